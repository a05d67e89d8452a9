"""``nsomo-cosim verify --out DIR``: the theorem-verification report.

Writes ``DIR/report.md``, ``DIR/report.html``, ``DIR/verdicts.json`` (one entry per
claim and parameter case) and the figures.
"""

from __future__ import annotations

import functools
import itertools
import math
import time

import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from nsomo_cosim.results import result_folder, versions, write_json

from . import discrete_maps as dm
from . import theorems as th
from ._report import Report, fmt, save_axes

GRID = {"mu": (0.2, 0.6, 0.9), "alpha": (1.0, 10.0, 100.0), "beta": (0.2, 0.4, 0.8), "k": (1.0, 15.0, 100.0)}
DELTAS_MAIN = (1.0, 5.0, 20.0)
DELTAS_RANGE = tuple(np.geomspace(0.1, 200.0, 12).round(6))


def grid_params(grid=GRID):
    for mu, al, be, k in itertools.product(grid["mu"], grid["alpha"], grid["beta"], grid["k"]):
        yield th.NRLParams(mu=mu, alpha=al, beta=be, k=k)


def _theorem3_light(delta, p):
    """Theorem 3 for the grid: the exact root checked by a DOP853 simulation (no OCP)."""
    claimed = th.claimed_ultimate_bound(delta, p)
    exact = th.ultimate_bound_exact(delta, p)
    sims = th.ultimate_bound_simulated(delta, p, cases=("constant",))
    if abs(sims["constant"] - exact) > 1e-6 * max(exact, 1e-12) + 1e-12:
        raise AssertionError(f"theorem 3: simulation {sims['constant']} vs root {exact} at {p}, Delta {delta}")
    holds = exact <= claimed * (1 + 1e-12)
    return th.verdict(
        "theorem3_ultimate_bound", {**p.as_dict(), "Delta": delta}, claimed, exact, holds,
        method="exact root of phi(x) = Delta (brentq) and LSODA simulation under constant tau_ext = Delta",
        tolerance="agree to 1e-6 relative",
        counterexample=None if holds else {"tau_ext": f"constant {delta} N·m", "ultimate_abs_ptilde": exact},
        corrected_bound=th.corrected_ultimate_bound(delta, p),
        corrected_holds=bool(exact <= th.corrected_ultimate_bound(delta, p) * (1 + 1e-12)),
        simulations=sims,
    )


def build_verdicts(quick: bool = False, progress: bool = True) -> list[dict]:
    """Every verdict of the report, in its order: the continuous theorems on the paper's parameters and a grid,
    then the discrete-time studies. Each case is ``(check, params, extra)``, ``check`` a function of this module
    returning the case's verdicts."""
    grid = {k: v[::2] for k, v in GRID.items()} if quick else GRID
    params = list(grid_params(grid))
    t1 = functools.partial(_theorem1, n_starts=6 if quick else 12)
    jobs = [(t1, th.PAPER, None), (_theorem2, th.PAPER, None)]
    jobs += [(_theorem3_full, th.PAPER, d) for d in DELTAS_MAIN]
    jobs += [(_theorem3, th.PAPER, d) for d in (DELTAS_RANGE[::3] if quick else DELTAS_RANGE)]
    jobs += [(check, p, None) for p in params for check in (t1, _theorem2)]
    jobs += [(_theorem3, p, 5.0) for p in params]
    hs = (1e-4, 1e-3, 1e-2)
    jobs += [(_discrete_nsomo, th.NRLParams(k=k), h) for h in hs for k in (5.0, 15.0, 50.0)]
    jobs += [(_discrete_somo, (T, Q), h) for h in hs for (T, Q) in ((10.0, 20.0), (1.6 * math.sqrt(200), 200.0),
                                                                   (1.0, 2000.0))]
    his = (1e-3, 1e-2) if quick else (1e-4, 1e-3, 1e-2)
    jobs += [(_implicit_nsomo_reaching, th.NRLParams(k=k), h) for h in his for k in (5.0, 15.0, 50.0)]
    jobs += [(_implicit_nsomo_invariant, th.PAPER, (h, D)) for h in his for D in (1.0, 5.0)]
    jobs += [(_implicit_somo_steps, (T, Q), h) for h in his for (T, Q) in ((10.0, 20.0), (1.6 * math.sqrt(200), 200.0))]
    jobs += [(_implicit_somo_rate, (10.0, 20.0, L), h) for h in (1e-3, 1e-2) for L in (10.0, 19.0, 25.0)]
    jobs += [(_exact_nsomo_reaching, th.PAPER, h) for h in his]
    jobs += [(_exact_nsomo_invariant, th.PAPER, (h, D)) for h in his for D in (1.0, 5.0)]
    jobs += [(_answer_delay, th.PAPER, h) for h in (1e-3, 1e-2)]
    verdicts = []
    for check, p, extra in tqdm(jobs, desc="verify", disable=not progress, unit="case"):
        verdicts += check(p, extra)
    return verdicts


