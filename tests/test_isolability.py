"""Isolability of eq. (50) and the contact sites of the Panda scenarios."""

import numpy as np
import pytest

from nsomo_cosim.analysis import isolability as I
from nsomo_cosim.analysis import panda_scenarios as S
from nsomo_cosim.robot_model import URDFModel


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return URDFModel(S.panda_urdfs(tmp_path_factory.mktemp("urdf"))[2])


def test_contact_torques_equal_virtual_work_by_finite_differences(model):
    """tau = J(p)^T F against the virtual work of F on a point fixed to the link, differentiated numerically."""
    pin = model._pin
    rng = np.random.default_rng(0)
    q = rng.uniform(I.Q_MIN, I.Q_MAX)
    for link in (2, 4, 7):
        pin.forwardKinematics(model.model, model.data, q)
        M = model.data.oMi[link]
        local = rng.normal(0, 0.05, 3)
        p = M.rotation @ local + M.translation
        F = rng.normal(0, 10, 3)
        tau = model.contact_torques(q, link, p[None], F[None])[0]
        fd = np.empty(7)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = 1e-6
            xs = []
            for s in (1, -1):
                pin.forwardKinematics(model.model, model.data, q + s * dq)
                Ms = model.data.oMi[link]
                xs.append(Ms.rotation @ local + Ms.translation)
            fd[j] = F @ (xs[0] - xs[1]) / 2e-6
        np.testing.assert_allclose(tau, fd, atol=1e-6)
        assert np.all(tau[link:] == 0.0)  # a push on link i never loads joints beyond i
        # several forces at once (the vectorised path) equal one at a time (the single-force path)
        both = model.contact_torques(q, link, np.stack([p, 2 * p]), np.stack([F, -F]))
        np.testing.assert_allclose(both, [tau, model.contact_torques(q, link, 2 * p[None], -F[None])[0]],
                                   rtol=1e-12, atol=1e-12)


def test_named_fraction_is_pose_invariant(model):
    """Eq. (50) names link i iff the moment about joint i (fixed in link i's frame) exceeds its threshold."""
    rng = np.random.default_rng(3)
    a = I.isolability(model, [S.Q_HOME], I.DEFAULT_THRESHOLDS, 10.0)
    b = I.isolability(model, list(rng.uniform(I.Q_MIN, I.Q_MAX, (4, 7))), I.DEFAULT_THRESHOLDS, 10.0)
    for k in a:
        assert a[k]["right"] == pytest.approx(b[k]["right"], abs=1e-12)


def test_isolability_fractions_partition_the_surface(model):
    res = I.isolability(model, [S.Q_HOME], I.DEFAULT_THRESHOLDS, 10.0)
    for r in res.values():
        assert r["right"] + r["lower"] + r["none"] == pytest.approx(1.0)
    # a huge threshold: eq. (50) names nothing anywhere
    none = I.isolability(model, [S.Q_HOME], np.full(7, 1e9), 10.0)
    assert all(r["none"] == pytest.approx(1.0) for r in none.values())


def test_scenario_sites_load_the_touched_links_joint(model):
    """The squeeze site: a push along the approach direction at the chosen surface point has a moment
    about joint 6 (the point is on link 6 and off its axis), unlike the push of earlier versions."""
    link, u = S.CONTACT_SITES["panda-hand-squeeze"]
    p = S.surface_point(model, S.Q_HOME, link, u)
    F = -10.0 * np.asarray(u) / np.linalg.norm(u)
    tau = model.contact_torques(S.Q_HOME, link, p[None], F[None])[0]
    assert abs(tau[5]) > 0.5  # N·m under 10 N: a lever arm over 5 cm about joint 6
    old = model.contact_torques(S.Q_HOME, 5, S._link_point(model, S.Q_HOME, 6)[None],
                            np.array([[0.0, -10.0, 0.0]]))[0]
    assert abs(old[4]) < 0.05  # the old site: through joint 5's axis


def test_isolability_command_writes_report(tmp_path, capsys):
    from nsomo_cosim.analysis.cli import main

    assert main(["isolability", "--out", str(tmp_path / "iso"), "--poses", "2"]) == 0
    assert "names the touched link" in capsys.readouterr().out
    for f in ("report.md", "report.html", "isolability.json", "isolability.png"):
        assert (tmp_path / "iso" / f).is_file()
