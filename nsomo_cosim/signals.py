"""Signals derived from recorded or simulated motion: joint accelerations for the TVDT regressor."""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["accelerations"]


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
        raise InputError(f"the log has {t.size} samples; accelerations need at least {3 * (2 * order + 1)}")
    if not 0 < cutoff_hz < fs / 2:
        raise InputError(f"cutoff {cutoff_hz} Hz must lie in (0, {fs / 2:.1f}) Hz (half the sample rate)")
    tu = np.arange(t[0], t[-1] + 0.5 * h, h)
    from scipy import signal as sps  # imported on use: 0.8 s, which a command that never filters should not pay

    sos = sps.butter(order, cutoff_hz, fs=fs, output="sos")
    out = np.empty_like(dq)
    for j in range(dq.shape[1]):  # one joint at a time: the filters' work arrays stay one column long
        vu = np.interp(tu, t, dq[:, j])
        if causal:
            vf = sps.sosfilt(sos, vu - vu[0]) + vu[0]
            au = np.concatenate([[0.0], np.diff(vf) / h])
        else:
            au = np.gradient(sps.sosfiltfilt(sos, vu), h)
        out[:, j] = np.interp(t, tu, au)
    return out
