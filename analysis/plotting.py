"""Figures (matplotlib; the command line selects the Agg backend, a script keeps its own): estimates against
truth, and a detector on a log."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from nsomo_cosim.scoring import runs

__all__ = ["plot_estimates", "plot_detection", "envelope", "band_envelope", "thin_band"]

COLORS = {"GM": "tab:blue", "SOMO": "tab:orange", "NSOMO": "tab:green", "truth": "k"}
#: a line of more samples is drawn as its min-max envelope over this many bins (what a figure can show)
MAX_BINS = 1500


def envelope(t, y, bins: int = MAX_BINS):
    """``(t, y)`` thinned for drawing: per bin the smallest and the largest sample, in time order, so every peak
    and every spike stays visible; short series are returned as they are."""
    t, y = np.asarray(t), np.asarray(y)
    if t.size <= 2 * bins:
        return t, y
    m = -(-t.size // bins)  # samples per bin
    nb = t.size // m
    head = y[: m * nb].reshape(nb, m)
    idx = np.sort(np.stack([head.argmin(1), head.argmax(1)], 1), 1) + (m * np.arange(nb))[:, None]
    idx = idx.ravel()
    if m * nb < t.size:  # the last, partial bin
        rest = y[m * nb:]
        idx = np.r_[idx, np.sort([m * nb + rest.argmin(), m * nb + rest.argmax()])]
    idx = idx[np.r_[True, np.diff(idx) > 0]]  # a bin whose min and max are one sample gives it once
    return t[idx], y[idx]


def plot_estimates(t, truth, estimates: dict, path, joints=None, title="", truth_label="true τ_ext"):
    """Figure 5 of the paper: per joint, estimates vs truth (top) and errors (bottom).

    Parameters
    ----------
    t : (N,) times (s); truth : (N, n) N·m; estimates : name -> (N, n) N·m.
    joints : list of 0-based joint indices to plot (default all).
    """
    truth = np.asarray(truth)
    n = truth.shape[-1]
    joints = list(range(n)) if joints is None else list(joints)
    W, H = 5.5 * len(joints), 6.5
    # fixed margins (inches), as plot_detection's: a layout engine measures every tick label first
    fig, axes = plt.subplots(2, len(joints), figsize=(W, H), squeeze=False, sharex=True,
                             gridspec_kw={"left": 0.85 / W, "right": 1 - 0.2 / W, "bottom": 0.55 / H,
                                          "top": 1 - (0.85 if title else 0.45) / H, "wspace": 1.0 / 5.5,
                                          "hspace": 0.35})
    for c, j in enumerate(joints):
        ax = axes[0, c]
        ax.plot(*envelope(t, truth[:, j]), color=COLORS["truth"], lw=1.2, label=truth_label)
        for name, est in estimates.items():
            ax.plot(*envelope(t, np.asarray(est)[:, j]), color=COLORS.get(name), lw=0.9, label=name)
        ax.set_ylabel(f"τ_ext,{j + 1} (N·m)")
        ax.set_title(f"({'abcdefgh'[c]}) joint {j + 1}: estimate vs truth")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[1, c]
        for name, est in estimates.items():
            ax.plot(*envelope(t, np.asarray(est)[:, j] - truth[:, j]), color=COLORS.get(name), lw=0.8, label=name)
        ax.set_ylabel(f"error joint {j + 1} (N·m)")
        ax.set_xlabel("t (s)")
        ax.set_title(f"({'abcdefgh'[c + len(joints)]}) joint {j + 1}: estimation error")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def band_envelope(t, lo, hi, bins: int = MAX_BINS):
    """``(t, lo, hi)`` of a threshold band thinned for drawing: per bin the lowest ``lo`` and the highest ``hi``,
    held over the bin, so the band drawn contains every sample's band; short series are returned as they are."""
    t, lo, hi = np.asarray(t), np.asarray(lo), np.asarray(hi)
    if t.size <= 2 * bins:
        return t, lo, hi
    edges = np.linspace(0, t.size, bins + 1).astype(int)
    lo_b, hi_b = np.minimum.reduceat(lo, edges[:-1]), np.maximum.reduceat(hi, edges[:-1])
    tt = np.stack([t[edges[:-1]], t[edges[1:] - 1]], 1).ravel()
    return tt, np.repeat(lo_b, 2), np.repeat(hi_b, 2)


