"""Observers against closed forms and an independent root finder."""

import numpy as np
import pytest
from scipy.optimize import brentq

from nsomo_cosim import GM, NSOMO, SOMO, GMParams, NSOMOParams, SOMOParams, make_observer, run_observer
from nsomo_cosim.reaching_laws import nrl


def _momentum_plant(tau_ext, h, N, n=1, p0=0.3):
    """A plant whose momentum obeys the one-step identity p_{k+1} = p_k + h (tau - beta + tau_ext)
    exactly (tau = beta = 0), so the only error is the observer's."""
    tau_ext = np.broadcast_to(np.asarray(tau_ext, float), (N, n))
    p = p0 + np.concatenate([np.zeros((1, n)), np.cumsum(h * tau_ext[:-1], axis=0)])
    return p, np.zeros((N, n)), np.zeros((N, n)), h * np.arange(N)


def test_gm_discrete_step_response_closed_form():
    h, K, N, d = 1e-3, 7.5, 3000, 2.0
    p, tau, beta, t = _momentum_plant(d, h, N)
    r = run_observer(GM(GMParams(K), n=1), t, tau, p, beta)[:, 0]
    k = np.arange(N)
    np.testing.assert_allclose(r, d * (1 - (1 - h * K) ** k), rtol=0, atol=1e-12)
    # and the continuous first-order response K/(s+K) to within O(h)
    assert np.max(np.abs(r - d * (1 - np.exp(-K * t)))) < 2 * d * h * K


def test_nsomo_steady_state_matches_root_of_nrl():
    h, N, d = 1e-3, 4000, 3.0
    P = NSOMOParams()
    p, tau, beta, t = _momentum_plant(d, h, N)
    obs = NSOMO(P, n=1)
    r = run_observer(obs, t, tau, p, beta)[:, 0]
    ptilde_star = brentq(lambda x: -nrl(x, 15, 0.6, 10, 0.4) - d, 1e-12, 10.0)
    assert r[-1] == pytest.approx(d, abs=1e-9)
    assert (p[-1, 0] - obs.p_hat[0]) == pytest.approx(ptilde_star, rel=1e-6)


def test_somo_super_twisting_converges_in_finite_time():
    h, N, d = 1e-4, 40000, 4.0
    P = SOMOParams(T=10.0, Q=20.0)
    p, tau, beta, t = _momentum_plant(d, h, N)
    r = run_observer(SOMO(P, n=1), t, tau, p, beta)[:, 0]
    # sigma can rise no faster than Q: it cannot reach d before d/Q
    assert np.all(r[t < d / 20.0 - 2 * h] < d)
    # after a finite time it stays within a band O(Q h) of the true value
    late = t > 1.5
    assert np.max(np.abs(r[late] - d)) < 5 * 20.0 * h


def test_somo_full_residual_includes_T_term():
    h, N, d = 1e-3, 50, 1.0
    p, tau, beta, t = _momentum_plant(d, h, N)
    r_sig = run_observer(SOMO(SOMOParams(), 1), t, tau, p, beta)
    r_full = run_observer(SOMO(SOMOParams(residual="full"), 1), t, tau, p, beta)
    assert r_full[5, 0] > r_sig[5, 0] > 0


def test_batch_equals_separate_runs():
    h, N = 1e-3, 500
    rng = np.random.default_rng(3)
    tau = rng.normal(size=(N, 4, 2))
    beta = rng.normal(size=(N, 4, 2))
    p = np.cumsum(rng.normal(size=(N, 4, 2)) * h, axis=0)
    t = h * np.arange(N)
    ks = np.array([5.0, 10.0, 15.0, 20.0])[:, None] * np.ones((1, 2))
    rb = run_observer(NSOMO(NSOMOParams(k=ks), n=2), t, tau, p, beta)
    for b in range(4):
        rs = run_observer(NSOMO(NSOMOParams(k=float(ks[b, 0])), n=2), t, tau[:, b], p[:, b], beta[:, b])
        np.testing.assert_allclose(rb[:, b], rs, rtol=1e-15, atol=0)


def test_irregular_steps_use_actual_dt():
    # GM with a true momentum ramp over irregular steps: r follows the exact recursion
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.5e-3, 2e-3, 999)])
    d, K = 1.0, 7.5
    p = (d * t)[:, None]
    r = run_observer(GM(GMParams(K), 1), t, np.zeros_like(p), p, np.zeros_like(p))[:, 0]
    pt = 0.0
    for k in range(1, len(t)):
        h = t[k] - t[k - 1]
        pt = pt + h * d - h * K * pt
        assert r[k] == pytest.approx(K * pt, abs=1e-12)


