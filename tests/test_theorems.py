"""The theorem checks cross-checked against closed forms and between their two methods."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from nsomo_cosim.analysis import discrete_maps as dm
from nsomo_cosim.analysis import theorems as th


def test_theorem1_holds_at_paper_parameters():
    v = th.theorem1(th.PAPER, n_grid=2001, n_starts=4)
    assert v["holds"] and v["grid_max"] <= 0 and v["ipopt_max"] <= 1e-12


@pytest.mark.parametrize("S0", [1e-3, 0.3, 7.0, 300.0])
def test_reaching_time_two_methods_agree(S0):
    tq = th.reaching_time_quad(S0)
    tc = th.reaching_time_casadi(S0)
    assert tq == pytest.approx(tc, abs=1e-8)
    # D in [mu, 1] brackets t between mu*t_u and t_u with t_u = atan(S0^beta)/(k beta) (eq. 23 with mu = 1)
    tu = math.atan(S0 ** 0.4) / (15 * 0.4)
    assert 0.6 * tu < tq < tu


def test_reaching_time_large_alpha_tends_to_eq23():
    p = th.NRLParams(alpha=1e7)
    S0 = 2.0
    # t1 of eq. (23) plus, for alpha -> inf, t2 -> (1-mu) Gamma(beta) / (k alpha^beta)
    expect = 0.6 / (15 * 0.4) * math.atan(S0 ** 0.4) + 0.4 * math.gamma(0.4) / (15 * 1e7 ** 0.4)
    assert th.reaching_time_quad(S0, p) == pytest.approx(expect, rel=1e-5)


def test_theorem2_claim_fails_at_paper_parameters_with_smallest_counterexample():
    v = th.theorem2()
    assert not v["holds"]
    assert v["claimed"] == pytest.approx(0.6 * math.pi / (2 * 15 * 0.4) + 0.4 / 30)
    assert v["sup_quad"] == pytest.approx(v["sup_casadi"], abs=1e-8)
    S0 = v["counterexample"]["S0"]
    assert th.reaching_time_quad(S0) > v["claimed"]
    assert th.reaching_time_quad(S0 * 0.999) < v["claimed"]
    assert v["corrected_holds"] and v["computed"] <= v["corrected_bound"]


@pytest.mark.parametrize("p", [th.NRLParams(mu=0.2, alpha=1.0, beta=0.8, k=1.0),
                               th.NRLParams(mu=0.9, alpha=100.0, beta=0.2, k=100.0, k2=3.0)])
def test_corrected_reaching_bound_holds_and_sup_by_two_methods(p):
    sq, sc = th.reaching_time_sup_quad(p), th.reaching_time_sup_casadi(p)
    assert sq == pytest.approx(sc, abs=1e-7)
    assert sq <= th.corrected_reaching_bound(p)


@pytest.mark.slow
def test_theorem3_exact_bound_ocp_and_claim():
    v = th.theorem3(5.0)
    x = v["computed"]
    assert th.PAPER.phi(x) == pytest.approx(5.0, rel=1e-10)
    assert v["ocp"] == pytest.approx(x, rel=1e-4)
    assert max(v["simulations"].values()) <= x * (1 + 1e-6)
    assert not v["holds"] and v["claimed"] < x <= v["corrected_bound"]


def test_theorem3_holds_for_large_delta():
    x = th.ultimate_bound_exact(20.0)
    assert x <= th.claimed_ultimate_bound(20.0, th.PAPER)


def test_hypotheses_refused_with_name():
    with pytest.raises(ValueError, match="0 < mu < 1"):
        th.NRLParams(mu=1.0)
    with pytest.raises(ValueError, match="0 < beta < 1"):
        th.NRLParams(beta=0.0)
    with pytest.raises(ValueError, match="alpha > 0"):
        th.NRLParams(alpha=-1.0)
    with pytest.raises(ValueError, match="k > 0"):
        th.NRLParams(k=0.0)
    with pytest.raises(ValueError, match="Delta"):
        th.theorem3(0.0)
    with pytest.raises(ValueError, match="finite"):
        th.NRLParams(mu=float("nan"))


def test_discrete_nsomo_period2_orbit_closed_form():
    d = dm.discrete_nsomo(1e-3, x0=[1e-4, 1.0], n_iter=4000)
    xc = d["analytic_period2_ptilde"]
    assert xc - 1e-3 * th.PAPER.phi(xc) == pytest.approx(-xc, rel=1e-9)  # x -> -x
    assert d["band_r"] == pytest.approx(d["analytic_period2_r"], rel=1e-6)
    assert d["band_r"] > 0  # the discrete NRL chatters, unlike the continuous claim


def test_discrete_nsomo_constant_disturbance_converges():
    d = dm.discrete_nsomo(1e-3, tau_ext=5.0, x0=[0.01, 1.0], n_iter=4000)
    assert d["band_r"] < 1e-10


def test_discrete_somo_band_order_qh():
    d = dm.discrete_somo(1e-3, T=10.0, Q=20.0, tau_ext=1.0)
    assert d["converges"] and d["band_sigma"] <= 10 * 20.0 * 1e-3


def test_sqrt_integral_identity_used_in_corrected_bound():
    # ∫_0^∞ e^{-a S} S^{b-1} dS = Γ(b)/a^b (the step of the corrected Theorem 2 bound)
    a, b = 10.0, 0.4
    v, _ = quad(lambda S: np.exp(-a * S) * S ** (b - 1), 0, np.inf, limit=200)
    assert v == pytest.approx(math.gamma(b) / a**b, rel=1e-6)


def test_casadi_nrl_equals_the_library_nrl():
    """The symbolic copy used by the casadi checks against the one NRL of nsomo_cosim.reaching_laws."""
    import casadi as ca

    from nsomo_cosim.analysis.theorems import nrl_casadi
    from nsomo_cosim.reaching_laws import nrl

    S = ca.SX.sym("S")
    f = ca.Function("f", [S], [nrl_casadi(S, 0.6, 10.0, 0.4, 15.0, 1.3)])
    for s in np.r_[-np.geomspace(1e-6, 50, 20), 0.0, np.geomspace(1e-6, 50, 20)]:
        assert float(f(s)) == pytest.approx(float(nrl(s, 15.0, 0.6, 10.0, 0.4, 1.3)), rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("h", [1e-3, 1e-2])
def test_implicit_nsomo_invariant_interval_is_the_closed_form(h):
    """Under a constant Delta the implicit error converges to x* + h Delta, x* the root of phi(x) = Delta
    (found here by brentq on the NRL directly); no disturbance within +-Delta leaves it."""
    from scipy.optimize import brentq

    from nsomo_cosim.reaching_laws import nrl

    D = 5.0
    xs = brentq(lambda x: -nrl(x, 15.0, 0.6, 10.0, 0.4, 1.0) - D, 0.0, 10.0, xtol=1e-15)
    v = dm.implicit_nsomo_invariant(h, D)
    assert v["sup_e"]["constant"] == pytest.approx(xs + h * D, rel=1e-9)
    assert v["sup_e_plus"]["constant"] == pytest.approx(xs, rel=1e-9)
    assert max(v["sup_e"].values()) <= (xs + h * D) * (1 + 1e-9)
    assert max(v["final_from_1e3"].values()) <= (xs + h * D) * (1 + 1e-9)


def test_implicit_nsomo_reaching_keeps_the_sign_and_meets_its_step_bound():
    r = dm.implicit_nsomo_reaching(1e-3)
    assert r["monotone_and_sign_kept"] and r["bound_holds"]
    assert all(0 < s <= b for s, b in zip(r["steps"], r["bound"], strict=True))


def test_implicit_somo_estimate_is_the_previous_sample_under_a_rate_bound():
    v = dm.implicit_somo_lipschitz(1e-2, 10.0)  # L = 10 < Q = 20: r_k = tau_ext_{k-1} exactly
    assert v["sup_error_vs_previous_sample"] <= 1e-9 and v["sup_error"] <= v["bound"] * (1 + 1e-6)
    assert dm.implicit_somo_lipschitz(1e-2, 25.0)["sup_error"] > 10 * 0.25  # L > Q: it leaves the sliding set
    f = dm.implicit_somo_finite_steps(1e-2)
    assert f["all_reached_and_held"] and 0 < f["max_steps"] < 400


@pytest.mark.parametrize("h", [1e-3, 1e-2])
def test_exact_nsomo_reaches_zero_in_the_continuous_time_and_its_invariant_is_the_flow(h):
    """The exact update's step count is the continuous reaching time (adaptive quadrature) rounded up, at every
    start; under a constant Delta its corrected error settles at x_h, and the continuous flow (solve_ivp on
    dS/dt = nrl(S), a second implementation) takes x_h + h Delta to x_h in h seconds; x_h is below Theorem 3's x*."""
    from scipy.integrate import solve_ivp

    from nsomo_cosim.reaching_laws import nrl

    r = dm.exact_nsomo_reaching(h)
    assert r["agree"] and r["monotone_and_sign_kept"]
    assert r["steps"][-1] == math.ceil(th.reaching_time_quad(1e4) / h)
    D = 5.0
    v = dm.exact_nsomo_invariant(h, D)
    assert v["sup_e"]["constant"] == pytest.approx(v["x_h"], rel=1e-9)
    assert max(v["sup_e"].values()) <= v["x_h"] * (1 + 1e-9) and max(v["final_from_1e3"].values()) <= v["x_h"] * 1.001
    sol = solve_ivp(lambda t, s: nrl(s, 15.0, 0.6, 10.0, 0.4, 1.0), (0.0, h), [v["x_h"] + h * D], rtol=1e-12,
                    atol=1e-14)
    assert sol.y[0, -1] == pytest.approx(v["x_h"], rel=1e-8)
    assert v["x_h"] < v["x_star_continuous"]


