"""The Modelica package (fmus/modelica/NsomoCosim.mo), compiled through pymoca to CasADi, against the Python
observers and the Python 2-DOF arm (second implementations of the same equations)."""

import math

import numpy as np
import pytest

from nsomo_cosim.disturbances import paper_2dof_disturbance
from nsomo_cosim.modelica import MODELS, CompiledModel, compile_model
from nsomo_cosim.observers import NSOMOParams, make_observer, run_observer
from nsomo_cosim.robot_model import TwoLinkArm


def test_every_model_compiles():
    for name in MODELS:
        m = compile_model(name)
        assert m.outputs and (m.states or name in ("TVDT", "ReachingLaws"))  # static models
    assert [str(s.symbol) for s in compile_model("NSOMO").inputs] == ["tau", "p", "beta", "rho"]


def test_reaching_law_functions_are_the_library_laws():
    """The Modelica functions of eqs. (9), (11), PRRL, (16), (17) equal nsomo_cosim.reaching_laws to 1e-12."""
    from nsomo_cosim import reaching_laws as RL

    g = {"k": 7.0, "eps": 0.8, "a": 0.35, "k1": 4.0, "k2": 1.7, "mu": 0.45, "alpha": 3.0, "beta_": 0.3}
    m = CompiledModel("ReachingLaws", **g)
    for S in np.r_[-np.geomspace(1e-8, 1e3, 12), 0.0, np.geomspace(1e-8, 1e3, 12)]:
        y = m.rhs(0.0, np.zeros(0), np.array([S]))[1]
        ref = [RL.constant_rate(S, 7.0), RL.exponential(S, 0.8, 7.0), RL.power_rate(S, 7.0, 0.35),
               RL.double_power_rate(S, 4.0, 1.7, 0.3), RL.nrl(S, 7.0, 0.45, 3.0, 0.3, 1.7)]
        np.testing.assert_allclose(y, np.array(ref, float), rtol=1e-12, atol=0)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("kind", ["GM", "SOMO", "NSOMO"])
def test_observer_models_by_euler_are_the_discrete_observers(kind, n):
    rng = np.random.default_rng(n)
    N = 1500
    dt = rng.uniform(0.5e-3, 2e-3, N - 1)  # irregular steps
    t = np.r_[0.0, np.cumsum(dt)]
    tau, beta, rho = rng.normal(0, 2, (N, n)), rng.normal(0, 2, (N, n)), rng.normal(0, 0.3, (N, n))
    p = np.cumsum(np.r_[np.zeros((1, n)), dt[:, None] * (tau - beta - rho + 3 * np.sin(3 * t)[:, None])[:-1]], 0)
    gains = {"GM": {"K": 40.0}, "SOMO": {"T": 8.0, "Q": 30.0}, "NSOMO": {"k": 12.0, "mu": 0.5}}[kind]
    model = CompiledModel(kind, n=n, **gains)
    x0 = p[0] if kind != "SOMO" else np.r_[p[0], np.zeros(n)]
    y = model.euler(t, np.concatenate([tau, p, beta, rho], 1), x0)[:, :n]
    r = run_observer(make_observer(kind, n, **gains), t, tau, p, beta, rho)
    assert np.max(np.abs(y - r)) <= 1e-12 * max(1.0, np.abs(r).max())
    assert np.abs(r).max() > 0.5


def test_two_link_model_is_eq_51_with_the_section_5_disturbance():
    arm = TwoLinkArm()
    model = CompiledModel("TwoLinkArm")
    dist = paper_2dof_disturbance()
    rng = np.random.default_rng(7)
    for _ in range(200):
        t = rng.uniform(0, 20)
        q, dq, tau = rng.uniform(-math.pi, math.pi, 2), rng.normal(0, 2, 2), rng.normal(0, 5, 2)
        xd, y = model.rhs(t, np.r_[q, dq], tau)
        ext = dist.value(t)
        dd = arm.accelerations(*q, *dq, *(tau + ext))
        np.testing.assert_allclose(xd, np.r_[dq, dd], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(y[4:], ext, rtol=1e-12, atol=1e-12)


def test_unknown_parameters_and_models_are_refused():
    with pytest.raises(ValueError, match="has no parameter"):
        CompiledModel("GM", Kp=3.0)
    with pytest.raises(ValueError, match="unknown Modelica model"):
        compile_model("PID")


def test_verify_takes_the_nrl_from_the_modelica_source():
    """Theorem 1's CasADi maximisation uses the NRL compiled from NsomoCosim.mo; it equals reaching_laws.nrl."""
    import casadi as ca

    from nsomo_cosim.analysis import theorems as th
    from nsomo_cosim.reaching_laws import nrl

    S = ca.SX.sym("S")
    f = ca.Function("f", [S], [th.nrl_casadi(S, 0.6, 10.0, 0.4, 15.0, 1.0)])
    for s in np.r_[-np.geomspace(1e-9, 1e4, 30), 0.0, np.geomspace(1e-9, 1e4, 30)]:
        assert float(f(s)) == pytest.approx(float(nrl(s, 15.0, 0.6, 10.0, 0.4, 1.0)), rel=1e-12, abs=1e-300)


def test_theorem2_3_dynamics_come_from_the_modelica_source():
    """The reaching-time ODE in x = |S|^beta (Theorem 2) is built from the Modelica NRL (as is Theorem 3's
    OCP, checked through its result in tests/test_theorems.py); it equals -beta k (1 + k2 x^2) / D(S)."""
    import casadi as ca

    from nsomo_cosim.analysis import theorems as th
    p = th.NRLParams(k=15.0, mu=0.6, alpha=10.0, beta=0.4, k2=1.3)
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [th.x_rate(x, p)])
    for v in np.r_[0.0, np.geomspace(1e-300, 1e6, 40), -np.geomspace(1e-12, 1e3, 10)]:
        S = abs(v) ** (1 / p.beta)
        closed = -p.beta * p.k * (1 + p.k2 * v * v) / (p.mu + (1 - p.mu) * np.exp(-p.alpha * S))
        assert float(f(v)) == pytest.approx(closed, rel=1e-12)


