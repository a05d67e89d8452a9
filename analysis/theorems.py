"""Computational checks of the paper's Section 3.2 claims (Theorems 1-3, Section 3.2.2).

Each check returns a *verdict*: a dict with ``claim``, ``params``, ``claimed``,
``computed``, ``holds``, ``counterexample``, ``corrected_bound``, ``method`` and
``tolerance``. Every computed number comes from two independent methods that
must agree to the stated tolerance (the report carries both).

The NRL (eq. 17), for ``S > 0``::

    dS/dt = -(k / D(S)) (S^(1-beta) + k2 S^(1+beta)),   D(S) = mu + (1-mu) e^(-alpha S)

The discrete-time behaviour of the shipped updates (Section 3.2.2 in discrete time, the implicit and exact
updates) is in :mod:`nsomo_cosim.analysis.discrete_maps`.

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
from scipy.optimize import brentq
from scipy.special import gamma as gamma_fn

from nsomo_cosim.errors import DivergedError, InputError
from nsomo_cosim.modelica import correction
from nsomo_cosim.observers import NSOMOParams
from nsomo_cosim.reaching_laws import nrl, nrl_gain

__all__ = [
    "NRLParams",
    "PAPER",
    "theorem1",
    "nrl_casadi",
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
def nrl_casadi(S, mu, alpha, beta, k, k2):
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
    expr = x * nrl_casadi(x, p.mu, p.alpha, p.beta, p.k, p.k2)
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
    from the Modelica source (:func:`nrl_casadi`); it equals ``-beta k (1 + k2 x^2) / D(S)``, smooth through
    ``x = 0`` (``S`` is floored at 1e-200 there, where the two forms agree to round-off)."""
    S = ca.fmax(ca.fabs(x) ** (1 / p.beta), _S_FLOOR)
    return p.beta * S ** (p.beta - 1) * nrl_casadi(S, p.mu, p.alpha, p.beta, p.k, p.k2)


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
        return u + nrl_casadi(a, p.mu, p.alpha, p.beta, p.k, p.k2) * x / a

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
