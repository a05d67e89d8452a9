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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal as sps

from ._files import load_json
from ._validation import as_float_array, check_finite, check_positive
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


#: what a plausible log of a robot arm stays within (SI units); beyond it :func:`check_plausible` refuses
PLAUSIBLE = {"min_rows": 50, "q_abs_rad": 4 * np.pi, "dq_abs_rad_s": 20.0, "tau_abs_nm": 1e4,
             "step_s": (1e-5, 1.0), "gap_steps": 100}


def check_plausible(log: LogData, where: str = "log") -> None:
    """Refuse a log that is probably in other units or broken (one line naming the problem): fewer than 50
    rows; joint angles beyond ±4π rad (degrees?); speeds beyond 20 rad/s; torques beyond 10⁴ N·m; a median
    step outside [10 µs, 1 s] (milliseconds for seconds?); a gap of more than 100 median steps. The CLI's
    ``--accept-implausible`` skips this check."""
    P = PLAUSIBLE
    if log.t.size < P["min_rows"]:
        raise ValueError(f"{where} has {log.t.size} rows; at least {P['min_rows']} are needed")
    for name, x, lim, hint in (("q", log.q, P["q_abs_rad"], "angles in degrees?"),
                               ("dq", log.dq, P["dq_abs_rad_s"], "speeds in deg/s?"),
                               ("tau", log.tau, P["tau_abs_nm"], "torques in N·mm or raw units?")):
        m = float(np.abs(x).max())
        if m > lim:
            j = int(np.unravel_index(np.argmax(np.abs(x)), x.shape)[1]) + 1
            raise ValueError(f"{where}: |{name}{j}| reaches {m:.4g}, beyond {lim:.4g} ({hint}); pass "
                             "--accept-implausible if it is right")
    dt = np.diff(log.t)
    h = float(np.median(dt))
    if not P["step_s"][0] <= h <= P["step_s"][1]:
        raise ValueError(f"{where}: median time step {h:.4g} s is outside [{P['step_s'][0]:g}, {P['step_s'][1]:g}] s "
                         "(time in ms?); pass --accept-implausible if it is right")
    k = int(np.argmax(dt))
    if dt[k] > P["gap_steps"] * h:
        raise ValueError(f"{where}: a gap of {dt[k]:.4g} s ({dt[k] / h:.0f} median steps) at t = {log.t[k]:.4g} s; "
                         "split the log there, or pass --accept-implausible")


def read_log(path, n: int | None = None, sort: bool = False) -> LogData:
    """Read a CSV log (see the module docstring); ``n`` = expected joint count."""
    path = Path(path)
    try:
        with open_text(path) as f:  # plain or gzipped CSV
            reader = csv.reader(f)
            header = [h.strip().lstrip("\ufeff") for h in next(reader)]  # a byte-order mark is not a name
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
        d = load_json(path, "robot extras file")
        if not isinstance(d, dict):
            raise ValueError(f"robot extras file {path} must hold a JSON object, got {type(d).__name__}")
        allowed = {"robot", "armature", "payload", "torque_sign", "torque_scale", "friction", "comment"}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"robot extras file {path}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")

        def vec(k):
            if k not in d:
                return None
            v = as_float_array(f"robot extras {k}", d[k])
            if v.size not in (1, n) or v.ndim > 1:
                raise ValueError(f"robot extras {k} has {v.size} entries, the robot has {n} joints")
            return check_finite(f"robot extras {k}", np.broadcast_to(v, (n,)).copy())

        arm, sign, scale = vec("armature"), vec("torque_sign"), vec("torque_scale")
        if arm is not None and np.any(arm < 0):
            raise ValueError(f"robot extras armature must be >= 0 (kg m^2), got {arm.tolist()}")
        if sign is not None and not np.all(np.isin(sign, (-1.0, 1.0))):
            raise ValueError(f"robot extras torque_sign must be +1 or -1 per joint, got {sign.tolist()}")
        if scale is not None and np.any(scale <= 0):
            raise ValueError(f"robot extras torque_scale must be > 0 per joint (a sign goes in torque_sign), got "
                             f"{scale.tolist()}")
        payload = None
        if "payload" in d:
            pl = d["payload"]
            if not isinstance(pl, dict) or "mass" not in pl or set(pl) - {"mass", "com"}:
                raise ValueError(f"robot extras payload must be {{\"mass\": kg, \"com\": [x, y, z] m}}, got {pl!r}")
            mass = check_positive("robot extras payload mass (kg)", as_float_array("payload mass", pl["mass"]))
            com = check_finite("robot extras payload com (m)", pl.get("com", (0.0, 0.0, 0.0)))
            if np.ndim(mass) != 0 or np.shape(com) != (3,):
                raise ValueError(f"robot extras payload: mass must be one number and com three, got {pl!r}")
            payload = (float(mass), tuple(float(c) for c in com))
        try:
            fr = friction_from_dict(d["friction"], n) if "friction" in d else None
        except KeyError as exc:
            raise ValueError(f"robot extras friction lacks {exc}") from None
        if "robot" in d and not isinstance(d["robot"], str):
            raise ValueError(f"robot extras robot must be a name (string), got {d['robot']!r}")
        return cls(d.get("robot", ""), arm, payload, sign, scale, fr)

    def corrected_torque(self, tau):
        tau = np.asarray(tau, float)
        if self.torque_sign is not None:
            tau = tau * self.torque_sign
        if self.torque_scale is not None:
            tau = tau * self.torque_scale
        return tau


