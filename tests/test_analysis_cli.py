import json
import math
import subprocess

import pytest

from nsomo_cosim import detector_model as DM
from nsomo_cosim.analysis.cli import main


@pytest.mark.slow
def test_verify_quick_writes_report(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["verify", "--out", str(out), "--quick", "--no-progress"]) == 0
    d = json.loads((out / "verdicts.json").read_text())["verdicts"]
    claims = {v["claim"] for v in d}
    assert {"theorem1_S_Sdot_nonpositive", "theorem2_reaching_time_bound", "theorem3_ultimate_bound",
            "sec322_nrl_no_chattering_discrete", "implicit_nsomo_reaches_zero", "implicit_nsomo_reaching_steps",
            "implicit_nsomo_invariant_set", "implicit_somo_finite_steps", "implicit_somo_rate_bound",
            "exact_nsomo_reaching_steps", "exact_nsomo_invariant_set", "implicit_nsomo_one_sample_later_linearised",
            "implicit_nsomo_delay_within_one_sample"} <= claims
    # the implicit updates' claims: the NRL's exact zero fails (with its corrected step bound), and so does "no more
    # than one sample later" (a jump through zero costs two), the rest hold
    for v in d:
        if v["claim"] == "implicit_nsomo_reaches_zero":
            assert not v["holds"] and v["corrected_holds"] and v["counterexample"]["p_tilde_1"] > 0
        elif v["claim"] == "implicit_nsomo_delay_within_one_sample":
            assert not v["holds"] and v["computed"] == 2.0 and v["counterexample"]["input"].startswith("jump")
        elif v["claim"].startswith(("implicit_", "exact_")):
            assert v["holds"], v
    for v in d:
        assert set(v) >= {"claim", "params", "claimed", "computed", "holds", "counterexample", "corrected_bound"}
    for f in ("report.md", "report.html", "theorem2_reaching_time.png"):
        assert (out / f).is_file()
    assert "find the claim false" in capsys.readouterr().out


@pytest.mark.slow
def test_bandwidth_report(tmp_path):
    out = tmp_path / "b"
    assert main(["bandwidth", "--out", str(out), "--t-final", "2"]) == 0
    d = json.loads((out / "bandwidth.json").read_text())
    assert abs(d["gm_bandwidth"][0]["continuous"] - 7.5) < 1e-6
    assert (out / "gm_bode.png").is_file() and (out / "report.html").is_file()


@pytest.mark.slow
def test_m0609_study_writes_report(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["m0609-study", "--out", str(out)]) == 0
    d = json.loads((out / "study.json").read_text())
    cal20 = next(c for c in d["calibration"] if c["calibration_s"] == 20)
    for k in ("GM", "NSOMO"):  # the README's calibration-length finding: 20 s suffice here
        assert cal20["calibrated"][k]["false_alarm_fraction"] < 0.005
        assert cal20["calibrated"][k]["pulses_detected"] == cal20["calibrated"][k]["pulses"]
    assert len(d["controller"]["thresholds_nm"]) == 6 and (out / "report.md").is_file()
    # the default calibration (refit) keeps the rest of the run under the 0.5 % budget after every calibration
    # length (short runs cover too little to refit: their thresholds stay the identified ones), and so does its
    # default margin in both halves (with 1.1 the second half -> first split raised 0.7-1.8 %)
    assert len(d["thresholds_both_logs_nm"]["NSOMO"]) == 6
    for c in d["calibration"]:
        for k, v in c["calibrated"].items():
            assert v["false_alarm_fraction"] < 0.005, (c["calibration_s"], k)
            if c["calibration_s"] == 5:
                assert v["thresholds_nm"] == d["thresholds_both_logs_nm"][k]
    for r in d["calibration_margin"]:
        if r["safety"] >= DM.REFIT_SAFETY:
            assert all(v["false_alarm_fraction"] < 0.005 for v in r["own"].values()), r["safety"]
    assert "calibrated on 20 s" in capsys.readouterr().out
    # the controller's residual follows the link-side torque sensor on the wrist joints (docs/detection.md)
    for log in d["controller"]["sources"].values():
        assert max(log["sensor_minus_model"][3:]) < -0.8


@pytest.mark.slow
def test_panda_sessions(tmp_path):
    """Simulated sessions of different friction and payload through identify / leave-one-out / calibrate."""
    from nsomo_cosim.analysis.panda_sessions import run_sessions

    st = run_sessions(tmp_path / "ps", t_final=20.0)  # 10 s sessions (under one circle period) leave 29 % (GM)
    for r in st["leave_one_session_out"]:
        for k in ("GM", "NSOMO"):
            v = r["observers"][k]
            assert v["false_alarm_fraction"] < 0.005 and v["pulses_detected"] == v["pulses"] >= 2, (r["left_out"], k)
    assert (tmp_path / "ps" / "s2_rough_1kg.csv").is_file() and (tmp_path / "ps" / "report.md").is_file()
    extras = json.loads((tmp_path / "ps" / "s2_rough_1kg.json").read_text())
    assert extras["payload"]["mass"] == 1.0


