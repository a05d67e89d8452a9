"""Drive model, saved detector model and the offline identify / calibrate / detect commands."""

import dataclasses
import gzip
import json

import numpy as np
import pytest

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim.analysis.cli import main
from nsomo_cosim.drive_model import DriveModel, calibrate_drive_model, drive_features, identify_drive_model
from nsomo_cosim.resources import data_path

M0609 = data_path("doosan_m0609")


def _synthetic(seed, level=1.0, offset=0.0, N=4000, n=3):
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 0.01
    dq = np.sin(np.outer(t, [0.7, 1.1, 1.9]) + rng.uniform(0, 6, n)) * [1.0, 0.8, 0.5]
    ID = 30 * np.sin(np.outer(t, [0.3, 0.5, 0.9])) + 5 * rng.normal(size=(N, n))
    g = 20 * np.cos(np.outer(t, [0.2, 0.4, 0.6])) + 25
    return ID, g, dq


A_TRUE = np.array([1.0, 1.2, 0.7])
C_TRUE = np.array([[8.0, 6.0, 3.0, 2.0, 0.5, 0.0], [12.0, 15.0, 5.0, 4.0, -1.0, 0.05], [2.0, 2.5, 1.0, 1.5, 0.2, 0.02]])


def _tau(ID, g, dq, level=1.0, offset=0.0, noise=0.0, seed=0):
    m = DriveModel(A_TRUE, C_TRUE, 0.02, level=level, offset=offset)
    return m.scale * ID + m.measured_friction(dq, g) + noise * np.random.default_rng(seed).normal(size=ID.shape)


def test_drive_model_recovers_scale_and_friction():
    """Noise-free data from a known model: least squares returns it (a closed form check)."""
    ID, g, dq = _synthetic(0)
    m = identify_drive_model([(ID, g, dq, _tau(ID, g, dq))], load_min_nm=5.0)
    np.testing.assert_allclose(m.scale, A_TRUE, rtol=1e-9)
    np.testing.assert_allclose(m.coef, C_TRUE, rtol=1e-7, atol=1e-8)
    tau, rho = m.observer_inputs(_tau(ID, g, dq), dq, g)
    np.testing.assert_allclose(tau - rho, ID, atol=1e-8)  # what the observers see: the rigid-body torque


def test_load_term_left_out_where_the_load_never_varies():
    ID, g, dq = _synthetic(1)
    g[:, 0] = 1e-3  # joint 1 carries no gravity load: its load feature would only extrapolate
    m = identify_drive_model([(ID, g, dq, _tau(ID, g, dq))], load_min_nm=5.0)
    assert m.fit["joint1"]["load_term"] is False and m.coef[0, -1] == 0.0
    assert m.fit["joint2"]["load_term"] is True


def test_calibration_recovers_a_new_friction_level_and_offset():
    ID, g, dq = _synthetic(2)
    m = identify_drive_model([(ID, g, dq, _tau(ID, g, dq))])
    ID2, g2, dq2 = _synthetic(3, N=2000)
    c = calibrate_drive_model(m, ID2, g2, dq2, _tau(ID2, g2, dq2, level=1.4, offset=[0.5, -2.0, 0.1]))
    np.testing.assert_allclose(c.level, 1.4, rtol=1e-7)
    np.testing.assert_allclose(c.offset, [0.5, -2.0, 0.1], atol=1e-7)
    np.testing.assert_array_equal(c.scale, m.scale)


@pytest.mark.parametrize("kw, match", [
    ({"scale": [1.0, -1.0]}, "torque sign"),
    ({"coef": np.zeros((2, 5))}, "coef finite"),
    ({"eps": 0.0}, "eps"),
])
def test_bad_drive_models_named(kw, match):
    args = {"scale": [1.0, 1.0], "coef": np.zeros((2, 6)), "eps": 0.02} | kw
    with pytest.raises(ValueError, match=match):
        DriveModel(**args)


def test_smooth_sign_has_no_chatter_at_rest():
    phi = drive_features(np.array([[1e-5], [-1e-5]]), np.zeros((2, 1)), 0.02)
    assert np.abs(phi[:, 0, 2] - phi[:, 0, 3]).max() < 1e-3  # |tanh| of a 10 µrad/s jitter, not ±1


@pytest.fixture(scope="module")
def m0609():
    return M0609 / "m0609.urdf", [DM.load_session(M0609 / "m0609.urdf", M0609 / f"{n}.csv.gz",
                                                  M0609 / f"extras_{n}.json") for n in ("free_joint", "free_random")]


def test_m0609_leave_one_session_out(m0609):
    """The acceptance criterion on the real logs: thresholds from one session, < 0.5 % false-alarm samples on the
    other, synthetic pulses (2 x the largest threshold) detected; measured delays 22-33 ms median."""
    urdf, S = m0609
    loo = DE.leave_one_out(urdf, S, DM.default_observers(100.0), rule="fixed", safety=1.5)
    for rec in loo:
        for k in ("GM", "NSOMO"):
            v = rec["observers"][k]
            assert v["false_alarm_fraction"] < 0.005, (rec["left_out"], k, v)
            assert v["pulses_detected"] == v["pulses"] == 12 and v["median_delay_ms"] <= 40, (rec["left_out"], k, v)
    # the same pulses on a detector that never flags: the metric counts them as missed
    assert DE.synthetic_pulses(S[1].t, np.ones(6))[1].any()


