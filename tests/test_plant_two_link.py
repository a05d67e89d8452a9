import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nsomo_cosim.disturbances import JointProfiles, Pulse, SignOfSine, Zero
from nsomo_cosim.plants.two_link import TwoLinkPlant
from nsomo_cosim.robot_model import TwoLinkArm, TwoLinkParams


def _run(plant, T, h=1e-3, tau=(0.0, 0.0)):
    plant.setup(0.0)
    plant.u["tau"] = np.asarray(tau, float)
    plant.u["tau_ext_in"] = 0.0
    N = int(round(T / h))
    for k in range(N):
        plant.do_step(k * h, h)
    return plant


def test_energy_conserved_without_torque_and_gravity():
    params = TwoLinkParams(g=0.0)
    plant = TwoLinkPlant("p", params, substeps=4, q0=[0.2, 0.5], dq0=[2.0, -3.0])
    arm = TwoLinkArm(params)
    E0 = arm.kinetic_energy(plant.q0, plant.dq0)
    _run(plant, 5.0)
    E1 = arm.kinetic_energy(plant.q, plant.dq)
    assert abs(E1 - E0) / E0 < 1e-9


def test_total_energy_conserved_with_gravity_at_fourth_order():
    drift = {}
    for sub in (2, 4):
        plant = TwoLinkPlant("p", TwoLinkParams(), substeps=sub, q0=[0.2, 0.5], dq0=[1.0, 0.0])
        arm = plant.arm
        E = lambda q, dq: arm.kinetic_energy(q, dq) + arm.potential_energy(q)  # noqa: E731
        E0 = E(plant.q0, plant.dq0)
        _run(plant, 3.0)
        drift[sub] = abs(E(plant.q, plant.dq) - E0) / abs(E0)
    assert drift[4] < 1e-7
    assert drift[2] / drift[4] > 8  # RK4: error ~ h^4, so halving the step divides it by ~16


def _reference(q0, dq0, tau, dist, T, jumps):
    """Independent reference: scipy's DOP853 on each smooth piece, restarted at the jumps."""
    arm = TwoLinkArm()
    x = np.r_[q0, dq0]
    edges = [0.0] + [j for j in jumps if 0 < j < T] + [T]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        mid = 0.5 * (a + b)
        f = lambda t, x: np.r_[x[2:], arm.forward_dynamics(x[:2], x[2:], tau + dist.value(t, mid))]  # noqa: E731
        x = solve_ivp(f, (a, b), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    return x


def test_exact_at_disturbance_jumps():
    dist = JointProfiles([Zero(), SignOfSine(5.0, 1.0 / 0.0123)])  # jumps off the 1 ms grid
    plant = TwoLinkPlant("p", disturbance=dist, substeps=4, q0=[0.1, 0.2], dq0=[0.0, 0.0])
    tau = np.array([0.3, -0.1])
    _run(plant, 0.05, tau=tau)
    ref = _reference([0.1, 0.2], [0.0, 0.0], tau, dist, 0.05, dist.breakpoints(0, 0.05))
    np.testing.assert_allclose(np.r_[plant.q, plant.dq], ref, atol=1e-9)


def test_exact_at_pulse_edges():
    """A rectangular pulse whose edge falls between samples is integrated exactly."""
    dist = JointProfiles([Zero(), Pulse(0.0105, 1.0, 2.0)])
    exact = _run(TwoLinkPlant("p", disturbance=dist, q0=[0, 0]), 0.02)
    ref = _reference([0, 0], [0, 0], np.zeros(2), dist, 0.02, dist.breakpoints(0, 0.02))
    np.testing.assert_allclose(np.r_[exact.q, exact.dq], ref, atol=1e-9)


def test_batch_plant_matches_single():
    q0 = np.array([[0.1, 0.2], [0.3, -0.4]])
    pb = _run(TwoLinkPlant("p", q0=q0, dq0=np.zeros_like(q0)), 0.2, tau=[0.1, 0.0])
    for b in range(2):
        ps = _run(TwoLinkPlant("p", q0=q0[b], dq0=[0, 0]), 0.2, tau=[0.1, 0.0])
        np.testing.assert_allclose(pb.q[b], ps.q, rtol=1e-13, atol=1e-15)


def test_plant_refuses_bad_input():
    plant = TwoLinkPlant("p")
    plant.setup(0.0)
    plant.u["tau"] = np.array([np.nan, 0.0])
    plant.u["tau_ext_in"] = 0.0
    with pytest.raises(ValueError, match="tau"):
        plant.do_step(0.0, 1e-3)
    with pytest.raises(ValueError, match="q0"):
        TwoLinkPlant("p", q0=[0.0, 0.0, 0.0], dq0=[0.0, 0.0, 0.0])


def _drive(plant, steps=400, h=1e-3, seed=0):
    """Step a plant under a random held torque; the outputs after every step."""
    rng = np.random.default_rng(seed)
    plant.setup(0.0)
    out = []
    for k in range(steps):
        plant.u["tau"] = rng.normal(0, 2, plant.q.shape)
        plant.u["tau_ext_in"] = 0.0
        plant.do_step(k * h, h)
        out.append(np.concatenate([plant.y[p].ravel() for p in ("q", "dq", "ddq", "p", "beta", "tau_ext")]))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("dist", [None, "paper"])
def test_c_integrator_equals_the_python_one(dist):
    """The plant FMU's model.c stepped through ctypes (backend 'c') gives the Python RK4's numbers bitwise, single
    and batched, with and without the Section 5 disturbance integrated inside (split at its jumps)."""
    from nsomo_cosim.disturbances import paper_2dof_disturbance

    d = paper_2dof_disturbance() if dist else None
    q0 = np.array([[0.1, -0.2], [0.0, 0.0], [1.0, 0.5]])
    for kw in ({}, {"q0": q0, "dq0": 0.3 * q0}):
        a = _drive(TwoLinkPlant(disturbance=d, backend="python", **kw), steps=3300 if dist else 400)
        b = _drive(TwoLinkPlant(disturbance=d, backend="c", **kw), steps=3300 if dist else 400)
        np.testing.assert_array_equal(a, b)


def test_c_integrator_takes_only_what_it_models():
    with pytest.raises(ValueError, match="backend 'c' takes no disturbance or Section 5's"):
        TwoLinkPlant(disturbance=JointProfiles([Pulse(0.1, 0.2, 1.0), Zero()]), backend="c").setup(0.0)
    p = TwoLinkPlant(disturbance=JointProfiles([Pulse(0.1, 0.2, 1.0), Zero()]))  # auto: falls back to Python
    p.setup(0.0)
    assert p._native is None
    with pytest.raises(ValueError, match="backend must be"):
        TwoLinkPlant(backend="fortran")
