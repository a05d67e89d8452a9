"""The observers and the detector on recorded logs of any robot with a URDF.

Log format (CSV with a header row; one row per sample; SI units)::

    t, q1..qn, dq1..dqn, tau1..taun [, ddq1..ddqn] [, label]

``t`` in s (irregular steps allowed: the observers use the actual step), ``q`` rad,
``dq`` rad/s, ``tau`` the measured joint torque N·m, optional ``ddq`` rad/s² and
``label`` (1 during a collision, 0 otherwise). Missing columns, NaN cells, and
non-monotonic time stamps are refused with the row or column named (``sort=True``
sorts instead, and says how many rows moved); nothing is dropped silently.

Robot extras (JSON) hold what a URDF does not::

    {"robot": "panda", "armature": [...n] kg m^2, "payload": {"mass": kg, "com": [x, y, z] m},
     "torque_sign": [...n], "torque_scale": [...n],
     "friction": {"model": "sigmoid", "phi1": [...], "phi2": [...], "phi3": [...]}
               | {"model": "viscous_coulomb", "viscous": [...], "coulomb": [...], "offset": [...]}}

The measured torque enters the observers as ``sign * scale * tau``; the friction model is
the known internal disturbance ``rho`` (eq. 4) the observers compensate.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal as sps

from .detection import events, fixed_indicator, identify_tvdt, indicator, isolate
from .friction import friction_from_dict
from .metrics import rms
from .observers import PAPER_TABLE1, observer_from_params, run_observer
from .resources import open_text
from .scoring import detection_scores

__all__ = ["LogData", "read_log", "write_log", "RobotExtras", "accelerations", "run_offline"]


@dataclass
class LogData:
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    ddq: np.ndarray | None = None
    label: np.ndarray | None = None
    notes: list = field(default_factory=list)

    @property
    def n(self):
        return self.q.shape[1]


def read_log(path, n: int | None = None, sort: bool = False) -> LogData:
    """Read a CSV log (see the module docstring); ``n`` = expected joint count."""
    path = Path(path)
    try:
        with open_text(path) as f:  # plain or gzipped CSV
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader)]
            rows = list(reader)
    except FileNotFoundError:
        raise FileNotFoundError(f"log file not found: {path}") from None
    except StopIteration:
        raise ValueError(f"log file {path} is empty") from None
    if "t" not in header:
        raise ValueError(f"log {path}: missing column 't'")
    nq = sum(1 for h in header if h.startswith("q") and h[1:].isdigit())
    if nq == 0:
        raise ValueError(f"log {path}: no q1..qn columns")
    if n is not None and nq != n:
        raise ValueError(f"log {path} has {nq} joints (q1..q{nq}) but the robot model has {n}")
    need = [f"{p}{i}" for p in ("q", "dq", "tau") for i in range(1, nq + 1)]
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"log {path}: missing column(s) {missing}")
    has_ddq = all(f"ddq{i}" in header for i in range(1, nq + 1))
    idx = {h: i for i, h in enumerate(header)}
    data = np.full((len(rows), len(header)), np.nan)
    for r, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"log {path}: row {r + 2} has {len(row)} cells, the header has {len(header)}")
        try:
            data[r] = [float(x) for x in row]
        except ValueError:
            raise ValueError(f"log {path}: row {r + 2} has a non-numeric cell") from None
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"log {path}: NaN or inf at row {r + 2}, column {header[c]!r} "
                         f"({len(np.unique(bad[:, 0]))} bad row(s) in all)")
    if len(rows) < 2:
        raise ValueError(f"log {path}: at least two samples are needed")
    col = lambda p: data[:, [idx[f"{p}{i}"] for i in range(1, nq + 1)]]  # noqa: E731
    t = data[:, idx["t"]]
    notes = []
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        if not sort:
            raise ValueError(f"log {path}: time stamps not strictly increasing at row {k + 3} "
                             f"(t = {t[k + 1]} after {t[k]}); pass sort=True (--sort) to sort them")
        order = np.argsort(t, kind="stable")
        moved = int(np.sum(order != np.arange(len(t))))
        data, t = data[order], t[order]
        if np.any(np.diff(t) == 0):
            dup = int(np.sum(np.diff(t) == 0))
            raise ValueError(f"log {path}: {dup} duplicate time stamp(s) after sorting; refusing to guess")
        notes.append(f"sorted: {moved} rows moved to make t increasing")
    label = data[:, idx["label"]] if "label" in idx else None
    if label is not None and not np.all(np.isin(label, (0.0, 1.0))):
        raise ValueError(f"log {path}: the label column must hold 0 or 1")
    return LogData(t, col("q"), col("dq"), col("tau"), col("ddq") if has_ddq else None,
                   None if label is None else label.astype(bool), notes)


def write_log(path, t, q, dq, tau, ddq=None, label=None) -> Path:
    path = Path(path)
    q = np.asarray(q)
    n = q.shape[1]
    header = ["t"] + [f"{p}{i}" for p in ("q", "dq", "tau") for i in range(1, n + 1)]
    cols = [np.asarray(t)[:, None], q, dq, tau]
    if ddq is not None:
        header += [f"ddq{i}" for i in range(1, n + 1)]
        cols.append(ddq)
    if label is not None:
        header.append("label")
        cols.append(np.asarray(label, float)[:, None])
    data = np.hstack(cols)
    with open(path, "w", newline="") as f:
        f.write(",".join(header) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.10g")
    return path


@dataclass
class RobotExtras:
    robot: str = ""
    armature: np.ndarray | None = None
    payload: tuple | None = None
    torque_sign: np.ndarray | None = None
    torque_scale: np.ndarray | None = None
    friction: object = None

    @classmethod
    def load(cls, path, n: int) -> RobotExtras:
        try:
            d = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"robot extras file not found: {path}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"malformed robot extras file {path}: {exc}") from exc
        allowed = {"robot", "armature", "payload", "torque_sign", "torque_scale", "friction", "comment"}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"robot extras file {path}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")

        def vec(k):
            if k not in d:
                return None
            v = np.broadcast_to(np.asarray(d[k], float), (n,)).copy() if np.size(d[k]) in (1, n) else None
            if v is None:
                raise ValueError(f"robot extras {k} has {np.size(d[k])} entries, the robot has {n} joints")
            return v

        payload = None
        if "payload" in d:
            payload = (float(d["payload"]["mass"]), tuple(d["payload"].get("com", (0.0, 0.0, 0.0))))
        fr = friction_from_dict(d["friction"], n) if "friction" in d else None
        return cls(d.get("robot", ""), vec("armature"), payload, vec("torque_sign"), vec("torque_scale"), fr)

    def corrected_torque(self, tau):
        tau = np.asarray(tau, float)
        if self.torque_sign is not None:
            tau = tau * self.torque_sign
        if self.torque_scale is not None:
            tau = tau * self.torque_scale
        return tau


def accelerations(t, dq, cutoff_hz: float = 20.0, order: int = 4, causal: bool = False):
    """Joint accelerations for the TVDT regressor (rad/s²), at the log's time stamps.

    The velocities are resampled on a uniform grid at the median step, low-pass filtered by a
    Butterworth filter (scipy ``butter``, second-order sections) and differentiated.
    ``causal=False``: zero-phase ``sosfiltfilt`` then central differences (offline, as the paper's
    ``filtfilt``). ``causal=True``: ``sosfilt`` then backward differences (what a controller can
    compute online; it lags by the filter's group delay, about ``order / (2 pi cutoff)`` s for ``order``
    poles at low frequency).
    """
    t = np.asarray(t, float)
    dq = np.asarray(dq, float)
    h = float(np.median(np.diff(t)))
    fs = 1.0 / h
    if not 0 < cutoff_hz < fs / 2:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie in (0, {fs / 2:.1f}) Hz (half the sample rate)")
    tu = np.arange(t[0], t[-1] + 0.5 * h, h)
    vu = np.stack([np.interp(tu, t, dq[:, j]) for j in range(dq.shape[1])], axis=1)
    sos = sps.butter(order, cutoff_hz, fs=fs, output="sos")
    if causal:
        vf = sps.sosfilt(sos, vu - vu[0], axis=0) + vu[0]
        au = np.vstack([np.zeros((1, vu.shape[1])), np.diff(vf, axis=0) / h])
    else:
        vf = sps.sosfiltfilt(sos, vu, axis=0)
        au = np.gradient(vf, h, axis=0)
    return np.stack([np.interp(t, tu, au[:, j]) for j in range(dq.shape[1])], axis=1)


def run_offline(log: LogData, model, extras: RobotExtras | None = None, observers=None, tvdt=None,
                identify: bool = False, identify_fraction: float = 1.0, safety: float = 1.2,
                threshold=None, robot: str = "") -> dict:
    """Observers, TVDT and detection on a log.

    Parameters
    ----------
    model : RobotModel with ``terms`` or ``momentum``/``beta``.
    observers : dict name -> parameter dataclass (default: Table 1).
    tvdt : TVDT, a TVDT per observer (dict), or None.
    identify : identify a TVDT per observer on the first ``identify_fraction`` of the log.
    threshold : fixed per-joint threshold (N·m) used when there is no TVDT.
    """
    extras = extras or RobotExtras()
    observers = observers or PAPER_TABLE1
    n = log.n
    if model.n != n:
        raise ValueError(f"the log has {n} joints but the model has {model.n}")
    if hasattr(model, "terms"):
        p, beta = model.terms(log.q, log.dq)
    else:
        p, beta = model.momentum(log.q, log.dq), model.beta(log.q, log.dq)
    tau = extras.corrected_torque(log.tau)
    rho = extras.friction(log.dq) if extras.friction is not None else None
    ddq_off = log.ddq if log.ddq is not None else accelerations(log.t, log.dq)
    ddq_on = accelerations(log.t, log.dq, causal=True)
    out = {"t": log.t, "ddq_offline": ddq_off, "ddq_online": ddq_on, "estimates": {}, "flags": {},
           "events": {}, "tvdt": {}, "metrics": {}, "notes": list(log.notes),
           "ddq_online_vs_offline_rms": rms(ddq_on - ddq_off, axis=0).tolist()}
    n_id = int(round(identify_fraction * len(log.t)))
    for name, params in observers.items():
        r = run_observer(observer_from_params(params, n), log.t, tau, p, beta, rho)
        out["estimates"][name] = r
        T = tvdt.get(name) if isinstance(tvdt, dict) else tvdt
        if identify:  # on the collision-free samples of the identification part only
            fr = np.ones(n_id, bool) if log.label is None else ~log.label[:n_id]
            T = identify_tvdt(r[:n_id][fr], log.q[:n_id][fr], log.dq[:n_id][fr], ddq_off[:n_id][fr], safety=safety,
                              robot=robot, observer=name)
        if T is not None:
            if T.n != n:
                raise ValueError(f"the TVDT has {T.n} joints, the log {n}")
            lo, up = T.envelope(log.q, log.dq, ddq_off)
            flags = indicator(r, lo, up)
            out["tvdt"][name] = T
        elif threshold is not None:
            flags = fixed_indicator(r, np.broadcast_to(threshold, (n,)))
        else:
            flags = np.zeros_like(r, bool)
        out["flags"][name] = flags
        out["events"][name] = events(log.t, flags, r)
        out["isolated_link"] = {**out.get("isolated_link", {}), name: isolate(flags)}
        test = slice(n_id, None) if identify and identify_fraction < 1 else slice(None)
        m = {"rms_residual_nm": rms(r[test], axis=0).tolist(),
             "alarm_samples": int(flags[test].any(axis=1).sum()),
             "alarm_events": len(events(log.t[test], flags[test]))}
        if log.label is not None:
            m.update(detection_scores(log.t[test], flags[test], log.label[test]))
        out["metrics"][name] = m
    return out
