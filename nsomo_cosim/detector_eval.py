"""Evaluating a detector model on collision-free logs: synthetic external-torque pulses of known timing, the
standard scores of a model on a free log with and without them, leave-one-log-out, and the choices the logs
themselves support: the threshold rule (:func:`select_rule`) and NSOMO's update (:func:`select_discretization`).
The model itself (identify, calibrate, detect) is :mod:`nsomo_cosim.detector_model`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .detector_model import DetectorModel, Session, detect, identify, identify_rules
from .errors import InputError
from .scoring import FALSE_ALARM_BUDGET, describe_delay, detection_scores

__all__ = ["synthetic_pulses", "with_pulses", "pulse_amplitude", "score_free_log", "describe_score",
           "leave_one_out", "select_rule", "select_discretization", "NSOMO_DISCRETIZATIONS", "SELECT_PULSES",
           "SELECT_BUDGET"]


def synthetic_pulses(t, thresholds_nm, n_pulses: int = 12, amplitude_factor: float = 2.0, rise_s: float = 0.03,
                     hold_s: float = 0.3, seed: int = 0, joints=None, start_s: float | None = None,
                     end_s: float | None = None, shape: str = "trapezoid"):
    """Trapezoidal external-torque pulses of known timing to add to a collision-free log (the one pulse
    generator of the package: the studies, ``panda-log`` and ``offline`` scores use it).

    Pulse i acts on joint ``joints[i mod len(joints)]`` (0-based; default every joint in turn) with amplitude
    ``amplitude_factor × thresholds_nm[j]`` and random sign, rising linearly over ``rise_s``, held ``hold_s``,
    falling over ``rise_s`` (``shape="hann"``: a raised cosine over the same width ``2 rise_s + hold_s``); onsets are
    spread over ``[start_s, end_s]`` (default the log less 0.5 s at each end),
    one at a random place in each of ``n_pulses`` equal slots. Returns ``(E (N, n) N·m, label (N,) bool, onsets
    (K,) s)``. Inject with ``tau - E`` (the actuators would have needed ``tau - E`` for the recorded motion had
    ``E`` acted), so the observers estimate ``+E``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0.0, 20.0, 0.01)
    >>> E, label, onsets = synthetic_pulses(t, [10.0, 4.0], n_pulses=4)
    >>> onsets.size, float(np.abs(E).max(axis=0)[1])
    (4, 8.0)
    """
    t = np.asarray(t, float)
    thr = np.asarray(thresholds_nm, float)
    n = thr.size
    joints = list(range(n)) if joints is None else [int(j) for j in joints]
    if not joints or min(joints) < 0 or max(joints) >= n:
        raise InputError(f"pulse joints must be in 0..{n - 1}, got {joints}")
    if shape not in ("trapezoid", "hann"):
        raise InputError(f"pulse shape must be 'trapezoid' or 'hann', got {shape!r}")
    rng = np.random.default_rng(seed)
    width = 2 * rise_s + hold_s
    start = t[0] + 0.5 if start_s is None else float(start_s)
    last = t[-1] - width - 0.5 if end_s is None else float(end_s) - width  # the last onset a slot may start at
    slots = np.linspace(start, last, n_pulses + 1)
    gap = slots[1] - slots[0] - width
    if gap <= 0:
        raise InputError(f"{last + width - start:.1f} s of log is too short for {n_pulses} pulses of {width:.2f} s")
    onsets = slots[:-1] + rng.uniform(0.1, 0.9, n_pulses) * gap
    E = np.zeros((t.size, n))
    label = np.zeros(t.size, bool)
    for i, on in enumerate(onsets):
        j = joints[i % len(joints)]
        x = t - on
        if shape == "hann":
            inside = (x >= 0) & (x < width)
            form = np.where(inside, 0.5 * (1 - np.cos(2 * np.pi * x / width)), 0.0)
        else:
            form = np.clip(np.minimum(x / rise_s, (width - x) / rise_s), 0.0, 1.0)
            inside = form > 0
        E[:, j] += np.sign(rng.uniform(-1, 1)) * amplitude_factor * thr[j] * form
        label |= inside
    return E, label, onsets


def with_pulses(session: Session, E, label) -> Session:
    """The session with the external torque ``E`` injected (``tau - E``) and ``label`` as its label."""
    return replace(session, log=replace(session.log, tau=session.log.tau - E, label=np.asarray(label, bool)))


def pulse_amplitude(model: DetectorModel) -> np.ndarray:
    """The largest threshold half-width among the model's observers, per joint (N·m): the reference amplitude of
    the synthetic pulses of :func:`score_free_log`, the same for every observer."""
    return np.max([T.half_width() for T in model.thresholds.values()], axis=0)


def score_free_log(model: DetectorModel, session: Session, amplitude_nm, pulse_factor: float = 2.0,
                   n_pulses: int = 12, rise_s: float = 0.03, free: dict | None = None) -> dict:
    """A detector on a collision-free log: per observer its false-alarm samples there (standard metrics) and
    its detection of :func:`synthetic_pulses` of ``pulse_factor × amplitude_nm`` (per joint), rising over
    ``rise_s``, added to it. ``free``: :func:`detect` of ``model`` on ``session`` where the caller has it already
    (several pulse families on one log)."""
    s = session
    free = detect(model, s) if free is None else free
    k_pulses = min(n_pulses, max(1, int((s.t[-1] - s.t[0]) / 1.5)))  # at most one per 1.5 s of log
    E, label, _ = synthetic_pulses(s.t, amplitude_nm, n_pulses=k_pulses, amplitude_factor=pulse_factor, rise_s=rise_s)
    pulsed = detect(model, with_pulses(s, E, label))
    out = {}
    for k in model.observers:
        fa = detection_scores(s.t, free["flags"][k], np.zeros(s.t.size))
        pu = detection_scores(s.t, pulsed["flags"][k], label)
        out[k] = {"false_alarm_fraction": fa["false_alarm_fraction"], "false_alarm_samples": fa["false_alarm_samples"],
                  "false_alarm_events": fa["false_alarm_events"],
                  "thresholds_nm": model.thresholds[k].half_width().tolist(),
                  "pulses_detected": pu["detected"], "pulses": pu["events"], "median_delay_ms": pu["median_delay_ms"],
                  "max_delay_ms": pu["max_delay_ms"], "pulse_delay_ms": pu["event_delay_ms"],
                  "pulse_false_alarm_fraction": pu["false_alarm_fraction"]}
    return out


def describe_score(v: dict) -> str:
    """One line of :func:`score_free_log`'s figures for one observer."""
    return (f"false-alarm samples {v['false_alarm_samples']} ({100 * v['false_alarm_fraction']:.2f} %), pulses "
            f"{v['pulses_detected']}/{v['pulses']}, {describe_delay(v['median_delay_ms'], v['max_delay_ms'])}")