def test_static_corrections_for_the_describing_functions():
    """The SOMO and NSOMO corrections taken from the Modelica blocks equal eq. (15)'s terms and eq. (17); the
    NSOMO describing function built on them equals python-control's on reaching_laws.nrl."""
    import control as ct

    from nsomo_cosim.analysis import bandwidth as bw
    from nsomo_cosim.modelica import correction
    from nsomo_cosim.reaching_laws import nrl

    f = correction("SOMO")
    for e in (-2.5, -1e-6, 0.0, 3e-4, 7.0):
        u, ds = (float(v) for v in f(e, 1.7, 30.0))
        assert u == pytest.approx(1.7 * np.sqrt(abs(e)) * np.sign(e), rel=1e-14, abs=0)
        assert ds == 30.0 * np.sign(e)
    P = NSOMOParams(k=12.0, mu=0.5, alpha=4.0, beta=0.3, k2=2.0)
    A = np.array([1e-3, 0.2, 5.0])
    ref = np.real(ct.describing_function(lambda x: -float(nrl(x, 12.0, 0.5, 4.0, 0.3, 2.0)), A))
    np.testing.assert_allclose(bw.nsomo_df(A, P), ref, rtol=1e-12)
    with pytest.raises(ValueError, match="no static correction"):
        correction("GM")


def test_tvdt_model_is_the_envelope_of_eq_46():
    from nsomo_cosim.thresholds import TVDT, regressor

    rng = np.random.default_rng(0)
    n = 3
    q, dq, ddq = rng.normal(0, 1, (200, n)), rng.normal(0, 1, (200, n)), rng.normal(0, 3, (200, n))
    dq[::7] = 0.0  # the sgn|dq| feature at rest
    W = regressor(q, dq, ddq, 0.7)
    T = TVDT(rng.uniform(-0.5, 0.5, (n, 5)), rng.uniform(0.5, 1, n), rng.uniform(0.5, 1, n), 0.7,
             w_min=np.percentile(W, 20, axis=0), w_max=np.percentile(W, 80, axis=0))  # clipping acts
    m = CompiledModel("TVDT", n=n, theta=T.theta, v_upper=T.v_upper, v_lower=T.v_lower, gamma=0.7, w_min=T.w_min,
                      w_max=T.w_max)
    lo, up = T.envelope(q, dq, ddq)
    y = np.array([m.rhs(0.0, np.zeros(0), np.r_[q[k], dq[k], ddq[k]])[1] for k in range(200)])
    np.testing.assert_allclose(y, np.c_[lo, up], rtol=1e-12, atol=1e-12)


def test_observer_model_takes_the_gains_and_refuses_what_it_is_not():
    from nsomo_cosim.modelica import observer_model
    from nsomo_cosim.observers import GMParams, NSOMOParams, SOMOParams

    m = observer_model(NSOMOParams(k=12.0, beta=0.3), 2)
    assert dict(zip(m.parameter_names, m._p[:1], strict=False)) == {"n": 2.0}
    assert observer_model(GMParams(K=3.0), 1).rhs(0.0, np.zeros(1), np.array([0.0, 1.0, 0.0, 0.0]))[1][0] == 3.0
    with pytest.raises(ValueError, match="only discretization='euler'"):
        observer_model(NSOMOParams(discretization="implicit"), 2)
    with pytest.raises(ValueError, match="only quadrature='rectangle'"):
        observer_model(GMParams(K=3.0, quadrature="held-torque"), 1)
    with pytest.raises(ValueError, match="sigma"):
        observer_model(SOMOParams(residual="full"), 2)