@pytest.mark.slow
def test_discretization_report_quick(tmp_path):
    from nsomo_cosim.analysis.discrete_maps import discrete_nsomo
    from nsomo_cosim.analysis.theorems import PAPER

    out = tmp_path / "d"
    assert main(["discretization", "--out", str(out), "--quick"]) == 0
    d = json.loads((out / "discretization.json").read_text())
    for rate in (100, 1000):
        st = d["step_test"][f"noise-free {rate} Hz"]
        for obs in ("SOMO", "NSOMO"):  # the implicit update removes the sample-alternating orbit at zero torque
            assert st[f"{obs} implicit"]["period2_amplitude_nm"] <= st[f"{obs} euler"]["period2_amplitude_nm"] / 10
        # the explicit NSOMO's orbit in the closed loop is the analytic period-2 orbit of the error map
        assert st["NSOMO euler"]["period2_amplitude_nm"] == pytest.approx(
            discrete_nsomo(1.0 / rate, PAPER)["analytic_period2_r"], rel=0.03)
    st = d["step_test"]["noise-free 100 Hz"]
    assert st["NSOMO implicit"]["chatter_p2p_nm"] <= st["NSOMO euler"]["chatter_p2p_nm"] / 10
    for b in d["gm_bandwidth"]:  # 'exact' has the pole of K/(s + K): exp(-K h)
        if b["discretization"] == "exact":
            assert b["pole_bandwidth_rad_s"] == pytest.approx(b["K"], rel=1e-12)
        if b["discretization"] == "euler" and b["K"] * 1e-3 * 1000 / b["rate_hz"] < 1:
            assert b["pole_bandwidth_rad_s"] == pytest.approx(-math.log(1 - b["K"] / b["rate_hz"]) * b["rate_hz"])
    assert (out / "report.md").is_file()


def test_run_backend_compiled(tmp_path, capsys):
    import numpy as np

    out = tmp_path / "sine"
    assert main(["run", "panda-sine", "--backend", "compiled", "--out", str(out), "--t-final", "2",
                 "--no-progress"]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["backend"] == "compiled"
    s = np.load(out / "signals.npz")
    assert np.ptp(s["plant.q"][:, 6]) > 0.05 and np.abs(s["plant.tau_ext"]).max() > 1.0  # it moved, the string pulled
    # paper-2dof on the compiled engine: tests/test_scenario_2dof.py (bit for bit, and its one-line refusal)


def test_the_core_commands_parse_alike_without_the_other_commands_modules():
    """For 'run' and 'scenarios' main builds only their parser (the other commands' modules are not imported): it
    gives the same arguments as the whole parser, and the whole one still lists every command."""
    import sys as _sys

    from nsomo_cosim.analysis.cli import CORE_COMMANDS, build_parser

    argv = ["run", "paper-2dof", "--seeds", "3", "--backend", "compiled", "--out", "x", "--overwrite"]
    whole, core = vars(build_parser().parse_args(argv)), vars(build_parser(only="run").parse_args(argv))
    assert whole == core and whole["seeds"] == 3
    assert vars(build_parser(only="scenarios").parse_args(["scenarios"])) == vars(build_parser().parse_args(
        ["scenarios"]))
    names = set(build_parser()._subparsers._group_actions[0].choices)
    assert set(CORE_COMMANDS) < names and {"offline", "bench", "robot-study", "verify"} <= names
    from nsomo_cosim.analysis.cli import COMMAND_MODULES

    # every other command is in the table, and its module's parser alone holds it, parsing as the whole one does
    assert names == set(CORE_COMMANDS) | set(COMMAND_MODULES) == {
        "run", "scenarios", "offline", "bench", "sweep", "fmu", "log", "verify", "bandwidth", "detect",
        "discretization", "isolability", "m0609-study", "panda-log", "panda-sessions", "ssp", "robot-study", "engines"}
    for cmd in COMMAND_MODULES:
        assert cmd in build_parser(only=cmd)._subparsers._group_actions[0].choices, cmd
    verify = ["verify", "--out", "x", "--quick"]
    assert vars(build_parser(only="verify").parse_args(verify)) == vars(build_parser().parse_args(verify))
    code = ("import sys; from nsomo_cosim.analysis.cli import build_parser; build_parser(only='run'); "
            "print(sorted(m for m in sys.modules if m.startswith('nsomo_cosim.analysis.') and "
            "m.split('.')[2] in ('bench', 'robot_study', 'ssp', 'discretization', 'sweep')))")
    out = subprocess.run([_sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