def leave_one_out(urdf, sessions: list, observers: dict, rule: str = "fixed", safety: float = 1.2, robot: str = "",
                  pulse_factor: float = 2.0, n_pulses: int = 12, **kw) -> list[dict]:
    """For each session: identify on the others, then :func:`score_free_log` on the left-out one, with pulses of
    ``pulse_factor`` × the largest threshold among the observers, per joint."""
    if len(sessions) < 2:
        raise InputError("leave-one-log-out needs at least two logs")
    out = []
    for i, s in enumerate(sessions):
        others = [x for j, x in enumerate(sessions) if j != i]
        m = identify(urdf, others, observers, rule, safety, robot, **kw)
        amp = pulse_amplitude(m)
        scores = score_free_log(m, s, amp, pulse_factor, n_pulses)
        out.append({"left_out": s.name, "identified_on": [x.name for x in others],
                    "pulse_amplitude_nm": (pulse_factor * amp).tolist(),
                    "pulses": next(iter(scores.values()))["pulses"], "observers": scores})
    return out


#: the slow pulses a rule choice is judged on (1 x the reference, 150 ms rise: closer to a real collision)
SELECT_PULSES = {"pulse_factor": 1.0, "rise_s": 0.15}
#: the false-alarm budget of a rule choice (:data:`nsomo_cosim.scoring.FALSE_ALARM_BUDGET`)
SELECT_BUDGET = FALSE_ALARM_BUDGET