def _theorem1(p, _, n_starts):
    return [th.theorem1(p, n_starts=n_starts)]


def _theorem2(p, _):
    return [th.theorem2(p)]


def _theorem3_full(p, delta):
    return [th.theorem3(delta, p)]


def _theorem3(p, delta):
    return [_theorem3_light(delta, p)]


def _discrete_nsomo(p, h):
    d = dm.discrete_nsomo(h, p)
    agree = abs(d["band_r"] - d["analytic_period2_r"]) <= 1e-6 * d["analytic_period2_r"]
    if not agree:
        raise AssertionError(f"discrete NSOMO: iteration {d['band_r']} vs analytic {d['analytic_period2_r']}")
    return [th.verdict(
        "sec322_nrl_no_chattering_discrete", {**p.as_dict(), "h": h}, 0.0, d["band_r"],
        d["band_r"] <= 1e-12,
        method="iteration of the discrete NSOMO error map from 57 starts (tau_ext = 0) and the analytic "
               "period-2 orbit phi(x_c) = 2 x_c/h",
        tolerance="agree to 1e-6 relative",
        counterexample={"tau_ext": 0.0, "band_r_Nm": d["band_r"], "band_ptilde_Nms": d["band_ptilde"]},
        corrected_bound=d["analytic_period2_r"], discrete=d,
    )]


def _discrete_somo(gains, h):
    T, Q = gains
    d = dm.discrete_somo(h, T=T, Q=Q)
    return [th.verdict(
        "somo_discrete_band", {"T": T, "Q": Q, "h": h, "tau_ext": 1.0}, Q * h,
        d["band_sigma"] if math.isfinite(d["band_sigma"]) else 1e300, d["converges"],
        method="iteration of the discrete super-twisting error map; claimed = the O(Q h) band",
        tolerance="converges: band <= 10 Q h", discrete=d,
    )]


def _implicit_nsomo_invariant(p, extra):
    h, D = extra
    d = dm.implicit_nsomo_invariant(h, D, p)
    return [_invariant_verdict(
        "implicit_nsomo_invariant_set", p, h, D, d, d["bound_e"],
        max(d["sup_e_plus"].values()) <= d["x_star"] * (1 + 1e-9),
        method="the shipped implicit update iterated under constant, alternating and random |d| <= Delta, "
               "from 0 and from |p~0| = 1000, over 2 s; claimed = x* + h Delta with phi(x*) = Delta")]


def _implicit_somo_steps(gains, h):
    T, Q = gains
    d = dm.implicit_somo_finite_steps(h, T=T, Q=Q, n_max=int(round(4.0 / h)))
    return [th.verdict(
        "implicit_somo_finite_steps", {"T": T, "Q": Q, "h": h, "tau_ext": 1.0}, float(round(4.0 / h)),
        float(d["max_steps"]), d["all_reached_and_held"],
        method="the shipped implicit SOMO on an exact momentum from 24 starts (p~0, sigma0); computed = the "
               "most steps until sigma = tau_ext exactly (then held for the rest of 4 s); claimed: within 4 s",
        tolerance="round-off of p - p_hat over h", discrete=d,
    )]


def _implicit_somo_rate(gains, h):
    T, Q, L = gains
    d = dm.implicit_somo_lipschitz(h, L, T=T, Q=Q)
    within = d["sup_error"] <= d["bound"] * (1 + 1e-6)
    return [th.verdict(
        "implicit_somo_rate_bound", {"T": T, "Q": Q, "L": L, "h": h}, d["bound"], d["sup_error"],
        within == (L <= Q),
        method="the shipped implicit SOMO under tau_ext = L sin t (rate <= L); claim: |r_k - tau_ext_k| <= L h "
               "(r_k = tau_ext_{k-1}) if and only if L <= Q",
        tolerance="1e-6 relative", discrete=d,
        counterexample=None if within else {"L": L, "sup_error": d["sup_error"]},
    )]


