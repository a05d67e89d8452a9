"""Detection scores against a label: the standard metrics, one implementation for simulated and recorded runs.

Definitions (stated in the README):

* an **event** is a maximal run of samples with ``label = 1``; it is **detected** when any sample
  inside the run is flagged;
* **delay** = time of the first flagged sample inside the run − time of the run's first sample,
  over the detected runs whose onset is observed (a run that starts at the log's first sample
  has none); reported as median, max and mean (ms);
* **false-alarm samples** = flagged samples with ``label = 0``: a count, and a fraction of **all**
  ``label = 0`` samples; **false-alarm events** = maximal runs of them, with how many touch a label
  (are adjacent to a labelled sample).

A grace window after each labelled run (flags up to ``grace_s`` after it neither count as false
alarms nor, if the run had none, as a late detection) is a separately named variant,
:func:`detection_scores_with_grace`, never the default and never reported alone.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

__all__ = ["runs", "detection_scores", "detection_scores_with_grace", "describe_delay", "FALSE_ALARM_BUDGET"]

#: the false-alarm budget a detector on collision-free motion is judged against: 0.5 % of its samples (the
#: leave-one-out warning of ``offline identify``, the threshold-rule choice, the studies' "not worse")
FALSE_ALARM_BUDGET = 0.005


def runs(mask) -> np.ndarray:
    """Maximal runs of ``True`` in a 1-D boolean series, as ``(K, 2)`` ``[start, stop)`` index pairs."""
    m = np.asarray(mask, bool)
    if m.ndim != 1:
        raise InputError(f"runs() takes a 1-D series, got shape {m.shape}")
    d = np.diff(np.concatenate([[0], m.view(np.int8), [0]]))
    return np.stack([np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]], axis=1)


def _inputs(t, flags, label):
    t = np.asarray(t, float)
    f = np.asarray(flags, bool)
    f = f.any(axis=-1) if f.ndim == 2 else f
    lab = np.asarray(label)
    if t.ndim != 1 or f.shape != t.shape or lab.shape != t.shape:
        raise InputError(f"t, flags and label must have one sample each: t {t.shape}, flags "
                         f"{np.shape(flags)}, label {lab.shape}")
    if not np.all(np.isin(lab, (0, 1))):
        raise InputError("label must hold only 0 and 1")
    return t, f, lab.astype(bool)


def _stats_ms(delays):
    d = 1e3 * np.asarray(delays, float)
    nan = float("nan")
    return {"delay_ms": d.tolist(), "median_delay_ms": float(np.median(d)) if d.size else nan,
            "max_delay_ms": float(d.max()) if d.size else nan, "mean_delay_ms": float(d.mean()) if d.size else nan}


def detection_scores(t, flags, label) -> dict:
    """The standard metrics (module docstring).

    Parameters
    ----------
    t : (N,) sample times (s).
    flags : (N,) or (N, n) alarm flags (any joint counts).
    label : (N,) 1 during a collision, 0 otherwise.

    Returns
    -------
    dict with ``events``, ``detected``, ``missed``, ``delay_ms`` (per detected run with an observed
    onset), ``event_delay_ms`` (per run, in order: its delay, NaN where it is missed or its onset unobserved,
    so that two detectors compare run by run), ``median_delay_ms``, ``max_delay_ms``, ``mean_delay_ms``,
    ``delays_observed`` (how many runs have an observed onset), ``false_alarm_samples``, ``label0_samples``,
    ``false_alarm_fraction``, ``false_alarm_events``, ``false_alarm_events_touching_label``,
    ``flagged_samples``, ``variant`` = ``"standard"``.

    Examples
    --------
    One collision (samples 3-5), flagged from its second sample; one stray flag before it:

    >>> import numpy as np
    >>> t = np.arange(10) * 0.01
    >>> label = np.array([0, 0, 0, 1, 1, 1, 0, 0, 0, 0], bool)
    >>> flags = np.array([0, 1, 0, 0, 1, 1, 0, 0, 0, 0], bool)
    >>> d = detection_scores(t, flags, label)
    >>> d["detected"], round(d["median_delay_ms"], 9), d["false_alarm_samples"], round(d["false_alarm_fraction"], 4)
    (1, 10.0, 1, 0.1429)
    """
    t, f, lab = _inputs(t, flags, label)
    ev = runs(lab)
    detected, delays, per_event = 0, [], []
    for a, b in ev:
        hit = np.nonzero(f[a:b])[0]
        per_event.append(np.nan)
        if hit.size:
            detected += 1
            if a > 0:
                delays.append(t[a + hit[0]] - t[a])
                per_event[-1] = 1e3 * delays[-1]
    fa = f & ~lab
    fa_runs = runs(fa)
    touch = 0
    for a, b in fa_runs:
        if (a > 0 and lab[a - 1]) or (b < lab.size and lab[b]):
            touch += 1
    n0 = int((~lab).sum())
    return {"variant": "standard", "events": int(len(ev)), "detected": int(detected), "missed": int(len(ev) - detected),
            **_stats_ms(delays), "event_delay_ms": per_event, "delays_observed": int(sum(1 for a, _ in ev if a > 0)),
            "false_alarm_samples": int(fa.sum()), "label0_samples": n0,
            "false_alarm_fraction": float(fa.sum() / n0) if n0 else float("nan"),
            "false_alarm_events": int(len(fa_runs)), "false_alarm_events_touching_label": int(touch),
            "flagged_samples": int(f.sum())}


def detection_scores_with_grace(t, flags, label, grace_s: float) -> dict:
    """A lenient variant, named as such: the events are the same label runs, but a run also counts as
    detected by a flag up to ``grace_s`` after its last sample (a late detection, its delay measured from
    the onset), and flags in that window are not false alarms."""
    if not grace_s >= 0:
        raise InputError(f"grace_s must be >= 0, got {grace_s}")
    t, f, lab = _inputs(t, flags, label)
    ev = runs(lab)
    grace = np.zeros_like(lab)
    ends = [int(np.searchsorted(t, t[b - 1] + grace_s, side="right")) for _, b in ev]
    for (_, b), e in zip(ev, ends, strict=True):
        grace[b:e] = True
    detected, delays = 0, []
    for (a, _), e in zip(ev, ends, strict=True):
        hit = np.nonzero(f[a:e])[0]
        if hit.size:
            detected += 1
            if a > 0:
                delays.append(t[a + hit[0]] - t[a])
    out = detection_scores(t, f & ~grace, lab)  # false alarms outside labels and grace windows
    out.update({"variant": f"grace {grace_s:g} s after each label (lenient)", "detected": int(detected),
                "missed": int(len(ev) - detected), **_stats_ms(delays), "flagged_samples": int(f.sum())})
    return out


def describe_delay(median_ms: float, max_ms: float, digits: int = 0) -> str:
    """``"delay median 15 / max 40 ms"``, or ``"no delay (nothing detected)"`` when no event was detected (the
    statistics are NaN then)."""
    if not (math.isfinite(median_ms) and math.isfinite(max_ms)):
        return "no delay (nothing detected)"
    return f"delay median {median_ms:.{digits}f} / max {max_ms:.{digits}f} ms"
