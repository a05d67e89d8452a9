"""The PyBullet Panda plant: identities that a correct ground truth and model must satisfy."""

import json

import numpy as np
import pytest

from nsomo_cosim.analysis import panda_scenarios as S
from nsomo_cosim.plants.panda.gaz_log import gaz_dir
from nsomo_cosim.plants.panda.plant import ContactObject, PandaPlant
from nsomo_cosim.plants.panda.urdf import load_parameters, panda_urdf, write_urdf


@pytest.fixture(scope="module")
def params():
    return load_parameters(gaz_dir() / "parameters.json")


def test_gm_residual_without_contact_exact_model(tmp_path, params):
    m, _ = S.build("t", tmp_path, model_error=False, friction=False, noise=False)
    res = m.run(10.0, record=["gm.tau_ext", "plant.tau_ext", "plant.q"], progress=False)
    assert np.abs(res["plant.tau_ext"]).max() == 0.0
    assert np.abs(res["gm.tau_ext"]).max() < 0.01  # N·m, every joint, 10 s of the circle
    assert np.ptp(res["plant.q"][:, 6]) > 1.5  # the end joint really moved (amplitude 1.02 rad)


def test_ground_truth_under_contact_is_what_pybullet_applied(panda_contact_run):
    disc, mom, ext, _ = panda_contact_run(PandaPlant)
    assert np.abs(ext).max() > 1.0  # there was contact
    assert np.abs(disc).max() < 1e-6  # semi-implicit Euler step: M (v+ - v)/h = tau - c + tau_ext, exactly
    assert np.abs(mom).max() < 5e-3  # the momentum form adds O(h) terms at contact onsets


def test_momentum_identity_under_smooth_applied_force(panda_contact_run):
    f = lambda t: np.array([0.0, 3.0 * np.sin(4 * t), -5.0 * (1 - np.cos(3 * t))])  # noqa: E731
    disc, mom, ext, _ = panda_contact_run(PandaPlant, steps=1500, f_ext=f)
    assert np.abs(ext).max() > 1.0
    # the momentum form carries the O(h) term h dM/dt (v+ - v)/h of the discrete step: measured 4.0e-4 N·m here,
    # above a 1e-4 target; the exact step identity holds to round-off
    assert np.abs(mom).max() < 1e-3
    assert np.abs(disc).max() < 1e-6


def test_bottle_scenario_short(tmp_path):
    from nsomo_cosim.analysis.scenarios import run_scenario

    r = run_scenario("panda-sine", tmp_path / "s", t_final=4.0, progress=False)
    m = json.loads((tmp_path / "s" / "metrics.json").read_text())
    for k in ("GM", "SOMO", "NSOMO"):
        assert set(m[k]["delay_s"]) == {"joint2", "joint3"} and set(m[k]["rms_nm"]) == {"joint2", "joint3"}
    assert (tmp_path / "s" / "estimates.png").is_file() and "paper delay" in r["table"]


def test_bad_inputs(tmp_path, params):
    path = write_urdf(tmp_path / "p.urdf", params, collision="mesh")
    inside = ContactObject("inside", "sphere", 0.1, path=lambda t: (0.0, 0.0, 0.3))
    with pytest.raises(ValueError, match="touches the robot at the start"):
        PandaPlant("p", path, S.Q_HOME, objects=[inside]).setup(0.0)
    with pytest.raises(FileNotFoundError, match="URDF not found"):
        PandaPlant("p", tmp_path / "missing.urdf", S.Q_HOME)
    with pytest.raises(ValueError, match="q0 must have 7"):
        PandaPlant("p", path, np.zeros(6))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="malformed"):
        load_parameters(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text(json.dumps({"kinematics": {}}))
    with pytest.raises(ValueError, match="lacks the key"):
        load_parameters(tmp_path / "bad.json")
    assert "panda_link7" in panda_urdf(params, collision="none")


def test_reference_and_object_paths():
    """The circle reference: its velocity is the central difference of its position (a second computation, to
    O(h^2)), it starts at rest at Q_HOME; an object waiting before and after its strike or squeeze is at one fixed
    place (the same tuple, so the plant skips re-setting it) and the path is continuous into and out of its motion."""
    c = S.CircleTrajectory(1.3)
    q0, dq0 = c(0.0)
    np.testing.assert_array_equal(q0, S.Q_HOME)
    np.testing.assert_array_equal(dq0, np.zeros(7))
    h = 1e-6
    for t in (0.4, 1.9, 2.0, 3.7, 25.0):
        q, dq = c(t)
        fd = (c(t + h)[0] - c(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(dq, fd, atol=1e-6)  # 1e-10 where smooth, 3e-7 at the ramp's end (t = 2)
    assert np.abs(c(3.7)[0] - S.Q_HOME).max() > 0.1
    target, u = np.array([0.4, 0.1, 0.6]), np.array([0.0, 0.0, -1.0])
    for path, (t_a, t_b) in ((S.strike_path(target, u, 9.0, 0.25, 0.03, 0.78), (8.5, 9.6)),
                             (S.squeeze_path(target, u, 4.0, 0.1), (4.0, 15.0))):
        assert path(0.0) is path(1.0) and path(100.0) is path(0.0)
        pts = np.array([path(t) for t in np.arange(t_a - 0.5, t_b + 0.5, 1e-3)])
        assert np.abs(np.diff(pts, axis=0)).max() < 2e-3  # continuous (at most 0.78 m/s over 1 ms)
        assert np.min(pts @ -u) < np.max(pts @ -u) - 0.02  # and it does move in


def test_circle_scale_scales_the_motion_and_a_changed_amplitude_takes_effect():
    """``scale`` (and any later change of ``A``) moves the reference's deviation from Q_HOME in proportion: the
    detection study's 0.6x-amplitude run is not the identified 1x circle (it was, through cached coefficients)."""
    full, small = S.CircleTrajectory(1.0), S.CircleTrajectory(1.0, scale=0.6)
    changed = S.CircleTrajectory(1.0)
    changed.A = changed.A * 0.6
    t = np.array([0.7, 3.1, 12.0])
    for c in (small, changed):
        for tk in t:
            np.testing.assert_allclose(c(tk)[0] - S.Q_HOME, 0.6 * (full(tk)[0] - S.Q_HOME), rtol=0, atol=1e-15)
            np.testing.assert_allclose(c(tk)[1], 0.6 * full(tk)[1], rtol=0, atol=1e-15)
        np.testing.assert_allclose(c.sample(t)[0] - S.Q_HOME, 0.6 * (full.sample(t)[0] - S.Q_HOME), atol=1e-15)
    with pytest.raises(ValueError, match="finite numbers >= 0"):
        S.CircleTrajectory(1.0, scale=float("nan"))