def _exact_nsomo_reaching(p, h):
    d = dm.exact_nsomo_reaching(h, p)
    return [th.verdict(
        "exact_nsomo_reaching_steps", {**p.as_dict(), "h": h}, float(max(d["claimed_steps"])),
        float(max(d["steps"])), d["agree"] and d["monotone_and_sign_kept"],
        method="the shipped exact update (the NRL's flow over each step) iterated from 27 starts |p~0| in "
               "[1e-9, 1e4] until p~ = 0 exactly; claimed: ceil(T(|p~0|)/h) steps at every start, T the "
               "continuous reaching time by adaptive quadrature; every step keeps the sign and decreases |p~|",
        tolerance="exact step counts (either neighbour where T/h is within 1e-6 of an integer)", discrete=d)]


def _exact_nsomo_invariant(p, extra):
    h, D = extra
    d = dm.exact_nsomo_invariant(h, D, p)
    return [_invariant_verdict(
        "exact_nsomo_invariant_set", p, h, D, d, d["x_h"], True,
        method="the shipped exact update iterated under constant, alternating and random |d| <= Delta, from 0 "
               "and from |p~0| = 1000, over 2 s; claimed = x_h with Phi_h(x_h + h Delta) = x_h (below the "
               "continuous ultimate bound x*, phi(x*) = Delta)")]


def _invariant_verdict(claim, p, h, delta, d, bound, also, method):
    """An invariant-set verdict of a shipped update under ``|d| <= delta`` (the runs of :mod:`.discrete_maps`): the
    largest error from 0 and the error reached from 1000 stay within ``bound``, and ``also`` holds."""
    worst = max(d["sup_e"].values())
    entered = max(d["final_from_1e3"].values())
    return th.verdict(claim, {**p.as_dict(), "h": h, "Delta": delta}, bound, worst,
                       worst <= bound * (1 + 1e-9) and entered <= bound * (1 + 1e-9) and also, method=method,
                       tolerance="1e-9 relative", discrete=d, corrected_bound=None)


def _answer_delay(p, h):
    """Two verdicts on how much later the implicit NSOMO answers than the explicit one (the design goal: "no more
    than one sample"): linearised (closed form), and the shipped observers on a sine and on a jump."""
    d = dm.nsomo_answer_delays(h, p)
    for row in d["linear"]:
        for name in ("euler", "implicit"):  # the closed form against the impulse response and scipy's group delay
            cf = row["closed_form"][name]
            if abs(row[f"{name}_centroid"] - cf) > 1e-9 * cf or abs(row[f"{name}_group_delay_1rad_s"] - cf) > 2e-3 * cf:
                raise AssertionError(f"answer delay, {name} at h = {h}: closed form {cf} vs {row}")
    lin = max(abs(r["excess_samples"] - 1.0) for r in d["linear"])
    ex = d["excess_samples"]
    worst = max(ex["implicit"].values())
    return [
        th.verdict(
            "implicit_nsomo_one_sample_later_linearised", {**p.as_dict(), "h": h}, 1.0,
            1.0 + lin, lin <= 1e-9,
            method="the error maps linearised at |tau_ext| = 1 and 5 N·m (lambda = phi'(x*) by CasADi): group delay "
                   "at zero frequency 1/(h lambda) samples explicit, 1 + 1/(h lambda) implicit; checked against the "
                   "impulse responses' centroids (1e-9) and scipy.signal.group_delay at 1 rad/s (2e-3)",
            tolerance="1e-9 samples", discrete=d["linear"]),
        th.verdict(
            "implicit_nsomo_delay_within_one_sample", {**p.as_dict(), "h": h}, 1.0, float(worst),
            worst <= 1.0 + 1e-9,
            method="the shipped euler, implicit and exact observers on an exact momentum: tau_ext = 5 sin t "
                   "(cross-correlation delay over two whole periods) and a jump -5 -> +5 N·m at a sample (samples "
                   "to 90 %); computed = the implicit update's larger excess over the explicit one, in samples",
            tolerance="exact sample counts; the sine's delay to 1e-3 samples",
            counterexample=None if worst <= 1.0 + 1e-9 else {"input": "jump -5 -> +5 N·m", **d["runs"]["implicit"],
                                                             "explicit_samples": d["runs"]["euler"][
                                                                 "jump_samples_to_90pct"]},
            corrected_bound=None, discrete=d),
    ]


