"""The discrete-time maps of the shipped observer updates (Section 3.2.2 in discrete time).

The continuous theorems are in :mod:`nsomo_cosim.analysis.theorems`; here the error maps that the explicit,
implicit and exact updates iterate with an exact momentum model: the explicit NSOMO's period-2 chatter band and its
analytic orbit, the super-twisting band, the implicit and exact updates' reaching steps and invariant sets under a
bounded disturbance, the implicit SOMO's finite steps and rate bound, and how much later the implicit NSOMO answers
than the explicit one. Each function returns the figures a verdict of :mod:`nsomo_cosim.analysis.verify` is made
from.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from nsomo_cosim.errors import InputError
from nsomo_cosim.reaching_laws import nrl

from .theorems import PAPER, NRLParams, nrl_casadi, reaching_time_quad, ultimate_bound_exact

__all__ = ["discrete_nsomo", "discrete_somo", "implicit_nsomo_reaching", "implicit_nsomo_invariant",
           "exact_nsomo_reaching", "exact_nsomo_invariant", "implicit_somo_finite_steps", "implicit_somo_lipschitz",
           "nsomo_answer_delays", "DISTURBANCES"]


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
    dphi = ca.Function("dphi", [S], [-ca.jacobian(nrl_casadi(S, p.mu, p.alpha, p.beta, p.k, p.k2), S)])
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