def test_model_round_trip_and_refusals(m0609, tmp_path):
    urdf, S = m0609
    m = DM.identify(urdf, S, {"NSOMO": DM.default_observers(100.0)["NSOMO"]}, "tvdt", 1.5, "doosan_m0609")
    m.save(tmp_path, urdf)
    m2 = DM.DetectorModel.load(tmp_path)
    a, b = DM.detect(m, S[1]), DM.detect(m2, S[1])
    np.testing.assert_array_equal(a["flags"]["NSOMO"], b["flags"]["NSOMO"])
    np.testing.assert_allclose(a["residuals"]["NSOMO"], b["residuals"]["NSOMO"], atol=1e-12)
    assert m2.provenance["logs"][0]["sha256"] == DM._sha256(M0609 / "free_joint.csv.gz")
    from nsomo_cosim.plants.two_link import two_link_urdf

    other = tmp_path / "arm.urdf"
    other.write_text(two_link_urdf())
    with pytest.raises(ValueError, match="detector model is for joints"):
        m2.check_robot(other)
    (tmp_path / "model.json").write_text("{}")
    with pytest.raises(ValueError, match="not a"):
        DM.DetectorModel.load(tmp_path)


@pytest.mark.parametrize("tamper, needle", [
    (lambda d: d.pop("robot"), "missing key 'robot'"),
    (lambda d: d["thresholds"]["NSOMO"].update(safety=-1), "safety factor must be a finite number >= 1"),
    (lambda d: d["thresholds"]["NSOMO"].update(fixed_nm=[1.0, 2.0]), "2 fixed thresholds for 6 joints"),
    (lambda d: d["thresholds"]["NSOMO"].update(fixed_nm=[0.0] * 6), "finite values > 0"),
    (lambda d: d["thresholds"]["NSOMO"].update(fixed_nm=[float("nan")] * 6), "finite values > 0"),
    (lambda d: d["thresholds"]["NSOMO"].update(rule="magic"), "rule must be 'fixed' or 'tvdt', got 'magic'"),
    (lambda d: d["thresholds"].update(FOO=d["thresholds"]["NSOMO"]), "'FOO', an observer the model does not have"),
    (lambda d: d.update(joint_names="abc"), "joint_names must be a list of names"),
    (lambda d: d.update(observers=[1, 2]), "malformed"),
])
def test_a_tampered_model_is_refused_with_the_file_and_the_fault(m0609, tmp_path, tamper, needle):
    """An edited model.json gives one ValueError naming it and what is wrong (it was a KeyError, or a model whose
    negative safety or zero thresholds flagged every sample)."""
    urdf, S = m0609
    m = DM.identify(urdf, S, {"NSOMO": DM.default_observers(100.0)["NSOMO"]}, "fixed", 1.5, "doosan_m0609")
    m.save(tmp_path, urdf)
    d = json.loads((tmp_path / "model.json").read_text())
    tamper(d)
    (tmp_path / "model.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="model.json") as err:
        DM.DetectorModel.load(tmp_path)
    assert needle in str(err.value)


def test_observer_config_validated(tmp_path):
    f = tmp_path / "o.toml"
    f.write_text("[GM]\nK = 30\n[NSOMO]\nk = 20.0\n")
    obs = DM.load_observer_config(f)
    assert set(obs) == {"GM", "NSOMO"} and float(obs["GM"].K) == 30
    for text, match in (("[GM]\nK = true\n", "must be a number"), ("[XX]\nK = 1\n", "tables must be"),
                        ("[GM]\nKK = 1\n", "takes keys"), ("[GM]\nK = -1\n", "K")):
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            DM.load_observer_config(f)


@pytest.mark.slow
def test_offline_identify_calibrate_detect_cli(tmp_path, capsys):
    u = str(M0609 / "m0609.urdf")
    logs = []
    for n in ("free_joint", "free_random"):
        logs += ["--log", str(M0609 / f"{n}.csv.gz"), "--extras", str(M0609 / f"extras_{n}.json")]
    assert main(["offline", "identify", "--urdf", u, *logs, "--out", str(tmp_path / "m")]) == 0
    assert "warning" not in capsys.readouterr().err  # leave-one-log-out false alarms under 0.5 %
    # without the extras (armature, payload) the sessions do not transfer, and identify says so
    bare = [x for x in logs if not x.endswith(".json") and x != "--extras"]
    assert main(["offline", "identify", "--urdf", u, *bare, "--out", str(tmp_path / "bare")]) == 0
    err = capsys.readouterr().err
    assert "warning: thresholds from the other logs raise false alarms on" in err and "--extras" in err
    d = json.loads((tmp_path / "m" / "model.json").read_text())
    assert d["provenance"]["leave_one_log_out"] and d["thresholds"]["GM"]["rule"] == "fixed"
    fr = ["--log", str(M0609 / "free_random.csv.gz"), "--extras", str(M0609 / "extras_free_random.json")]
    assert main(["offline", "calibrate", "--model", str(tmp_path / "m"), *fr, "--out", str(tmp_path / "m2")]) == 0
    assert main(["offline", "detect", "--model", str(tmp_path / "m2"), *fr, "--out", str(tmp_path / "d")]) == 0
    head = (tmp_path / "d" / "flags.csv").read_text().splitlines()[0].split(",")
    assert head[:4] == ["t", "GM", "SOMO", "NSOMO"] and "NSOMO_j6" in head
    assert (tmp_path / "d" / "residuals.csv").is_file() and (tmp_path / "d" / "residuals.png").is_file()
    flags = np.loadtxt(tmp_path / "d" / "flags.csv", delimiter=",", skiprows=1)
    assert flags[:, 3].mean() < 0.005  # NSOMO on its calibration run
    # --region: the calibration bounded by its run; on the run itself every sample is inside, so the flags agree
    capsys.readouterr()
    assert main(["offline", "calibrate", "--model", str(tmp_path / "m"), *fr, "--out", str(tmp_path / "m3"),
                 "--region"]) == 0
    assert "region: j1 [" in capsys.readouterr().out
    assert (tmp_path / "m3" / "uncalibrated" / "model.json").is_file()
    assert main(["offline", "detect", "--model", str(tmp_path / "m3"), *fr, "--out", str(tmp_path / "d3")]) == 0
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "d3" / "flags.csv", delimiter=",", skiprows=1), flags)
    # calibrating the calibrated model again replaces its calibration: the saved model nests one level, not two
    capsys.readouterr()
    assert main(["offline", "calibrate", "--model", str(tmp_path / "m2"), *fr, "--out", str(tmp_path / "m4")]) == 0
    assert f"{tmp_path / 'm2'} was calibrated on free_random" in capsys.readouterr().out
    assert (tmp_path / "m4" / "uncalibrated" / "model.json").is_file()
    assert not (tmp_path / "m4" / "uncalibrated" / "uncalibrated").exists()
    m2d, m4d = (json.loads((tmp_path / x / "model.json").read_text()) for x in ("m2", "m4"))
    assert m4d["provenance"]["calibration"].pop("replaces") == "free_random.csv.gz"
    assert m2d["provenance"]["calibration"].pop("replaces") is None and m4d == m2d  # as calibrated once
    # a calibration run shorter than MIN_CALIBRATION_S is refused (it would shrink the thresholds too far)
    short = tmp_path / "short.csv"
    short.write_text("\n".join(gzip.decompress((M0609 / "free_random.csv.gz").read_bytes()).decode()
                                .splitlines()[:1001]) + "\n")  # about 10 s
    cal = ["offline", "calibrate", "--model", str(tmp_path / "m"), "--log", str(short), "--extras",
           str(M0609 / "extras_free_random.json")]
    capsys.readouterr()
    assert main([*cal, "--out", str(tmp_path / "s")]) == 2
    assert "s long; calibrate on at least 20 s" in capsys.readouterr().err and not (tmp_path / "s").exists()
    assert main([*cal, "--out", str(tmp_path / "s"), "--accept-short"]) == 0
    # a model for another robot is refused, naming the joints
    from nsomo_cosim.plants.two_link import two_link_urdf

    (tmp_path / "m2" / "robot.urdf").write_text(two_link_urdf())
    assert main(["offline", "detect", "--model", str(tmp_path / "m2"), *fr, "--out", str(tmp_path / "e")]) == 2
    assert "error" in capsys.readouterr().err