def _implicit_nsomo_reaching(p, h):
    from nsomo_cosim.reaching_laws import nrl_implicit

    d = dm.implicit_nsomo_reaching(h, p)
    params = {**p.as_dict(), "h": h}
    e1 = float(nrl_implicit(1e-6, h, p.k, p.mu, p.alpha, p.beta, p.k2)[0])
    return [
        th.verdict(
            "implicit_nsomo_reaches_zero", params, 0.0, e1, e1 == 0.0,
            method="one implicit step from |p~| = 1e-6 N·m·s (tau_ext = 0): the root of a + h phi(a) = c > 0 is "
                   "positive, so p~ = 0 is approached, never reached (the continuous NRL reaches it in finite time)",
            tolerance="exact", counterexample={"p_tilde_0": 1e-6, "p_tilde_1": e1},
            corrected_bound=max(d["bound"]), corrected_holds=d["bound_holds"] and d["monotone_and_sign_kept"],
            discrete=d),
        th.verdict(
            "implicit_nsomo_reaching_steps", params, float(max(d["bound"])), float(max(d["steps"])),
            d["bound_holds"] and d["monotone_and_sign_kept"],
            method="the shipped implicit update iterated from 27 starts |p~0| in [1e-9, 1e4] to |p~| <= 1e-12; "
                   "claimed = the step bound of discrete_maps.implicit_nsomo_reaching; every step keeps the sign and "
                   "decreases |p~|",
            tolerance="exact step counts", discrete=d),
    ]


def _fig_reaching(folder):
    p = th.PAPER
    S0 = np.geomspace(1e-4, 1e8, 80)
    t = [th.reaching_time_quad(s, p) for s in S0]
    sel = S0[::8]
    tc = [th.reaching_time_casadi(s, p) for s in sel]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.semilogx(S0, t, label="t(S0), quadrature of eq. (22)")
    ax.semilogx(sel, tc, "o", mfc="none", label="t(S0), CVODES + root-finder")
    ax.axhline(th.claimed_reaching_bound(p), color="r", ls="--", label="claimed T1 + T2 (eq. 28)")
    ax.axhline(th.corrected_reaching_bound(p), color="g", ls=":", label="corrected bound")
    ax.axhline(th.reaching_time_sup_quad(p), color="k", lw=0.6, label="supremum")
    save_axes(fig, ax, folder / "theorem2_reaching_time.png",
              "|S0| (N·m·s)",
              "reaching time (s)",
              "Theorem 2 at the paper's parameters")


def _fig_ultimate(folder):
    p = th.PAPER
    D = np.geomspace(0.1, 200, 60)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.loglog(D, [th.ultimate_bound_exact(d, p) for d in D], "k", label="exact sup |p~| (root of φ = Δ)")
    ax.loglog(D, [th.claimed_ultimate_bound(d, p) for d in D], "r--", label="claimed, eq. (29)")
    ax.loglog(D, [th.corrected_ultimate_bound(d, p) for d in D], "g:", label="corrected (D ≤ 1)")
    save_axes(fig, ax, folder / "theorem3_ultimate_bound.png",
              "Δ (N·m)",
              "ultimate |p~| (N·m·s)",
              "Theorem 3 at the paper's parameters")


def _fig_discrete(folder):
    hs = np.geomspace(1e-5, 2e-2, 25)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k in (5.0, 15.0, 50.0):
        p = th.NRLParams(k=k)
        ax.loglog(hs * 1e3, [dm.discrete_nsomo(h, p, x0=[1e-3, 1.0], n_iter=4000)["band_r"] for h in hs],
                  label=f"NSOMO k = {k:g}")
    ax.loglog(hs * 1e3, 20.0 * hs, "k--", label="SOMO σ band ≈ Q h (Q = 20)")
    save_axes(fig, ax, folder / "discrete_chattering.png",
              "sample time h (ms)",
              "chattering band of r (N·m, peak)",
              "Discrete-time chattering at τ_ext = 0 (continuous theory: none for the NRL)")


