"""Hostile and careless input to the CLI: every case is refused with one line naming the problem (exit 2),
nothing is lost, nothing hangs. (The FMUs' hostile calls are in test_fmu.py, result folders in test_results.py,
schedulers and killed sweeps in test_sweep.py.)"""

import json

import numpy as np
import pytest

from analysis.cli import main
from nsomo_cosim.resources import data_path

M0609 = data_path("doosan_m0609")


def _err(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (rc, err)
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def _toml(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("text, needle", [
    ("[observers.GM]\nK = true\n", "gm.K must be a number"),
    ('h = "0.001"\n', "h must be a number"),
    ("seed = true\n", "seed must be a non-negative integer"),
    ("seeds = 1.5\n", "seeds must be a positive integer"),
    ('plant = "this:s"\n', "does not import arbitrary modules"),
    ("[controller]\nKp = [1.0, 2.0, 3.0]\n", "controller.Kp has 3 entries"),
    ("[trajectory]\namplitude = 1e6\n", "trajectory.amplitude"),
    ("t_final = 1e9\n", "over the 2 GiB limit"),
    ("bogus = 1\n", "unknown key(s) ['bogus']"),
    ("h = \n", "malformed scenario file"),
])
def test_bad_scenario_files(tmp_path, capsys, text, needle):
    err = _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), "--config", _toml(tmp_path, text),
                        "--no-progress"])
    assert needle in err
    assert not (tmp_path / "o").exists()


def test_empty_observers_table(tmp_path, capsys):
    from analysis.scenarios import two_dof

    base = (two_dof._CONFIG_DIR / "paper-2dof.toml").read_text()
    text = base[:base.index("[observers.GM]")] + "[observers]\n"
    assert "[observers] is empty" in _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), "--config",
                                                   _toml(tmp_path, text), "--no-progress"])


@pytest.mark.parametrize("extra, needle", [
    (["--seeds", "10000000"], "over the 2 GiB limit"),
    (["--t-final", "1e9"], "over the 2 GiB limit"),
    (["--t-final", "nan"], "t_final"),
])
def test_runaway_work_refused_before_it_starts(tmp_path, capsys, extra, needle):
    assert needle in _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), *extra, "--no-progress"])


def test_config_that_is_a_folder_and_unwritable_out(tmp_path, capsys):
    assert "is a folder, not a file" in _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), "--config",
                                             str(tmp_path)])
    assert "cannot" in _err(capsys, ["run", "paper-2dof", "--out", "/proc/nsomo/out"])


def test_out_dot_and_user_folders_refused_before_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert "current folder" in _err(capsys, ["run", "paper-2dof", "--out", ".", "--overwrite"])
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.csv").write_text("keep")
    assert "not written by nsomo-cosim" in _err(capsys, ["run", "paper-2dof", "--out", "mine", "--overwrite"])
    assert (tmp_path / "mine" / "data.csv").read_text() == "keep"


def test_two_runs_into_one_out(tmp_path, capsys):
    out = str(tmp_path / "o")
    assert main(["run", "paper-2dof", "--out", out, "--t-final", "2", "--no-progress"]) == 0
    before = (tmp_path / "o" / "metrics.json").read_text()
    assert "--overwrite" in _err(capsys, ["run", "paper-2dof", "--out", out, "--t-final", "3", "--no-progress"])
    assert (tmp_path / "o" / "metrics.json").read_text() == before


def test_unknown_scenario_and_fmu_out_folder(tmp_path, capsys):
    assert "unknown scenario" in _err(capsys, ["run", "nope", "--out", str(tmp_path / "o")])
    (tmp_path / "x.fmu").mkdir()
    assert "is a folder" in _err(capsys, ["fmu", "build", "--out", str(tmp_path / "x.fmu")])
    (tmp_path / "y.fmu").write_text("mine")
    assert "--overwrite" in _err(capsys, ["fmu", "build", "--out", str(tmp_path / "y.fmu")])
    assert (tmp_path / "y.fmu").read_text() == "mine"