def _left_out(sessions: list, groups: list):
    """``(train, test)`` for each group of sessions left out in turn (``groups[i]`` labels ``sessions[i]``)."""
    for label in dict.fromkeys(groups):
        yield ([s for s, g in zip(sessions, groups, strict=True) if g != label],
               [s for s, g in zip(sessions, groups, strict=True) if g == label])


def _tally() -> dict:
    """A choice's figures over the logs left out, filled by :func:`_count` and closed by :func:`_close`."""
    return {"worst_false_alarm_fraction": 0.0, "detected": 0, "pulses": 0, "delays": []}


def _count(t: dict, v: dict) -> None:
    """Add one left-out log's score of one observer (:func:`score_free_log`) to a tally."""
    t["worst_false_alarm_fraction"] = max(t["worst_false_alarm_fraction"], v["false_alarm_fraction"])
    t["detected"] += v["pulses_detected"]
    t["pulses"] += v["pulses"]
    t["delays"].append(v["median_delay_ms"])


def _close(t: dict) -> dict:
    """A tally's median delay (ms): the median of the logs' medians, NaN where none detected a pulse."""
    d = np.asarray(t.pop("delays"), float)
    t["median_delay_ms"] = float(np.nanmedian(d)) if np.isfinite(d).any() else float("nan")
    return t


def select_rule(urdf, sessions: list, groups: list, observers: dict, safety: float = 1.5, robot: str = "",
                budget: float = SELECT_BUDGET, peak_quantile: float = 1.0):
    """Per observer, the threshold rule the sessions themselves support, and the model identified with it.

    Each group of sessions (``groups[i]`` labels ``sessions[i]``: a day, or each log its own) is left out in turn:
    the rest is identified with both rules (fixed and the paper's TVDT, eq. 43-46, the same ``safety``) and the
    left-out logs are scored with the same slow pulses (:data:`SELECT_PULSES`, referenced to the fixed model's
    thresholds). TVDT is chosen for an observer where its worst false-alarm fraction stays within ``budget`` and it
    detects at least as many pulses as fixed thresholds, no later (median of the logs' medians); otherwise fixed.
    Fewer than two groups: fixed, as nothing can be left out. ``peak_quantile``: the fixed candidate's peak
    (:func:`~nsomo_cosim.detector_model.fit_thresholds`), in every identification. Returns ``(model, report)``: the
    model identified on every session with the chosen rule per observer, and per observer the figures of both rules.
    """
    if len(groups) != len(sessions):
        raise InputError(f"select_rule: {len(groups)} group labels for {len(sessions)} sessions")
    labels = list(dict.fromkeys(groups))
    if len(labels) < 2:
        fixed = identify(urdf, sessions, observers, "fixed", safety, robot, peak_quantile=peak_quantile)
        return fixed, {k: {"rule": "fixed", "why": "one group: nothing to leave out"} for k in observers}
    tally = {k: {r: _tally() for r in ("fixed", "tvdt")} for k in observers}
    for train, test in _left_out(sessions, groups):
        models = identify_rules(urdf, train, observers, ("fixed", "tvdt"), safety, robot, peak_quantile=peak_quantile)
        amp = pulse_amplitude(models["fixed"])
        for r, m in models.items():
            for s in test:
                for k, v in score_free_log(m, s, amp, **SELECT_PULSES).items():
                    _count(tally[k][r], v)
    every = identify_rules(urdf, sessions, observers, ("fixed", "tvdt"), safety, robot, peak_quantile=peak_quantile)
    fixed, tvdt = every["fixed"], every["tvdt"]
    report, thresholds = {}, {}
    for k in observers:
        f, t = _close(tally[k]["fixed"]), _close(tally[k]["tvdt"])
        no_later = not (t["median_delay_ms"] > f["median_delay_ms"])  # nan (nothing detected) is not later
        take = t["worst_false_alarm_fraction"] <= budget and t["detected"] >= f["detected"] and no_later
        report[k] = {"rule": "tvdt" if take else "fixed", "fixed": f, "tvdt": t, "budget": budget,
                     "left_out": labels}
        thresholds[k] = (tvdt if take else fixed).thresholds[k]
    model = replace(fixed, thresholds=thresholds, provenance={**fixed.provenance, "rule_selection": report})
    return model, report


