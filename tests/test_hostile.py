"""Hostile and careless input to the CLI: every case is refused with one line naming the problem (exit 2),
nothing is lost, nothing hangs. (The FMUs' hostile calls are in test_fmu.py, result folders in test_results.py,
schedulers and killed sweeps in test_sweep.py.)"""

import json

import numpy as np
import pytest

from nsomo_cosim.analysis.cli import main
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
    from nsomo_cosim.analysis.scenarios import two_dof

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


@pytest.mark.slow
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
    ({"friction": {"model": "sigmoid", "phi1": 1}}, "the sigmoid model needs"),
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



# -- round two: files of the wrong shape or kind, identity checks ------------------------------------------------


def _wide_header(path, tmp_path):
    out = tmp_path / "wide.csv"
    head, *rows = path.read_text().splitlines()
    out.write_text(head + ",x" + "y" * (200 << 10) + "\n" + "\n".join(rows) + "\n")  # one 200-KiB header field
    return out


def _dup_column(path, tmp_path):
    head, *rows = path.read_text().splitlines()
    out = tmp_path / "dup.csv"
    out.write_text(head + ",tau1\n" + "\n".join(r + ",999" for r in rows) + "\n")
    return out


def _fifo(path, tmp_path):
    import os

    out = tmp_path / "fifo.csv"
    os.mkfifo(out)  # no writer: reading it would block for ever
    return out


def _device(path, tmp_path):
    return "/dev/zero"  # endless: a reader would never see the end of the header


@pytest.mark.parametrize("fn, needle", [(_wide_header, "the header line is not CSV (field larger than field limit"),
                                        (_dup_column, "column(s) ['tau1'] appear more than once"),
                                        (_fifo, "is a FIFO, not a regular file"),
                                        (_device, "is a device, not a regular file")])
def test_logs_of_the_wrong_structure_or_kind(good_log, tmp_path, capsys, fn, needle):
    bad = fn(good_log, tmp_path)
    for cmd in ("run", "identify"):
        err = _err(capsys, ["offline", cmd, "--urdf", str(M0609 / "m0609.urdf"), "--log", str(bad), "--out",
                            str(tmp_path / "o")])
        assert needle in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name, text, needle", [
    ("extras.json", '{"friction": "viscous"}', "friction must be a JSON object"),
    ("extras.json", '{"friction": {"model": "sigmoid", "phi1": 1}}', "the sigmoid model needs ['phi2', 'phi3']"),
    ("extras.json", '{"friction": {"model": "viscous_coulomb", "viscus": 1}}', "unknown key(s) ['viscus']"),
    ("friction.json", "[1, 2]", "friction model file"),
])
def test_json_files_of_the_wrong_structure(good_log, tmp_path, capsys, name, text, needle):
    f = tmp_path / name
    f.write_text(text)
    flag = "--extras" if name == "extras.json" else "--friction"
    err = _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(good_log), flag, str(f),
                        "--out", str(tmp_path / "o")])
    assert needle in err, err