def test_calibration_safety_sets_the_margin_over_the_calibration_run():
    """Thresholds after calibration are ``safety x max |r|`` on the calibration run (where that is above the
    floor): doubling the factor doubles them, the model records it, and a bad factor is refused."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    m = DM.identify(urdf, S, DM.default_observers(100.0), "fixed", 1.5)
    run = S[1].select(slice(0, 2000))
    a, _ = DM.calibrate(m, run, safety=1.2, min_fraction=0.0, min_coverage=0.0, method="friction")
    b, rep = DM.calibrate(m, run, safety=2.4, min_fraction=0.0, min_coverage=0.0, method="friction")
    res = DM.residuals(run, a.drive, m.observers)
    for k in m.thresholds:
        np.testing.assert_allclose(a.thresholds[k].fixed, 1.2 * np.abs(res[k]).max(0), rtol=1e-12)
        np.testing.assert_allclose(b.thresholds[k].fixed, 2 * a.thresholds[k].fixed, rtol=1e-12)
        assert b.thresholds[k].safety == 2.4 and rep[k]["safety"] == 2.4
    c, _ = DM.calibrate(m, run, min_fraction=0.0, min_coverage=0.0, method="friction")  # None: identified factor
    np.testing.assert_allclose(c.thresholds["GM"].fixed, 1.25 * a.thresholds["GM"].fixed, rtol=1e-12)
    for bad in (0.9, float("nan")):
        with pytest.raises(ValueError, match="calibration safety factor"):
            DM.calibrate(m, run, safety=bad)
    # the command's help names the default the library uses
    import argparse

    from nsomo_cosim.analysis.offline_cli import _add_calibrate

    sub = argparse.ArgumentParser().add_subparsers()
    _add_calibrate(sub)
    assert f"{DM.CALIBRATION_SAFETY:g}," in sub.choices["calibrate"].format_help().replace("\n", " ")


def test_unidentifiable_scale_is_kept_nominal():
    """A joint whose rigid-body torque is negligible next to its friction (the Panda's joint 7 on the real
    log fitted a = 0.02 before this rule): its scale stays 1 and the fit says so."""
    ID, g, dq = _synthetic(4)
    tau = _tau(ID, g, dq)
    ID[:, 2] *= 1e-4
    m = identify_drive_model([(ID, g, dq, tau + 0.05 * np.random.default_rng(0).normal(size=tau.shape))])
    assert m.fit["joint3"]["scale_fixed"] and m.scale[2] == 1.0
    assert not m.fit["joint1"]["scale_fixed"] and abs(m.scale[0] - 1.0) < 1e-2


def test_friction_calibration_never_narrows_a_threshold_and_reports_coverage():
    """The friction method's default floor (1): every calibrated threshold is at least the identified one, per joint
    and observer, whatever the run; and the coverage of the identified range is the interval overlap, by hand."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    m = DM.identify(urdf, S, DM.default_observers(100.0), "fixed", 1.5)
    rng = m.provenance["identified_range"]
    q = np.concatenate([s.log.q for s in S])
    np.testing.assert_array_equal(rng["q_min"], q.min(0))
    run = S[1].select(slice(0, 2000))
    cal, rep = DM.calibrate(m, run, safety=1.0, method="friction")  # the smallest margin: the run's own peak
    narrowed_at_half, _ = DM.calibrate(m, run, safety=1.0, min_fraction=0.5, method="friction")
    some_narrower = False
    for k, T in m.thresholds.items():
        assert np.all(cal.thresholds[k].fixed >= T.fixed)
        some_narrower |= bool(np.any(narrowed_at_half.thresholds[k].fixed < T.fixed))
    assert some_narrower  # the run alone would narrow some: the floor is what holds them
    lo, hi = np.array(rng["q_min"]), np.array(rng["q_max"])
    rq = run.log.q[run.free]
    expect = (np.minimum(hi, rq.max(0)) - np.maximum(lo, rq.min(0))) / (hi - lo)
    np.testing.assert_allclose(rep["coverage"]["q"], expect, rtol=1e-12)
    rdq, dq_all = run.log.dq[run.free], np.concatenate([s.log.dq for s in S])  # speed: the direction covered least
    expect_dq = np.clip(np.minimum(rdq.max(0) / dq_all.max(0), rdq.min(0) / dq_all.min(0)), 0, 1)
    np.testing.assert_allclose(rep["coverage"]["dq"], expect_dq, rtol=1e-12)
    assert all(0 < c <= 1 for c in rep["coverage"]["q"] + rep["coverage"]["dq"])
    # a joint the run covers less than MIN_COVERAGE of keeps its identified friction, offset and threshold
    cov = np.minimum(rep["coverage"]["q"], rep["coverage"]["dq"])
    low = cov < DM.MIN_COVERAGE
    assert low.any() and rep["calibrated_joints"] == (~low).tolist()
    np.testing.assert_array_equal(cal.drive.level[low], m.drive.level[low])
    np.testing.assert_array_equal(cal.drive.offset[low], m.drive.offset[low])
    for k, T in m.thresholds.items():
        np.testing.assert_array_equal(cal.thresholds[k].fixed[low], T.fixed[low])
    every, rep0 = DM.calibrate(m, run, safety=1.0, min_coverage=0.0, method="friction")
    assert all(rep0["calibrated_joints"]) and np.any(every.drive.level[low] != m.drive.level[low])


