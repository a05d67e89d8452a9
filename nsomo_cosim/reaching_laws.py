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

import math
from functools import cache

import numpy as np

from ._validation import check_open_unit, check_positive

__all__ = [
    "constant_rate",
    "exponential",
    "power_rate",
    "double_power_rate",
    "nrl_gain",
    "nrl",
    "nrl_implicit",
    "NRL_IMPLICIT_MAX_ITER",
    "nrl_reaching_time",
    "nrl_exact",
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
    return -nrl_gain(a, k, mu, alpha) * (a ** (1.0 - beta) + k2 * a ** (1.0 + beta)) * np.sign(S)


def _broadcast(*arrays):
    """The arguments as float arrays broadcast to one shape."""
    shape = np.broadcast_shapes(*(np.shape(a) for a in arrays))
    return tuple(np.broadcast_to(np.asarray(a, dtype=float), shape) for a in arrays)


#: iteration cap of :func:`nrl_implicit` (Newton with bisection fallback; the C copy uses the same)
NRL_IMPLICIT_MAX_ITER = 60
#: :func:`nrl_implicit` stops once a Newton step in ``ln a`` is below this (the next error is its square)
NRL_IMPLICIT_TOL = 1e-9


def nrl_implicit(c, h, k, mu, alpha, beta, k2=1.0):
    """One backward-Euler step of the NRL, eq. (17): the root ``a`` of ``a + h phi(a) = c``.

    ``phi(a) = k/(mu + (1-mu) e^{-alpha a}) (a^(1-beta) + k2 a^(1+beta))`` is ``-nrl`` on ``a >= 0``:
    positive and strictly increasing, so for ``c >= 0`` the left side is strictly increasing from 0
    and the root in ``[0, c]`` is unique. For the sliding variable ``S`` with ``|S| = c``, the
    implicit step is ``S+ = a sgn(S)`` and the correction ``phi(a) sgn(S)``.

    Method: Newton on ``G(z) = ln(a + h phi(a)) - ln c`` in ``z = ln a`` (evaluated as
    ``(1 - beta) z - ln c + ln(a^beta + h g (1 + k2 a^(2 beta)))``, which stays finite where ``a``
    underflows). Each term of the sum is
    a power of ``a`` times the bounded gain, so ``G`` is close to a log-sum-exp of lines (convex)
    with slopes between ``1 - beta`` and ``1 + beta``. Each term alone gives an upper bound on
    the root (``g >= k``); the largest term being at least ``c/3`` with ``g <= k/mu`` gives a lower
    bound. Newton starts at the upper bound, and a step that leaves the bracket (kept up to date
    from the sign of ``G``) is replaced by bisection. It stops when a Newton step is below
    ``NRL_IMPLICIT_TOL`` in ``ln a`` (then the error is of the order of its square, below the
    round-off) or after ``NRL_IMPLICIT_MAX_ITER`` iterations.

    Parameters
    ----------
    c : array_like
        ``|S|`` before the step, ``>= 0`` (N·m·s for NSOMO).
    h : float
        Step (s), ``> 0``.
    k, mu, alpha, beta, k2 : float or array_like
        The NRL's parameters (validated by the caller), broadcast against ``c``.

    Returns
    -------
    a : ndarray
        ``|S+|``, the root.
    phi : ndarray
        ``phi(a)``, the correction's magnitude (``(c - a)/h`` up to round-off).
    iterations : ndarray of int
        Newton/bisection iterations per entry (0 where ``c = 0``).
    """
    c, k, mu, alpha, beta, k2 = _broadcast(c, k, mu, alpha, beta, k2)
    shape = c.shape
    pos = c > 0.0
    lc = np.log(np.where(pos, c, 1.0))
    lhk = np.log(h * k)
    lk2 = np.log(k2)
    z_hi = np.minimum(lc, np.minimum((lc - lhk) / (1.0 - beta), (lc - lhk - lk2) / (1.0 + beta)))
    l3 = lc - math.log(3.0)
    lhkm = lhk - np.log(mu)
    z_lo = np.minimum(l3, np.minimum((l3 - lhkm) / (1.0 - beta), (l3 - lhkm - lk2) / (1.0 + beta)))
    z = z_hi.copy()
    active = pos.copy()
    iterations = np.zeros(shape, dtype=int)
    # With ab = a^beta: a + h phi(a) = a^(1-beta) W, W = ab + h g (1 + k2 ab^2), so G = (1-beta) z - ln c + ln W:
    # every quantity stays representable even where a itself underflows.
    phi = np.zeros(shape)
    for _ in range(NRL_IMPLICIT_MAX_ITER):
        if not active.any():
            break
        a = np.exp(z)
        ab = np.exp(beta * z)
        E = np.exp(-alpha * a)
        D = mu + (1.0 - mu) * E
        hg = h * k / D
        ab2 = ab * ab
        tail = hg * (1.0 + k2 * ab2)
        W = ab + tail
        G = (1.0 - beta) * z - lc + np.log(W)
        dg = a * (1.0 - mu) * alpha * E / D  # d ln g / dz
        dG = (1.0 - beta) + (beta * ab + hg * dg * (1.0 + k2 * ab2) + 2.0 * beta * hg * k2 * ab2) / W
        z_hi = np.where(active & (G > 0.0), z, z_hi)
        z_lo = np.where(active & (G <= 0.0), z, z_lo)
        zn = z - G / dG
        zn = np.where((zn >= z_lo) & (zn <= z_hi), zn, 0.5 * (z_lo + z_hi))
        # phi at zn from this evaluation: phi(z) = (c/h) (tail/W) e^G, and d ln phi/dz = s; the step is below
        # NRL_IMPLICIT_TOL when the loop ends, so exp(G + s dz) to second order is exact to round-off
        s_ = (1.0 - beta) + dg + 2.0 * beta * k2 * ab2 / (1.0 + k2 * ab2)
        x = G + s_ * (zn - z)
        phi = np.where(active, (c / h) * (tail / W) * (1.0 + x + 0.5 * x * x), phi)
        step = np.abs(zn - z)
        z = np.where(active, zn, z)
        iterations += active
        active &= (step > NRL_IMPLICIT_TOL) & (G != 0.0)
    a = np.where(pos, np.exp(z), 0.0)
    return a, phi, iterations


#: Gauss-Legendre nodes of :func:`nrl_reaching_time` (the C copy holds the same rule as a table)
NRL_TIME_NODES = 32
#: the NRL's gain term ``exp(-alpha |S|)`` is dropped beyond ``alpha |S| = NRL_TIME_CUT`` (below 4e-18 there)
NRL_TIME_CUT = 40.0


@cache
def _gauss_legendre_01(n=NRL_TIME_NODES):
    """The ``n``-point Gauss-Legendre rule on ``[0, 1]`` (nodes, weights), computed once."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _nrl_E(theta, alpha, beta, r):
    """``E(t) = exp(-alpha (tan t / r)^(1/beta))``, ``r = sqrt(k2)`` (see :func:`nrl_reaching_time`)."""
    return np.exp(-alpha * (np.tan(theta) / r) ** (1.0 / beta))


def _nrl_I(theta, mu, alpha, beta, r):
    """``I(t) = mu t + (1 - mu) int_0^t E``: the reaching time in units of ``1/(k beta r)``."""
    v, w = _gauss_legendre_01()
    top = np.minimum(theta, np.arctan(r * (NRL_TIME_CUT / alpha) ** beta))
    th = top[..., None] * v ** 3  # t = top v^3 smooths the t^(1/beta) behaviour of E at 0
    E = _nrl_E(th, alpha[..., None], beta[..., None], r[..., None])
    return mu * theta + (1.0 - mu) * np.sum(w * E * 3.0 * v * v, axis=-1) * top


def nrl_reaching_time(x, k, mu, alpha, beta, k2=1.0):
    """The NRL's reaching time from ``|S| = x`` to 0, ``T(x) = int_0^x ds / phi(s)`` (s), eq. (17) / Theorem 2.

    With ``u = s^beta`` and ``u = tan(t)/sqrt(k2)`` the integral is
    ``T = (mu Th + (1 - mu) int_0^Th E(t) dt) / (k beta sqrt(k2))``, ``Th = arctan(sqrt(k2) x^beta)``,
    ``E(t) = exp(-alpha (tan t / sqrt k2)^(1/beta))`` in ``(0, 1]``: the ``mu`` part in closed form, the rest by
    ``NRL_TIME_NODES``-point Gauss-Legendre in ``v`` (``t = t_top v^3``, ``t_top`` where ``alpha s`` reaches
    ``NRL_TIME_CUT``). Relative error against adaptive quadrature (``nsomo_cosim.analysis.theorems.reaching_time_quad``,
    ``x`` from 1e-9 to 1e4, ``beta`` 0.2-0.8): at most 1e-8 for ``k2 <= 1`` and ``alpha >= 1`` (1e-11 at
    Table 1's ``alpha = 10``, ``beta = 0.4``); it grows where the cut nears ``t = pi/2``, ``alpha`` small and
    ``k2`` large (2e-6 at ``alpha = 0.1``, ``k2 = 1``; 5e-5 at ``alpha = 0.1``, ``k2 = 10``, ``beta = 0.2``).
    :func:`nrl_exact` is then the exact flow of this ``T``: still monotone, never overshooting.
    """
    x, k, mu, alpha, beta, k2 = _broadcast(x, k, mu, alpha, beta, k2)
    r = np.sqrt(k2)
    return _nrl_I(np.arctan(r * x ** beta), mu, alpha, beta, r) / (k * beta * r)


def nrl_exact(c, h, k, mu, alpha, beta, k2=1.0):
    """The NRL's own flow over a step: ``|S|`` from ``c`` after ``h`` seconds of ``dS/dt = nrl(S)`` (eq. 17).

    The root ``a`` of ``T(c) - T(a) = h`` with the reaching time ``T`` of :func:`nrl_reaching_time`, or ``a = 0``
    when ``T(c) <= h`` (the sliding set is reached inside the step and held). The flow never crosses 0, so
    there is no overshoot and no period-2 orbit, and, unlike backward Euler, it keeps the continuous law's
    speed: a step answer within one sample of the continuous observer's. Solved for ``Th_a = arctan(sqrt(k2)
    a^beta)``: ``I(Th) = mu Th + (1 - mu) int_0^Th E`` is increasing and concave (``I' = mu + (1 - mu) E(Th)``
    in ``[mu, 1]``, ``E`` decreasing), so Newton from the lower bound ``Th_c - h k beta sqrt(k2) / mu`` climbs
    to the root without overshoot; it stops when a step is below 1e-15 rad, or after
    ``NRL_IMPLICIT_MAX_ITER`` iterations.

    Returns ``(a, phi, iterations)`` as :func:`nrl_implicit` does, ``phi = (c - a)/h`` the mean correction.
    """
    c, k, mu, alpha, beta, k2 = _broadcast(c, k, mu, alpha, beta, k2)
    r = np.sqrt(k2)
    H = h * k * beta * r  # the step in units of I
    Tc = np.arctan(r * c ** beta)
    target = _nrl_I(Tc, mu, alpha, beta, r) - H
    moving = (c > 0.0) & (target > 0.0)  # else the sliding set is reached inside the step
    active = moving.copy()
    th = np.where(moving, np.maximum(Tc - H / mu, 0.0), 0.0)
    iterations = np.zeros(c.shape, dtype=int)
    for _ in range(NRL_IMPLICIT_MAX_ITER):
        if not active.any():
            break
        G = _nrl_I(th, mu, alpha, beta, r) - target
        step = np.where(active, -G / (mu + (1.0 - mu) * _nrl_E(th, alpha, beta, r)), 0.0)
        th = np.minimum(th + step, Tc)
        iterations += active
        active &= np.abs(step) > 1e-15
    a = np.where(moving, (np.tan(th) / r) ** (1.0 / beta), 0.0)
    return a, (c - a) / h, iterations