def accelerations(t, dq, cutoff_hz: float | None = None, order: int = 4, causal: bool = False):
    """Joint accelerations for the TVDT regressor (rad/s²), at the log's time stamps.

    The velocities are resampled on a uniform grid at the median step, low-pass filtered by a
    Butterworth filter (scipy ``butter``, second-order sections; cutoff 20 Hz, or a quarter of the sample
    rate for logs slower than 80 Hz) and differentiated.
    ``causal=False``: zero-phase ``sosfiltfilt`` then central differences (offline, as the paper's
    ``filtfilt``). ``causal=True``: ``sosfilt`` then backward differences (what a controller can
    compute online; it lags by the filter's group delay, about ``order / (2 pi cutoff)`` s for ``order``
    poles at low frequency).
    """
    t = np.asarray(t, float)
    dq = np.asarray(dq, float)
    h = float(np.median(np.diff(t)))
    fs = 1.0 / h
    cutoff_hz = min(20.0, 0.25 * fs) if cutoff_hz is None else cutoff_hz  # 20 Hz, or fs/4 for slow logs
    if t.size < 3 * (2 * order + 1):
        raise ValueError(f"the log has {t.size} samples; accelerations need at least {3 * (2 * order + 1)}")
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
        gaps = []
        r = run_observer(observer_from_params(params, n), log.t, tau, p, beta, rho,
                         max_step=2.5 * float(np.median(np.diff(log.t))), report=gaps)
        out["notes"] += [g for g in gaps if g not in out["notes"]]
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
            detection = "tvdt"
        elif threshold is not None:
            flags = fixed_indicator(r, np.broadcast_to(threshold, (n,)))
            detection = "fixed"
        else:
            flags = np.zeros_like(r, bool)
            detection = "off (no TVDT or threshold: no sample can be flagged)"
        out["flags"][name] = flags
        out["events"][name] = events(log.t, flags, r)
        out["isolated_link"] = {**out.get("isolated_link", {}), name: isolate(flags)}
        test = slice(n_id, None) if identify and identify_fraction < 1 else slice(None)
        m = {"detection": detection, "rms_residual_nm": rms(r[test], axis=0).tolist(),
             "alarm_samples": int(flags[test].any(axis=1).sum()),
             "alarm_events": len(events(log.t[test], flags[test]))}
        if log.label is not None:
            m.update(detection_scores(log.t[test], flags[test], log.label[test]))
        out["metrics"][name] = m
    return out