def test_refit_calibration_is_identification_on_the_run_where_it_narrows_or_must_widen():
    """The default method, checked against a second path: per joint whose threshold it refits, the drive model and
    the thresholds are those of ``identify`` on the calibration run alone (safety REFIT_SAFETY); a joint keeps its
    identified drive model and thresholds where the run does not cover it, or where the run's thresholds would be
    wider although the identified ones flag at most WIDEN_FRACTION of the run (computed here with the run's own
    drive model)."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    obs = DM.default_observers(100.0)
    m = DM.identify(urdf, S, obs, "fixed", 1.5)
    run = S[1].select(slice(0, 4000))
    cal, rep = DM.calibrate(m, run)
    assert rep["method"] == "refit"
    own = DM.identify(urdf, [run], obs, "fixed", DM.REFIT_SAFETY)
    res = DM.residuals(run, own.drive, obs)
    cover = np.minimum(rep["coverage"]["q"], rep["coverage"]["dq"]) >= DM.MIN_COVERAGE
    takes = []
    for k, T in m.thresholds.items():
        over = (np.abs(res[k]) > T.fixed)[run.free].mean(axis=0)
        take = cover & ((own.thresholds[k].fixed <= T.fixed) | (over > DM.WIDEN_FRACTION))
        assert rep[k]["refitted_thresholds"] == take.tolist()
        np.testing.assert_allclose(cal.thresholds[k].fixed[take], own.thresholds[k].fixed[take], rtol=1e-12)
        np.testing.assert_array_equal(cal.thresholds[k].fixed[~take], T.fixed[~take])
        takes.append(take)
    adopt = np.any(takes, axis=0)
    assert adopt.any() and not adopt.all()  # the run refits some joints and keeps others
    assert rep["calibrated_joints"] == adopt.tolist()
    np.testing.assert_allclose(cal.drive.scale[adopt], own.drive.scale[adopt], rtol=1e-12)
    np.testing.assert_allclose(cal.drive.coef[adopt], own.drive.coef[adopt], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(cal.drive.scale[~adopt], m.drive.scale[~adopt])
    np.testing.assert_array_equal(cal.drive.coef[~adopt], m.drive.coef[~adopt])
    # the refitted detector flags none of its own run's free samples (safety >= 1 over its peak)
    flags = DM.detect(cal, run)["flags"]
    assert all(not flags[k][run.free].any() for k in obs)
    with pytest.raises(ValueError, match="calibration method must be one of"):
        DM.calibrate(m, run, method="magic")


def test_a_friction_term_larger_than_the_joint_ever_carried_is_implausible():
    """implausible_terms flags exactly the joints where one friction term exceeds REFIT_TERM_FACTOR x the run's
    peak torque (closed form on a hand-made model)."""
    from nsomo_cosim.drive_model import DriveModel, drive_features, implausible_terms

    ID, g, dq = _synthetic(3)
    tau = _tau(ID, g, dq)
    coef = np.zeros((3, 6))
    coef[:, 0] = 0.1
    coef[1, 2] = 1e4  # tanh+ on joint 2: cancelling-fit size
    phi = drive_features(dq, g, 0.02)
    coef[2, 2] = 1.5 * np.abs(tau[:, 2]).max() / np.abs(phi[:, 2, 2]).max()  # joint 3: 1.5 x its torque, kept
    m = DriveModel(np.ones(3), coef)
    got = implausible_terms(m, dq, g, tau)
    by_hand = [np.abs(phi[:, j, :] * coef[j]).max() > 2.0 * np.abs(tau[:, j]).max() for j in range(3)]
    assert got.tolist() == by_hand == [False, True, False]
    assert implausible_terms(m, dq, g, tau, factor=1.0).tolist() == [False, True, True]


@pytest.mark.slow
def test_offline_identify_rule_auto_saves_the_rules_the_logs_support(m0609, tmp_path, capsys):
    """``offline identify --rule auto``: each observer's saved rule and thresholds are select_rule's with each log
    left out in turn, computed directly; the model detects as saved (a mixed-rule model round-trips)."""
    from nsomo_cosim import detector_eval as DE

    u = str(M0609 / "m0609.urdf")
    logs = []
    for n in ("free_joint", "free_random"):
        logs += ["--log", str(M0609 / f"{n}.csv.gz"), "--extras", str(M0609 / f"extras_{n}.json")]
    assert main(["offline", "identify", "--urdf", u, *logs, "--rule", "auto", "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    d = json.loads((tmp_path / "a" / "model.json").read_text())
    urdf, sessions = m0609
    direct, rep = DE.select_rule(urdf, sessions, [s.name for s in sessions], DM.default_observers(100.0), 1.5,
                                 d["robot"])
    for k, v in rep.items():
        assert d["thresholds"][k]["rule"] == v["rule"] and f"{k:6s} rule {v['rule']}" in out
    assert {v["rule"] for v in rep.values()} == {"fixed", "tvdt"}  # this pair of logs takes both
    back = DM.DetectorModel.load(tmp_path / "a")
    for k in rep:
        assert np.allclose(back.thresholds[k].half_width(), direct.thresholds[k].half_width(), rtol=1e-12, atol=0)


def test_a_region_bounded_calibration_detects_as_the_calibration_inside_and_the_model_outside(tmp_path):
    """calibrate(..., region=True): on every sample whose configuration lies in the calibration run's box (widened
    by the margins) the residuals, bands and flags are the plain calibration's; elsewhere they are the identified
    model's own (its drive model, its observers' residuals): both computed here by detect() of each model alone.
    The model saves and loads with its region and the model outside it."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    obs = DM.default_observers(100.0)
    m = DM.identify(urdf, S, obs, "fixed", 1.5)
    run = S[1].select(slice(0, 3000))
    plain, _ = DM.calibrate(m, run, guard=False)
    bounded, rep = DM.calibrate(m, run, region=True, guard=False)
    assert rep["region"] and bounded.fallback is m and plain.region is None and bounded.guard is None
    box = DM.operating_range([run])
    assert bounded.region == {"q_min": box["q_min"], "q_max": box["q_max"]}
    test = S[0]  # the other session: partly inside the box, partly outside
    inside = DM.in_region(bounded.region, test.log.q)
    assert 0.02 < inside.mean() < 0.98, inside.mean()
    lo, hi = np.array(box["q_min"]), np.array(box["q_max"])
    pad = np.maximum(0.1 * (hi - lo), 0.05)
    np.testing.assert_array_equal(inside, np.all((test.log.q >= lo - pad) & (test.log.q <= hi + pad), axis=1))
    got, cal, ident = DM.detect(bounded, test), DM.detect(plain, test), DM.detect(m, test)
    for k in obs:
        for part in ("residuals", "flags"):
            np.testing.assert_array_equal(got[part][k][inside], cal[part][k][inside])
            np.testing.assert_array_equal(got[part][k][~inside], ident[part][k][~inside])
        for i in (0, 1):
            np.testing.assert_array_equal(got["bands"][k][i][~inside], ident["bands"][k][i][~inside])
    bounded.save(tmp_path, urdf)
    back = DM.DetectorModel.load(tmp_path)
    assert back.region == bounded.region and back.fallback.region is None
    again = DM.detect(back, test)
    for k in obs:
        np.testing.assert_array_equal(again["flags"][k], got["flags"][k])
    import json

    d = json.loads((tmp_path / "model.json").read_text())
    (tmp_path / "model.json").write_text(json.dumps({**d, "fallback": "../elsewhere"}))
    with pytest.raises(ValueError, match="the model it was calibrated from is in 'uncalibrated', got '../elsewhere'"):
        DM.DetectorModel.load(tmp_path)
    # a region-bounded model saved before the fallback had its own key (under "region", in outside_region/) loads
    (tmp_path / "uncalibrated").rename(tmp_path / "outside_region")
    old = {k: v for k, v in d.items() if k != "fallback"}
    (tmp_path / "model.json").write_text(json.dumps({**old, "region": {**d["region"], "fallback": "outside_region"}}))
    legacy = DM.detect(DM.DetectorModel.load(tmp_path), test)
    for k in obs:
        np.testing.assert_array_equal(legacy["flags"][k], got["flags"][k])
    d["region"]["q_min"] = d["region"]["q_min"][:2]
    (tmp_path / "model.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="region: q_min and q_max must be 6 finite angles each"):
        DM.DetectorModel.load(tmp_path)


def _gate_by_loop(t, cal, unc, level_s, tau_s, confirm_s):
    """guard_gate's docstring, sample by sample: the reference the vectorised gate is checked against."""
    h = float(np.median(np.diff(t)))
    D = max(1, int(round(confirm_s / h)))
    N, n = cal.shape
    any_unc = unc.any(axis=1)
    gate = np.ones((N, n), bool)
    total = np.zeros(n)
    history = []
    for i in range(N):
        confirmed = any_unc[i:i + D + 1].any()
        total = total * np.exp(-h / tau_s) + h * (cal[i] & ~confirmed)
        history.append(total.copy())
        gate[i] = (history[i - D] if i >= D else np.zeros(n)) < level_s
    return gate


def test_the_guard_gate_follows_its_definition_and_cuts_an_unconfirmed_stream_after_level_plus_confirm():
    """guard_gate against a sample-by-sample loop of its docstring on random flags; and its closed form: a
    calibrated flag that nothing confirms, on every sample from t = 0, is let through for confirm_s (the look-back)
    plus the time its sum takes to reach level_s, h (1 - a^(k+1)) / (1 - a) >= level_s with a = exp(-h / tau_s),
    then never again while it lasts; flags the uncalibrated detector confirms within confirm_s never close it."""
    rng = np.random.default_rng(3)
    t = np.arange(4000) * 0.01
    cal = rng.random((t.size, 3)) < 0.05
    unc = rng.random((t.size, 3)) < 0.002
    for g in ({"level_s": 0.03, "tau_s": 5.0, "confirm_s": 0.1}, DM.GUARD):
        np.testing.assert_array_equal(DM.guard_gate(t, cal, unc, **g), _gate_by_loop(t, cal, unc, **g))
    h, g = 0.01, DM.GUARD
    stream = np.ones((t.size, 1), bool)
    open_ = DM.guard_gate(t, stream, np.zeros_like(stream), **g)
    a = np.exp(-h / g["tau_s"])
    k = int(np.ceil(np.log(1 - g["level_s"] * (1 - a) / h) / np.log(a))) - 1  # first sample whose sum >= level
    D = round(g["confirm_s"] / h)
    assert open_[:D + k].all() and not open_[D + k:].any(), (np.flatnonzero(~open_)[:3], D + k)
    # the same stream, confirmed every 0.05 s by the uncalibrated detector: never closed
    confirm = np.zeros_like(stream)
    confirm[::5] = True
    assert DM.guard_gate(t, stream, confirm, **g).all()


def test_a_guarded_calibration_flags_what_the_uncalibrated_model_flags_and_its_own_flags_while_the_gate_is_open(
        tmp_path):
    """calibrate()'s default guard: on the other M0609 session the guarded model's flags are the identified
    model's flags, or the unguarded calibration's where guard_gate is open (each detector run alone here); so it
    never misses what the identified model finds. It saves and loads with its guard and the model it came from."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    m = DM.identify(urdf, S, DM.default_observers(100.0), "fixed", 1.5)
    run = S[1].select(slice(0, 3000))
    plain, _ = DM.calibrate(m, run, guard=False)
    guarded, rep = DM.calibrate(m, run)
    assert guarded.guard == DM.GUARD == rep["guard"] and guarded.fallback is m and plain.fallback is None
    test = S[0]
    got, cal, ident = DM.detect(guarded, test), DM.detect(plain, test), DM.detect(m, test)
    differs = False
    for k in m.observers:
        gate = DM.guard_gate(test.t, cal["flags"][k], ident["flags"][k], **DM.GUARD)
        np.testing.assert_array_equal(got["flags"][k], ident["flags"][k] | (cal["flags"][k] & gate))
        np.testing.assert_array_equal(got["residuals"][k], cal["residuals"][k])
        assert not (ident["flags"][k] & ~got["flags"][k]).any()
        differs |= bool((got["flags"][k] != cal["flags"][k]).any())
    assert differs  # the gate closed somewhere on this other-session log
    guarded.save(tmp_path, urdf)
    back = DM.DetectorModel.load(tmp_path)
    assert back.guard == DM.GUARD and back.fallback.guard is None
    for k in m.observers:
        np.testing.assert_array_equal(DM.detect(back, test)["flags"][k], got["flags"][k])
    import json

    d = json.loads((tmp_path / "model.json").read_text())
    (tmp_path / "model.json").write_text(json.dumps({**d, "guard": {**d["guard"], "tau_s": -1}}))
    with pytest.raises(ValueError, match="guard tau_s must be a finite number > 0"):
        DM.DetectorModel.load(tmp_path)
    (tmp_path / "model.json").write_text(json.dumps({k: v for k, v in d.items() if k != "fallback"}))
    with pytest.raises(ValueError, match="a region or guard needs the model it was calibrated from"):
        DM.DetectorModel.load(tmp_path)


@pytest.mark.slow
def test_calibrating_a_calibrated_model_replaces_its_calibration_instead_of_stacking_it(tmp_path):
    """A second calibration (tomorrow's run) starts from the identified model the first one kept: the same model,
    flags and thresholds as calibrating the identified model on that run directly (a second path), one level of
    fallback, the old run named in the report; a calibration that kept no identified model is refused."""
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    m = DM.identify(urdf, S, DM.default_observers(100.0), "fixed", 1.5)
    day1, day2 = S[1].select(slice(0, 3000)), S[0].select(slice(0, 3000))
    first, rep1 = DM.calibrate(m, day1)
    again, rep = DM.calibrate(first, day2)
    direct, _ = DM.calibrate(m, day2)
    assert rep1["replaces"] is None and rep["replaces"] == day1.name != day2.name
    assert again.fallback is m and again.fallback.fallback is None
    assert again.provenance["calibration"]["log"] == day2.name
    for k in m.observers:
        np.testing.assert_array_equal(again.thresholds[k].half_width(), direct.thresholds[k].half_width())
        np.testing.assert_array_equal(DM.detect(again, S[1])["flags"][k], DM.detect(direct, S[1])["flags"][k])
    assert not np.array_equal(first.thresholds["GM"].half_width(), again.thresholds["GM"].half_width())
    plain, _ = DM.calibrate(m, day1, guard=False)
    with pytest.raises(ValueError, match=r"calibrated already \(on .*\) without the guard or a region"):
        DM.calibrate(plain, day2)


def test_the_fixed_rule_takes_a_peak_quantile_of_the_pooled_residuals():
    """fit_thresholds(..., peak_quantile=q): safety × the q-quantile of |r| over the sessions' free samples pooled.
    Closed form: |r| = 1 .. 10001 split over two sessions (one sample labelled, left out) has the linear 0.9995
    quantile 1 + 0.9995 × 10000 = 9996 and the max 10001; identify() passes it on and records it."""
    from types import SimpleNamespace

    vals = np.arange(1.0, 10002.0)
    rng = np.random.default_rng(0)
    r = rng.permutation(vals) * rng.choice([-1.0, 1.0], vals.size)
    a, b = r[:4000, None], np.concatenate([r[4000:], [1e9]])[:, None]  # a labelled outlier, not free
    sa = SimpleNamespace(free=np.ones(a.shape[0], bool))
    sb = SimpleNamespace(free=np.concatenate([np.ones(b.shape[0] - 1, bool), [False]]))
    T = DM.fit_thresholds([a, b], [sa, sb], "fixed", 1.5, "GM", "")
    assert T.fixed.tolist() == [1.5 * 10001]
    T = DM.fit_thresholds([a, b], [sa, sb], "fixed", 1.5, "GM", "", peak_quantile=0.9995)
    np.testing.assert_allclose(T.fixed, [1.5 * 9996], rtol=1e-12)
    for bad in (0.5, 1.01, True, float("nan")):
        with pytest.raises(ValueError, match="the peak quantile must be a number in"):
            DM.fit_thresholds([a], [sa], "fixed", 1.5, "GM", "", peak_quantile=bad)
    from nsomo_cosim.analysis.m0609 import sessions

    urdf, S = sessions()
    obs = {"GM": DM.default_observers(100.0)["GM"]}
    m = DM.identify(urdf, S, obs, "fixed", 1.5, peak_quantile=0.9995)
    assert m.provenance["peak_quantile"] == 0.9995
    res = [DM.residuals(s, m.drive, obs)["GM"][s.free] for s in S]
    np.testing.assert_allclose(m.thresholds["GM"].fixed, 1.5 * np.quantile(np.abs(np.concatenate(res)), 0.9995, axis=0),
                               rtol=1e-12)
    assert np.all(m.thresholds["GM"].fixed < DM.identify(urdf, S, obs, "fixed", 1.5).thresholds["GM"].fixed)


@pytest.mark.slow
def test_rule_auto_takes_the_peak_quantile_for_its_fixed_candidate(m0609, tmp_path, capsys):
    """--rule auto --peak-quantile Q: every identification of the choice fits the fixed candidate at the quantile,
    so an observer left on fixed thresholds has those of identify(..., "fixed", peak_quantile=Q) (a second path),
    lower than by the max; the command records the quantile."""
    from nsomo_cosim import detector_eval as DE

    urdf, sessions = m0609
    obs = DM.default_observers(100.0)
    groups = [s.name for s in sessions]
    m, rep = DE.select_rule(urdf, sessions, groups, obs, 1.5, "r", peak_quantile=0.9995)
    at_q = DM.identify(urdf, sessions, obs, "fixed", 1.5, "r", peak_quantile=0.9995)
    by_max = DM.identify(urdf, sessions, obs, "fixed", 1.5, "r")
    fixed = [k for k, v in rep.items() if v["rule"] == "fixed"]
    assert fixed
    for k in fixed:
        np.testing.assert_array_equal(m.thresholds[k].fixed, at_q.thresholds[k].fixed)
        assert np.all(m.thresholds[k].fixed < by_max.thresholds[k].fixed)
    u = str(M0609 / "m0609.urdf")
    logs = []
    for n in ("free_joint", "free_random"):
        logs += ["--log", str(M0609 / f"{n}.csv.gz"), "--extras", str(M0609 / f"extras_{n}.json")]
    assert main(["offline", "identify", "--urdf", u, *logs, "--rule", "auto", "--peak-quantile", "0.9995",
                 "--out", str(tmp_path / "a")]) == 0
    d = json.loads((tmp_path / "a" / "model.json").read_text())
    assert d["provenance"]["rule"]["peak_quantile"] == 0.9995 and d["provenance"]["peak_quantile"] == 0.9995


@pytest.mark.slow
def test_nsomo_update_chosen_by_the_logs_left_out_in_turn(m0609, tmp_path, capsys):
    """select_discretization: each update's figures are those of identifying NSOMO with it on the other log and
    scoring the left-out one with the default observers' slow pulses (recomputed here); the choice is the rule's
    (within budget, most pulses, then soonest, then the given update) applied to those figures; one group keeps
    the given update; offline identify --nsomo-discretization auto saves the chosen update and its figures."""
    from nsomo_cosim import detector_eval as DE

    urdf, S = m0609
    obs = DM.default_observers(100.0)
    chosen, rep = DE.select_discretization(urdf, S, [s.name for s in S], obs, "fixed", 1.5, "r")
    for d in DE.NSOMO_DISCRETIZATIONS:
        worst, found, delays = 0.0, 0, []
        for i in (0, 1):
            train, test = [S[1 - i]], S[i]
            amp = DE.pulse_amplitude(DM.identify(urdf, train, obs, "fixed", 1.5, "r"))
            m = DM.identify(urdf, train, {"NSOMO": dataclasses.replace(obs["NSOMO"], discretization=d)}, "fixed",
                            1.5, "r")
            v = DE.score_free_log(m, test, amp, **DE.SELECT_PULSES)["NSOMO"]
            worst, found = max(worst, v["false_alarm_fraction"]), found + v["pulses_detected"]
            delays.append(v["median_delay_ms"])
        assert (rep[d]["worst_false_alarm_fraction"], rep[d]["detected"]) == (worst, found), d
        assert rep[d]["median_delay_ms"] == pytest.approx(float(np.nanmedian(delays)), rel=1e-12, abs=0)
    ok = [d for d in DE.NSOMO_DISCRETIZATIONS if rep[d]["worst_false_alarm_fraction"] <= DE.SELECT_BUDGET]
    best = min(ok, key=lambda d: (-rep[d]["detected"], rep[d]["median_delay_ms"], d != "implicit"))
    assert rep["choice"] == best == chosen["NSOMO"].discretization and chosen["GM"] == obs["GM"]
    one, why = DE.select_discretization(urdf, S, ["d", "d"], obs, "fixed", 1.5, "r")
    assert one["NSOMO"] == obs["NSOMO"] and why["why"] == "one group: nothing to leave out"
    with pytest.raises(ValueError, match="the observers have no NSOMO"):
        DE.select_discretization(urdf, S, ["a", "b"], {"GM": obs["GM"]})
    u = str(M0609 / "m0609.urdf")
    logs = []
    for n in ("free_joint", "free_random"):
        logs += ["--log", str(M0609 / f"{n}.csv.gz"), "--extras", str(M0609 / f"extras_{n}.json")]
    capsys.readouterr()
    assert main(["offline", "identify", "--urdf", u, *logs, "--nsomo-discretization", "auto",
                 "--out", str(tmp_path / "a")]) == 0
    assert f"NSOMO   update {best}: euler " in capsys.readouterr().out
    d = json.loads((tmp_path / "a" / "model.json").read_text())
    assert d["observers"]["NSOMO"]["discretization"] == best
    assert d["provenance"]["nsomo_discretization_selection"]["choice"] == best


def test_identify_refuses_a_peak_quantile_with_another_rule_or_out_of_range(tmp_path, capsys):
    """--peak-quantile is the fixed rule's; with --rule tvdt, or outside (0.9, 1], one line and no model."""
    u = str(M0609 / "m0609.urdf")
    log = ["--log", str(M0609 / "free_random.csv.gz"), "--extras", str(M0609 / "extras_free_random.json")]
    for extra, msg in ((["--rule", "tvdt", "--peak-quantile", "0.999"], "does not go with --rule tvdt"),
                       (["--peak-quantile", "0.5"], "the peak quantile must be a number in (0.9, 1]")):
        assert main(["offline", "identify", "--urdf", u, *log, *extra, "--out", str(tmp_path / "m")]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "m").exists()
