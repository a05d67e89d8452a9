"""The robot study on a folder of logs: its protocol (leave one day out, same-day calibration on another
trajectory, leave one log out) checked against the detector-model functions called directly, and its manifest
refusals. The data: the packaged M0609 logs, each cut in two time halves written as two 'trajectories' of its
day (the UR10e's logs, which have real same-day pairs, are not shipped: their study is in docs/detection.md)."""

import gzip

import numpy as np
import pytest

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim.analysis import robot_study as RS
from nsomo_cosim.analysis.cli import main
from nsomo_cosim.resources import data_path

M0609 = data_path("doosan_m0609")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("robot")
    (d / "r.urdf").write_text((M0609 / "m0609.urdf").read_text())
    lines = []
    for day, name in (("2019-03-28", "free_joint"), ("2019-04-02", "free_random")):
        (d / f"extras_{name}.json").write_text((M0609 / f"extras_{name}.json").read_text())
        head, *rows = gzip.decompress((M0609 / f"{name}.csv.gz").read_bytes()).decode().splitlines()
        rows = rows[:4000]
        half = len(rows) // 2
        for part, chunk in (("a", rows[:half]), ("b", rows[half:])):
            (d / f"{name}_{part}.csv").write_text("\n".join([head, *chunk]) + "\n")
            lines += ["[[log]]", f'file = "{name}_{part}.csv"', f'day = "{day}"', f'extras = "extras_{name}.json"', ""]
    (d / "study.toml").write_text('robot = "m0609-halves"\nurdf = "r.urdf"\n\n' + "\n".join(lines))
    return d


@pytest.mark.slow
def test_the_study_follows_its_protocol(folder, tmp_path):
    r = RS.run_study(tmp_path / "o", data=folder, progress=False)
    assert {x["left_out_day"] for x in r["leave_one_day_out"]} == {"2019-03-28", "2019-04-02"}
    assert len(r["leave_one_day_out"]) == 4 and len(r["leave_one_log_out"]) == 4
    assert [(x["calibrated_on"], x["log"]) for x in r["calibration_same_day"]] == [
        ("free_joint_a.csv", "free_joint_b.csv"), ("free_joint_b.csv", "free_joint_a.csv"),
        ("free_random_a.csv", "free_random_b.csv"), ("free_random_b.csv", "free_random_a.csv")]
    # one check recomputed by hand from the detector-model functions
    _, urdf, logs = RS.load_manifest(folder / "study.toml", folder)
    S = {lg.name: DM.load_session(urdf, lg.path, lg.extras) for lg in logs}
    obs = DM.default_observers(r["sample_rate_hz"])
    m = DM.identify(urdf, [S["free_joint_a.csv"], S["free_joint_b.csv"]], obs, "fixed", 1.5, "m0609-halves")
    amp = DE.pulse_amplitude(m)
    row = r["calibration_same_day"][2]
    for label, kw in (("calibrated", {}), ("friction_floor_1", {"method": "friction"})):
        cal, _ = DM.calibrate(m, S["free_random_a.csv"], **kw)
        by_hand = DE.score_free_log(cal, S["free_random_b.csv"], amp)
        slow = DE.score_free_log(cal, S["free_random_b.csv"], amp, pulse_factor=1.0, rise_s=0.15)
        for k in obs:
            v = row[label][k]
            assert v["false_alarm_fraction"] == by_hand[k]["false_alarm_fraction"]
            assert v["median_delay_ms"] == pytest.approx(by_hand[k]["median_delay_ms"], nan_ok=True)
            assert v["slow_detected"] == slow[k]["pulses_detected"]
            assert v["slow_median_delay_ms"] == pytest.approx(slow[k]["median_delay_ms"], nan_ok=True)
            if label == "friction_floor_1":
                assert all(cal.thresholds[k].fixed >= m.thresholds[k].fixed)
    for x in r["calibration_same_day"]:  # the verdicts are what the figures say
        for label in RS.CALIBRATIONS:
            c, u = x[label], x["uncalibrated"]
            assert x[f"{label}_no_more_false_alarms"] == all(c[k]["false_alarm_fraction"] <=
                                                             u[k]["false_alarm_fraction"] for k in obs)
            assert x[f"{label}_not_worse"] == all(
                c[k]["false_alarm_fraction"] <= max(u[k]["false_alarm_fraction"], 0.005)
                and c[k]["slow_detected"] >= u[k]["slow_detected"]
                and not (u[k]["slow_median_delay_ms"] < c[k]["slow_median_delay_ms"] - 1.0) for k in obs)
    # deployment: identified on all four logs, calibrated on each, scored on the other three; one pair by hand
    assert len(r["deployment"]) == 12 and {x["calibrated_on"] for x in r["deployment"]} == set(S)
    m_all = DM.identify(urdf, [S[lg.name] for lg in logs], obs, "fixed", 1.5, "m0609-halves")
    amp_all = DE.pulse_amplitude(m_all)
    pair = ("free_random_a.csv", "free_joint_b.csv")
    row = next(x for x in r["deployment"] if (x["calibrated_on"], x["log"]) == pair)
    assert (row["day"], row["calibration_day"]) == ("2019-03-28", "2019-04-02")
    cal, _ = DM.calibrate(m_all, S["free_random_a.csv"])
    for label, model in (("uncalibrated", m_all), ("calibrated", cal)):
        slow = DE.score_free_log(model, S["free_joint_b.csv"], amp_all, pulse_factor=1.0, rise_s=0.15)
        for k in obs:
            assert row[label][k]["slow_detected"] == slow[k]["pulses_detected"]
            assert row[label][k]["false_alarm_fraction"] == DE.score_free_log(
                model, S["free_joint_b.csv"], amp_all)[k]["false_alarm_fraction"]
    for x in r["deployment"]:  # the guard: every slow pulse the identified model finds, found
        assert all(x["calibrated"][k]["slow_detected"] >= x["uncalibrated"][k]["slow_detected"] for k in obs)
    text = (tmp_path / "o" / "report.md").read_text()
    assert "Leave one day out" in text and "not worse in" in text
    assert "Deployment: identified on every log" in text and "| deployment, calibrated | GM |" in text