def test_per_joint_gains():
    o = GM(GMParams(K=[1.0, 2.0, 3.0]), n=3)
    o.reset(np.zeros(3))
    r = o.residual(np.ones(3))
    np.testing.assert_array_equal(r, [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    "kind,kw,msg",
    [
        ("NSOMO", dict(mu=1.2), "nsomo.mu"),
        ("NSOMO", dict(beta=1.0), "nsomo.beta"),
        ("NSOMO", dict(k=0.0), "nsomo.k"),
        ("GM", dict(K=-7.5), "gm.K"),
        ("SOMO", dict(Q=0.0), "somo.Q"),
        ("SOMO", dict(T=[1.0, np.nan]), "somo.T"),
    ],
)
def test_bad_parameters_named(kind, kw, msg):
    with pytest.raises(ValueError, match=msg):
        make_observer(kind, 2, **kw)


def test_wrong_gain_length_and_unknown_observer():
    with pytest.raises(ValueError, match="gm.K has 3 entries"):
        GM(GMParams(K=[1.0, 2.0, 3.0]), n=2)
    with pytest.raises(ValueError, match="unknown observer"):
        make_observer("KALMAN", 2)


def test_bad_signals_named_and_state_untouched():
    o = NSOMO(NSOMOParams(), n=2)
    o.reset(np.zeros(2))
    with pytest.raises(ValueError, match="signal p"):
        o.residual(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        o.residual(np.zeros(3))
    o.residual(np.zeros(2))
    before = o.p_hat.copy()
    with pytest.raises(ValueError, match="tau"):
        o.advance(np.array([np.inf, 0.0]), np.zeros(2), 1e-3)
    np.testing.assert_array_equal(o.p_hat, before)
    with pytest.raises(ValueError, match="step h"):
        o.advance(np.zeros(2), np.zeros(2), 0.0)


def test_run_observer_refuses_non_monotonic_time():
    with pytest.raises(ValueError, match="strictly increasing"):
        run_observer(GM(n=1), [0.0, 0.002, 0.001], np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((3, 1)))


def test_gaps_are_sub_stepped_like_the_densely_sampled_log():
    """A log with dropped samples, sub-stepped, equals the observer run on the full-rate log whose missing
    samples carry held inputs and linearly interpolated momentum (a second implementation of the same thing)."""
    rng = np.random.default_rng(1)
    h = 0.01
    t_full = np.arange(200) * h
    keep = np.ones(200, bool)
    keep[50:69] = False  # a 200 ms gap: 20 nominal steps
    tk = t_full[keep]
    p = rng.normal(size=(tk.size, 2)).cumsum(0)
    tau, beta = rng.normal(size=(tk.size, 2)), rng.normal(size=(tk.size, 2))
    notes = []
    r = run_observer(NSOMO(NSOMOParams(), 2), tk, tau, p, beta, max_step=h, report=notes)
    # the dense version: insert the missing samples explicitly
    idx = np.searchsorted(tk, t_full, side="right") - 1
    w = ((t_full - tk[idx]) / np.append(np.diff(tk), 1.0)[idx])[:, None]
    nxt = np.minimum(idx + 1, tk.size - 1)
    p_d = p[idx] + w * (p[nxt] - p[idx])
    r_d = run_observer(NSOMO(NSOMOParams(), 2), t_full, tau[idx], p_d, beta[idx])
    np.testing.assert_allclose(r, r_d[keep], atol=1e-12)
    assert notes and "sub-stepped 1 gap" in notes[0] and "200.0 ms" in notes[0], notes
    # without sub-stepping the one long explicit step is a different (and here much larger) answer
    r1 = run_observer(NSOMO(NSOMOParams(), 2), tk, tau, p, beta)
    assert np.abs(r1 - r).max() > 1.0


def test_an_overflowing_step_is_named_with_its_sample():
    """Every input finite, their sum not: the refusal says so and names the sample (it said 'incompatible shapes')."""
    import warnings

    t = np.arange(20) * 1e-3
    z = np.zeros((20, 2))
    tau = z.copy()
    tau[7] = 1e308
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(ValueError, match=r"overflows .* no step was taken \(at sample 7\)"):
            run_observer(make_observer("GM", 2), t, tau, z, -tau)
