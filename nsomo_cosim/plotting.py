"""Figures (matplotlib, Agg backend): estimates against truth, and errors."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_estimates"]

COLORS = {"GM": "tab:blue", "SOMO": "tab:orange", "NSOMO": "tab:green", "truth": "k"}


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
    fig, axes = plt.subplots(2, len(joints), figsize=(5.5 * len(joints), 6.5), squeeze=False,
                             sharex=True)
    for c, j in enumerate(joints):
        ax = axes[0, c]
        ax.plot(t, truth[:, j], color=COLORS["truth"], lw=1.2, label=truth_label)
        for name, est in estimates.items():
            ax.plot(t, np.asarray(est)[:, j], color=COLORS.get(name), lw=0.9, label=name)
        ax.set_ylabel(f"τ_ext,{j + 1} (N·m)")
        ax.set_title(f"({'abcdefgh'[c]}) joint {j + 1}: estimate vs truth")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[1, c]
        for name, est in estimates.items():
            ax.plot(t, np.asarray(est)[:, j] - truth[:, j], color=COLORS.get(name), lw=0.8, label=name)
        ax.set_ylabel(f"error joint {j + 1} (N·m)")
        ax.set_xlabel("t (s)")
        ax.set_title(f"({'abcdefgh'[c + len(joints)]}) joint {j + 1}: estimation error")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
