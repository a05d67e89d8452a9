"""Estimation metrics of the paper's Table 2 (and Table 3's delay and RMS).

Signals are sampled at ``t_k = t0 + k h``; arrays have the time axis first.
Integrals are rectangle sums over the samples ``k = 0 .. N-1`` (the value at
``t_k`` held over ``[t_k, t_k + h)``), which is what a 1 kHz data logger gives.

Definitions (the paper gives only IAE's formula; the rest are our readings,
stated in the README):

* **IAE** ``= ∫_0^{t_f} |tau_hat - tau_ext| dt`` per joint (N·m·s; the paper
  prints "Nm").
* **delay**: the lag (s) maximising the cross-correlation
  ``c(L) = Σ_k tau_hat[k + L] tau_ext[k]`` over a window of whole periods;
  refined by a parabola through the three best lags.
* **rise time**: first time after ``t_search`` at which ``tau_hat`` reaches
  ``fraction × level``.
* **settling time**: after each jump of a piecewise-constant ``tau_ext``, the
  time until ``|tau_hat - tau_ext|`` stays inside the band until the next jump;
  the mean over the jumps whose hold interval lies inside the record.
* **chattering**: RMS of ``tau_hat - tau_ext`` over the second half of each hold
  interval (the estimate has settled there, so what is left is chattering and noise).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["iae", "rms", "xcorr_delay", "valid_correlation", "rise_time", "settling_times", "hold_rms"]


def iae(est, truth, h):
    """Integral of the absolute error per joint, ``(..., n)`` (N·m·s)."""
    e = np.asarray(est, float) - np.asarray(truth, float)
    return np.abs(e[:-1]).sum(axis=0) * h


def rms(x, axis=0):
    """Root mean square along ``axis`` (no temporary the size of ``x``: a long log's residuals are large)."""
    x = np.asarray(x, float)
    if x.ndim == 2 and axis in (0, -2):
        return np.sqrt(np.einsum("ij,ij->j", x, x) / x.shape[0])
    return np.sqrt(np.mean(x * x, axis=axis))


def valid_correlation(a, b) -> np.ndarray:
    """``scipy.signal.correlate(a, b, mode="valid", method="fft")`` for real ``a`` at least as long as the 1-D ``b``, by
    the same FFTs (``scipy.fft``, the same lengths): bitwise the same values, without importing ``scipy.signal``
    (0.7-1.9 s on this 2-core VM, more than the rest of a paper-2dof run on the compiled engine). A 2-D ``a``
    (N, B) is B series along axis 0, correlated with the one ``b`` in one batched transform."""
    from scipy import fft as sp_fft

    a, b = np.asarray(a, float), np.asarray(b, float)[::-1]
    if a.ndim not in (1, 2) or b.ndim != 1 or b.size > a.shape[0] or b.size == 0:
        raise InputError(f"valid_correlation needs a 1-D or 2-D signal at least as long as a 1-D one, got {a.shape}, "
                         f"{b.shape}")
    n = a.shape[0] + b.size - 1
    nfft = sp_fft.next_fast_len(n, True)
    fb = sp_fft.rfft(b, nfft)
    full = sp_fft.irfft(sp_fft.rfft(a, nfft, axis=0) * (fb if a.ndim == 1 else fb[:, None]), nfft, axis=0)[:n]
    return full[b.size - 1 : a.shape[0]]


def xcorr_delay(est, truth, h, i0, i1, max_lag_s=0.5):
    """Lag (s) of ``est`` behind ``truth`` maximising their cross-correlation.

    Parameters
    ----------
    est : array_like, shape (N,) or (N, B)
        The estimate, or B of them (then the lags are returned as an array of B).
    truth : array_like, shape (N,)
    h : float
        Sample time (s).
    i0, i1 : int
        Window ``truth[i0:i1]``; ``est`` is read over ``[i0 - L, i1 + L)``.
    max_lag_s : float
        Largest lag searched, both signs (s).

    Notes
    -----
    The correlation is not normalised, so for a periodic ``truth`` the window must hold a whole number of
    periods: over a part period the segments at different lags differ in energy and the peak moves (a sine
    delayed by 20 ms reads -20 ms over a 14.5-s window, 20.0 ms over two periods; ``tests/test_metrics.py``).
    """
    est = np.asarray(est, float)
    truth = np.asarray(truth, float)
    L = int(round(max_lag_s / h))
    if i0 - L < 0 or i1 + L > est.shape[0]:
        raise InputError(
            f"window [{i0}, {i1}) with max lag {L} samples does not fit a record of {est.shape[0]}"
        )
    c = valid_correlation(est[i0 - L : i1 + L], truth[i0:i1])  # c[j] <-> lag j - L
    if c.ndim == 2:  # a batch of estimates (N, B): one lag each
        return np.array([_peak_lag(c[:, b], L, h) for b in range(c.shape[1])])
    return _peak_lag(c, L, h)


def _peak_lag(c, L, h):
    """The lag (s) of the correlation's peak, refined by a parabola through its neighbours."""
    j = int(np.argmax(c))
    frac = 0.0
    if 0 < j < c.size - 1:
        den = c[j - 1] - 2 * c[j] + c[j + 1]
        if den < 0:
            frac = 0.5 * (c[j - 1] - c[j + 1]) / den
    return (j - L + frac) * h


def rise_time(est, t, level, fraction=0.97, t_search=0.05):
    """First time ``t >= t_search`` with ``est >= fraction * level`` (for ``level > 0``).

    Returns NaN if never reached.
    """
    est = np.asarray(est, float)
    t = np.asarray(t, float)
    thr = fraction * level
    idx = np.nonzero((t >= t_search) & ((est >= thr) if level > 0 else (est <= thr)))[0]
    return float(t[idx[0]]) if idx.size else float("nan")


def settling_times(est, truth, t, jumps, band=0.05, t_next=None):
    """Settling time after each jump (s).

    Parameters
    ----------
    jumps : sequence of float
        Jump times of ``truth``; jump ``i`` holds until ``jumps[i+1]`` (or
        ``t_next`` for the last one).

    Returns
    -------
    list of float
        One value per jump whose hold interval ends inside the record; NaN when
        the error never enters the band for good.
    """
    est = np.asarray(est, float)
    truth = np.asarray(truth, float)
    t = np.asarray(t, float)
    jumps = list(jumps)
    if not jumps:
        return []
    ends = jumps[1:] + [t_next if t_next is not None else np.inf]
    out = []
    for ts, te in zip(jumps, ends, strict=True):
        if te > t[-1]:
            continue
        sel = (t >= ts) & (t < te)
        err = np.abs(est[sel] - truth[sel])
        tt = t[sel]
        outside = np.nonzero(err > band)[0]
        if outside.size == 0:
            out.append(0.0)
        elif outside[-1] == err.size - 1:
            out.append(float("nan"))
        else:
            out.append(float(tt[outside[-1] + 1] - ts))
    return out


def hold_rms(est, truth, t, jumps, t_end=None):
    """RMS of ``est - truth`` over the second half of each hold interval."""
    est = np.asarray(est, float)
    truth = np.asarray(truth, float)
    t = np.asarray(t, float)
    t_end = t[-1] if t_end is None else t_end
    jumps = list(jumps)
    if not jumps:
        return float("nan")
    ends = jumps[1:] + [t_end]
    sel = np.zeros(t.shape, bool)
    for ts, te in zip(jumps, ends, strict=True):
        sel |= (t >= 0.5 * (ts + te)) & (t < te)
    if not np.any(sel):
        return float("nan")
    return float(rms(est[sel] - truth[sel]))