def _urdf_variant(tmp_path, old, new):
    text = (M0609 / "m0609.urdf").read_text()
    assert old in text
    f = tmp_path / "r.urdf"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old, new, needle", [
    ('ixx="0.018"', 'ixx="nan"', "link 'link1': ixx = 'nan' is not finite"),
    ('ixx="0.018"', 'ixx="abc"', "ixx = 'abc' is not a number"),
    ('ixx="0.018"', 'ixx="-0.5"', "not positive semi-definite"),
    ('ixx="0.018"', 'ixx="0.5"', "break the triangle inequality"),
])
def test_urdf_inertials_that_no_body_has_are_refused_in_one_line(good_log, tmp_path, capfd, old, new, needle):
    """urdfdom reports what it cannot parse on the C stderr and drops it; the package checks first, and keeps
    urdfdom's lines off the terminal."""
    f = _urdf_variant(tmp_path, old, new)
    assert main(["offline", "run", "--urdf", str(f), "--log", str(good_log), "--out", str(tmp_path / "o")]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_negative_mass_and_urdfdom_errors(tmp_path, capfd):
    from nsomo_cosim.robot_model import URDFModel

    text = (M0609 / "m0609.urdf").read_text()
    i = text.index("<mass value=\"")
    j = text.index("\"", i + 13)
    (tmp_path / "neg.urdf").write_text(text[:i] + '<mass value="-2.0' + text[j:])
    with pytest.raises(ValueError, match="mass -2 kg is negative"):
        URDFModel(tmp_path / "neg.urdf")
    (tmp_path / "joint.urdf").write_text(text.replace('type="revolute"', 'type="bogus"', 1))
    with pytest.raises(ValueError, match="malformed URDF"):
        URDFModel(tmp_path / "joint.urdf")
    assert "Error:" not in capfd.readouterr().err  # urdfdom's lines kept off the terminal


def test_a_model_with_an_edited_urdf_or_a_list_for_model_json_is_refused(good_log, tmp_path, capsys):
    model = tmp_path / "m"
    assert main(["offline", "identify", "--urdf", str(M0609 / "m0609.urdf"), "--log", str(good_log),
                 "--extras", str(M0609 / "extras_free_random.json"), "--out", str(model)]) == 0
    capsys.readouterr()
    urdf = model / "robot.urdf"
    urdf.write_text(urdf.read_text().replace('ixx="0.018"', 'ixx="0.019"', 1))
    err = _err(capsys, ["offline", "detect", "--model", str(model), "--log", str(good_log), "--out",
                        str(tmp_path / "o")])
    assert "not the URDF this detector model was identified with" in err
    (model / "model.json").write_text("[]")
    assert "holds a JSON list, not an object" in _err(capsys, ["offline", "detect", "--model", str(model), "--log",
                                                               str(good_log), "--out", str(tmp_path / "o")])


def test_a_compiler_that_writes_no_library_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CC", "true")
    assert "exited 0 but wrote no library" in _err(capsys, ["fmu", "build", "--joints", "2", "--out",
                                                            str(tmp_path / "o.fmu")])
    assert not list(tmp_path.iterdir())


def test_ssp_packages_of_the_wrong_structure(tmp_path, capsys):
    import zipfile

    from nsomo_cosim.analysis import ssp

    good = ssp.write_ssp("paper-2dof", tmp_path / "p.ssp")
    with zipfile.ZipFile(good) as z:
        parts = {n: z.read(n) for n in z.namelist()}

    def variant(name, **change):
        f = tmp_path / name
        with zipfile.ZipFile(f, "w") as z:
            for n, data in {**parts, **change}.items():
                z.writestr(n, data)
        return str(f)

    ssd = parts["SystemStructure.ssd"].decode()
    bad_conn = variant("c.ssp", **{"SystemStructure.ssd": ssd.replace('endConnector="p[1]"', 'endConnector="pp[1]"',
                                                                      1).encode()})
    not_zip = variant("z.ssp", **{"resources/observer.fmu": b"not a zip"})
    for pkg, needle in ((bad_conn, "a connector 'gm' does not declare"), (not_zip, "is not an FMU (BadZipFile")):
        assert needle in _err(capsys, ["ssp", "simulate", pkg, "--t-final", "0.1", "--step", "1e-3", "--out",
                                       str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.replace('"gain (1/s), Table 1";', '"gain (1/s), Table 1"', 1), "syntax error"),
    (lambda s: s.replace("tau_ext[i] = K[i] *", "tau_ext[i] = Kx[i] *", 1), "uses 'Kx', which nothing declares"),
    (lambda s: s.replace("end NSOMO;", "end NSOMOX;"), "'end NSOMOX;' closes 'NSOMO'"),
    (lambda s: s[:s.index("  model GM ")] + s[s.index("end GM;") + 7:], "NsomoCosim.GM not found"),
    (lambda s: "", "is empty"),
])
def test_an_edited_modelica_source_is_refused_in_one_line(tmp_path, capsys, monkeypatch, edit, needle):
    import shutil

    from nsomo_cosim.resources import fmu_sources

    src = tmp_path / "fmus"
    shutil.copytree(fmu_sources(), src)
    mo = src / "modelica" / "NsomoCosim.mo"
    mo.write_text(edit(mo.read_text()))
    monkeypatch.setenv("NSOMO_FMU_SOURCES", str(src))
    err = _err(capsys, ["fmu", "build", "--from-modelica", "GM", "--joints", "2", "--out", str(tmp_path / "o.fmu")])
    assert needle in err and "NsomoCosim.mo" in err, err
    assert not (tmp_path / "o.fmu").exists()


@pytest.mark.parametrize("text, needle", [
    ('observer = "NSOMO"\nt_final = 2.0\n[space]\n' + "\n".join(f"{k} = {[round(0.04 * i, 2) for i in range(1, 21)]}"
                                                                 for k in ("k", "mu", "alpha", "beta", "k2")),
     "has 3,200,000 points, over the limit of 100,000"),
    ('observer = "NSOMO"\nmode = "random"\nsamples = 1000000000000\nt_final = 2.0\n[space]\nk = [1.0, 20.0]\n',
     "has 1,000,000,000,000 points"),
])
def test_sweeps_too_large_are_refused_before_work(tmp_path, capsys, text, needle):
    cfg = _toml(tmp_path, text, "s.toml")
    assert needle in _err(capsys, ["sweep", cfg, "--out", str(tmp_path / "s")])
    assert not (tmp_path / "s").exists()


