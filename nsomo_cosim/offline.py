"""The observers and the detector on one recorded log (``nsomo-cosim offline run``): the one-log pipeline.

The log format and robot extras: :mod:`nsomo_cosim.logs`; saved detector models for several logs:
:mod:`nsomo_cosim.detector_model`.
"""

from __future__ import annotations

import numpy as np

from .detection import events, fixed_indicator, indicator, isolate
from .errors import InputError
from .logs import LogData, RobotExtras
from .metrics import rms
from .observers import PAPER_TABLE1, observer_from_params, run_observer
from .scoring import detection_scores
from .signals import accelerations
from .thresholds import identify_tvdts

__all__ = ["run_offline", "observer_residuals", "GAP_STEPS"]

#: gaps longer than this many median steps are sub-stepped (:func:`nsomo_cosim.observers.run_observer`)
GAP_STEPS = 2.5


def observer_residuals(observers: dict, t, tau, p, beta, rho=None, notes: list | None = None) -> dict:
    """The residual step of every recorded-log command: each observer of ``observers`` (name -> parameters) run
    over the log, ``(N, n)`` each; gaps longer than :data:`GAP_STEPS` median steps are sub-stepped, and the first
    note of each kind is appended to ``notes``."""
    n = np.shape(tau)[1]
    max_step = GAP_STEPS * float(np.median(np.diff(t)))
    out = {}
    for name, params in observers.items():
        gaps: list = []
        out[name] = run_observer(observer_from_params(params, n), t, tau, p, beta, rho, max_step=max_step,
                                 report=gaps, backend="auto")
        if notes is not None:
            notes += [g for g in gaps if g not in notes]
    return out


def run_offline(log: LogData, model, extras: RobotExtras | None = None, observers=None, tvdt=None,
                identify: bool = False, identify_fraction: float = 1.0, safety: float = 1.2,
                threshold=None, robot: str = "", cutoff_hz: float | None = None) -> dict:
    """Observers, TVDT and detection on a log.

    Parameters
    ----------
    model : RobotModel (its ``terms``, compiled where it has such a path).
    observers : dict name -> parameter dataclass (default: Table 1).
    tvdt : TVDT, a TVDT per observer (dict), or None.
    identify : identify a TVDT per observer on the first ``identify_fraction`` of the log.
    threshold : fixed per-joint threshold (N·m) used when there is no TVDT.
    cutoff_hz : low-pass cutoff of the accelerations (default: :func:`nsomo_cosim.signals.accelerations`'s).
    """
    extras = extras or RobotExtras()
    observers = observers or PAPER_TABLE1
    n = log.n
    if model.n != n:
        raise InputError(f"the log has {n} joints but the model has {model.n}")
    p, beta = model.terms(log.q, log.dq, backend="auto")
    tau = extras.corrected_torque(log.tau)
    rho = extras.friction(log.dq) if extras.friction is not None else None
    # accelerations: the zero-phase (offline) estimate, kept only where a TVDT needs it, and its RMS distance to
    # the causal (online) one, computed a joint at a time (a 1-h 1 kHz log keeps no extra full-size array)
    need_ddq = identify or tvdt is not None or log.ddq is not None
    ddq_off = log.ddq if log.ddq is not None else (accelerations(log.t, log.dq, cutoff_hz) if need_ddq else None)
    online_rms = []
    for j in range(n):
        a_off = ddq_off[:, j] if ddq_off is not None else accelerations(log.t, log.dq[:, j:j + 1], cutoff_hz)[:, 0]
        online_rms.append(float(rms(accelerations(log.t, log.dq[:, j:j + 1], cutoff_hz, causal=True)[:, 0] - a_off)))
    out = {"t": log.t, "ddq_offline": ddq_off, "estimates": {}, "flags": {},
           "events": {}, "tvdt": {}, "metrics": {}, "notes": list(log.notes),
           "ddq_online_vs_offline_rms": online_rms}
    n_id = int(round(identify_fraction * len(log.t)))
    out["estimates"] = observer_residuals(observers, log.t, tau, p, beta, rho, out["notes"])
    del p, beta, rho  # the model terms are done with: a long log's detection runs without them
    if identify:  # on the collision-free samples of the identification part only; one regressor for all observers
        fr = np.ones(n_id, bool) if log.label is None else ~log.label[:n_id]
        identified = identify_tvdts({name: r[:n_id][fr] for name, r in out["estimates"].items()}, log.q[:n_id][fr],
                                    log.dq[:n_id][fr], ddq_off[:n_id][fr], safety=safety, robot=robot)
    for name, r in out["estimates"].items():
        T = identified[name] if identify else (tvdt.get(name) if isinstance(tvdt, dict) else tvdt)
        if T is not None:
            if T.n != n:
                raise InputError(f"the TVDT has {T.n} joints, the log {n}")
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
