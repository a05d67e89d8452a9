"""verify for the user's own observers: each verdict against an independent simulation of the discrete update
(the error map iterated by hand, or nsomo_cosim.analysis.theorems' map), at the user's rate."""

import math

import numpy as np
import pytest

from nsomo_cosim import detector_model as DM
from nsomo_cosim.analysis import discrete_maps as dm
from nsomo_cosim.analysis import theorems as th
from nsomo_cosim.analysis.cli import main
from nsomo_cosim.analysis.verify_model import check_observers, one_line
from nsomo_cosim.resources import data_path

H = 0.01  # 100 Hz


def _by_claim(verdicts, claim, obs=None):
    return [v for v in verdicts if v["claim"] == claim and (obs is None or v["observer"] == obs)]


@pytest.mark.parametrize("K, stable", [(250.0, False), (25.0, True), (199.0, True), (201.0, False)])
def test_gm_stability_at_the_users_rate(K, stable):
    (v,) = _by_claim(check_observers({"GM": DM.GMParams(K=K)}, H, 1, {"GM": [5.0]}), "stability")
    assert v["holds"] is stable and v["computed"] == pytest.approx(H * K) and v["margin"] == pytest.approx(2 - H * K)
    e = 1.0
    for _ in range(200):  # the explicit GM error map by hand: e+ = (1 - h K) e
        e *= 1 - H * K
    assert (abs(e) < 1.0) is stable


@pytest.mark.parametrize("k, stable", [(57.0, True), (63.0, False)])  # h k (1 + k2) / mu = 1.9 and 2.1
def test_nsomo_stability_just_inside_and_outside_its_bound(k, stable):
    (v,) = _by_claim(check_observers({"NSOMO": DM.NSOMOParams(k=k)}, H, 1, {"NSOMO": [5.0]}), "stability")
    assert v["holds"] is stable and v["computed"] == pytest.approx(H * k * 2 / 0.6)
    # the NRL error map x+ = x - h phi(x) from an error of 1 N·m·s (analysis/theorems.py, not the observer's)
    d = dm.discrete_nsomo(H, th.NRLParams(k=k), tau_ext=0.0, x0=np.array([1.0]), n_iter=4000)
    assert (d["largest_converging_x0"] == 1.0) is stable


def test_step_answer_band_and_sensitivity_against_independent_maps():
    v = check_observers({"GM": DM.GMParams(K=25.0), "NSOMO": DM.NSOMOParams()}, H, 2, {"GM": [5.0, 2.0],
                                                                                    "NSOMO": [5.0, 2.0]})
    for r in _by_claim(v, "step_reaching", "GM"):  # r_k = D (1 - (1 - hK)^k): first k within 5 % of D
        assert r["samples"] == math.ceil(math.log(0.05) / math.log(1 - H * 25.0)) and r["holds"]
    band = dm.discrete_nsomo(H, th.PAPER, tau_ext=0.0, x0=np.array([1.0]), n_iter=4000)["band_r"]
    for c in _by_claim(v, "chatter_band", "NSOMO"):  # the observer's period-2 orbit is the error map's
        assert c["computed"] == pytest.approx(band, rel=1e-9) and c["holds"]
    for s in _by_claim(v, "smallest_detectable_torque", "NSOMO"):
        assert s["claimed"] == pytest.approx(s["params"]["threshold_nm"] + band, rel=1e-9) and s["holds"]
    for d in _by_claim(v, "disturbance_bound", "NSOMO"):  # corrected Theorem 3 holds; the root solves phi = D
        p = th.PAPER
        assert d["holds"] and abs(p.phi(d["computed"]) - d["params"]["step_nm"]) < 1e-9 * d["params"]["step_nm"]
    assert "every update stable" in one_line(v)


def test_verify_config_and_model_on_the_command_line(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[GM]\nK = 250.0\n")
    assert main(["verify", "--config", str(cfg), "--rate", "100", "--out", str(tmp_path / "v1")]) == 0
    assert "UNSTABLE at this rate for GM j1" in capsys.readouterr().out
    assert main(["verify", "--config", str(cfg), "--out", str(tmp_path / "v2")]) == 2
    assert "needs --rate" in capsys.readouterr().err
    M = data_path("doosan_m0609")
    assert main(["offline", "identify", "--urdf", str(M / "m0609.urdf"), "--log", str(M / "free_random.csv.gz"),
                 "--extras", str(M / "extras_free_random.json"), "--out", str(tmp_path / "m")]) == 0
    assert "theory check:" in capsys.readouterr().out  # identify prints the outcome for the model it wrote
    assert main(["verify", "--model", str(tmp_path / "m"), "--out", str(tmp_path / "v3")]) == 0
    import json

    v = json.loads((tmp_path / "v3" / "verdicts.json").read_text())
    assert v["sample_rate_hz"] == pytest.approx(100.0, rel=0.05)
    got = {(x["observer"], x["joint"], x["claim"]) for x in v["verdicts"]}
    for obs in ("GM", "SOMO", "NSOMO"):
        for j in range(1, 7):
            for claim in ("stability", "step_reaching", "chatter_band", "smallest_detectable_torque"):
                assert (obs, j, claim) in got
    assert all({"claim", "params", "claimed", "computed", "holds", "counterexample", "corrected_bound", "method",
                "tolerance"} <= set(x) for x in v["verdicts"])


@pytest.mark.parametrize("text, extra, needle", [
    ("[GM]\nK = [1.0, 2.0, 3.0]\n[NSOMO]\nk = [1.0, 2.0]\n", [], "one entry or n; got lists of [1, 2, 3]"),
    ("[GM]\nK = 25.0\n", ["--step", "1e300"], "--step must be a torque in (0, 1e+06] N·m"),
    ("[GM]\nK = 25.0\n", ["--step", "nan"], "--step must be a torque"),
    ("[GM]\nK = 25.0\n", ["--rate", "0"], "the sample rate must be in [1, 1e6] Hz"),
])
def test_bad_verify_inputs_are_one_line(tmp_path, capsys, text, extra, needle):
    cfg = tmp_path / "o.toml"
    cfg.write_text(text)
    rate = [] if "--rate" in extra else ["--rate", "100"]
    assert main(["verify", "--config", str(cfg), *rate, *extra, "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "v").exists()


def test_per_joint_gains_are_judged_joint_by_joint():
    """NSOMO with a different k on each joint: each joint's verdicts use its own gain (the stability bound and
    the Theorem-3 root of joint 2 are those of k = 63, joint 1's of k = 15)."""
    v = check_observers({"NSOMO": DM.NSOMOParams(k=[15.0, 63.0])}, H, 2, {"NSOMO": [5.0, 5.0]})
    st = {x["joint"]: x for x in _by_claim(v, "stability")}
    assert st[1]["holds"] and not st[2]["holds"] and st[2]["computed"] == pytest.approx(H * 63.0 * 2 / 0.6)
    (d,) = _by_claim(v, "disturbance_bound")  # joint 2 is unstable: only joint 1 is judged further
    assert d["joint"] == 1 and abs(th.PAPER.phi(d["computed"]) - 10.0) < 1e-9
