"""Computational checks of the paper's Section 3.2 claims (Theorems 1-3, Section 3.2.2).

Each check returns a *verdict*: a dict with ``claim``, ``params``, ``claimed``,
``computed``, ``holds``, ``counterexample``, ``corrected_bound``, ``method`` and
``tolerance``. Every computed number comes from two independent methods that
must agree to the stated tolerance (the report carries both).

The NRL (eq. 17), for ``S > 0``::

    dS/dt = -(k / D(S)) (S^(1-beta) + k2 S^(1+beta)),   D(S) = mu + (1-mu) e^(-alpha S)

Findings (see :func:`theorem2` and :func:`theorem3` for the derivations):

* Theorem 2, eq. (25)-(27): the AM-GM step (25) bounds ``t2`` by
  ``∫ (1-mu) e^(-alpha S) / (2 k S) dS``, which diverges at ``S = 0``; eq. (27)
  then sets this divergent integral to ``(1-mu)/(2k)`` (eq. 26 used with
  ``gamma = 1``, where ``Gamma((gamma-1)/p) = Gamma(0)`` is infinite). The
  claimed bound is therefore not proved, and it is false whenever
  ``∫_0^∞ e^(-alpha S) S^(beta-1) / (1 + k2 S^(2 beta)) dS > 1/2``.
  A bound that holds (``t1`` exactly as eq. 23, ``t2`` by dropping the
  denominator, or ``e^(-alpha S) <= 1``)::

      t < mu pi / (2 k beta sqrt(k2)) + (1-mu) min(pi / (2 k beta sqrt(k2)), Gamma(beta) / (k alpha^beta))

* Theorem 3, eq. (35)/(39): the guaranteed-decrease condition is
  ``|p~| > (Delta D / k)^(1/(1-beta))`` and ``D`` lies in ``[mu, 1]``; replacing
  ``D`` by its *lower* bound ``mu`` goes the wrong way (the region where the
  proof shows ``dV/dt < 0`` is not ``|p~| > (mu Delta/k)^(...)``). With ``D <= 1``
  the valid ultimate bound is ``min((Delta/k)^(1/(1-beta)), (Delta/k)^(1/(1+beta)))``;
  the exact one is the root of ``phi(x) = Delta``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq, minimize_scalar
from scipy.special import gamma as gamma_fn

from nsomo_cosim.errors import DivergedError, InputError
from nsomo_cosim.modelica import correction
from nsomo_cosim.observers import NSOMOParams
from nsomo_cosim.reaching_laws import nrl, nrl_gain

__all__ = [
    "NRLParams",
    "PAPER",
    "theorem1",
    "verdict",
    "reaching_time_quad",
    "reaching_time_casadi",
    "reaching_time_sup_quad",
    "reaching_time_sup_casadi",
    "theorem2",
    "ultimate_bound_exact",
    "ultimate_bound_ocp",
    "x_rate",
    "ultimate_bound_simulated",
    "theorem3",
    "discrete_nsomo",
    "discrete_somo",
]


@dataclass(frozen=True)
class NRLParams(NSOMOParams):
    """The NSOMO's gains (fields and defaults of :class:`NSOMOParams`, Table 1) as scalar floats,
    checked against the theorems' hypotheses: ``0 < mu < 1``, ``alpha > 0``, ``0 < beta < 1``,
    ``k > 0``, ``k2 > 0``. Being NSOMO parameters, they also build the observer they describe."""

    def __post_init__(self):
        for name in ("mu", "alpha", "beta", "k", "k2"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"hypothesis violated: {name} must be a finite number, got {v!r}")
        if not 0 < self.mu < 1:
            raise InputError(f"hypothesis of eq. (17) violated: 0 < mu < 1, got mu = {self.mu}")
        if not 0 < self.beta < 1:
            raise InputError(f"hypothesis of eq. (16)-(17) violated: 0 < beta < 1, got beta = {self.beta}")
        if not self.alpha > 0:
            raise InputError(f"hypothesis of eq. (17) violated: alpha > 0, got alpha = {self.alpha}")
        if not self.k > 0:
            raise InputError(f"hypothesis of eq. (17) violated: k > 0, got k = {self.k}")
        if not self.k2 > 0:
            raise InputError(f"hypothesis of eq. (16) violated: k2 > 0, got k2 = {self.k2}")

    def phi(self, x):
        """The NRL's restoring term for ``x >= 0``: ``(k/D(x)) (x^(1-beta) + k2 x^(1+beta))`` (``-nrl(x)``)."""
        return -nrl(x, self.k, self.mu, self.alpha, self.beta, self.k2, validate=False)

    def as_dict(self):
        """The NRL's parameters (the observer's ``discretization`` is no hypothesis of the theorems: left out)."""
        return {k: v for k, v in asdict(self).items() if k != "discretization"}


PAPER = NRLParams()


def _check_delta(delta):
    if not (isinstance(delta, int | float) and math.isfinite(delta) and delta > 0):
        raise InputError(f"Assumption 1 violated: the disturbance bound Delta must be > 0, got {delta!r}")
    return float(delta)


def verdict(claim, params, claimed, computed, holds, method, tolerance, counterexample=None,
             corrected_bound=None, **extra):
    for name, v in (("claimed", claimed), ("computed", computed)):
        if v is None or not np.all(np.isfinite(v)):
            raise DivergedError(f"{claim}: {name} value is not finite ({v!r}); refusing to report")
    return {
        "claim": claim,
        "params": params,
        "claimed": claimed,
        "computed": computed,
        "holds": bool(holds),
        "counterexample": counterexample,
        "corrected_bound": corrected_bound,
        "method": method,
        "tolerance": tolerance,
        **extra,
    }