# -- recorded logs ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    """The first 6 s of the M0609 free_random log as a plain CSV."""
    import gzip

    d = tmp_path_factory.mktemp("log")
    lines = gzip.decompress((M0609 / "free_random.csv.gz").read_bytes()).decode().splitlines()
    (d / "log.csv").write_text("\n".join(lines[:601]) + "\n")
    return d / "log.csv"


def _variant(path, tmp_path, fn):
    head, *rows = path.read_text().splitlines()
    a = np.array([[float(x) for x in r.split(",")] for r in rows])
    head, a = fn(head, a)
    out = tmp_path / "bad.csv"
    out.write_text(head + "\n" + "\n".join(",".join(f"{x:.10g}" for x in r) for r in a) + "\n")
    return out


def _deg(h, a):
    a[:, 1:7] = np.degrees(a[:, 1:7])
    return h, a


def _ms(h, a):
    a[:, 0] *= 1e3
    return h, a


def _gap(h, a):
    a[300:, 0] += 100.0
    return h, a


def _huge(h, a):
    a[5, 3] = 1e300
    return h, a


def _short(h, a):
    return h, a[:10]


@pytest.mark.parametrize("fn, needle", [(_deg, "degrees?"), (_ms, "time in ms?"), (_gap, "a gap of 100"),
                                        (_huge, "|q3| reaches 1e+300"), (_short, "has 10 rows")])
def test_implausible_logs(good_log, tmp_path, capsys, fn, needle):
    bad = _variant(good_log, tmp_path, fn)
    for cmd in (["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(bad)],
                ["offline", "identify", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(bad)]):
        assert needle in _err(capsys, [*cmd, "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


def test_byte_order_mark_and_accept_implausible(good_log, tmp_path, capsys):
    bom = tmp_path / "bom.csv"
    bom.write_text("\ufeff" + good_log.read_text())
    assert main(["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(bom), "--out",
                 str(tmp_path / "o")]) == 0
    assert "detection is off" in capsys.readouterr().out
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["metrics"]
    assert m["GM"]["detection"].startswith("off")
    deg = _variant(good_log, tmp_path, _deg)
    assert main(["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(deg), "--out",
                 str(tmp_path / "d"), "--accept-implausible"]) == 0


def _cut_gzip(path, tmp_path):
    import gzip

    out = tmp_path / "cut.csv.gz"
    out.write_bytes(gzip.compress(path.read_bytes())[:400])
    return out


def _binary(path, tmp_path):
    out = tmp_path / "binary.csv"
    out.write_bytes(b"t,q1\n" + bytes(range(128, 256)) * 4)
    return out


def _word(path, tmp_path):
    head, *rows = path.read_text().splitlines()
    cells = rows[40].split(",")
    cells[8] = "n/a"  # dq2
    rows[40] = ",".join(cells)
    out = tmp_path / "word.csv"
    out.write_text("\n".join([head, *rows]) + "\n")
    return out


@pytest.mark.parametrize("fn, needle", [(_cut_gzip, "a damaged or truncated gzip file"),
                                        (_binary, "not a UTF-8 text file"),
                                        (_word, "row 42, column 'dq2': 'n/a' is not a number")])
def test_unreadable_logs_are_named(good_log, tmp_path, capsys, fn, needle):
    bad = fn(good_log, tmp_path)
    err = _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(bad), "--out",
                        str(tmp_path / "o")])
    assert needle in err and str(bad) in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("interval", ["1000,2000", "2.001,2.002"])
def test_label_intervals_that_hold_no_sample(good_log, tmp_path, capsys, interval):
    """An event outside the log, or between two samples, would drop out of the scores without a word."""
    lab = tmp_path / "labels.csv"
    lab.write_text("start_s,end_s\n1,2\n" + interval + "\n")
    err = _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(good_log), "--out",
                        str(tmp_path / "o"), "--labels", str(lab), "--threshold", "20"])
    assert "row 3" in err and "holds no sample of the log" in err


@pytest.mark.parametrize("value, needle", [("-1", "finite values > 0"), ("nan", "finite values > 0"),
                                           ("1,2", "1 or 6 finite values"), ("abc", "separated by commas")])
def test_bad_thresholds(good_log, tmp_path, capsys, value, needle):
    assert needle in _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(good_log),
                                   "--out", str(tmp_path / "o"), "--threshold", value])