def test_without_data_it_runs_the_packaged_m0609(tmp_path, capsys):
    assert main(["robot-study", "--out", str(tmp_path / "m"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "leave one log out: worst false-alarm samples" in out


def test_manifests_are_checked(folder, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    for text, needle in (('urdf = "r.urdf"\n[[log]]\nfile = "nope.csv"\nday = "x"\n', "the log nope.csv is not in"),
                         ('urdf = "r.urdf"\nlog = 3\n', "at least one [[log]] table"),
                         ('urdf = "r.urdf"\n[[log]]\nfile = "free_joint_a.csv"\n', 'give file = "...", day'),
                         ('urdf = "r.urdf"\nbogus = 1\n[[log]]\nfile = "a"\nday = "b"\n', "unknown key(s) ['bogus']")):
        bad.write_text(text)
        assert main(["robot-study", "--data", str(folder), "--manifest", str(bad), "--out", str(tmp_path / "o")]) == 2
        assert needle in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["robot-study", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "matches none of the shipped manifests" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_observers_and_pulses_can_be_fixed_for_comparisons(folder, tmp_path, capsys):
    """--config picks the observers, --pulse-nm the pulses' amplitude: two studies of different observers then
    score the same pulses (the same onsets and sizes), which the default (the model's own thresholds) does not."""
    for name, text in (("gm.toml", "[GM]\nK = 25.0\n"), ("ns.toml", '[NSOMO]\ndiscretization = "implicit"\n')):
        (tmp_path / name).write_text(text)
    amp = "20,30,15,5,5,5"
    for name in ("gm.toml", "ns.toml"):
        assert main(["robot-study", "--data", str(folder), "--config", str(tmp_path / name), "--pulse-nm", amp,
                     "--out", str(tmp_path / name[:-5]), "--no-progress"]) == 0
    import json

    a, b = (json.loads((tmp_path / k / "study.json").read_text()) for k in ("gm", "ns"))
    assert list(a["observers"]) == ["GM"] and b["observers"]["NSOMO"]["discretization"] == "implicit"
    assert a["pulse_reference_nm"] == b["pulse_reference_nm"] == [20.0, 30.0, 15.0, 5.0, 5.0, 5.0]
    pulses = {x["log"]: x["observers"] for x in a["leave_one_log_out"]}
    assert all(v["GM"]["pulses"].endswith("/12") for v in pulses.values())
    capsys.readouterr()
    assert main(["robot-study", "--data", str(folder), "--pulse-nm", "1,2", "--out", str(tmp_path / "x"),
                 "--no-progress"]) == 2
    assert "2 amplitudes for a robot of 6 joints" in capsys.readouterr().err


def test_identify_keeps_no_cancelling_friction_fit(folder):
    """20 s of free_joint move some joints too little to separate their friction features: least squares fitted
    cancelling terms there (6.6e4 N·m per unit on joint 6 before this rule; NSOMO then diverged on the other day's
    log). identify keeps only the scale and offset on such a joint, says so, and no friction term of the model
    exceeds twice the joint's largest torque (implausible_terms, computed here on the same samples); calibrated on
    that run, detection on the other day runs."""
    from nsomo_cosim.drive_model import OFFSET, implausible_terms

    _, urdf, logs = RS.load_manifest(folder / "study.toml", folder)
    S = {lg.name: lg.load(urdf) for lg in logs}
    run = S["free_joint_b.csv"]
    m = DM.identify(urdf, [run], DM.default_observers(100.0), "fixed", 1.5)
    flagged = [j for j in range(6) if m.drive.fit[f"joint{j + 1}"]["friction_implausible"]]
    assert flagged  # the rule acted on this run
    assert not implausible_terms(m.drive, run.log.dq, run.g, run.log.tau).any()
    for j in flagged:  # only the offset is left among the friction features
        assert not np.delete(m.drive.coef[j], OFFSET).any()
    base = DM.identify(urdf, [S["free_joint_a.csv"], run], DM.default_observers(100.0), "fixed", 1.5)
    cal, _ = DM.calibrate(base, run, min_coverage=0.0)
    for k, r in DM.detect(cal, S["free_random_a.csv"])["residuals"].items():
        assert np.all(np.isfinite(r)), k


def test_slices_of_one_log_make_a_study(tmp_path, capsys):
    """The packaged Panda log cut in three slices of one day: the same-day check identifies on the third slice;
    the slices' sample counts add up to the log's; bad slices are refused in one line."""
    r = RS.run_study(tmp_path / "p", robot="panda_gaz2019", progress=False)
    assert not r["leave_one_day_out"] and len(r["calibration_same_day"]) == 6 and len(r["leave_one_log_out"]) == 3
    assert r["source"] == "--robot panda_gaz2019"
    assert "robot-study --robot panda_gaz2019" in (tmp_path / "p" / "report.md").read_text()
    from nsomo_cosim.plants.panda.gaz_log import load_gaz_log

    folder, manifest = RS._packaged_folder("panda_gaz2019", tmp_path)
    _, urdf, logs = RS.load_manifest(manifest, folder)
    assert sum(lg.load(urdf).t.size for lg in logs) == load_gaz_log().t.size
    bad = tmp_path / "bad.toml"
    for cut in ("start_s = 5.0\nend_s = 2.0", "start_s = -1", 'start_s = "x"'):
        bad.write_text(f'urdf = "panda_gaz2019.urdf"\n[[log]]\nfile = "panda_log.csv"\nday = "d"\n{cut}\n'
                       '[[log]]\nfile = "panda_log.csv"\nday = "d"\n')
        assert main(["robot-study", "--data", str(folder), "--manifest", str(bad), "--out", str(tmp_path / "x")]) == 2
        assert "start_s and end_s must be numbers" in capsys.readouterr().err
    bad.write_text('urdf = "panda_gaz2019.urdf"\n' + '[[log]]\nfile = "panda_log.csv"\nday = "d"\n' * 2)
    assert main(["robot-study", "--data", str(folder), "--manifest", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "listed twice" in capsys.readouterr().err


def test_not_worse_is_the_budget_rule():
    """A calibration is not worse where no observer has more false-alarm samples than uncalibrated or the 0.5 %
    budget, and it finds every slow pulse the uncalibrated detector finds, none more than 1 ms later (closed
    cases, pulse by pulse: NaN is a missed pulse)."""
    nan = float("nan")
    u = {"GM": {"false_alarm_fraction": 0.0, "slow_delay_ms": [100.0, 100.0, nan]}}

    def cal(fa=0.0, delays=(100.0, 100.0, nan)):
        return {"GM": {"false_alarm_fraction": fa, "slow_delay_ms": list(delays)}}

    assert RS.not_worse(cal(0.004), u) and RS.not_worse(cal(0.005), u)
    assert not RS.not_worse(cal(0.006), u)
    assert RS.not_worse(cal(0.02), {"GM": {**u["GM"], "false_alarm_fraction": 0.03}})  # fewer than uncalibrated
    assert not RS.not_worse(cal(delays=(100.0, nan, nan)), u)  # a pulse the uncalibrated detector finds, missed
    assert RS.not_worse(cal(delays=(100.0, 100.0, 300.0)), u)  # one more found, late: its median rises, not worse
    assert RS.not_worse(cal(delays=(101.0, 60.0, nan)), u) and not RS.not_worse(cal(delays=(101.5, 60.0, nan)), u)
    assert RS.not_worse(cal(delays=(nan, nan, 120.0)), {"GM": {**u["GM"], "slow_delay_ms": [nan, nan, nan]}})


@pytest.mark.slow
def test_the_study_takes_the_threshold_rule_and_safety(folder, tmp_path):
    """--rule tvdt --safety 1.8: every identification uses them; a left-out day's scores equal the
    detector-model functions called directly with that rule."""
    r = RS.run_study(tmp_path / "t", data=folder, progress=False, rule="tvdt", safety=1.8)
    assert (r["rule"], r["safety"]) == ("tvdt", 1.8)
    assert "tvdt rule, safety 1.8" in (tmp_path / "t" / "report.md").read_text()
    _, urdf, logs = RS.load_manifest(folder / "study.toml", folder)
    S = {lg.name: DM.load_session(urdf, lg.path, lg.extras) for lg in logs}
    m = DM.identify(urdf, [S["free_random_a.csv"], S["free_random_b.csv"]], DM.default_observers(r["sample_rate_hz"]),
                    "tvdt", 1.8, "m0609-halves")
    assert all(T.rule == "tvdt" for T in m.thresholds.values())
    by_hand = DE.score_free_log(m, S["free_joint_a.csv"], DE.pulse_amplitude(m))
    (row,) = [x for x in r["leave_one_day_out"] if x["log"] == "free_joint_a.csv"]
    for k, v in by_hand.items():
        assert row["observers"][k]["false_alarm_fraction"] == v["false_alarm_fraction"]
        assert row["observers"][k]["pulses"] == f"{v['pulses_detected']}/{v['pulses']}"


def test_the_study_refuses_an_unknown_rule_or_safety(tmp_path):
    with pytest.raises(Exception, match="--rule: threshold rule must be 'fixed' or 'tvdt', got 'max'"):
        RS.run_study(tmp_path / "x", robot="doosan_m0609", rule="max", progress=False)
    with pytest.raises(Exception, match="--safety"):
        RS.run_study(tmp_path / "y", robot="doosan_m0609", safety=-1.0, progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


@pytest.mark.slow
def test_select_rule_follows_its_rule_on_the_groups_left_out(folder):
    """select_rule's figures are the leave-one-day-out scores of both rules computed directly, its choice is the
    docstring's rule on them, and its model carries the chosen rule's thresholds; one group gives fixed."""
    _, urdf, logs = RS.load_manifest(folder / "study.toml", folder)
    S = [DM.load_session(urdf, lg.path, lg.extras) for lg in logs]
    days = [lg.day for lg in logs]
    obs = DM.default_observers(100.0)
    model, rep = DE.select_rule(urdf, S, days, obs, 1.5, "r")
    by_rule = {}
    for r in ("fixed", "tvdt"):
        worst, found, n = {k: 0.0 for k in obs}, {k: 0 for k in obs}, {k: 0 for k in obs}
        for d in dict.fromkeys(days):
            train = [s for s, g in zip(S, days, strict=True) if g != d]
            fixed = DM.identify(urdf, train, obs, "fixed", 1.5, "r")
            m = fixed if r == "fixed" else DM.identify(urdf, train, obs, r, 1.5, "r")
            for s in [s for s, g in zip(S, days, strict=True) if g == d]:
                sc = DE.score_free_log(m, s, DE.pulse_amplitude(fixed), pulse_factor=1.0, rise_s=0.15)
                for k in obs:
                    worst[k] = max(worst[k], sc[k]["false_alarm_fraction"])
                    found[k] += sc[k]["pulses_detected"]
                    n[k] += sc[k]["pulses"]
        by_rule[r] = (worst, found, n)
    every = {r: DM.identify(urdf, S, obs, r, 1.5, "r") for r in ("fixed", "tvdt")}
    # these 20-s halves leave every rule over the 0.5 % budget across days; a budget of 1 lets the other tests decide
    loose, rep_loose = DE.select_rule(urdf, S, days, obs, 1.5, "r", budget=1.0)
    chosen = set()
    for budget, mod, rp in ((0.005, model, rep), (1.0, loose, rep_loose)):
        for k in obs:
            for r in ("fixed", "tvdt"):
                assert rp[k][r]["worst_false_alarm_fraction"] == by_rule[r][0][k]
                assert (rp[k][r]["detected"], rp[k][r]["pulses"]) == (by_rule[r][1][k], by_rule[r][2][k])
            f, t = rp[k]["fixed"], rp[k]["tvdt"]
            take = (t["worst_false_alarm_fraction"] <= budget and t["detected"] >= f["detected"]
                    and not t["median_delay_ms"] > f["median_delay_ms"])
            assert rp[k]["rule"] == ("tvdt" if take else "fixed")
            assert mod.thresholds[k].rule == rp[k]["rule"]
            assert np.array_equal(mod.thresholds[k].half_width(), every[rp[k]["rule"]].thresholds[k].half_width())
            chosen.add(rp[k]["rule"])
    assert chosen == {"fixed", "tvdt"}  # both branches of the choice are taken
    one, why = DE.select_rule(urdf, S[:2], ["d", "d"], obs, 1.5, "r")
    assert all(T.rule == "fixed" for T in one.thresholds.values()) and all(v["rule"] == "fixed" for v in why.values())
    with pytest.raises(Exception, match="2 group labels for 4 sessions"):
        DE.select_rule(urdf, S, days[:2], obs, 1.5, "r")


@pytest.mark.slow
def test_the_study_can_choose_nsomos_update_in_every_identification(tmp_path):
    """--nsomo-discretization auto: each identification chooses from its own logs, grouped by day; one training day
    keeps the given update, the deployment identification (both days) takes select_discretization's choice on them,
    and the report says how to regenerate it."""
    r = RS.run_study(tmp_path / "n", robot="doosan_m0609", progress=False, nsomo_discretization="auto")
    sel = {tuple(x["identified_on"]): x["nsomo_discretization"] for x in r["rule_selections"]}
    _, urdf, logs = RS.load_manifest(RS.MANIFESTS / "m0609.toml", M0609)
    S = [DM.load_session(urdf, lg.path, lg.extras) for lg in logs]
    _, rep = DE.select_discretization(urdf, S, [lg.day for lg in logs], DM.default_observers(100.0), "fixed", 1.5,
                                      r["robot"])
    assert sel[tuple(lg.name for lg in logs)] == rep["choice"]
    assert all(v == "implicit" for k, v in sel.items() if len(k) == 1)
    assert r["observers"]["NSOMO"]["discretization"] == "implicit"  # the given one; the choices are per model
    assert "--nsomo-discretization auto" in (tmp_path / "n" / "report.md").read_text()
    with pytest.raises(ValueError, match="--nsomo-discretization takes auto"):
        RS.run_study(tmp_path / "x", robot="doosan_m0609", progress=False, nsomo_discretization="euler")