#: the NSOMO updates :func:`select_discretization` compares (eq. 17 stepped explicitly, backward Euler, the exact flow)
NSOMO_DISCRETIZATIONS = ("euler", "implicit", "exact")


def select_discretization(urdf, sessions: list, groups: list, observers: dict, rule: str = "fixed",
                          safety: float = 1.5, robot: str = "", budget: float = SELECT_BUDGET,
                          peak_quantile: float = 1.0):
    """NSOMO's update (:data:`NSOMO_DISCRETIZATIONS`) that the sessions themselves support, as :func:`select_rule`
    chooses a rule.

    Each group of sessions is left out in turn: the rest is identified with each update (NSOMO alone, the same
    ``rule`` and ``safety``) and the left-out logs are scored with the same slow pulses (:data:`SELECT_PULSES`,
    referenced to the thresholds of ``observers`` identified on the rest, so every update meets the same pulses).
    The update chosen keeps its worst false-alarm fraction within ``budget`` and detects the most pulses; between
    those, the sooner (median of the logs' medians); then the one ``observers`` has. With fewer than two groups, or
    no update within the budget, ``observers`` is kept. Returns ``(observers, report)``: ``observers`` with
    NSOMO's update chosen, and per update its figures."""
    if "NSOMO" not in observers:
        raise InputError("select_discretization chooses NSOMO's update; the observers have no NSOMO")
    if len(groups) != len(sessions):
        raise InputError(f"select_discretization: {len(groups)} group labels for {len(sessions)} sessions")
    given = observers["NSOMO"].discretization
    labels = list(dict.fromkeys(groups))
    if len(labels) < 2:
        return dict(observers), {"choice": given, "why": "one group: nothing to leave out"}
    cands = {d: {"NSOMO": replace(observers["NSOMO"], discretization=d)} for d in NSOMO_DISCRETIZATIONS}
    tally = {d: _tally() for d in cands}
    for train, test in _left_out(sessions, groups):
        amp = pulse_amplitude(identify(urdf, train, observers, rule, safety, robot, peak_quantile=peak_quantile))
        for d, obs in cands.items():
            m = identify(urdf, train, obs, rule, safety, robot, peak_quantile=peak_quantile)
            for s in test:
                _count(tally[d], score_free_log(m, s, amp, **SELECT_PULSES)["NSOMO"])
    for t in tally.values():
        _close(t)

    def rank(d):  # more pulses first, then sooner (nothing detected: last), then the given update
        t = tally[d]
        delay = t["median_delay_ms"] if np.isfinite(t["median_delay_ms"]) else float("inf")
        return (-t["detected"], delay, d != given)

    within = [d for d in cands if tally[d]["worst_false_alarm_fraction"] <= budget]
    choice = min(within, key=rank) if within else given
    report = {"choice": choice, "given": given, "budget": budget, "left_out": labels, **tally}
    return {**observers, "NSOMO": replace(observers["NSOMO"], discretization=choice)}, report