# --------------------------------------------------------------------------------------------------
# Theorem 1: S dS/dt <= 0
# --------------------------------------------------------------------------------------------------
def _nrl_casadi(S, mu, alpha, beta, k, k2):
    """The NRL, eq. (17), as CasADi symbols, taken from the Modelica source (``NsomoCosim.NSOMO`` through
    pymoca, :func:`nsomo_cosim.modelica.correction`: its output is ``-nrl(e)``), not a hand-written copy."""
    return -correction("NSOMO")(S, k, mu, alpha, beta, k2)


def theorem1(p: NRLParams = PAPER, n_grid: int = 20001, s_max: float = 100.0, n_starts: int = 12):
    """Check eq. (19), ``S dS/dt <= 0`` with equality only at ``S = 0``.

    Methods: (a) dense grid in ``S`` (log-spaced out to ``s_max``, both signs)
    checking ``S dS/dt + |S| |dS/dt| = 0`` (the sign of ``dS/dt`` is opposite to
    ``S``) and ``S dS/dt < 0`` for ``S != 0``; (b) casadi/IPOPT multi-start
    maximisation of ``S dS/dt`` over ``S in [-s_max, s_max]``, whose maximum must be 0.
    """
    pos = np.geomspace(1e-12, s_max, n_grid // 2)
    S = np.r_[-pos[::-1], 0.0, pos]
    sdot = nrl(S, p.k, p.mu, p.alpha, p.beta, p.k2, validate=False)
    prod = S * sdot
    grid_ok = bool(np.all(prod[S != 0] < 0) and prod[S == 0][0] == 0
                   and np.allclose(prod + np.abs(S) * np.abs(sdot), 0, atol=1e-300))
    # casadi: maximise S*Sdot (smooth away from 0; starts on both sides)
    x = ca.SX.sym("S")
    expr = x * _nrl_casadi(x, p.mu, p.alpha, p.beta, p.k, p.k2)
    nlp = {"x": x, "f": -expr}
    solver = ca.nlpsol("t1", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                               "ipopt.tol": 1e-12, "ipopt.max_iter": 200})
    best = -np.inf
    for s0 in np.r_[np.geomspace(1e-3, s_max, n_starts // 2), -np.geomspace(1e-3, s_max, n_starts // 2)]:
        r = solver(x0=s0, lbx=-s_max, ubx=s_max)
        best = max(best, -float(r["f"]))
    worst_grid = float(np.max(prod))
    holds = grid_ok and best <= 1e-12
    return verdict(
        "theorem1_S_Sdot_nonpositive", p.as_dict(), 0.0, max(worst_grid, best), holds,
        method=f"dense grid of {S.size} points in [-{s_max}, {s_max}] (sign identity) and casadi/IPOPT "
               f"multi-start maximisation ({n_starts} starts)",
        tolerance="max S·dS/dt <= 1e-12",
        grid_max=worst_grid, ipopt_max=best,
    )


# --------------------------------------------------------------------------------------------------
# Theorem 2: reaching time
# --------------------------------------------------------------------------------------------------
def claimed_reaching_bound(p: NRLParams) -> float:
    """Eq. (28): ``T1 + T2 = mu pi / (2 k beta) + (1 - mu) / (2 k)`` (the paper has k2 = 1)."""
    return p.mu * math.pi / (2 * p.k * p.beta) + (1 - p.mu) / (2 * p.k)


def corrected_reaching_bound(p: NRLParams) -> float:
    """A bound that holds (module docstring): eq. (23) for ``t1``, and for ``t2`` the
    smaller of ``e^(-alpha S) <= 1`` and dropping ``1 + k2 S^(2 beta) >= 1``."""
    r = math.sqrt(p.k2)
    t1 = p.mu * math.pi / (2 * p.k * p.beta * r)
    t2 = (1 - p.mu) * min(math.pi / (2 * p.k * p.beta * r), gamma_fn(p.beta) / (p.k * p.alpha ** p.beta))
    return t1 + t2


def reaching_time_quad(S0: float, p: NRLParams = PAPER) -> float:
    """Eq. (22) by adaptive quadrature (QUADPACK with the algebraic weight ``S^(beta-1)``)."""
    S0 = abs(float(S0))
    if S0 == 0:
        return 0.0
    g = lambda S: 1 / (nrl_gain(S, p.k, p.mu, p.alpha) * (1 + p.k2 * S ** (2 * p.beta)))  # noqa: E731
    v, _ = quad(g, 0.0, S0, weight="alg", wvar=(p.beta - 1, 0.0), limit=400, epsabs=1e-14, epsrel=1e-12)
    return v


#: floor of S in :func:`x_rate` (the NRL's own expression is 0 * inf at S = 0; its limit is finite)
_S_FLOOR = 1e-200


def x_rate(x, p: NRLParams):
    """casadi: ``dx/dt`` of ``x = |S|^beta`` under the NRL, ``beta |S|^(beta - 1) nrl(|S|)`` with ``nrl`` taken
    from the Modelica source (:func:`_nrl_casadi`); it equals ``-beta k (1 + k2 x^2) / D(S)``, smooth through
    ``x = 0`` (``S`` is floored at 1e-200 there, where the two forms agree to round-off)."""
    S = ca.fmax(ca.fabs(x) ** (1 / p.beta), _S_FLOOR)
    return p.beta * S ** (p.beta - 1) * _nrl_casadi(S, p.mu, p.alpha, p.beta, p.k, p.k2)


def _x_ode(p: NRLParams):
    """casadi: the ODE of :func:`x_rate` over a horizon ``T`` (time scaled to [0, 1])."""
    x = ca.SX.sym("x")
    T = ca.SX.sym("T")
    ode = T * x_rate(x, p)
    return ca.integrator("nrl_x", "cvodes", {"x": x, "p": T, "ode": ode}, 0.0, 1.0,
                         {"abstol": 1e-13, "reltol": 1e-12, "max_num_steps": 200000})


def reaching_time_casadi(S0: float, p: NRLParams = PAPER, _F=None) -> float:
    """Reaching time by simulation: casadi's CVODES integrates the NRL (in ``x = |S|^beta``,
    which crosses 0 with non-zero speed) over a horizon ``T``, and a bracketing root-finder
    (Brent) solves ``x(T) = 0`` for ``T`` (the event time)."""
    S0 = abs(float(S0))
    if S0 == 0:
        return 0.0
    F = _F or _x_ode(p)
    # bracket the event time between the closed-form t1 of eq. (23) (a lower bound: x(T) > 0) and
    # the corrected bound (an upper bound, short enough that x stays finite after the crossing)
    r = math.sqrt(p.k2)
    lo = p.mu / (p.k * p.beta * r) * math.atan(r * S0 ** p.beta)
    hi = corrected_reaching_bound(p) * 1.01
    x0 = S0 ** p.beta
    g = lambda T: float(F(x0=x0, p=T)["xf"])  # noqa: E731
    return brentq(g, lo, hi, xtol=1e-14, rtol=1e-13)


def reaching_time_sup_quad(p: NRLParams = PAPER) -> float:
    """``sup_{S0} t(S0) = ∫_0^∞ D(x^(1/beta)) / (beta k (1 + k2 x^2)) dx`` (quadrature)."""
    h = lambda x: 1 / (p.beta * nrl_gain(x ** (1 / p.beta), p.k, p.mu, p.alpha) * (1 + p.k2 * x * x))  # noqa: E731
    v, _ = quad(h, 0.0, np.inf, limit=400, epsabs=1e-14, epsrel=1e-12)
    return v


def reaching_time_sup_casadi(p: NRLParams = PAPER) -> float:
    """The same supremum by casadi/CVODES as a quadrature state over
    ``theta = atan(sqrt(k2) x) in [0, pi/2)``, where the integrand is smooth and bounded."""
    th = ca.SX.sym("theta")
    q = ca.SX.sym("q")
    x = ca.tan(th) / math.sqrt(p.k2)  # dt = dx / |dx/dt| = (1 + k2 x^2) dtheta / (sqrt(k2) |dx/dt|)
    rate = (1 + p.k2 * x * x) / (math.sqrt(p.k2) * ca.fabs(x_rate(x, p)))
    # integrate in s in [0, 1], theta = s * (pi/2) * (1 - 1e-12)
    s = ca.SX.sym("s")
    scale = 0.5 * math.pi * (1 - 1e-12)
    dae = {"x": q, "t": s, "ode": ca.substitute(rate, th, s * scale) * scale}
    F = ca.integrator("sup", "cvodes", dae, 0.0, 1.0, {"abstol": 1e-13, "reltol": 1e-12})
    return float(F(x0=0.0)["xf"])


def theorem2(p: NRLParams = PAPER, tol: float = 1e-7):
    """Claimed bound (eq. 28) vs the computed supremum of the reaching time.

    ``counterexample``: the smallest ``S0`` whose reaching time exceeds the claimed
    bound (bisection on ``t(S0)``, which increases with ``S0``), with ``t(S0)`` by both methods.
    """
    claimed = claimed_reaching_bound(p)
    sup_q = reaching_time_sup_quad(p)
    sup_c = reaching_time_sup_casadi(p)
    if abs(sup_q - sup_c) > tol:
        raise AssertionError(f"theorem 2: methods disagree: quad {sup_q} vs casadi {sup_c}")
    sup = 0.5 * (sup_q + sup_c)
    corrected = corrected_reaching_bound(p)
    holds = sup <= claimed + tol
    cex = None
    if not holds:
        f = lambda ls: reaching_time_quad(10.0 ** ls, p) - claimed  # noqa: E731
        hi = 0.0
        while f(hi) <= 0:
            hi += 2.0
            if hi > 60:
                break
        ls = brentq(f, -12.0, hi, xtol=1e-10) if f(hi) > 0 else None
        if ls is not None:
            S0 = 10.0 ** ls * (1 + 1e-9)
            cex = {"S0": S0, "t_quad": reaching_time_quad(S0, p),
                   "t_casadi": reaching_time_casadi(S0, p), "claimed": claimed}
    return verdict(
        "theorem2_reaching_time_bound", p.as_dict(), claimed, sup, holds,
        method="supremum of eq. (22) over S0 by scipy quad on [0, ∞) in x = S^beta, and by casadi CVODES "
               "quadrature over theta = atan(sqrt(k2) x); t(S0) by quad (algebraic weight) and by CVODES + "
               "Brent root-finder on the horizon (the event time)",
        tolerance=f"methods agree to {tol:g} s",
        counterexample=cex, corrected_bound=corrected,
        corrected_holds=bool(sup <= corrected + tol),
        sup_quad=sup_q, sup_casadi=sup_c,
        faulty_step="eq. (25)-(27): the bound of eq. (25) is ∫ (1-mu) e^(-alpha S)/(2kS) dS, which diverges "
                    "at S = 0; eq. (27) equates it to (1-mu)/(2k) (eq. 26 with gamma = 1 needs Gamma(0), "
                    "infinite). T2 is not a bound of t2.",
    )


# --------------------------------------------------------------------------------------------------
# Theorem 3: ultimate bound of the observation error
# --------------------------------------------------------------------------------------------------
def claimed_ultimate_bound(delta: float, p: NRLParams) -> float:
    """Eq. (29)/(42): ``min((mu Delta/k)^(1/(1-beta)), (mu Delta/k)^(1/(1+beta)))``."""
    r = p.mu * delta / p.k
    return min(r ** (1 / (1 - p.beta)), r ** (1 / (1 + p.beta)))


def corrected_ultimate_bound(delta: float, p: NRLParams) -> float:
    """With ``D <= 1`` (so ``k/D >= k``): ``min((Delta/k)^(1/(1-beta)), (Delta/(k k2))^(1/(1+beta)))``."""
    r = delta / p.k
    return min(r ** (1 / (1 - p.beta)), (r / p.k2) ** (1 / (1 + p.beta)))


def ultimate_bound_exact(delta: float, p: NRLParams = PAPER) -> float:
    """The root ``x*`` of ``phi(x) = Delta`` (``phi`` increases strictly): the ultimate
    bound for ``|tau_ext| <= Delta``, reached by the constant disturbance ``Delta``."""
    delta = _check_delta(delta)
    hi = 1.0
    while p.phi(hi) < delta:
        hi *= 2
    return brentq(lambda x: p.phi(x) - delta, 0.0, hi, xtol=1e-15, rtol=1e-14)


def ultimate_bound_ocp(delta: float, p: NRLParams = PAPER, horizon: float | None = None, N: int = 40,
                       eps: float = 1e-6, substeps: int = 8) -> float:
    """Largest ``p~(T)`` over disturbances ``|tau_ext| <= Delta`` (piecewise constant on
    ``N`` intervals): a casadi/IPOPT optimal-control problem, multiple shooting with RK4,
    ``p~(0) = 0``; ``|x|`` smoothed as ``sqrt(x^2 + eps^2)``."""
    delta = _check_delta(delta)
    xs = ultimate_bound_exact(delta, p)
    horizon = horizon or max(20 * xs / delta, 20.0 / p.k)
    opti = ca.Opti()
    X = opti.variable(N + 1)
    U = opti.variable(N)
    dt = horizon / N

    def f(x, u):  # d p~/dt = tau_ext + nrl(p~), the NRL from the Modelica source with |x| -> sqrt(x^2 + eps^2)
        a = ca.sqrt(x * x + eps * eps)
        return u + _nrl_casadi(a, p.mu, p.alpha, p.beta, p.k, p.k2) * x / a

    opti.subject_to(X[0] == 0)
    for i in range(N):
        x, u = X[i], U[i]
        m = substeps
        h = dt / m
        for _ in range(m):
            k1 = f(x, u)
            k2_ = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2_, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2_ + 2 * k3 + k4)
        opti.subject_to(X[i + 1] == x)
    opti.subject_to(opti.bounded(-delta, U, delta))
    opti.minimize(-X[N])
    opti.set_initial(U, 0.5 * delta)
    opti.set_initial(X, np.r_[0.0, np.full(N, 0.5 * xs)])
    opti.solver("ipopt", {"print_time": 0}, {"print_level": 0, "tol": 1e-10, "max_iter": 1000,
                                             "sb": "yes"})
    sol = opti.solve()
    return float(sol.value(X[N]))


def ultimate_bound_simulated(delta: float, p: NRLParams = PAPER, t_final: float | None = None,
                             cases=("constant", "bang_bang_1Hz", "sine_0.5Hz", "sine_5Hz")) -> dict:
    """Largest late ``|p~|`` under constant, bang-bang and sinusoidal disturbances of
    amplitude ``Delta`` (scipy LSODA, stiff-aware: phi is steep near 0), over the second half of the run."""
    delta = _check_delta(delta)
    xs = ultimate_bound_exact(delta, p)
    t_final = t_final or max(40 * xs / delta, 40.0 / p.k, 4.0)

    def phi_signed(x):
        a = abs(x)
        return math.copysign(p.phi(a), x) if a > 0 else 0.0

    table = {
        "constant": lambda t: delta,
        "bang_bang_1Hz": lambda t: delta * (1 if math.sin(2 * math.pi * t) >= 0 else -1),
        "sine_0.5Hz": lambda t: delta * math.sin(math.pi * t),
        "sine_5Hz": lambda t: delta * math.sin(10 * math.pi * t),
    }
    out = {}
    for name in cases:
        d = table[name]
        max_step = 1e-3 if name != "constant" else t_final / 200
        sol = solve_ivp(lambda t, x, d=d: [d(t) - phi_signed(x[0])], (0, t_final), [0.0], method="LSODA",
                        rtol=1e-10, atol=1e-13, max_step=max_step, dense_output=False)
        late = sol.t > 0.5 * t_final
        out[name] = float(np.max(np.abs(sol.y[0][late])))
    return out


def theorem3(delta: float, p: NRLParams = PAPER, tol: float = 1e-4):
    """Claimed neighbourhood (eq. 29) vs the largest ultimate ``|p~|`` for ``|tau_ext| < Delta``."""
    delta = _check_delta(delta)
    claimed = claimed_ultimate_bound(delta, p)
    exact = ultimate_bound_exact(delta, p)
    ocp = ultimate_bound_ocp(delta, p)
    sims = ultimate_bound_simulated(delta, p)
    if abs(ocp - exact) > tol * max(1.0, exact):
        raise AssertionError(f"theorem 3: OCP {ocp} and root {exact} disagree")
    worst_sim = max(sims.values())
    if worst_sim > exact * (1 + 1e-6):
        raise AssertionError(f"theorem 3: a simulation exceeded the exact bound: {sims} > {exact}")
    corrected = corrected_ultimate_bound(delta, p)
    holds = exact <= claimed * (1 + 1e-12)
    cex = None if holds else {"tau_ext": f"constant {delta} N·m (or any constant in ({claimed and p.phi(claimed):.6g}, "
                                         f"{delta}) N·m)", "ultimate_abs_ptilde": exact,
                              "phi_at_claimed_bound": float(p.phi(claimed))}
    return verdict(
        "theorem3_ultimate_bound", {**p.as_dict(), "Delta": delta}, claimed, exact, holds,
        method="exact root of phi(x) = Delta (brentq); casadi/IPOPT optimal control over |tau_ext| <= Delta "
               "(RK4 multiple shooting); LSODA simulations with constant, bang-bang and sinusoidal tau_ext",
        tolerance=f"OCP and root agree to {tol:g} relative; simulations never exceed the root",
        counterexample=cex, corrected_bound=corrected, corrected_holds=bool(exact <= corrected * (1 + 1e-12)),
        ocp=ocp, simulations=sims,
        faulty_step="eq. (35)/(39): the decrease condition is |p~| > (Delta D/k)^(1/(1∓beta)) with D in [mu, 1];"
                    " replacing D by its lower bound mu shrinks the region the proof needs. Using D <= 1 gives the"
                    " corrected bound.",
    )


# --------------------------------------------------------------------------------------------------
# Section 3.2.2 in discrete time
# --------------------------------------------------------------------------------------------------
def _phi_signed(x, p: NRLParams):
    return -nrl(x, p.k, p.mu, p.alpha, p.beta, p.k2, validate=False)


def discrete_nsomo(h: float, p: NRLParams = PAPER, tau_ext: float = 0.0, x0=None, n_iter: int = 20000):
    """The discrete NSOMO error map ``x_{k+1} = x_k + h (tau_ext - phi(x_k))`` (the
    observer's update with an exact momentum model).

    Returns the chattering band (max ``|x - x*|`` and max ``|r - tau_ext|`` over the last
    quarter of the iterations, from every start ``x0``) and the largest start that still
    converges, with the analytic estimates: period-2 band ``phi(x_c) = 2 x_c / h`` for
    ``tau_ext = 0``, divergence beyond ``h phi(x) > 2 x``.
    """
    if not (h > 0 and math.isfinite(h)):
        raise InputError(f"step h must be > 0, got {h!r}")
    x0 = np.geomspace(1e-8, 1e6, 57) if x0 is None else np.asarray(x0, float)
    x = x0.copy()
    tail = n_iter // 4
    xs = ultimate_bound_exact(abs(tau_ext), p) * np.sign(tau_ext) if tau_ext != 0 else 0.0
    band_x = np.zeros_like(x)
    band_r = np.zeros_like(x)
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(n_iter):
            r = _phi_signed(x, p)
            if i >= n_iter - tail:
                band_x = np.maximum(band_x, np.abs(x - xs))
                band_r = np.maximum(band_r, np.abs(r - tau_ext))
            x = x + h * (tau_ext - r)
    ok = np.isfinite(x) & (band_x < 1.0)
    # analytic: h phi(z) = 2 z has two roots, the period-2 amplitude around 0 (small z, where
    # phi ~ k z^(1-beta) overshoots) and the divergence threshold (large z, phi ~ (k/mu) z^(1+beta))
    ratio = lambda lz: math.log(h * p.phi(math.exp(lz))) - math.log(2.0) - lz  # noqa: E731
    lz_min = minimize_scalar(ratio, bounds=(-120.0, 120.0), method="bounded").x
    if ratio(lz_min) < 0:
        xc = math.exp(brentq(ratio, -120.0, lz_min, xtol=1e-12))
        xdiv = math.exp(brentq(ratio, lz_min, 120.0, xtol=1e-12))
    else:  # h too large: no start converges
        xc = xdiv = float("nan")
    return {
        "h": h, "tau_ext": tau_ext,
        "band_ptilde": float(np.max(band_x[ok])) if ok.any() else float("nan"),
        "band_r": float(np.max(band_r[ok])) if ok.any() else float("nan"),
        "largest_converging_x0": float(np.max(x0[ok])) if ok.any() else 0.0,
        "smallest_diverging_x0": float(np.min(x0[~ok])) if (~ok).any() else None,
        "analytic_period2_ptilde": xc, "analytic_period2_r": 2 * xc / h,
        "analytic_divergence_x0": xdiv,
    }


def discrete_somo(h: float, T: float = 10.0, Q: float = 20.0, tau_ext: float = 1.0, n_iter: int = 20000,
                  x0: float = 0.1):
    """Discrete super-twisting error dynamics (eq. 15, explicit Euler, exact model):
    ``x_{k+1} = x_k + h (tau_ext - T |x_k|^(1/2) sgn x_k - sigma_k)``,
    ``sigma_{k+1} = sigma_k + h Q sgn x_k``, from ``x_0``; band of ``sigma - tau_ext`` over the
    last quarter. ``converges`` means the band is at most ``10 Q h``."""
    if not (h > 0 and T > 0 and Q > 0):
        raise InputError(f"need h, T, Q > 0, got {h}, {T}, {Q}")
    x, s = float(x0), 0.0
    tail = n_iter // 4
    bx = bs = 0.0
    for i in range(n_iter):
        sg = (x > 0) - (x < 0)
        u = T * math.sqrt(abs(x)) * sg + s
        if i >= n_iter - tail:
            bx = max(bx, abs(x))
            bs = max(bs, abs(s - tau_ext))
        x, s = x + h * (tau_ext - u), s + h * Q * sg
        if not math.isfinite(x) or abs(x) > 1e6:
            return {"h": h, "T": T, "Q": Q, "converges": False, "band_ptilde": float("inf"),
                    "band_sigma": float("inf")}
    # super-twisting in discrete time keeps a band O(Q h) in sigma; a band far beyond it is a
    # large limit cycle (T too small for Q at this step), which we do not call convergence
    return {"h": h, "T": T, "Q": Q, "tau_ext": tau_ext, "converges": bool(bs <= 10 * Q * h),
            "band_ptilde": bx, "band_sigma": bs, "estimate_band_sigma_Qh": Q * h}


# --------------------------------------------------------------------------------------------------
# The implicit (backward-Euler) updates that ship: discrete counterparts of Theorems 2 and 3
# --------------------------------------------------------------------------------------------------
def implicit_nsomo_reaching(h: float, p: NRLParams = PAPER, e0s=None, eps: float = 1e-12, n_max: int = 100000):
    """The implicit NSOMO error map without disturbance, ``e+ = a(e)`` with ``a + h phi(a) = |e|``
    (:func:`nsomo_cosim.reaching_laws.nrl_implicit`, what the observer runs), from each ``|e0|``.

    Counts the steps to ``|e| <= eps`` and checks that every step keeps the sign and decreases ``|e|``.
    The bound it is compared with follows from ``phi(x) >= k x^(1-beta)`` and ``phi(x) >= k k2 x^(1+beta)``
    (``g >= k``), with ``e_s = (h k)^(1/beta)``:

    * steps with ``e+ >= 1``: ``e+ <= e/(1 + h k k2)``, so at most ``ceil(ln e0 / ln(1 + h k k2))``;
    * steps with ``e_s/2 < e+ < 1``: ``e+ <= e/(1 + h k)``, so at most ``1 + ceil(ln(2/e_s)/ln(1 + h k))``
      (``ceil(ln(2 e0/e_s)/ln(1 + h k))`` when ``e0 <= 1``);
    * below: ``h k e+^(1-beta) <= e`` gives ``e+/e_s <= (e/e_s)^(1/(1-beta))`` (convergence of order
      ``1/(1-beta)``), so ``ceil(ln(ln(e_s/eps)/ln 2)/ln(1/(1-beta)))`` more steps reach ``eps``.

    In exact arithmetic ``e`` never reaches 0: the root of ``a + h phi(a) = c > 0`` is positive.
    """
    from nsomo_cosim.reaching_laws import nrl_implicit

    e0s = np.geomspace(1e-9, 1e4, 27) if e0s is None else np.asarray(e0s, float)
    es = (h * p.k) ** (1.0 / p.beta)
    pexp = 1.0 / (1.0 - p.beta)
    steps, bounds, monotone, positive_after = [], [], True, []
    for e0 in e0s:
        e, n = float(e0), 0
        while e > eps and n < n_max:
            a = float(nrl_implicit(e, h, p.k, p.mu, p.alpha, p.beta, p.k2)[0])
            monotone &= 0.0 <= a < e
            e, n = a, n + 1
        steps.append(n)
        lo = min(es / 2, 1.0)
        n_far = math.ceil(math.log(e0) / math.log1p(h * p.k * p.k2)) if e0 > 1 else 0
        if e0 > 1:
            n_mid = 1 + math.ceil(math.log(1.0 / lo) / math.log1p(h * p.k))
        else:
            n_mid = math.ceil(math.log(e0 / lo) / math.log1p(h * p.k)) if e0 > lo else 0
        n_tail = math.ceil(math.log(math.log(es / eps) / math.log(2.0)) / math.log(pexp)) if es / 2 > eps else 0
        bounds.append(n_far + n_mid + max(n_tail, 0))
        positive_after.append(e > 0.0)
    return {"h": h, "eps": eps, "e0": e0s.tolist(), "steps": steps, "bound": bounds, "e_s": es,
            "monotone_and_sign_kept": bool(monotone), "bound_holds": bool(all(s <= b for s, b in zip(steps, bounds,
                                                                                                       strict=True))),
            "still_positive_at_eps": sum(positive_after)}


#: the bounded disturbances the discrete invariant-set claims are checked under, each from two starts
DISTURBANCES = ("constant", "alternating", "random")


def _disturbed_runs(h: float, delta: float, t_final: float, seed: int):
    """``(d, e0)`` for the invariant-set checks: ``d`` (steps, 6) the constant, alternating and random
    disturbances ``|d_k| <= delta`` over ``t_final`` s (:data:`DISTURBANCES`), each twice; ``e0`` the starts
    0 (the first three columns) and 1000 (the last three)."""
    n_iter = int(round(t_final / h))
    rng = np.random.default_rng(seed)
    d = np.stack([np.full(n_iter, delta), delta * (-1.0) ** np.arange(n_iter), rng.uniform(-delta, delta, n_iter)], 1)
    return np.concatenate([d, d], 1), np.r_[np.zeros(3), np.full(3, 1e3)]


def _by_disturbance(x) -> dict:
    return dict(zip(DISTURBANCES, np.asarray(x).tolist(), strict=True))


def implicit_nsomo_invariant(h: float, delta: float, p: NRLParams = PAPER, t_final: float = 2.0, seed: int = 0):
    """Bounded disturbance: ``e_{k+1} = a(e_k) + h d_k``, ``|d_k| <= delta``. The smallest invariant interval
    is ``|e| <= x* + h delta`` with ``phi(x*) = delta`` (then ``|a(e)| <= x*``): if ``|e| <= x* + h delta`` then
    ``a(|e|) <= a(x* + h delta) = x*``. Checked from 0 (never left) and from ``|e0| = 1000`` (entered), under
    a constant, an alternating and a random disturbance, over ``t_final`` s; the constant one attains it."""
    from nsomo_cosim.reaching_laws import nrl_implicit

    xs = ultimate_bound_exact(delta, p)
    d, e = _disturbed_runs(h, delta, t_final, seed)
    sup_e, sup_a = np.zeros(6), np.zeros(6)
    for dk in d:
        a = nrl_implicit(np.abs(e), h, p.k, p.mu, p.alpha, p.beta, p.k2)[0] * np.sign(e)
        sup_e, sup_a = np.maximum(sup_e, np.abs(e)), np.maximum(sup_a, np.abs(a))
        e = a + h * dk
    return {"h": h, "Delta": delta, "x_star": xs, "bound_e": xs + h * delta, "sup_e": _by_disturbance(sup_e[:3]),
            "sup_e_plus": _by_disturbance(sup_a[:3]), "final_from_1e3": _by_disturbance(np.abs(e[3:]))}


def exact_nsomo_reaching(h: float, p: NRLParams = PAPER, e0s=None, n_max: int = 1_000_000):
    """The exact NSOMO error map without disturbance, ``e+ = Phi_h(e)``: the NRL's own flow over a step
    (:func:`nsomo_cosim.reaching_laws.nrl_exact`, what the observer runs with ``discretization = "exact"``),
    from each ``|e0|``.

    Counts the steps until ``e = 0`` exactly (the flow reaches the sliding set inside a step and holds it), and
    checks that every step keeps the sign and decreases ``|e|``. The claim compared with is the continuous law's
    own: ``n = ceil(T(|e0|) / h)``, with ``T`` from adaptive quadrature (:func:`reaching_time_quad`, a second
    implementation of eq. 22); where ``T / h`` lies within 1e-6 of an integer either neighbour counts.
    """
    from nsomo_cosim.reaching_laws import nrl_exact

    e0s = np.geomspace(1e-9, 1e4, 27) if e0s is None else np.asarray(e0s, float)
    steps, claims, monotone = [], [], True
    for e0 in e0s:
        e, n = float(e0), 0
        while e > 0.0 and n < n_max:
            a = float(nrl_exact(e, h, p.k, p.mu, p.alpha, p.beta, p.k2)[0])
            monotone &= 0.0 <= a < e
            e, n = a, n + 1
        steps.append(n)
        claims.append(reaching_time_quad(e0, p) / h)
    agree = [n == math.ceil(c) or (abs(c - round(c)) <= 1e-6 * max(1.0, c) and abs(n - round(c)) <= 1)
             for n, c in zip(steps, claims, strict=True)]
    return {"h": h, "e0": e0s.tolist(), "steps": steps, "T_over_h": claims,
            "claimed_steps": [math.ceil(c) for c in claims], "agree": bool(all(agree)),
            "monotone_and_sign_kept": bool(monotone)}


def exact_nsomo_invariant(h: float, delta: float, p: NRLParams = PAPER, t_final: float = 2.0, seed: int = 0):
    """Bounded disturbance under the exact update: ``e_{k+1} = Phi_h(e_k + h d_k)``, ``|d_k| <= delta`` (the
    disturbance enters the prediction, the flow corrects it). The smallest invariant interval of the corrected
    error is ``|e| <= x_h`` with ``Phi_h(x_h + h delta) = x_h`` (``Phi_h`` is increasing: from ``|e| <= x_h`` the
    prediction stays within ``x_h + h delta`` and the flow brings it back within ``x_h``). Checked from 0 (never
    left) and from ``|e0| = 1000`` (entered) under a constant, an alternating and a random disturbance over
    ``t_final`` s; the constant one attains it. ``x_h`` is below the continuous ultimate bound ``x*``
    (``phi(x*) = delta``): over the step the flow runs from ``x_h + h delta`` down to ``x_h``, where the mean of
    ``phi`` is ``delta``."""
    from nsomo_cosim.reaching_laws import nrl_exact

    def flow(x):
        return float(nrl_exact(x, h, p.k, p.mu, p.alpha, p.beta, p.k2)[0])

    xs = ultimate_bound_exact(delta, p)
    hi = 2.0 * xs + h * delta  # flow(hi + h delta) < hi: phi > delta all along
    xh = brentq(lambda x: flow(x + h * delta) - x, 0.0, hi, xtol=1e-15, rtol=1e-14)
    d, e = _disturbed_runs(h, delta, t_final, seed)
    sup_e = np.zeros(6)
    for dk in d:
        c = e + h * dk
        e = nrl_exact(np.abs(c), h, p.k, p.mu, p.alpha, p.beta, p.k2)[0] * np.sign(c)
        sup_e = np.maximum(sup_e, np.abs(e))
    return {"h": h, "Delta": delta, "x_h": xh, "x_star_continuous": xs, "sup_e": _by_disturbance(sup_e[:3]),
            "final_from_1e3": _by_disturbance(np.abs(e[3:]))}


def implicit_somo_finite_steps(h: float, T: float = 10.0, Q: float = 20.0, d: float = 1.0, n_max: int = 20000):
    """Constant disturbance ``d``: the implicit super-twisting reaches the sliding set (``e+ = 0``) and
    ``sigma = d`` exactly (to the round-off of ``p - p_hat`` over ``h``) in finitely many steps from every
    start of a grid, and stays. Runs the shipped
    observer on the momentum of a plant driven by ``d`` (``p_{k+1} = p_k + h d``)."""
    from nsomo_cosim.observers import make_observer

    e0s, s0s = np.array([-10.0, -1e-3, 0.0, 1e-3, 1.0, 10.0]), np.array([-5.0, 0.0, 0.7 * d, 5.0])
    E0, S0 = np.meshgrid(e0s, s0s)
    B = E0.size
    obs = make_observer("SOMO", 1, T=T, Q=Q, discretization="implicit")
    obs.reset(np.zeros((B, 1)))
    obs.p_hat = -E0.reshape(B, 1)  # e_0 = p_0 - p_hat_0
    obs.sigma = S0.reshape(B, 1).copy()
    obs._h = h
    p = np.zeros((B, 1))
    last_off = np.full(B, -1)  # the last sample whose estimate is not d (to round-off)
    for k in range(n_max):
        r = obs.residual(p)[:, 0]
        off = np.abs(r - d) > 1e-12 * max(1.0, abs(d)) + 16 * np.finfo(float).eps * (np.abs(p[:, 0]) + 1.0) / h
        last_off[off] = k
        obs.advance(np.zeros((B, 1)), np.zeros((B, 1)), h)
        p = p + h * d
    held = n_max - 1 - last_off.max()
    return {"h": h, "T": T, "Q": Q, "d": d, "starts": B, "max_steps": int(last_off.max() + 1),
            "samples_held_after": int(held), "all_reached_and_held": bool(held >= n_max // 2)}


def implicit_somo_lipschitz(h: float, L: float, T: float = 10.0, Q: float = 20.0, t_final: float = 20.0):
    """A disturbance of rate at most ``L`` (``d = (L/w) sin(w t)``, ``w = 1`` rad/s): once on the sliding set
    the implicit super-twisting stays there iff ``L <= Q``, and then its estimate is the previous sample's
    disturbance, ``r_k = d_{k-1}``, so ``|r_k - d_k| <= L h``. Runs the shipped observer."""
    from nsomo_cosim.observers import make_observer, run_observer

    t = h * np.arange(int(round(t_final / h)))
    d = (L / 1.0) * np.sin(t)[:, None]
    p = np.concatenate([[[0.0]], np.cumsum(h * d[:-1], 0)])
    z = np.zeros_like(p)
    r = run_observer(make_observer("SOMO", 1, T=T, Q=Q, discretization="implicit"), t, z, p, z)
    late = t >= 2.0
    err = float(np.max(np.abs(r[late] - d[late])))
    lag = float(np.max(np.abs(r[late][1:] - d[late][:-1]))) if late.sum() > 1 else float("nan")
    return {"h": h, "L": L, "Q": Q, "sup_error": err, "bound": L * h, "sup_error_vs_previous_sample": lag}


def nsomo_answer_delays(h: float, p: NRLParams = PAPER, operating=(1.0, 5.0), t_final: float = 20.0):
    """How many samples later the implicit (and the exact) NSOMO answers than the explicit one, eq. (18).

    **Linearised** about ``|tau_ext| = d`` (``lambda = phi'(x*)``, ``phi(x*) = d``; ``g = h lambda``), the
    residual's maps from the external torque are, explicit ``r+ = (1 - g) r + g d`` and implicit
    ``r+ = (r + g d)/(1 + g)``; their group delays at zero frequency are ``1/g`` and ``1 + 1/g`` samples
    (``a/(1 - a)`` for the pole ``a``, plus the one-sample input delay both share): backward Euler answers
    **exactly one sample later** at every rate and operating point. Checked against
    ``scipy.signal.group_delay`` at 1 rad/s (the paper-2dof sine) and the filters' impulse-response centroids.

    **The shipped observers** (``run_observer``) on an exact momentum, ``tau = beta = 0``: ``tau_ext = 5 sin t``
    (paper-2dof's joint 1; the cross-correlation delay of Table 2) and a jump from -5 to +5 N·m at a sample
    (joint 2's square wave; samples until 90 % of the jump), the excess over the explicit update in samples.
    The sine's delay is taken over its second and third periods (``t_final`` must leave 0.5 s beyond them).
    """
    from scipy import signal as sps

    from nsomo_cosim.metrics import xcorr_delay
    from nsomo_cosim.observers import make_observer, run_observer

    S = ca.SX.sym("S")
    dphi = ca.Function("dphi", [S], [-ca.jacobian(_nrl_casadi(S, p.mu, p.alpha, p.beta, p.k, p.k2), S)])
    linear = []
    for d in operating:
        g = h * float(dphi(ultimate_bound_exact(d, p)))
        filters = {"euler": ([0.0, g], [1.0, g - 1.0]), "implicit": ([0.0, g / (1 + g)], [1.0, -1.0 / (1 + g)])}
        row = {"tau_ext": d, "h_lambda": g, "closed_form": {"euler": 1.0 / g, "implicit": 1.0 + 1.0 / g}}
        for name, (b, a) in filters.items():
            row[f"{name}_group_delay_1rad_s"] = float(sps.group_delay((b, a), w=[h])[1][0])
            imp = sps.lfilter(b, a, np.r_[1.0, np.zeros(int(60 / min(g, 1.0)) + 200)])
            row[f"{name}_centroid"] = float(np.arange(imp.size) @ imp / imp.sum())
        row["excess_samples"] = row["closed_form"]["implicit"] - row["closed_form"]["euler"]
        linear.append(row)
    par = p.as_dict()
    runs = {}
    t = h * np.arange(int(round(t_final / h)) + 1)
    mom = (5.0 * (1.0 - np.cos(t)))[:, None]  # the exact momentum of tau_ext = 5 sin t
    N, j = int(round(0.8 / h)) + 600, 600  # a jump at sample j acts on the momentum from t_j on
    ext = np.where(np.arange(N) >= j, 5.0, -5.0)
    pj = np.r_[0.0, np.cumsum(h * ext[:-1])][:, None]
    period = int(round(2 * math.pi / h))
    for disc in ("euler", "implicit", "exact"):
        r = run_observer(make_observer("NSOMO", 1, discretization=disc, **par), t, np.zeros_like(mom), mom,
                         np.zeros_like(mom), backend="auto")[:, 0]
        delay = xcorr_delay(r, 5.0 * np.sin(t), h, period, 3 * period)  # two whole periods after the first
        rj = run_observer(make_observer("NSOMO", 1, discretization=disc, **par), h * np.arange(N),
                          np.zeros_like(pj), pj, np.zeros_like(pj), backend="auto")[:, 0]
        runs[disc] = {"sine_delay_s": float(delay), "jump_samples_to_90pct": int(np.argmax(rj[j:] >= 4.0))}
    excess = {disc: {"sine": (runs[disc]["sine_delay_s"] - runs["euler"]["sine_delay_s"]) / h,
                     "jump": runs[disc]["jump_samples_to_90pct"] - runs["euler"]["jump_samples_to_90pct"]}
              for disc in ("implicit", "exact")}
    return {"h": h, "linear": linear, "runs": runs, "excess_samples": excess}
