"""The Panda on MuJoCo beside PyBullet: the same free motion (a second engine's integration of the same URDF), the
one-step ground-truth identity and MuJoCo's own constraint force as a second reading of it, a short contact scenario
on both engines, and the refusals."""

import json

import numpy as np
import pytest

from nsomo_cosim.analysis import panda_scenarios as S
from nsomo_cosim.plants.panda.gaz_log import gaz_dir
from nsomo_cosim.plants.panda.mujoco_plant import MujocoPandaPlant
from nsomo_cosim.plants.panda.plant import ContactObject
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf

mujoco = pytest.importorskip("mujoco")  # in the [test] extra: .ci/run fails on a skip


@pytest.fixture(scope="module")
def params():
    return load_parameters(gaz_dir() / "parameters.json")


def test_free_motion_is_the_same_on_both_engines(tmp_path):
    """Both engines step semi-implicit Euler on the same URDF: with the scenario's controller, friction, model error
    and sensor noise (the same seed) the joint angles agree to round-off (measured 7.5e-16 rad over 2 s)."""
    res = {}
    for eng in S.ENGINES:
        m, _ = S.build("t", tmp_path, trajectory=S.CircleTrajectory(1.0), engine=eng)
        res[eng] = m.run(2.0, record=["plant.q", "gm.tau_ext"], progress=False)
    assert np.ptp(res["pybullet"]["plant.q"], axis=0).max() > 0.3  # the arm moved
    assert np.abs(res["pybullet"]["plant.q"] - res["mujoco"]["plant.q"]).max() < 1e-12
    assert np.abs(res["pybullet"]["gm.tau_ext"] - res["mujoco"]["gm.tau_ext"]).max() < 1e-9


def test_mujoco_ground_truth_is_what_mujoco_applied(panda_contact_run):
    """A ball pressed into the arm: the step identity M (v+ - v)/h = tau_link - c + tau_ext holds to round-off with
    the ground truth Σ J^T F (Pinocchio's Jacobians at MuJoCo's contact points), which equals MuJoCo's own
    qfrc_constraint; the momentum form holds to O(h) at contact onsets, as on Bullet."""
    disc, mom, ext, gap = panda_contact_run(MujocoPandaPlant)
    assert np.abs(ext).max() > 1.0
    assert np.abs(disc).max() < 1e-6
    assert np.abs(gap).max() < 1e-9
    assert np.abs(mom).max() < 5e-3


def test_a_short_impact_on_both_engines(tmp_path):
    """panda-impact up to just after its first strike (8.9 s) on each engine: the contact is on link 4 on both,
    every observer's residual answers it, and the result says which engine ran."""
    from nsomo_cosim.analysis.scenarios import run_scenario

    for eng in S.ENGINES:
        run_scenario("panda-impact", tmp_path / eng, t_final=9.6, progress=False, engine=eng)
        m = json.loads((tmp_path / eng / "metrics.json").read_text())
        assert m["config"]["engine"] == eng
        assert 100 < m["peak_contact_force_n"] < 1000  # the cushion's holder gives way at 500 N on both
        for k in ("GM", "SOMO", "NSOMO"):
            assert 0 <= m[k]["delay_s"]["joint2"] < 0.5
    sig = np.load(tmp_path / "mujoco" / "signals.npz")
    assert np.abs(sig["plant.tau_ext"]).max() > 10.0


def test_engine_refusals(tmp_path, params, capsys):
    from nsomo_cosim.analysis.cli import main

    with pytest.raises(ValueError, match="compiled Panda loop runs on Bullet"):
        S.build("t", tmp_path, engine="mujoco", backend="compiled")
    with pytest.raises(ValueError, match="--engine must be one of"):
        S.build("t", tmp_path, engine="ode")
    assert main(["run", "paper-2dof", "--engine", "mujoco", "--out", str(tmp_path / "x")]) == 2
    assert "has no Panda" in capsys.readouterr().err and not (tmp_path / "x").exists()
    path = write_urdf(tmp_path / "p.urdf", params, collision="mesh")
    with pytest.raises(ValueError, match="q0 must have 7"):
        MujocoPandaPlant("p", path, np.zeros(6))
    inside = ContactObject("inside", "sphere", 0.1, path=lambda t: (0.0, 0.0, 0.3))
    with pytest.raises(ValueError, match="touches the robot at the start"):
        MujocoPandaPlant("p", path, S.Q_HOME, objects=[inside]).setup(0.0)


@pytest.mark.slow
def test_the_engines_report(tmp_path, capsys):
    """``nsomo-cosim engines`` with short contact runs: both engines' figures are written, MuJoCo's two readings of
    the ground truth agree, and each claim's verdict is what the detection figures say (recomputed here)."""
    from nsomo_cosim.analysis.cli import main
    from nsomo_cosim.analysis.engines import claims

    assert main(["engines", "--out", str(tmp_path / "e"), "--t-final", "10", "--no-progress"]) == 0
    r = json.loads((tmp_path / "e" / "engines.json").read_text())
    assert r["free_motion"]["max_joint_angle_difference_rad"] < 1e-7
    for per in r["contact"].values():
        assert set(per) == {"pybullet", "mujoco"}
        assert per["mujoco"]["max_truth_minus_qfrc_constraint_nm"] < 1e-9
    for claim, a, b in claims(r):
        if "detected by every observer" in claim:
            name = claim.split(":")[0]
            for eng, got in (("pybullet", a), ("mujoco", b)):
                d = r["detection"][eng]
                assert got == all(d[o]["collision"][name]["detected"] == d[o]["collision"][name]["events"]
                                  for o in ("GM", "SOMO", "NSOMO"))
    text = (tmp_path / "e" / "report.md").read_text()
    assert "Which claims hold on both engines" in text and (tmp_path / "e" / "detect-mujoco" / "metrics.json").is_file()
    assert "panda-impact: every contact detected" in capsys.readouterr().out
