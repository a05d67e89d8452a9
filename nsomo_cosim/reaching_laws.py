"""Sliding-mode reaching laws, as pure vectorised functions.

Every law here returns the prescribed rate of the sliding variable, ``dS/dt``,
exactly as the paper writes it (the minus sign included). ``S`` may have any
shape; gains broadcast against it, so per-joint gains of shape ``(n,)`` work on
``S`` of shape ``(..., n)``.

``sgn(0) = 0`` throughout (``numpy.sign``), so every law has ``S = 0`` as an
equilibrium.

An observer uses a law as its correction term: with the momentum error
``p_tilde`` as the sliding variable, the correction is ``u = -law(p_tilde)``,
so that without external torque ``d p_tilde/dt = law(p_tilde)`` (see
:mod:`nsomo_cosim.observers`).
"""

from __future__ import annotations

import numpy as np

from ._validation import check_open_unit, check_positive

__all__ = [
    "constant_rate",
    "exponential",
    "power_rate",
    "double_power_rate",
    "nrl_gain",
    "nrl",
]


def constant_rate(S, k):
    """Constant-rate reaching law, eq. (9): ``dS/dt = -k sgn(S)``.

    Parameters
    ----------
    S : array_like
        Sliding variable.
    k : float or array_like
        Rate, ``k > 0`` (units of S per second).
    """
    k = check_positive("k", k)
    return -k * np.sign(S)


def exponential(S, eps, k):
    """Exponential reaching law, eq. (11)/(20): ``dS/dt = -eps sgn(S) - k S``.

    Parameters
    ----------
    eps : float or array_like
        Switching gain, ``eps > 0``.
    k : float or array_like
        Proportional gain, ``k > 0`` (1/s).
    """
    eps = check_positive("eps", eps)
    k = check_positive("k", k)
    S = np.asarray(S, dtype=float)
    return -eps * np.sign(S) - k * S


def power_rate(S, k, a):
    """Power-rate reaching law (PRRL): ``dS/dt = -k |S|^a sgn(S)``, ``0 < a < 1``."""
    k = check_positive("k", k)
    a = check_open_unit("a", a)
    S = np.asarray(S, dtype=float)
    return -k * np.abs(S) ** a * np.sign(S)


def double_power_rate(S, k1, k2, beta):
    """Double power-rate reaching law DPRRL, eq. (16).

    ``dS/dt = -k1 |S|^(1-beta) sgn(S) - k2 |S|^(1+beta) sgn(S)``, ``0 < beta < 1``.
    """
    k1 = check_positive("k1", k1)
    k2 = check_positive("k2", k2)
    beta = check_open_unit("beta", beta)
    S = np.asarray(S, dtype=float)
    a = np.abs(S)
    return -(k1 * a ** (1.0 - beta) + k2 * a ** (1.0 + beta)) * np.sign(S)


def nrl_gain(S, k, mu, alpha):
    """The NRL's scaling gain ``k / (mu + (1 - mu) exp(-alpha |S|))`` of eq. (17).

    It rises from ``k`` at ``S = 0`` to ``k / mu`` as ``|S| -> inf``.
    """
    S = np.asarray(S, dtype=float)
    return k / (mu + (1.0 - mu) * np.exp(-alpha * np.abs(S)))


def nrl(S, k, mu, alpha, beta, k2=1.0, *, validate=True):
    """The paper's new reaching law NRL, eq. (17).

    ``dS/dt = -k / (mu + (1-mu) e^{-alpha|S|}) * (|S|^(1-beta) + k2 |S|^(1+beta)) sgn(S)``

    Eq. (18) (NSOMO) is the case ``k2 = 1``; ``k2`` is kept general here.

    Parameters
    ----------
    S : array_like
        Sliding variable (for NSOMO, the momentum error in N·m·s).
    k : float or array_like
        Gain, ``k > 0``.
    mu : float or array_like
        Gain-range parameter, ``0 < mu < 1``; the gain varies in ``[k, k/mu]``.
    alpha : float or array_like
        Rate of the gain change, ``alpha > 0`` (1/units of S).
    beta : float or array_like
        Power, ``0 < beta < 1``.
    k2 : float or array_like, default 1
        Weight of the far-field term, ``k2 > 0``.
    validate : bool, default True
        Check the parameters (skip on a hot path whose parameters were
        validated once at construction).
    """
    if validate:
        k = check_positive("k", k)
        mu = check_open_unit("mu", mu)
        alpha = check_positive("alpha", alpha)
        beta = check_open_unit("beta", beta)
        k2 = check_positive("k2", k2)
    S = np.asarray(S, dtype=float)
    a = np.abs(S)
    g = k / (mu + (1.0 - mu) * np.exp(-alpha * a))
    return -g * (a ** (1.0 - beta) + k2 * a ** (1.0 + beta)) * np.sign(S)
