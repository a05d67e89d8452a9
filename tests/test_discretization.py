"""The observers' discretisations: each checked against an independent reference (scipy's discretised
filters, a bracketing root finder, the set-valued inclusion it solves, closed-form orbits)."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.signal as sig
from scipy.optimize import brentq

from nsomo_cosim.observers import PAPER_TABLE1, make_observer, observer_from_params, run_observer
from nsomo_cosim.reaching_laws import NRL_IMPLICIT_MAX_ITER, nrl_implicit


def _momentum(d, h, rule="zoh"):
    """The momentum of a plant with tau = beta = 0 driven by ``d`` (N, n): held (``zoh``) or trapezoidal."""
    inc = h * d[:-1] if rule == "zoh" else 0.5 * h * (d[:-1] + d[1:])
    return np.concatenate([np.zeros((1, d.shape[1])), np.cumsum(inc, 0)])


@pytest.mark.parametrize("fs,K", [(100, 7.5), (100, 50.0), (1000, 200.0)])
@pytest.mark.parametrize("disc,method,rule", [("exact", "zoh", "zoh"), ("tustin", "bilinear", "trapezoid")])
def test_gm_exact_and_tustin_are_the_sampled_first_order_filter(fs, K, disc, method, rule):
    h = 1.0 / fs
    t = h * np.arange(int(4 / h))
    rng = np.random.default_rng(fs)
    d = np.repeat(rng.normal(0, 2, (int(np.ceil(t.size / 7)), 2)), 7, 0)[:t.size]  # piecewise constant
    d[:7] = 0.0  # no external torque at the start (the observers' r_0 = 0)
    z = np.zeros_like(d)
    r = run_observer(make_observer("GM", 2, K=K, discretization=disc), t, z, _momentum(d, h, rule), z)
    num, den, _ = sig.cont2discrete(([K], [1.0, K]), h, method)
    y = sig.lfilter(num.ravel(), den, d, axis=0)
    assert np.max(np.abs(r - y)) <= 1e-12 * max(1.0, np.abs(y).max())
    # explicit Euler is not that filter (its pole is 1 - K h, not exp(-K h))
    r_e = run_observer(make_observer("GM", 2, K=K), t, z, _momentum(d, h, rule), z)
    assert np.max(np.abs(r_e - y)) > 1e-3


def _log_lhs(z, h, k, mu, alpha, beta, k2):
    """ln(a + h phi(a)) at a = e^z, written as log-sum-exps (not the solver's form), finite for any z."""
    g = k / (mu + (1 - mu) * math.exp(-alpha * math.exp(z)))
    log_psi = np.logaddexp((1 - beta) * z, math.log(k2) + (1 + beta) * z)
    return float(np.logaddexp(z, math.log(h * g) + log_psi))


def test_nrl_implicit_root_to_machine_precision_within_the_cap():
    worst = 0
    for k, mu, alpha, beta, k2 in [(15, 0.6, 10, 0.4, 1), (500, 0.05, 1e4, 0.02, 50), (0.1, 0.99, 1e-3, 0.98, 1e-3)]:
        for h in (1e-5, 1e-3, 1e-2, 1.0):
            c = np.logspace(-300, 6, 400)
            a, phi, it = nrl_implicit(c, h, k, mu, alpha, beta, k2)
            worst = max(worst, int(it.max()))
            for ci, ai in zip(c[::10], a[::10], strict=True):
                # an independent bracketing solver on the same equation in ln a
                lo = math.log(ci)
                while _log_lhs(lo, h, k, mu, alpha, beta, k2) > math.log(ci):
                    lo -= 50.0
                z = brentq(lambda x, ci=ci: _log_lhs(x, h, k, mu, alpha, beta, k2) - math.log(ci), lo, math.log(ci),
                           xtol=1e-14, rtol=4 * np.finfo(float).eps)
                ref = math.exp(z)
                if ref > 1e-290:  # representable with full precision
                    assert ai == pytest.approx(ref, rel=1e-12 * max(1.0, abs(z)))
                else:
                    assert ai <= 1e-280
            big = a > 1e-290
            assert np.all(np.abs(a + h * phi - c)[big] <= 1e-13 * c[big])  # the equation holds to round-off
            assert np.all((a >= 0) & (a <= c) & (phi > 0) & (h * phi <= c * (1 + 1e-12)))
    assert worst < NRL_IMPLICIT_MAX_ITER  # never stopped by the cap
    a, phi, it = nrl_implicit(np.zeros(3), 1e-3, 15, 0.6, 10, 0.4, 1)
    assert not a.any() and not phi.any() and not it.any()


def test_implicit_somo_solves_the_set_valued_inclusion():
    """e+ = pt - h u, u = T |e+|^(1/2) s + sigma+, sigma+ = sigma + h Q s, s in Sgn(e+) (Brogliato et al. 2020)."""
    rng = np.random.default_rng(3)
    T, Q, h = 10.0, 20.0, 1e-2
    obs = make_observer("SOMO", 1, T=T, Q=Q, discretization="implicit", residual="full")
    hits_inside = 0
    for _ in range(2000):
        pt, sigma = rng.normal(0, 10.0 ** rng.uniform(-5, 1)), rng.normal(0, 3)
        obs.reset(np.zeros(1))
        obs.sigma, obs._h = np.array([sigma]), h
        u = obs.residual(np.array([pt]))[0]
        sn = obs._sigma_next[0]
        s = (sn - sigma) / (h * Q)
        x = (u - sn) / (T * s) if s != 0 else 0.0  # |e+|^(1/2) from u = T |e+|^(1/2) s + sigma+
        assert abs(s) <= 1 + 1e-12 and x >= -1e-12
        e_new = x * x * math.copysign(1.0, s)
        assert e_new + h * u == pytest.approx(pt, abs=1e-12 * max(1.0, abs(pt)))  # e+ = pt - h u
        if abs(x) > 1e-9:
            assert abs(s) == pytest.approx(1.0, abs=1e-12)  # off the sliding set: s = sgn(e+)
        else:  # on it: s is the multiplier in [-1, 1]
            hits_inside += 1
    assert 20 < hits_inside < 1980  # both branches exercised


def _error_dynamics(fs, t_final=6.0):
    h = 1.0 / fs
    t = h * np.arange(int(round(t_final / h)))
    d = np.where((t >= 1.0) & (t < 3.0), 0.5, 0.0)[:, None] * np.ones((1, 2))
    return t, d, _momentum(d, h)


@pytest.mark.parametrize("fs", [100, 1000])
def test_implicit_removes_the_period_two_orbit_at_zero_torque(fs):
    from nsomo_cosim.analysis.discrete_maps import discrete_nsomo
    from nsomo_cosim.analysis.theorems import PAPER

    t, d, p = _error_dynamics(fs)
    z = np.zeros_like(p)
    tail = t >= 4.0
    band = {}
    for name in ("SOMO", "NSOMO"):
        for disc in ("euler", "implicit"):
            obs = make_observer(name, 2, discretization=disc)
            band[name, disc] = np.ptp(run_observer(obs, t, z, p, z)[tail], axis=0).max()
    # the explicit NSOMO sits on the analytic period-2 orbit r = +-2 x_c / h (discrete_maps.discrete_nsomo)
    orbit = discrete_nsomo(1.0 / fs, PAPER)["analytic_period2_r"]
    assert band["NSOMO", "euler"] == pytest.approx(2 * orbit, rel=1e-3)
    assert band["NSOMO", "implicit"] <= band["NSOMO", "euler"] / 10
    # the explicit SOMO's sigma moves in steps of Q h
    assert band["SOMO", "euler"] >= 20.0 / fs * (1 - 1e-9)
    assert band["SOMO", "implicit"] <= band["SOMO", "euler"] / 10


def test_implicit_somo_holds_a_constant_torque_exactly_after_finitely_many_steps():
    t, d, p = _error_dynamics(100)
    z = np.zeros_like(p)
    r = run_observer(make_observer("SOMO", 2, discretization="implicit"), t, z, p, z)
    hold = (t > 2.0) & (t < 3.0)
    assert np.max(np.abs(r[hold] - 0.5)) <= 1e-12
    r_e = run_observer(make_observer("SOMO", 2), t, z, p, z)
    assert np.max(np.abs(r_e[hold] - 0.5)) > 0.05


@pytest.mark.parametrize("kind,disc", [("GM", "exact"), ("GM", "tustin"), ("SOMO", "implicit"), ("NSOMO", "implicit")])
def test_batch_with_per_member_gains_equals_single_runs(kind, disc):
    rng = np.random.default_rng(1)
    B, n, N, h = 3, 2, 400, 1e-2
    t = h * np.arange(N)
    tau, beta = rng.normal(0, 1, (N, B, n)), rng.normal(0, 1, (N, B, n))
    p = np.cumsum(h * (tau - beta + np.sin(t)[:, None, None]), 0)
    base = dataclasses.replace(PAPER_TABLE1[kind], discretization=disc)
    gain = {"GM": "K", "SOMO": "Q", "NSOMO": "k"}[kind]
    vals = np.array([0.5, 1.0, 2.0])[:, None] * getattr(base, gain)
    batch = run_observer(observer_from_params(dataclasses.replace(base, **{gain: vals}), n), t, tau, p, beta)
    for b in range(B):
        one = run_observer(observer_from_params(dataclasses.replace(base, **{gain: vals[b, 0]}), n), t, tau[:, b],
                           p[:, b], beta[:, b])
        np.testing.assert_allclose(batch[:, b], one, rtol=0, atol=1e-12)


def test_discretization_is_validated_with_the_allowed_names():
    with pytest.raises(ValueError, match="gm.discretization must be one of 'euler', 'exact', 'tustin'"):
        make_observer("GM", 2, discretization="implicit")
    with pytest.raises(ValueError,
                       match="nsomo.discretization must be one of 'euler', 'implicit', 'exact', got 'tustin'"):
        make_observer("NSOMO", 2, discretization="tustin")
    with pytest.raises(ValueError, match="somo.discretization must be one of 'euler', 'implicit', got 'exact'"):
        make_observer("SOMO", 2, discretization="exact")
    with pytest.raises(ValueError, match="somo.discretization"):
        make_observer("SOMO", 2, discretization=1)
    obs = make_observer("GM", 2, discretization="tustin")
    obs.reset(np.zeros(2))
    obs.step(np.zeros(2), np.zeros(2), np.zeros(2), 1e-3)
    with pytest.raises(ValueError, match="needs this sample's tau and beta"):
        obs.residual(np.ones(2))


def test_the_key_works_in_scenario_and_observer_files(tmp_path):
    from nsomo_cosim import detector_model as DM
    from nsomo_cosim.analysis.scenarios import two_dof

    cfg = two_dof.config_from_dict({"observers": {"NSOMO": {"discretization": "implicit"},
                                                  "GM": {"K": 7.5, "discretization": "exact"}}})
    assert cfg.observers["NSOMO"].discretization == "implicit"
    assert cfg.to_dict()["observers"]["GM"]["discretization"] == "exact"
    obs = DM.observers_from_dict({"SOMO": {"T": 10.0, "Q": 200.0, "discretization": "implicit"}})
    assert obs["SOMO"].discretization == "implicit"
    with pytest.raises(ValueError, match="discretization"):
        two_dof.config_from_dict({"observers": {"GM": {"discretization": "implicit"}}})


def _held_torque_log(h, N=3000, trapezoid_tau=False, seed=3):
    """A 2-joint momentum that integrates a torque and beta = c t exactly: the torque held over each step (or
    linear between samples), beta linear, so the held-torque (or trapezoid) quadrature has no error at all."""
    rng = np.random.default_rng(seed)
    t = h * np.arange(N)
    tau = np.repeat(rng.normal(0, 2, (N // 50 + 1, 2)), 50, axis=0)[:N]
    c = np.array([40.0, -25.0])  # d(beta)/dt (N·m/s)
    beta = c * t[:, None]
    dtau = 0.5 * (tau[:-1] + tau[1:]) if trapezoid_tau else tau[:-1]
    dp = h * dtau - c * 0.5 * (t[1:] ** 2 - t[:-1] ** 2)[:, None]
    return t, tau, np.r_[np.zeros((1, 2)), np.cumsum(dp, 0)] + 0.3, beta, c


@pytest.mark.parametrize("kind,disc", [("GM", "euler"), ("GM", "exact"), ("SOMO", "implicit"), ("NSOMO", "implicit")])
@pytest.mark.parametrize("quad", ["held-torque", "trapezoid"])
def test_quadrature_is_exact_where_its_input_model_holds(kind, disc, quad):
    """Closed form: the momentum integrates exactly what the quadrature assumes, so every residual is 0 (round-off);
    the rectangle has GM's residual converge to the per-step mismatch c h / 2 (beta's half-step lag). (Not the
    explicit NSOMO: its period-2 orbit grows from round-off, the chatter the implicit update removes.)"""
    h = 1e-3
    t, tau, p, beta, c = _held_torque_log(h, trapezoid_tau=quad == "trapezoid")
    par = dataclasses.replace(PAPER_TABLE1[kind], discretization=disc, quadrature=quad)
    r = run_observer(observer_from_params(par, 2), t, tau, p, beta)
    assert np.abs(r).max() <= 1e-9
    rect = run_observer(make_observer("GM", 2), t, tau, p, beta)
    if quad == "held-torque":
        np.testing.assert_allclose(rect[-1], -c * h / 2, rtol=1e-3)
    else:  # the rectangle also misses the torque's half-step jumps here
        assert np.abs(rect).max() >= np.abs(c).min() * h / 2


@pytest.mark.parametrize("quad,theta", [("held-torque", 0.0), ("trapezoid", 1.0)])
def test_quadrature_equals_the_rectangle_on_shifted_momentum(quad, theta):
    """A second implementation: on a fixed step, the trapezoid on beta (and tau) is the rectangle observer fed
    p + (h/2)(beta - theta tau), since the shift telescopes through the Euler recursion."""
    rng = np.random.default_rng(5)
    N, h = 800, 1e-2
    t = h * np.arange(N)
    tau, beta = rng.normal(0, 1, (N, 3)), rng.normal(0, 1, (N, 3))
    p = np.cumsum(h * (tau - beta + np.sin(t)[:, None]), 0)
    for kind, disc in (("GM", "exact"), ("SOMO", "implicit"), ("NSOMO", "implicit"), ("NSOMO", "euler")):
        base = dataclasses.replace(PAPER_TABLE1[kind], discretization=disc)
        r = run_observer(observer_from_params(dataclasses.replace(base, quadrature=quad), 3), t, tau, p, beta)
        ref = run_observer(observer_from_params(base, 3), t, tau, p + 0.5 * h * (beta - theta * tau), beta)
        np.testing.assert_allclose(r, ref, rtol=0, atol=1e-10)


def test_quadrature_is_validated_and_needs_the_sample_inputs():
    with pytest.raises(ValueError, match="nsomo.quadrature must be one of 'rectangle', 'held-torque', 'trapezoid'"):
        make_observer("NSOMO", 2, quadrature="simpson")
    with pytest.raises(ValueError, match="tustin' is trapezoidal in every input already"):
        make_observer("GM", 2, discretization="tustin", quadrature="held-torque")
    obs = make_observer("SOMO", 2, quadrature="held-torque")
    assert obs.output_needs_inputs and not make_observer("SOMO", 2).output_needs_inputs
    obs.step(np.zeros(2), np.zeros(2), np.zeros(2), 1e-3)
    with pytest.raises(ValueError, match="SOMO quadrature 'held-torque': residual\\(p, tau, beta"):
        obs.residual(np.ones(2))


_NRL_SETS = [dict(k=15.0, mu=0.6, alpha=10.0, beta=0.4, k2=1.0), dict(k=105.9, mu=0.167, alpha=4.2, beta=0.3, k2=1.0),
             dict(k=3.0, mu=0.9, alpha=100.0, beta=0.6, k2=0.1), dict(k=15.0, mu=0.3, alpha=100.0, beta=0.5, k2=10.0)]


#: the sets and two corners where small alpha and large k2 or small beta stretch the table's range
_NRL_CORNERS = [dict(k=15.0, mu=0.6, alpha=0.1, beta=0.2, k2=10.0), dict(k=15.0, mu=0.05, alpha=1.0, beta=0.05, k2=1.0),
                dict(k=15.0, mu=0.6, alpha=0.1, beta=0.8, k2=10.0)]


def _I_theta(x, mu, alpha, beta, k2, **_):
    """k beta sqrt(k2) T(x) as the integral of D(theta) = mu + (1 - mu) E over theta (Theorem 2's change of
    variable), by QUADPACK on pieces split where alpha s passes 1e-6 ... 30: a second, independent route."""
    from scipy.integrate import quad

    r = math.sqrt(k2)
    th = lambda s: math.atan(r * s**beta)  # noqa: E731
    f = lambda t: mu + (1 - mu) * math.exp(-alpha * (math.tan(t) / r) ** (1 / beta))  # noqa: E731
    top = th(x)
    cuts = sorted({0.0, top} | {th(s / alpha) for s in (1e-6, 1e-4, 1e-2, 0.1, 0.3, 1, 3, 10, 20, 30)
                                if th(s / alpha) < top})
    return sum(quad(f, a, b, epsabs=0.0, epsrel=1e-13, limit=500)[0] for a, b in zip(cuts[:-1], cuts[1:], strict=True))


@pytest.mark.parametrize("par", _NRL_SETS)
def test_nrl_reaching_time_equals_adaptive_quadrature(par):
    """The tabulated reaching time against scipy's adaptive quad with the algebraic weight (analysis/theorems.py,
    Theorem 2: itself good to about 1e-10 here) and against the theta-form quadrature to 1e-13."""
    from nsomo_cosim.analysis.theorems import NRLParams, reaching_time_quad
    from nsomo_cosim.reaching_laws import nrl_reaching_time

    p = NRLParams(**par)
    scale = par["k"] * par["beta"] * math.sqrt(par["k2"])
    for x in (1e-9, 3e-8 / par["alpha"], 1e-4, 0.01, 0.3, 3.0, 50.0, 1e4):  # the second: just inside the table
        assert nrl_reaching_time(x, **par) == pytest.approx(reaching_time_quad(x, p), rel=1e-9)
        assert nrl_reaching_time(x, **par) * scale == pytest.approx(_I_theta(x, **par), rel=1e-13, abs=0.0)


@pytest.mark.parametrize("par", _NRL_CORNERS)
def test_nrl_reaching_time_holds_in_the_corners(par):
    """Where the old 32-point rule was off by 5e-5 (alpha = 0.1, k2 = 10, beta = 0.2), the table holds 1e-10."""
    from nsomo_cosim.reaching_laws import nrl_reaching_time

    scale = par["k"] * par["beta"] * math.sqrt(par["k2"])
    for x in np.geomspace(1e-9, 1e4, 14):
        assert nrl_reaching_time(x, **par) * scale == pytest.approx(_I_theta(x, **par), rel=1e-10, abs=0.0)


@pytest.mark.parametrize("par", _NRL_SETS + _NRL_CORNERS)
def test_nrl_exact_moves_the_reaching_time_by_the_step_to_round_off(par):
    """T(c) - T(a) = h with T from the independent theta-form quadrature: the error, in units of the step, is
    what the round-off of I(c) - I(a) allows (I is O(1), the step 1e-3 ... 1e-2 of it)."""
    from nsomo_cosim.reaching_laws import nrl_exact

    c = np.geomspace(1e-7, 1e3, 23)
    for h in (1e-3, 1e-2):
        a, _, it = nrl_exact(c, h, **par)
        H = h * par["k"] * par["beta"] * math.sqrt(par["k2"])
        moved = np.flatnonzero(a > 0)
        assert moved.size >= 5
        for i in moved:
            assert abs(_I_theta(c[i], **par) - _I_theta(a[i], **par) - H) <= 2e-11 * H
        assert it.max() <= 4


@pytest.mark.parametrize("par", _NRL_SETS + _NRL_CORNERS)
def test_nrl_exact_below_the_table_moves_at_the_law_s_rate(par):
    """Tiny errors and a short step put the root below the table (the series branch): over the step the flow moves
    at the law's own rate, (c - a)/h = phi(c) to first order in h, the closed form of eq. (17)."""
    from nsomo_cosim.reaching_laws import nrl, nrl_exact, nrl_table

    t = nrl_table(par["mu"], par["alpha"], par["beta"], par["k2"])
    c = math.exp(t.y_lo) * np.geomspace(1e-3, 0.5, 6)  # every one below the table's low end
    h = 1e-6 * c.min() / -nrl(c.min(), **par)  # a step that moves the smallest by 1e-6 of itself
    a, phi, it = nrl_exact(c, h, **par)
    assert np.all((a > 0) & (a < c)) and it.min() >= 1
    np.testing.assert_allclose(phi, -nrl(c, **par), rtol=2e-6)  # the next term: h phi'/2, below 1e-6 here


def test_nrl_reaching_time_at_the_smallest_beta_it_takes():
    """beta = 0.01 with k2 = 1000 and mu = 0.01, the worst of a grid over beta, alpha, k2, mu (a probe, December
    2026): the table still holds about 1e-9 against the theta-form quadrature."""
    from nsomo_cosim.reaching_laws import nrl_reaching_time

    par = dict(k=1.0, mu=0.01, alpha=1.0, beta=0.01, k2=1000.0)
    scale = par["beta"] * math.sqrt(par["k2"])
    for x in np.geomspace(1e-6, 1e3, 9):
        assert nrl_reaching_time(x, **par) * scale == pytest.approx(_I_theta(x, **par), rel=2e-9, abs=0.0)


def test_exact_nsomo_refuses_a_beta_below_its_table():
    """The table holds 1e-9 down to beta = 0.01 (tests above); below, NSOMOParams and the table refuse, one line."""
    from nsomo_cosim.reaching_laws import nrl_reaching_time

    with pytest.raises(ValueError, match=r"NSOMO discretization 'exact' needs beta >= 0.01 .*got beta = 0.005"):
        make_observer("NSOMO", 2, discretization="exact", beta=0.005)
    make_observer("NSOMO", 2, discretization="implicit", beta=0.005)  # the implicit update takes any beta
    with pytest.raises(ValueError, match="the NRL's tabulated reaching time needs beta >= 0.01"):
        nrl_reaching_time(1.0, 15.0, 0.6, 10.0, 0.001)
    from nsomo_cosim.reaching_laws import nrl_table

    for bad, msg in ((dict(mu=0.0), "mu must lie in the open interval"), (dict(alpha=-1.0), "alpha must be > 0"),
                     (dict(k2=float("nan")), "k2 must be a finite number")):
        with pytest.raises(ValueError, match=msg):
            nrl_table(**{**dict(mu=0.6, alpha=10.0, beta=0.4, k2=1.0), **bad})


def test_nrl_implicit_warm_start_gives_the_same_root_in_fewer_iterations():
    """On a smooth sequence of errors the warm start (the last root along its tangent) finds the cold start's root
    to round-off with fewer iterations; a start outside the bracket is ignored."""
    par = _NRL_SETS[0]
    c = 0.02 + 0.015 * np.sin(np.linspace(0, 6, 400))[:, None] * np.array([1.0, 0.5, 2.0])
    warm = np.zeros((3, 3))
    cold_its = warm_its = 0
    for row in c:
        a0, phi0, i0 = nrl_implicit(row, 1e-3, **par)
        a1, phi1, i1 = nrl_implicit(row, 1e-3, **par, warm=warm)
        np.testing.assert_allclose(a1, a0, rtol=1e-14)
        np.testing.assert_allclose(phi1, phi0, rtol=1e-14)
        cold_its += i0.sum()
        warm_its += i1.sum()
    assert warm_its < 0.7 * cold_its
    bad = np.array([[50.0] * 3, [0.0] * 3, [1.0] * 3])  # a tangent pointing far outside the bracket
    a2, _, _ = nrl_implicit(c[0], 1e-3, **par, warm=bad)
    np.testing.assert_allclose(a2, nrl_implicit(c[0], 1e-3, **par)[0], rtol=1e-14)


@pytest.mark.parametrize("par", _NRL_SETS)
def test_nrl_exact_is_the_flow_of_the_law(par):
    """The exact step moves the reaching time by h (or reaches 0), composes (two half steps = one step, the
    semigroup property backward Euler lacks) and agrees with an ODE solver of dS/dt = nrl(S)."""
    from scipy.integrate import solve_ivp

    from nsomo_cosim.reaching_laws import nrl, nrl_exact, nrl_implicit, nrl_reaching_time

    c = np.geomspace(1e-8, 1e3, 45)
    for h in (1e-3, 1e-2):
        a, phi, it = nrl_exact(c, h, **par)
        moved = a > 0
        assert moved.any() and (~moved).any()
        T = nrl_reaching_time(c, **par)
        np.testing.assert_allclose(T[moved] - nrl_reaching_time(a[moved], **par), h, rtol=1e-9)
        assert np.all(T[~moved] <= h * (1 + 1e-12))
        np.testing.assert_allclose(phi, (c - a) / h, rtol=1e-15)
        assert it.max() <= 8
        a1, _, _ = nrl_exact(c, h / 2, **par)
        a2, _, _ = nrl_exact(a1, h / 2, **par)
        np.testing.assert_allclose(a2, a, rtol=1e-9, atol=1e-300)
        b1, _, _ = nrl_implicit(c, h / 2, **par)
        b2, _, _ = nrl_implicit(b1, h / 2, **par)
        assert np.abs(b2 - nrl_implicit(c, h, **par)[0]).max() > 1e-6  # backward Euler does not compose
    for c0 in (0.05, 2.0):
        sol = solve_ivp(lambda t, y: nrl(y, **par), (0, 1e-3), [c0], rtol=1e-12, atol=1e-15)
        assert nrl_exact(c0, 1e-3, **par)[0] == pytest.approx(sol.y[0, -1], rel=1e-8)


def test_exact_nsomo_answers_a_step_within_a_sample_of_the_continuous_law():
    """Closed form: after a jump of the torque from -5 to +5 N·m (each scheme on its own equilibrium first), the
    continuous law covers 90 % of it in t90; the exact update needs ceil(t90/h) samples (at most one more than
    the explicit update's overshooting answer), backward Euler more, at 100 Hz and 1 kHz."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    from nsomo_cosim.reaching_laws import nrl

    par = _NRL_SETS[0]
    phi = lambda e: -nrl(e, **par)  # noqa: E731
    e0 = brentq(lambda e: phi(e) + 5.0, -10.0, 0.0)
    hit = lambda t, y: phi(y[0]) - 4.0  # noqa: E731
    hit.terminal = True
    t90 = solve_ivp(lambda t, y: [5.0 - phi(y[0])], (0, 1), [e0], events=hit, rtol=1e-12, atol=1e-14).t_events[0][0]
    for h in (1e-2, 1e-3):
        N, j = 800, 600  # the torque jumps at sample j: it acts on the momentum from t_j on
        ext = np.where(np.arange(N) >= j, 5.0, -5.0)
        p = np.r_[0.0, np.cumsum(h * ext[:-1])][:, None]
        z = np.zeros_like(p)
        t = h * np.arange(N)
        counts = {}
        for disc in ("euler", "exact", "implicit"):
            r = run_observer(make_observer("NSOMO", 1, discretization=disc), t, z, p, z)[:, 0]
            assert r[j - 1] == pytest.approx(-5.0, abs=1e-6)  # settled at -5 N·m
            counts[disc] = int(np.argmax(r[j:] >= 4.0))  # samples after the jump
        assert counts["exact"] == math.ceil(t90 / h)
        assert counts["exact"] <= counts["euler"] + 1 and counts["implicit"] > counts["exact"]
