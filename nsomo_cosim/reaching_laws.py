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
from .errors import InputError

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
    "NRLTable",
    "nrl_table",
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
#: :func:`nrl_implicit` stops once a Newton or bisection step in ``ln a`` is below this (the next error is its
#: square), or a Halley step below ``NRL_IMPLICIT_TOL_HALLEY`` (the next error is its cube)
NRL_IMPLICIT_TOL = 1e-9
NRL_IMPLICIT_TOL_HALLEY = 1e-6


def nrl_implicit(c, h, k, mu, alpha, beta, k2=1.0, warm=None):
    """One backward-Euler step of the NRL, eq. (17): the root ``a`` of ``a + h phi(a) = c``.

    ``phi(a) = k/(mu + (1-mu) e^{-alpha a}) (a^(1-beta) + k2 a^(1+beta))`` is ``-nrl`` on ``a >= 0``:
    positive and strictly increasing, so for ``c >= 0`` the left side is strictly increasing from 0
    and the root in ``[0, c]`` is unique. For the sliding variable ``S`` with ``|S| = c``, the
    implicit step is ``S+ = a sgn(S)`` and the correction ``phi(a) sgn(S)``.

    Method: Halley's iteration on ``G(z) = ln(a + h phi(a)) - ln c`` in ``z = ln a`` (evaluated as
    ``(1 - beta) z - ln c + ln(a^beta + h g (1 + k2 a^(2 beta)))``, which stays finite where ``a``
    underflows). Each term of the sum is
    a power of ``a`` times the bounded gain, so ``G`` is close to a log-sum-exp of lines (convex)
    with slopes between ``1 - beta`` and ``1 + beta``. Each term alone gives an upper bound on
    the root (``g >= k``); the largest term being at least ``c/3`` with ``g <= k/mu`` gives a lower
    bound. It starts at the upper bound; a Halley step that leaves the bracket (kept up to date
    from the sign of ``G``) is replaced by Newton's, and that by bisection. It stops when a Halley
    step is below ``NRL_IMPLICIT_TOL_HALLEY`` in ``ln a`` (the error is then of the order of its
    cube) or another step below ``NRL_IMPLICIT_TOL`` (its square), both below the round-off, or
    after ``NRL_IMPLICIT_MAX_ITER`` iterations: 2.1-2.7 iterations per joint on the benchmark's
    inputs, against 2.8-3.1 for Newton's alone.

    Parameters
    ----------
    c : array_like
        ``|S|`` before the step, ``>= 0`` (N·m·s for NSOMO).
    h : float
        Step (s), ``> 0``.
    k, mu, alpha, beta, k2 : float or array_like
        The NRL's parameters (validated by the caller), broadcast against ``c``.
    warm : ndarray of shape ``(3,) + c.shape``, optional
        A warm start, updated in place: per entry the last root ``ln a``, its ``ln c`` and ``d ln a / d ln c``
        there (``0``: none; zeros to begin with, and again when ``h`` changes). The iteration then starts from
        the last root moved along that tangent, where that lies inside the bracket: 1.6 iterations per joint
        instead of 2.7 on the benchmark's smooth input, the same root to round-off.

    Returns
    -------
    a : ndarray
        ``|S+|``, the root.
    phi : ndarray
        ``phi(a)``, the correction's magnitude (``(c - a)/h`` up to round-off).
    iterations : ndarray of int
        Halley/Newton/bisection iterations per entry (0 where ``c = 0``).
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
    if warm is not None:
        zw = warm[0] + (lc - warm[1]) * warm[2]
        z = np.where((warm[2] != 0.0) & (zw > z_lo) & (zw < z_hi), zw, z)
    active = pos.copy()
    iterations = np.zeros(shape, dtype=int)
    hk, omu, b1, bb = h * k, 1.0 - mu, 1.0 - beta, beta * beta
    # With ab = a^beta: a + h phi(a) = a^(1-beta) W, W = ab + h g (1 + k2 ab^2), so G = (1-beta) z - ln c + ln W:
    # every quantity stays representable even where a itself underflows.
    phi = np.zeros(shape)
    for _ in range(NRL_IMPLICIT_MAX_ITER):
        if not active.any():
            break
        a = np.exp(z)
        ab = np.exp(beta * z)
        E = np.exp(-alpha * a)
        invD = 1.0 / (mu + omu * E)
        hg = hk * invD
        m_ = alpha * a
        q2 = k2 * ab * ab
        Q = 1.0 + q2
        dQ = 2.0 * beta * q2
        tail = hg * Q
        invW = 1.0 / (ab + tail)
        G = b1 * z - lc + np.log(ab + tail)
        dg = m_ * omu * E * invD  # d ln g / dz
        W1 = (beta * ab + hg * (dg * Q + dQ)) * invW  # W'/W
        W2 = (bb * ab + hg * (Q * dg * (2.0 * dg + 1.0 - m_) + 2.0 * dg * dQ + 2.0 * beta * dQ)) * invW  # W''/W
        dG = b1 + W1
        d2G = W2 - W1 * W1
        z_hi = np.where(active & (G > 0.0), z, z_hi)
        z_lo = np.where(active & (G <= 0.0), z, z_lo)
        # Halley (the next error of the order of the step cubed), else Newton (squared), else bisection
        zn = z - 2.0 * G * dG / (2.0 * dG * dG - G * d2G)
        halley = (zn >= z_lo) & (zn <= z_hi)
        zn = np.where(halley, zn, z - G / dG)
        zn = np.where((zn >= z_lo) & (zn <= z_hi), zn, 0.5 * (z_lo + z_hi))
        tol = np.where(halley, NRL_IMPLICIT_TOL_HALLEY, NRL_IMPLICIT_TOL)
        # phi at zn from this evaluation: ln phi = ln g + (1-beta) z + ln(1 + k2 a^(2 beta)) has the derivatives
        # s1, s2 in z, so exp(G + s1 d + s2 d^2/2) to second order is phi (h / c) (W / tail) to round-off once the
        # step d is below the tolerance
        d = zn - z
        s1 = b1 + dg + 2.0 * beta * q2 / Q
        s2 = dg * (1.0 - m_ + dg) + 4.0 * bb * q2 / (Q * Q)
        x = G + d * (s1 + 0.5 * s2 * d)
        phi = np.where(active, (c / h) * (tail * invW) * (1.0 + x + 0.5 * x * x), phi)
        z = np.where(active, zn, z)
        iterations += active
        if warm is not None:
            done = active & ~((np.abs(d) > tol) & (G != 0.0))
            warm[0] = np.where(done, zn, warm[0])
            warm[1] = np.where(done, lc, warm[1])
            warm[2] = np.where(done, 1.0 / dG, warm[2])
        active &= (np.abs(d) > tol) & (G != 0.0)
    a = np.where(pos, np.exp(z), 0.0)
    return a, phi, iterations


#: the NRL's gain term ``exp(-alpha |S|)`` is dropped beyond ``alpha |S| = NRL_TIME_CUT`` (below 4e-18 there)
NRL_TIME_CUT = 40.0
#: intervals and polynomial degree of the NRL's tabulated reaching-time function (:func:`nrl_table`)
NRL_TABLE_INTERVALS = 96
NRL_TABLE_DEGREE = 12
#: the table starts where ``alpha |S|`` is at most this and ``k2 |S|^(2 beta)`` at most ``NRL_TABLE_Q``; below,
#: a convergent series (:func:`_nrl_K_low`)
NRL_TABLE_LOW = 1e-8
NRL_TABLE_Q = 0.25
#: terms of that series: ``NRL_TABLE_Q^m`` falls below 1e-17 at ``m = 28``
NRL_TABLE_SERIES = 28
#: the smallest beta the table takes: below it the table's intervals grow wider than the gain's transition and
#: its error passes 1e-9 (1e-7 and a step at the table's top at beta = 0.001)
NRL_TABLE_MIN_BETA = 0.01
#: :func:`nrl_exact` stops once a Newton step in ``ln |S+|`` is below this (the next error is of its square)
NRL_EXACT_TOL = 1e-8


@cache
def _cheb_matrices(deg=NRL_TABLE_DEGREE):
    """Chebyshev points of the first kind on [-1, 1] (ascending), the matrix from values there to the coefficients
    of the interpolant (discrete orthogonality), and ``T_n`` (``n <= deg + 1``) at the points."""
    N = deg + 1
    j = np.arange(N)
    x = -np.cos(np.pi * (j + 0.5) / N)
    n = np.arange(N)[:, None]
    to_coef = (2.0 / N) * np.cos(n * np.pi * (N - 1 - j[None, :] + 0.5) / N)  # T_n(x_j) = cos(n pi (N-1-j+1/2)/N)
    to_coef[0] *= 0.5
    T = np.cos(np.arange(N + 1)[None, :] * np.arccos(x)[:, None])
    return x, to_coef, T


def _nrl_K_low(u, alpha, beta, r, k2):
    """``K = int_0^s (1 - e^(-alpha s')) dtheta`` below the table (``u = s^beta``): the series of ``1 - E`` to second
    order in ``alpha s`` times ``r / (1 + k2 u^2)`` in powers of ``q = k2 u^2 <= NRL_TABLE_Q``."""
    u, alpha, beta, r, k2 = _broadcast(u, alpha, beta, r, k2)
    q = k2 * u * u
    ib = 1.0 / beta
    m = np.arange(NRL_TABLE_SERIES)
    w = (-q[..., None]) ** m
    s1 = np.sum(w / (ib[..., None] + 2 * m + 1.0), axis=-1)
    s2 = np.sum(w / (2 * ib[..., None] + 2 * m + 1.0), axis=-1)
    s = u ** ib
    return alpha * r * u * s * (s1 - 0.5 * alpha * s * s2)


@cache
def _cheb_to_powers(deg=NRL_TABLE_DEGREE):
    """Row ``n``: the power-series coefficients of ``T_n`` (exact integers)."""
    out = np.zeros((deg + 1, deg + 1))
    for n in range(deg + 1):
        out[n, : n + 1] = np.polynomial.chebyshev.cheb2poly(np.eye(deg + 1)[n])[: n + 1]
    return out


class NRLTable:
    """The NRL's reaching-time function of one parameter set, tabulated in ``y = ln |S|``.

    With ``theta = arctan(sqrt(k2) |S|^beta)`` the reaching time of eq. (17) is ``T = I / (k beta sqrt(k2))``,
    ``I = theta - (1 - mu) K``, ``K = int_0^theta (1 - E) dtheta'``, ``E = exp(-alpha |S|)`` (Theorem 2): the
    ``mu`` part in closed form. In ``y`` the integrand ``(1 - E) dtheta/dy`` is analytic (``E = exp(-alpha e^y)``,
    ``theta = arctan(sqrt(k2) e^(beta y))``), so on ``NRL_TABLE_INTERVALS`` equal intervals of ``[y_lo, y_hi]``
    (``alpha |S|`` from ``NRL_TABLE_LOW`` to ``NRL_TIME_CUT``) it is interpolated at ``NRL_TABLE_DEGREE + 1``
    Chebyshev points and integrated term by term (Clenshaw-Curtis), and ``I`` is interpolated in turn; below
    ``y_lo`` ``K`` is a convergent series, above ``y_hi`` ``E`` is dropped (``I = mu theta + C_top``). Relative error
    of ``T`` against adaptive quadrature: about 1e-15 at Table 1's parameters (tests/test_discretization.py).
    Built once per parameter set (:func:`nrl_table`); the C copy builds the same table when the FMU's
    initialisation ends.
    """

    def __init__(self, mu, alpha, beta, k2):
        self.mu, self.alpha = float(check_open_unit("mu", mu)), float(check_positive("alpha", alpha))
        self.beta, self.k2 = float(check_open_unit("beta", beta)), float(check_positive("k2", k2))
        if not self.beta >= NRL_TABLE_MIN_BETA:
            raise InputError(f"the NRL's tabulated reaching time needs beta >= {NRL_TABLE_MIN_BETA} (its error passes "
                             f"1e-9 below), got beta = {self.beta}")
        self.r = r = math.sqrt(self.k2)
        mu, alpha, beta, k2 = self.mu, self.alpha, self.beta, self.k2
        M = NRL_TABLE_INTERVALS
        x, to_coef, T = _cheb_matrices()
        self.y_lo = min(math.log(NRL_TABLE_LOW / alpha), math.log(NRL_TABLE_Q / k2) / (2.0 * beta))
        self.y_hi = math.log(NRL_TIME_CUT / alpha)
        self.w = w = (self.y_hi - self.y_lo) / M
        Y = (self.y_lo + w * np.arange(M))[:, None] + 0.5 * w * (x[None, :] + 1.0)
        u = np.exp(beta * Y)
        f = -np.expm1(-alpha * np.exp(Y)) * (beta * r) * u / (1.0 + k2 * u * u)  # (1 - E) dtheta/dy
        c = f @ to_coef.T
        # the antiderivative's coefficients (zero at each interval's left end), times w/2
        A = np.zeros((M, c.shape[1] + 1))
        cp = np.concatenate([c, np.zeros((M, 2))], axis=1)
        A[:, 1] = cp[:, 0] - 0.5 * cp[:, 2]
        n = np.arange(2, c.shape[1] + 1)
        A[:, 2:] = (cp[:, 1:-2] - cp[:, 3:]) / (2.0 * n)
        A[:, 0] = -np.sum(A[:, 1:] * (-1.0) ** np.arange(1, A.shape[1]), axis=1)
        A *= 0.5 * w
        total = np.sum(A, axis=1)  # each interval's integral: F(+1)
        K_lo = float(_nrl_K_low(np.array(math.exp(beta * self.y_lo)), alpha, beta, r, k2))
        K_left = K_lo + np.concatenate([[0.0], np.cumsum(total)[:-1]])
        K = K_left[:, None] + A @ T.T
        cheb = (np.arctan(r * u) - (1.0 - mu) * K) @ to_coef.T  # I on each interval, Chebyshev coefficients
        #: I on interval j in powers of x in [-1, 1] (y = y_lo + w (j + (x + 1)/2)), for Horner's rule
        self.coef = cheb @ _cheb_to_powers()
        kk = np.arange(self.coef.shape[1])
        sgn = (-1.0) ** kk
        self.lo = self.coef @ sgn  # I at each interval's ends and dI/dy there
        self.hi = self.coef.sum(axis=1)
        self.dlo = (self.coef @ (kk * -sgn)) * (2.0 / w)
        self.dhi = (self.coef @ (kk * 1.0)) * (2.0 / w)
        th_hi = math.atan(r * math.exp(beta * self.y_hi))
        self.C_top = float(self.hi[-1]) - mu * th_hi


@cache
def nrl_table(mu: float, alpha: float, beta: float, k2: float = 1.0) -> NRLTable:
    """The :class:`NRLTable` of one parameter set, built once."""
    return NRLTable(mu, alpha, beta, k2)


class _TableSet:
    """The tables of broadcast parameter arrays, gathered per element for vectorised evaluation."""

    def __init__(self, mu, alpha, beta, k2):
        rows = np.stack([mu.ravel(), alpha.ravel(), beta.ravel(), k2.ravel()], axis=1)
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        tabs = [nrl_table(*row) for row in uniq]
        inv = inv.reshape(mu.shape)
        self.index = inv
        for name in ("mu", "alpha", "beta", "k2", "r", "y_lo", "y_hi", "w", "C_top"):
            setattr(self, name, np.array([getattr(t, name) for t in tabs])[inv])
        self.coef = np.stack([t.coef for t in tabs])
        for name in ("lo", "hi", "dlo", "dhi"):
            setattr(self, name, np.stack([getattr(t, name) for t in tabs]))
        self.lo_el = self.lo[inv.ravel()].reshape(inv.shape + (NRL_TABLE_INTERVALS,))  # per element: I's left ends
        self.top = self.hi[inv, NRL_TABLE_INTERVALS - 1]  # and I at the table's top

    def value(self, y):
        """``I(y)`` elementwise on the table interval holding each ``y`` (clipped to the table)."""
        j = np.clip(np.floor((y - self.y_lo) / self.w), 0, NRL_TABLE_INTERVALS - 1).astype(int)
        x = 2.0 * ((y - self.y_lo) / self.w - j) - 1.0
        cf = self.coef[self.index, j]  # (..., P + 1)
        xp = np.cumprod(np.broadcast_to(x[..., None], cf.shape), axis=-1)  # x^1 .. x^(P+1)
        return cf[..., 0] + np.sum(cf[..., 1:] * xp[..., :-1], axis=-1)


_POWERS = np.arange(1.0, NRL_TABLE_DEGREE + 1)
_TABLE_SETS: dict = {}


def _table_set(mu, alpha, beta, k2) -> _TableSet:
    key = (mu.shape, mu.tobytes(), alpha.tobytes(), beta.tobytes(), k2.tobytes())
    ts = _TABLE_SETS.get(key)
    if ts is None:
        if len(_TABLE_SETS) > 64:
            _TABLE_SETS.clear()
        ts = _TABLE_SETS[key] = _TableSet(mu, alpha, beta, k2)
    return ts


def _nrl_I_of_y(y, ts: _TableSet):
    """``I`` (see :class:`NRLTable`) at ``y = ln |S|``, elementwise: the series below the table, the table, and
    the closed form above it."""
    low = y < ts.y_lo
    high = y >= ts.y_hi
    out = ts.value(np.clip(y, ts.y_lo, ts.y_hi))
    if low.any():
        ul = np.exp(ts.beta[low] * y[low])
        out[low] = np.arctan(ts.r[low] * ul) - (1.0 - ts.mu[low]) * _nrl_K_low(
            ul, ts.alpha[low], ts.beta[low], ts.r[low], ts.k2[low])
    if high.any():
        out[high] = ts.mu[high] * np.arctan(ts.r[high] * np.exp(ts.beta[high] * y[high])) + ts.C_top[high]
    return out


def nrl_reaching_time(x, k, mu, alpha, beta, k2=1.0):
    """The NRL's reaching time from ``|S| = x`` to 0, ``T(x) = int_0^x ds / phi(s)`` (s), eq. (17) / Theorem 2.

    ``T = I / (k beta sqrt(k2))`` with the tabulated ``I`` of :class:`NRLTable` (built once per parameter set).
    Relative error against adaptive quadrature (``nsomo_cosim.analysis.theorems.reaching_time_quad``, ``x`` from
    1e-9 to 1e4): at most 1e-13 on the tests' parameter sets, 1e-11 in the corners ``alpha = 0.1``, ``k2 = 10``,
    ``beta = 0.2`` (tests/test_discretization.py).
    """
    x, k, mu, alpha, beta, k2 = _broadcast(x, k, mu, alpha, beta, k2)
    shape = x.shape
    x, k, mu, alpha, beta, k2 = (np.ravel(v) for v in (x, k, mu, alpha, beta, k2))
    ts = _table_set(mu, alpha, beta, k2)
    pos = x > 0.0
    I = _nrl_I_of_y(np.log(np.where(pos, x, 1.0)), ts)
    return (np.where(pos, I, 0.0) / (k * beta * ts.r)).reshape(shape)


def nrl_exact(c, h, k, mu, alpha, beta, k2=1.0):
    """The NRL's own flow over a step: ``|S|`` from ``c`` after ``h`` seconds of ``dS/dt = nrl(S)`` (eq. 17).

    The root ``a`` of ``T(c) - T(a) = h`` with the reaching time ``T`` of :func:`nrl_reaching_time`, or ``a = 0``
    when ``T(c) <= h`` (the sliding set is reached inside the step and held). The flow never crosses 0, so
    there is no overshoot and no period-2 orbit, and, unlike backward Euler, it keeps the continuous law's
    speed: a step answer within one sample of the continuous observer's.

    Method, in ``I = k beta sqrt(k2) T`` (:class:`NRLTable`): the target ``I(c) - h k beta sqrt(k2)`` is looked
    up among the table's interval ends, a cubic Hermite inverse on that interval (``I`` and ``dI/dy`` at its
    ends) gives ``y = ln a`` to about 1e-4, and Newton on the interval's polynomial (bisection where a step
    leaves the bracket) stops once a step is below ``NRL_EXACT_TOL``: two iterations on most inputs, no
    transcendental function inside them. Above the table (``alpha a > NRL_TIME_CUT``) ``a`` is in closed form;
    below it Newton runs on the series. It never takes more than ``NRL_IMPLICIT_MAX_ITER`` iterations.

    Returns ``(a, phi, iterations)`` as :func:`nrl_implicit` does, ``phi = (c - a)/h`` the mean correction.
    """
    c, k, mu, alpha, beta, k2 = _broadcast(c, k, mu, alpha, beta, k2)
    shape = c.shape
    c, k, mu, alpha, beta, k2 = (np.ravel(v) for v in (c, k, mu, alpha, beta, k2))
    ts = _table_set(mu, alpha, beta, k2)
    H = h * k * beta * ts.r  # the step in units of I
    pos = c > 0.0
    target = np.where(pos, _nrl_I_of_y(np.log(np.where(pos, c, 1.0)), ts), 0.0) - H
    moving = pos & (target > 0.0)  # else the sliding set is reached inside the step
    iterations = np.zeros(c.shape, dtype=int)
    y = np.zeros(c.shape)
    M = NRL_TABLE_INTERVALS
    high = moving & (target >= ts.top)
    low = moving & (target < ts.lo_el[:, 0])
    mid = moving & ~high & ~low
    if high.any():  # E dropped: I = mu theta + C_top
        th = (target[high] - ts.C_top[high]) / ts.mu[high]
        y[high] = np.log(np.tan(th) / ts.r[high]) / ts.beta[high]
    if mid.any():
        idx = ts.index[mid]
        T = target[mid]
        j = np.clip(np.sum(ts.lo_el[mid] <= T[:, None], axis=1) - 1, 0, M - 1)
        I0, I1, d0, d1 = ts.lo[idx, j], ts.hi[idx, j], ts.dlo[idx, j], ts.dhi[idx, j]
        w = ts.w[mid]
        y0 = ts.y_lo[mid] + w * j
        y1 = y0 + w
        D = I1 - I0
        s = (T - I0) / D  # cubic Hermite inverse: y(I) with dy/dI = 1/(dI/dy) at the ends
        z = (1 + 2 * s) * (1 - s) ** 2 * y0 + s * (1 - s) ** 2 * D / d0 + s * s * (3 - 2 * s) * y1 \
            + s * s * (s - 1) * D / d1
        z = np.clip(z, y0, y1)
        # the interval's polynomial in y: x = ax y + bx, I = sum cf_k x^k, dI/dy = ax sum k cf_k x^(k-1)
        cf = ts.coef[idx, j]
        ax = 2.0 / w
        bx = -ax * ts.y_lo[mid] - 2.0 * j - 1.0
        dcf = cf[:, 1:] * _POWERS

        def interval(z):
            x = ax * z + bx
            xp = np.cumprod(np.broadcast_to(x[:, None], (x.size, NRL_TABLE_DEGREE)), axis=1)  # x^1 .. x^P
            return (cf[:, 0] + np.sum(cf[:, 1:] * xp, axis=1) - T,
                    ax * (dcf[:, 0] + np.sum(dcf[:, 1:] * xp[:, :-1], axis=1)))

        z, its = _newton(z, interval, (y0, y1))
        y[mid] = z
        iterations[mid] = its
    if low.any():  # Newton on the series, from theta = target (K << theta there)
        sub = _Sub(ts, low)
        T = target[low]
        z = np.log(np.tan(T) / sub.r) / sub.beta

        def series(z):
            u = np.exp(sub.beta * z)
            G = np.arctan(sub.r * u) - (1.0 - sub.mu) * _nrl_K_low(u, sub.alpha, sub.beta, sub.r, sub.k2) - T
            D = sub.mu + (1.0 - sub.mu) * np.exp(-sub.alpha * np.exp(z))
            return G, D * sub.beta * sub.r * u / (1.0 + sub.k2 * u * u)

        z, its = _newton(z, series)
        y[low] = z
        iterations[low] = its
    a = np.minimum(np.where(moving, np.exp(y), 0.0), c)
    return a.reshape(shape), ((c - a) / h).reshape(shape), iterations.reshape(shape)


def _newton(z, f, bracket=None):
    """Newton per element from ``z`` on ``f(z) -> (G, dG/dz)``, each element stopping once its step is below
    ``NRL_EXACT_TOL`` (or ``G`` is 0), at most ``NRL_IMPLICIT_MAX_ITER`` steps; with ``bracket = (lo, hi)`` kept up to
    date from the sign of ``G``, a step that leaves it is bisection. Returns ``(z, iterations)``."""
    lo, hi = bracket if bracket is not None else (None, None)
    active = np.ones(z.shape, bool)
    its = np.zeros(z.shape, dtype=int)
    for _ in range(NRL_IMPLICIT_MAX_ITER):
        if not active.any():
            break
        G, dG = f(z)
        zn = z - G / dG
        if bracket is not None:
            lo = np.where(active & (G < 0.0), z, lo)
            hi = np.where(active & (G > 0.0), z, hi)
            zn = np.where((zn >= lo) & (zn <= hi), zn, 0.5 * (lo + hi))
        step = np.abs(zn - z)
        z = np.where(active, zn, z)
        its += active
        active &= (step > NRL_EXACT_TOL) & (G != 0.0)
    return z, its


class _Sub:
    """The elements ``mask`` of a :class:`_TableSet`."""

    def __init__(self, ts: _TableSet, mask):
        for name in ("mu", "alpha", "beta", "k2", "r"):
            setattr(self, name, getattr(ts, name)[mask])