def thin_band(t, lo, hi, bins: int = MAX_BINS):
    """``(t_band, lo, hi)`` of a band of (N, n) arrays thinned per joint by :func:`band_envelope`, to keep instead of
    the full band (a long log's TVDT envelope for every observer would not fit in memory at once)."""
    parts = [band_envelope(t, lo[:, j], hi[:, j], bins) for j in range(lo.shape[1])]
    return parts[0][0], np.stack([p[1] for p in parts], 1), np.stack([p[2] for p in parts], 1)


def plot_detection(t, residuals: dict, bands: dict, label, flags: dict, path, title=""):
    """A detector on a log: one column per observer, one row per joint; the residual (N·m) with its
    threshold band (``bands[k]``: ``(lo, hi)``, each (N, n), or ``(t_band, lo, hi)`` thinned already by
    :func:`thin_band`; None when detection is off), flagged
    samples marked, labelled samples (``label``, or None) shaded. Long logs are drawn thinned (:func:`envelope`,
    :func:`band_envelope`; at most 3000 flag marks per panel, evenly chosen)."""
    obs = list(residuals)
    n = next(iter(residuals.values())).shape[1]
    W, H = 5.0 * len(obs), 1.9 * n
    # fixed margins (inches): a layout engine measures every tick label of every panel, a second on 21 panels
    fig, axes = plt.subplots(n, len(obs), figsize=(W, H), squeeze=False, sharex=True,
                             gridspec_kw={"left": 0.75 / W, "right": 1 - 0.15 / W, "bottom": 0.5 / H,
                                          "top": 1 - (0.75 if title else 0.45) / H, "wspace": 0.9 / 5.0,
                                          "hspace": 0.25})
    spans = [] if label is None else [(t[a], t[b - 1]) for a, b in runs(label)]
    for c, k in enumerate(obs):
        r, band, f = residuals[k], bands.get(k), flags[k]
        for j in range(n):
            ax = axes[j, c]
            for i, (a, b) in enumerate(spans):
                ax.axvspan(a, b, color="tab:red", alpha=0.15, lw=0, label="label = 1" if i == 0 else None)
            if band is not None:
                tb, lo, hi = (t, *band) if len(band) == 2 else band  # (lo, hi) of every sample, or thinned already
                ax.fill_between(*band_envelope(tb, lo[:, j], hi[:, j]), color="0.85", lw=0, label="threshold band")
            ax.plot(*envelope(t, r[:, j]), color=COLORS.get(k), lw=0.7, label=f"{k} residual")
            idx = np.nonzero(f[:, j])[0]
            if idx.size:
                idx = idx[np.linspace(0, idx.size - 1, min(idx.size, 3000)).astype(int)]
                ax.plot(t[idx], r[idx, j], "k.", ms=2, label="flagged")
            ax.set_ylabel(f"joint {j + 1} (N·m)", fontsize=8)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(k)
                ax.legend(loc="upper right", fontsize=6)
        axes[-1, c].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_bench_scaling(scaling, path):
    """The bench's scaling figure: NSOMO's step against the joints and against the batch size."""
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].loglog(scaling["n"], scaling["NSOMO_us"], "o-")
    ax[0].set_xlabel("joints n")
    ax[0].set_ylabel("µs per step (one instance)")
    ax[0].set_title("NSOMO step vs joints")
    ax[1].loglog(scaling["batch"], scaling["NSOMO_batch_us_per_instance"], "o-")
    ax[1].set_xlabel("batch size (n = 7)")
    ax[1].set_ylabel("µs per step per instance")
    ax[1].set_title("NSOMO step vs batch")
    for a in ax:
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