@pytest.mark.parametrize("extras, needle", [
    ({"torque_scale": [0, 0, 0, 0, 0, 0]}, "torque_scale must be > 0"),
    ({"torque_sign": [2, 0.5, 1, 1, 1, 1]}, "torque_sign must be +1 or -1"),
    ({"armature": True}, "must be a number"),
    ({"payload": {"com": [0, 0, 0]}}, "payload must be"),
    ({"payload": {"mass": -1.0}}, "payload mass"),
    ({"armature": [1, 2]}, "has 2 entries"),
    ({"robot": 3}, "must be a name"),
    ({"friction": {"model": "sigmoid", "phi1": 1}}, "friction lacks"),
])
def test_bad_robot_extras(good_log, tmp_path, capsys, extras, needle):
    f = tmp_path / "e.json"
    f.write_text(json.dumps(extras))
    assert needle in _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(good_log),
                                   "--extras", str(f), "--out", str(tmp_path / "o")])


def test_bad_offline_model_inputs(good_log, tmp_path, capsys):
    u = str(M0609 / "m0609.urdf")
    assert "--safety" in _err(capsys, ["offline", "identify", "--urdf", u, "--log", str(good_log), "--safety", "0.5",
                                       "--out", str(tmp_path / "o")])
    assert "no detector model" in _err(capsys, ["offline", "detect", "--model", str(tmp_path), "--log",
                                                str(good_log), "--out", str(tmp_path / "o")])
    assert "one --extras per --log" in _err(capsys, ["offline", "identify", "--urdf", u, "--log", str(good_log),
                                                     "--log", str(good_log), "--log", str(good_log), "--extras",
                                                     "a.json", "--extras", "b.json", "--out", str(tmp_path / "o")])


def test_cutoff_option(good_log, tmp_path, capsys):
    u = str(M0609 / "m0609.urdf")
    assert "cutoff 80.0 Hz must lie in (0, 50.0) Hz" in _err(capsys, ["offline", "run", "--urdf", u, "--log",
                                                                      str(good_log), "--out", str(tmp_path / "o"),
                                                                      "--cutoff", "80"])
    assert main(["offline", "run", "--urdf", u, "--log", str(good_log), "--out", str(tmp_path / "p"), "--cutoff", "5",
                 "--identify"]) == 0


def test_duplicate_sweep_grid_values(tmp_path, capsys):
    cfg = _toml(tmp_path, 'observer = "NSOMO"\nt_final = 2.0\n[space]\nk = [10.0, 10.0]\n', "s.toml")
    assert "lists a value twice" in _err(capsys, ["sweep", cfg, "--out", str(tmp_path / "s")])


@pytest.mark.parametrize("argv, needle", [
    (["detect", "--t-final", "nan"], "--t-final must be between 5 and 600"),
    (["panda-sessions", "--t-final", "1e6"], "--t-final must be between 2 and 600"),
    (["run", "panda-impact", "--t-final", "-3"], "t_final must be a positive number"),
    (["run", "paper-2dof", "--t-final", "nan"], "t_final must be a finite number, got nan"),
    (["isolability", "--poses", "-3"], "--poses must be between 0 and 10000"),
    (["isolability", "--force", "nan"], "--force takes push forces"),
])
def test_bad_horizons(tmp_path, capsys, argv, needle):
    assert needle in _err(capsys, [*argv, "--out", str(tmp_path / "o")])


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        main(["--debug", "run", "nope", "--out", str(tmp_path / "o")])


@pytest.mark.parametrize("steps, refused", [(99, False), (101, True)])
def test_the_gap_limit_is_100_median_steps(steps, refused):
    """check_plausible's gap rule at its boundary: a gap of 99 median steps passes, 101 is refused."""
    from nsomo_cosim.logs import LogData, check_plausible

    h, n = 0.01, 400
    t = h * np.arange(n)
    t[200:] += h * (steps - 1)  # the step from row 199 to 200 is `steps` median steps long
    z = np.zeros((n, 2))
    log = LogData(t, z, z, z, None, None, [], None)
    if refused:
        with pytest.raises(ValueError, match=f"a gap of .* \\({steps} median steps\\)"):
            check_plausible(log)
    else:
        check_plausible(log)