def write_report(verdicts, folder, wall):
    R = Report("Verification of the paper's Section 3.2 claims")
    n_false = sum(not v["holds"] for v in verdicts)
    R.p(f"{len(verdicts)} verdicts, {n_false} of them find the claim false. Wall time {wall:.1f} s on this "
        "machine. Every number is computed; each verdict states its method and the tolerance to which its "
        "two methods agree. Parameters outside the theorems' hypotheses are refused, never reported.")
    R.h("Summary")
    rows = []
    for claim in dict.fromkeys(v["claim"] for v in verdicts):
        vs = [v for v in verdicts if v["claim"] == claim]
        rows.append([claim, len(vs), sum(v["holds"] for v in vs), sum(not v["holds"] for v in vs)])
    R.table(["claim", "cases", "holds", "fails"], rows)

    paper = [v for v in verdicts if v["params"].get("mu") == 0.6 and v["params"].get("alpha") == 10.0
             and v["params"].get("beta") == 0.4 and v["params"].get("k") == 15.0]
    R.h("At the paper's parameters (μ = 0.6, α = 10, β = 0.4, k = 15, k2 = 1)")
    R.table(["claim", "Δ", "claimed", "computed", "holds", "counterexample", "corrected bound (holds)", "method"],
            [[v["claim"], fmt(v["params"].get("Delta")), fmt(v["claimed"]), fmt(v["computed"]), fmt(v["holds"]),
              fmt(v["counterexample"]) if v["counterexample"] else "—",
              f"{fmt(v['corrected_bound'])} ({fmt(v.get('corrected_holds', True))})"
              if v["corrected_bound"] is not None else "—", v["method"] + "; " + v["tolerance"]]
             for v in paper if v["claim"].startswith("theorem")])

    t2 = next(v for v in paper if v["claim"] == "theorem2_reaching_time_bound")
    R.h("Theorem 2: reaching time")
    R.p("Eq. (23) for t1 is right. The faulty step: " + t2["faulty_step"] + " The supremum of the true reaching "
        f"time is {t2['computed']:.6f} s against the claimed {t2['claimed']:.6f} s; the smallest |S0| that "
        f"breaks the claim is {t2['counterexample']['S0']:.4g} N·m·s. Corrected bound (verified on every case "
        "below): t < μπ/(2kβ√k2) + (1−μ) min(π/(2kβ√k2), Γ(β)/(kα^β)).")
    R.figure(folder / "theorem2_reaching_time.png", "Reaching time vs initial |S0|: claimed, corrected, two methods")
    g2 = [v for v in verdicts if v["claim"] == "theorem2_reaching_time_bound"]
    R.table(["μ", "α", "β", "k", "claimed (s)", "sup t (s)", "holds", "smallest breaking S0", "corrected (s)",
             "corrected holds"],
            [[fmt(v["params"]["mu"]), fmt(v["params"]["alpha"]), fmt(v["params"]["beta"]), fmt(v["params"]["k"]),
              fmt(v["claimed"]), fmt(v["computed"]), fmt(v["holds"]),
              fmt(v["counterexample"]["S0"]) if v["counterexample"] else "—", fmt(v["corrected_bound"]),
              fmt(v["corrected_holds"])] for v in g2])

    t3 = [v for v in verdicts if v["claim"] == "theorem3_ultimate_bound"]
    R.h("Theorem 3: ultimate bound of the observation error")
    R.p("The largest ultimate |p~| for |τ_ext| < Δ is the root x* of φ(x) = Δ (φ increases strictly; the "
        "constant disturbance Δ attains it in the limit; the optimal-control problem finds the same value). "
        "The faulty step: eq. (35)/(39) replace D = μ + (1−μ)e^{−α|p~|} ∈ [μ, 1] by its lower bound μ, which "
        "shrinks the region where the proof needs dV/dt < 0. With D ≤ 1 the bound "
        "min((Δ/k)^{1/(1−β)}, (Δ/(k k2))^{1/(1+β)}) holds (verified on every case).")
    R.figure(folder / "theorem3_ultimate_bound.png", "Ultimate |p~| vs Δ: exact, claimed (eq. 29), corrected")
    R.table(["μ", "α", "β", "k", "Δ", "claimed", "exact sup |p~|", "holds", "corrected", "corrected holds", "method"],
            [[fmt(v["params"]["mu"]), fmt(v["params"]["alpha"]), fmt(v["params"]["beta"]), fmt(v["params"]["k"]),
              fmt(v["params"]["Delta"]), fmt(v["claimed"]), fmt(v["computed"]), fmt(v["holds"]),
              fmt(v["corrected_bound"]), fmt(v["corrected_holds"]), "OCP + sims" if "ocp" in v else "sim"]
             for v in t3])

    R.h("Theorem 1: S·dS/dt ≤ 0")
    t1 = [v for v in verdicts if v["claim"] == "theorem1_S_Sdot_nonpositive"]
    R.p(f"Holds in all {sum(v['holds'] for v in t1)}/{len(t1)} cases (grid maximum and IPOPT maximum of S·dS/dt "
        "are ≤ 0, equal to 0 only at S = 0). Method: " + t1[0]["method"] + ".")

    R.h("Section 3.2.2 in discrete time (explicit Euler at h)")
    dn = [v for v in verdicts if v["claim"] == "sec322_nrl_no_chattering_discrete"]
    R.p("In continuous time the NRL has dS/dt → 0 at S → 0, hence no chattering. The discrete NSOMO "
        "p~_{k+1} = p~_k + h(τ_ext − φ(p~_k)) is not: near 0, φ ≈ k|p~|^{1−β} is steeper than 2|p~|/h, so 0 "
        "repels and the error settles on a period-2 orbit with φ(x_c) = 2x_c/h (iteration and analytic orbit "
        "agree). Under a constant τ_ext ≠ 0 the fixed point is away from 0 and attracting (no chattering). "
        "Starts beyond h φ(x) = 2x diverge.")
    R.figure(folder / "discrete_chattering.png", "Discrete chattering band of the residual at τ_ext = 0")
    R.table(["k", "h (s)", "band of r (N·m)", "band of p~ (N·m·s)", "analytic r band", "largest converging |p~0|",
             "analytic divergence |p~0|"],
            [[fmt(v["params"]["k"]), fmt(v["params"]["h"]), fmt(v["computed"]),
              fmt(v["discrete"]["band_ptilde"]), fmt(v["discrete"]["analytic_period2_r"]),
              fmt(v["discrete"]["largest_converging_x0"]), fmt(v["discrete"]["analytic_divergence_x0"])]
             for v in dn])
    ds = [v for v in verdicts if v["claim"] == "somo_discrete_band"]
    R.p("SOMO (super-twisting, σ as estimate) at τ_ext = 1 N·m: the discrete σ keeps a band of order Q·h.")
    R.table(["T", "Q", "h (s)", "Q h", "band of σ (N·m)", "converges (band ≤ 10 Q h)"],
            [[fmt(v["params"]["T"]), fmt(v["params"]["Q"]), fmt(v["params"]["h"]), fmt(v["claimed"]),
              fmt(v["computed"]), fmt(v["holds"])] for v in ds])
    R.h("The implicit updates that ship (discretization = \"implicit\")")
    R.p("Backward Euler of the error dynamics: the correction is the law at the new error, e+ = p~ − h u. For "
        "the NSOMO, e+ + h φ(e+) = p~ has one root, of the sign of p~ and smaller in size: no overshoot, hence no "
        "period-2 orbit. Its steps, with e_s = (hk)^(1/β): geometric by 1 + hk·k2 above 1, by 1 + hk down to "
        "e_s/2, then of order 1/(1−β) (e+/e_s ≤ (e/e_s)^(1/(1−β))). Under |τ_ext| ≤ Δ the interval "
        "|p~| ≤ x* + hΔ (φ(x*) = Δ, the continuous ultimate bound) is invariant and the corrected error stays "
        "within x*. For the super-twisting SOMO the set-valued sign is resolved exactly: with a constant "
        "τ_ext it reaches σ = τ_ext exactly in finitely many steps; under a rate bound L it then stays on the "
        "sliding set with r_k = τ_ext(k−1) if and only if L ≤ Q.")
    rows = []
    for claim in ("implicit_nsomo_reaches_zero", "implicit_nsomo_reaching_steps", "implicit_nsomo_invariant_set",
                  "implicit_somo_finite_steps", "implicit_somo_rate_bound"):
        for v in (v for v in verdicts if v["claim"] == claim):
            rows.append([claim, ", ".join(f"{k} = {fmt(x)}" for k, x in v["params"].items()
                                          if k in ("k", "h", "Delta", "T", "Q", "L")),
                         fmt(v["claimed"]), fmt(v["computed"]), fmt(v["holds"]),
                         fmt(v["counterexample"]) if v["counterexample"] else "—",
                         f"{fmt(v['corrected_bound'])} ({fmt(v.get('corrected_holds', True))})"
                         if v["corrected_bound"] is not None else "—"])
    R.table(["claim", "case", "claimed", "computed", "holds", "counterexample", "corrected (holds)"], rows)
    R.h("The exact NSOMO update that ships (discretization = \"exact\")")
    R.p("The NRL's own flow over each step: the corrected error is where dS/dt = nrl(S) takes the predicted error "
        "in h seconds, from the reaching time T of eq. (22). It reaches p~ = 0 exactly, in ceil(T(|p~0|)/h) steps: "
        "the continuous law's reaching time rounded up to the sample. Under |τ_ext| ≤ Δ the corrected error stays "
        "within x_h, the fixed point of Φ_h(x + hΔ) = x, which lies below the continuous ultimate bound x* "
        "(φ(x*) = Δ, Theorem 3's exact bound).")
    rows = [[v["claim"], ", ".join(f"{k} = {fmt(x)}" for k, x in v["params"].items() if k in ("k", "h", "Delta")),
             fmt(v["claimed"]), fmt(v["computed"]), fmt(v["holds"]),
             fmt(v["discrete"]["x_star_continuous"]) if "x_star_continuous" in v["discrete"] else "—"]
            for v in verdicts if v["claim"] in ("exact_nsomo_reaching_steps", "exact_nsomo_invariant_set")]
    R.table(["claim", "case", "claimed", "computed", "holds", "continuous x* (N·m·s)"], rows)
    R.h("How much later the non-explicit NSOMO answers")
    late = [v["discrete"]["excess_samples"] for v in verdicts if v["claim"] == "implicit_nsomo_delay_within_one_sample"]
    span = lambda xs: fmt(min(xs)) if min(xs) == max(xs) else f"{fmt(min(xs))}–{fmt(max(xs))}"  # noqa: E731
    R.p("Linearised about an operating torque (λ = φ'(x*), g = hλ), the residual follows r+ = (1 − g)r + g·τ_ext "
        "explicit and r+ = (r + g·τ_ext)/(1 + g) implicit: group delays 1/g and 1 + 1/g samples at zero frequency. "
        "Backward Euler therefore answers exactly one sample later on slow inputs, at every rate: the edge of a "
        "\"no more than one sample longer\" allowance (the shipped observers on the sine: "
        f"{span([x['implicit']['sine'] for x in late])} samples). A jump through zero crosses the law's stiff region "
        "(φ' → ∞ at 0), where the explicit update overshoots and backward Euler takes its smallest steps: "
        f"{span([x['implicit']['jump'] for x in late])} samples more. The exact flow (the continuous law) is "
        f"{span([x['exact']['sine'] for x in late])} samples later on the sine and "
        f"{span([x['exact']['jump'] for x in late])} on the jump, and backward Euler never contracts faster than it "
        "(e+ + hφ(e+) = p~ against e(h) = p~ − ∫φ(e) with e(s) ≥ e(h)).")
    rows = []
    for v in (v for v in verdicts if v["claim"] == "implicit_nsomo_delay_within_one_sample"):
        d = v["discrete"]
        rows.append([fmt(v["params"]["h"]), *(fmt(d["runs"][k]["sine_delay_s"] * 1e3) for k in ("euler", "implicit",
                                                                                              "exact")),
                     *(fmt(d["runs"][k]["jump_samples_to_90pct"]) for k in ("euler", "implicit", "exact")),
                     fmt(d["excess_samples"]["implicit"]["sine"]), fmt(d["excess_samples"]["implicit"]["jump"]),
                     fmt(v["holds"])])
    R.table(["h (s)", "sine delay euler (ms)", "implicit", "exact", "jump samples euler", "implicit", "exact",
             "implicit excess, sine (samples)", "jump", "within one sample"], rows)
    R.write(folder)


def run_verify(out, quick=False, overwrite=False, progress=True):
    t0 = time.perf_counter()
    with result_folder(out, overwrite=overwrite) as tmp:
        verdicts = build_verdicts(quick=quick, progress=progress)
        _fig_reaching(tmp)
        _fig_ultimate(tmp)
        _fig_discrete(tmp)
        wall = time.perf_counter() - t0
        write_json(tmp / "verdicts.json", {"verdicts": verdicts, "versions": versions(), "wall_s": wall,
                                           "quick": quick})
        write_report(verdicts, tmp, wall)
    return verdicts, wall