def test_bench_checks_its_output_before_the_work(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    for out, needle in ((tmp_path / "d", "must end in .json"), (tmp_path / "b.txt", "must end in .json")):
        assert needle in _err(capsys, ["bench", "--out", str(out), "--quick"])
    (tmp_path / "e.json").mkdir()
    assert "is a folder" in _err(capsys, ["bench", "--out", str(tmp_path / "e.json"), "--quick"])
    assert not list(tmp_path.glob("*.partial"))


def test_noise_bound_beyond_the_physical_is_one_line(tmp_path, capsys):
    err = _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), "--config",
                        _toml(tmp_path, "noise_bound = 1e200\n"), "--no-progress"])
    assert "noise_bound" in err and "at most 1" in err


def test_a_label_file_that_is_no_interval_csv_and_an_ssp_that_is_a_device(good_log, tmp_path, capsys):
    bad = tmp_path / "lab.csv"
    bad.write_text('{"a": \n')  # one cell: neither a header of two names nor an interval
    assert "row 1: expected start_s,end_s" in _err(capsys, ["offline", "run", "--urdf", str(M0609 / "m0609.urdf"),
                                                            "--log", str(good_log), "--labels", str(bad), "--out",
                                                            str(tmp_path / "o")])
    assert "is a device, not a regular file" in _err(capsys, ["ssp", "simulate", "/dev/zero", "--t-final", "1",
                                                              "--step", "1e-3", "--out", str(tmp_path / "o")])


def test_a_bug_keeps_its_traceback(monkeypatch, tmp_path):
    """Only the package's own errors (and the file system's) become one line: a plain ValueError from a bug
    propagates with its traceback."""
    from nsomo_cosim.analysis import ssp
    from nsomo_cosim.errors import InputError

    def bug(*a, **k):
        raise ValueError("a bug, not a user error")

    monkeypatch.setattr(ssp, "write_ssp", bug)
    with pytest.raises(ValueError, match="a bug"):
        main(["ssp", "build", "paper-2dof", "--out", str(tmp_path / "p.ssp")])

    def user(*a, **k):
        raise InputError("a user error")

    monkeypatch.setattr(ssp, "write_ssp", user)
    assert main(["ssp", "build", "paper-2dof", "--out", str(tmp_path / "p.ssp")]) == 2


@pytest.mark.parametrize("text, needle", [
    ("[observers]\nGM = 5\n", "[observers.GM] must be a table"),
    ("observers = 3\n", "[observers] must be a table"),
    ("trajectory = 3\n", "[trajectory] must be a table"),
    ("controller = [1, 2]\n", "[controller] must be a table"),
])
def test_scenario_tables_of_the_wrong_shape(tmp_path, capsys, text, needle):
    assert needle in _err(capsys, ["run", "paper-2dof", "--out", str(tmp_path / "o"), "--config",
                                   _toml(tmp_path, text), "--no-progress"])


def test_sweep_space_of_the_wrong_shape_and_osp_folders(tmp_path, capsys):
    cfg = _toml(tmp_path, 'observer = "GM"\nspace = 3\n', "s.toml")
    assert "[space] must be a table" in _err(capsys, ["sweep", cfg, "--out", str(tmp_path / "s")])
    pytest.importorskip("libcosimpy")
    (tmp_path / "empty").mkdir()
    for folder in (tmp_path / "empty", "/dev/zero"):
        assert "is not an OSP system folder" in _err(capsys, ["fmu", "run-osp", str(folder)])


def test_usage_errors_are_one_line_too(capsys):
    err = _err(capsys, ["run", "paper-2dof", "--out", "x", "--seeds", "1e3"])
    assert "invalid int value: '1e3'" in err and "--help" in err


def test_calibrate_warns_when_it_moves_a_threshold_far(tmp_path, capsys):
    """Calibrating on free_joint without its payload extras (the 5 kg the identification knew of) widens
    thresholds several-fold: said on stderr (identify warns in the same case), nothing refused."""
    M = M0609
    assert main(["offline", "identify", "--urdf", str(M / "m0609.urdf"), "--log", str(M / "free_joint.csv.gz"),
                 "--extras", str(M / "extras_free_joint.json"), "--log", str(M / "free_random.csv.gz"), "--extras",
                 str(M / "extras_free_random.json"), "--out", str(tmp_path / "m")]) == 0
    capsys.readouterr()
    assert main(["offline", "calibrate", "--model", str(tmp_path / "m"), "--log", str(M / "free_joint.csv.gz"),
                 "--out", str(tmp_path / "c")]) == 0  # no --extras: the payload is missing
    err = capsys.readouterr().err
    assert "warning: calibration moved" in err and "--extras" in err


def test_a_short_paper_2dof_run_says_its_table_is_not_the_papers():
    from nsomo_cosim.analysis.scenarios.two_dof import PAPER_T_FINAL, table_markdown

    m = {"GM": {"iae": [1.0, 2.0], "j1_delay_s": 0.1, "j1_rise_s": 0.2, "j2_settle_s": 0.3, "j2_chatter_rms": 0.01}}
    assert "Note: this run is 5 s long" in table_markdown(m, t_final=5.0)
    assert "Note:" not in table_markdown(m, t_final=PAPER_T_FINAL)