def test_backward_euler_never_contracts_faster_than_the_flow():
    """Per step, e+ + h phi(e+) = p~ (implicit) against e(h) = p~ - integral of phi(e(s)) with e(s) >= e(h) (the
    flow): the implicit error is never the smaller, on a grid of errors and steps (two implementations)."""
    from nsomo_cosim.reaching_laws import nrl_exact, nrl_implicit

    P = th.PAPER
    e = np.geomspace(1e-9, 1e4, 200)
    for h in (1e-4, 1e-3, 1e-2, 0.1):
        imp = nrl_implicit(e, h, P.k, P.mu, P.alpha, P.beta, P.k2)[0]
        flow = nrl_exact(e, h, P.k, P.mu, P.alpha, P.beta, P.k2)[0]
        assert np.all(imp >= flow * (1 - 1e-12)) and np.any(imp > 1.01 * flow)


@pytest.mark.parametrize("h", [1e-3, 1e-2])
def test_implicit_nsomo_answers_one_sample_later_on_a_sine_and_two_on_a_jump(h):
    """Closed form (linearised): the implicit group delay is the explicit one plus exactly one sample, here against
    the impulse responses; the shipped observers on a sine agree with it to 0.01 sample, and a jump through zero
    costs two samples (the verification report's counterexample to "no more than one sample")."""
    d = dm.nsomo_answer_delays(h)
    for row in d["linear"]:
        g = row["h_lambda"]
        assert row["euler_centroid"] == pytest.approx(1 / g, rel=1e-9)
        assert row["implicit_centroid"] == pytest.approx(1 + 1 / g, rel=1e-9)
    assert d["excess_samples"]["implicit"]["sine"] == pytest.approx(1.0, abs=0.01)
    assert d["excess_samples"]["implicit"]["jump"] == 2
    assert d["excess_samples"]["exact"]["jump"] == 1 and 0.45 < d["excess_samples"]["exact"]["sine"] < 0.6
