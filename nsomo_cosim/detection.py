"""Collision detection and isolation on residuals (Section 4): the indicator of eq. (49) against a TVDT
envelope (:mod:`nsomo_cosim.thresholds`) or fixed thresholds, isolation by eq. (50) (a contact on link i
loads joints 1..i, so the highest flagged joint is the collided link), debouncing, and events.
"""

from __future__ import annotations

import numpy as np

__all__ = ["indicator", "fixed_indicator", "isolate", "debounce", "events"]


def indicator(r, lower, upper) -> np.ndarray:
    """Eq. (49): 1 where the residual leaves the envelope."""
    r = np.asarray(r, float)
    return (r > upper) | (r < lower)


def fixed_indicator(r, threshold) -> np.ndarray:
    """A fixed per-joint threshold on ``|r|`` (as robot vendors ship)."""
    return np.abs(np.asarray(r, float)) > np.asarray(threshold, float)


def isolate(flags) -> np.ndarray:
    """Eq. (50): the collided link, the highest flagged joint (1-based); 0 where none is flagged."""
    f = np.asarray(flags, bool)
    n = f.shape[-1]
    idx = np.where(f, np.arange(1, n + 1), 0)
    return idx.max(axis=-1)


def debounce(flags, k: int) -> np.ndarray:
    """Keep a flag only once it has been raised for ``k`` consecutive samples (time axis first)."""
    f = np.asarray(flags, bool)
    if k <= 1:
        return f
    c = np.cumsum(f, axis=0, dtype=np.int64)
    shifted = np.concatenate([np.zeros((k,) + f.shape[1:], np.int64), c[:-k]], axis=0)
    return (c - shifted) >= k


def events(t, flags, r=None, min_gap_s: float = 0.0) -> list[dict]:
    """Collision events from an any-joint flag series: onset, end, peak |r| and links.

    ``flags`` is (N, n); an event is a maximal run of samples with any joint flagged
    (:func:`nsomo_cosim.scoring.runs`); runs whose gap (from one's last sample to the next's first) is at
    most ``min_gap_s`` are merged.
    """
    from .scoring import runs

    t = np.asarray(t, float)
    f = np.asarray(flags, bool)
    spans = runs(f.any(axis=-1)).tolist()
    merged = []
    for a, b in spans:
        if merged and min_gap_s > 0 and t[a] - t[merged[-1][1] - 1] <= min_gap_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = []
    for a, b in merged:
        sl = slice(a, b)
        ev = {"onset_s": float(t[a]), "end_s": float(t[b - 1]), "joints": sorted(set(np.nonzero(f[sl].any(0))[0] + 1)),
              "link": int(isolate(f[sl].any(0)))}
        if r is not None:
            ra = np.abs(np.asarray(r, float)[sl])
            ev["peak_nm"] = float(ra.max())
            ev["peak_joint"] = int(np.unravel_index(np.argmax(ra), ra.shape)[1] + 1)
        out.append(ev)
    return out
