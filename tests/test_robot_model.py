import numpy as np
import pytest

from nsomo_cosim.robot_model import TwoLinkArm, TwoLinkParams


@pytest.fixture
def arm():
    return TwoLinkArm()


def test_mass_matrix_matches_eq52_by_hand(arm):
    q = np.array([0.3, 0.7])
    m1 = m2 = 0.55
    rc1 = rc2 = 0.18
    r1 = 0.36
    M11 = m1 * rc1**2 + m2 * (r1**2 + rc2**2 + 2 * r1 * rc2 * np.cos(q[1]))
    M12 = m2 * (rc2**2 + r1 * rc2 * np.cos(q[1]))
    M22 = m2 * rc2**2
    np.testing.assert_allclose(arm.mass_matrix(q), [[M11, M12], [M12, M22]], rtol=1e-14)
    lam = np.linalg.eigvalsh(arm.mass_matrix(np.array([0.0, 0.0])))
    assert lam.min() == pytest.approx(1.6e-3, rel=0.05)


def test_property1_mdot_equals_c_plus_ct(arm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, dq = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        eps = 1e-6
        Mdot = (arm.mass_matrix(q + eps * dq) - arm.mass_matrix(q - eps * dq)) / (2 * eps)
        C = arm.coriolis_matrix(q, dq)
        np.testing.assert_allclose(Mdot, C + C.T, atol=1e-8)


def test_momentum_derivative_is_tau_minus_beta(arm):
    """Eq. (13): d/dt (M dq) = tau - beta along the true dynamics (central differences)."""
    rng = np.random.default_rng(2)
    q, dq, tau = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    eps = 1e-6
    ddq = arm.forward_dynamics(q, dq, tau)
    pp = arm.momentum(q + eps * dq, dq + eps * ddq)
    pm = arm.momentum(q - eps * dq, dq - eps * ddq)
    np.testing.assert_allclose((pp - pm) / (2 * eps), tau - arm.beta(q, dq), atol=1e-7)


def test_gravity_is_gradient_of_potential(arm):
    q = np.array([0.4, -1.1])
    eps = 1e-7
    grad = [(arm.potential_energy(q + eps * e) - arm.potential_energy(q - eps * e)) / (2 * eps)
            for e in np.eye(2)]
    np.testing.assert_allclose(grad, arm.gravity(q), rtol=1e-7)


def test_batched_terms(arm):
    q = np.random.default_rng(0).normal(size=(5, 2))
    dq = np.random.default_rng(1).normal(size=(5, 2))
    pb = arm.momentum(q, dq)
    for b in range(5):
        np.testing.assert_allclose(pb[b], arm.mass_matrix(q[b]) @ dq[b], rtol=1e-14)


def test_bad_inputs(arm):
    with pytest.raises(ValueError, match="signal q"):
        arm.momentum(np.array([0.0, np.nan]), np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        arm.beta(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="two_link.m1"):
        TwoLinkParams(m1=-1.0)


def test_two_link_terms_equal_the_matrices():
    """p and beta from the closed forms of ``terms`` equal ``M(q) dq`` and ``g(q) - C(q, dq)^T dq`` built from
    ``mass_matrix``, ``coriolis_matrix`` and ``gravity`` (a second implementation), any batch shape."""
    import numpy as np
    import pytest

    from nsomo_cosim.robot_model import TwoLinkArm

    arm, rng = TwoLinkArm(), np.random.default_rng(3)
    for shape in ((2,), (5, 2), (3, 4, 2)):
        q, dq = rng.normal(size=shape), rng.normal(size=shape)
        p, b = arm.terms(q, dq)
        np.testing.assert_allclose(p, np.einsum("...ij,...j->...i", arm.mass_matrix(q), dq), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(b, arm.gravity(q) - np.einsum("...ji,...j->...i", arm.coriolis_matrix(q, dq), dq),
                                   rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(p, arm.momentum(q, dq))
    with pytest.raises(ValueError, match="no compiled path|closed forms"):
        arm.terms(q, dq, backend="c")
