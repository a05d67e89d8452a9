"""End to end: the paper-2dof scenario against the paper's Table 2, the CLI and the examples."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nsomo_cosim.analysis.cli import main
from nsomo_cosim.analysis.scenarios import run_scenario, two_dof

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "paper"
    return run_scenario("paper-2dof", out, progress=False), out


@pytest.mark.slow
def test_table2_where_paper_is_unambiguous(full_run):
    r, out = full_run
    m = r["metrics"]
    assert m["GM"]["iae"][0] == pytest.approx(8.49, rel=0.05)
    assert m["GM"]["iae"][1] == pytest.approx(8.67, rel=0.05)
    assert m["SOMO"]["iae"][1] == pytest.approx(16.01, rel=0.05)
    assert m["NSOMO"]["iae"][0] == pytest.approx(1.05, rel=0.10)
    assert m["NSOMO"]["iae"][1] == pytest.approx(1.06, rel=0.10)
    assert m["NSOMO"]["iae"][1] < min(m["GM"]["iae"][1], m["SOMO"]["iae"][1])
    # GM is K/(s+K): its settling time after a 10 N·m jump into a 0.05 band is ln(200)/K
    assert m["GM"]["j2_settle_s"] == pytest.approx(np.log(200) / 7.5, abs=0.01)
    # and its lag on a 1 rad/s sine is atan(1/K)/1 rad/s
    assert m["GM"]["j1_delay_s"] == pytest.approx(np.arctan(1 / 7.5), abs=0.005)
    # rise times and the NSOMO/SOMO delays against Table 2, within its printed precision (0.01 s) or 0.05 s
    # where our reading of "rise time" is stated (README); NSOMO's settling against Table 2
    for k, tol in (("GM", 0.02), ("SOMO", 0.05), ("NSOMO", 0.02)):
        assert m[k]["j1_rise_s"] == pytest.approx(two_dof.PAPER_TABLE2[k]["j1_rise_s"], abs=tol), k
    for k in ("SOMO", "NSOMO"):
        assert m[k]["j1_delay_s"] == pytest.approx(two_dof.PAPER_TABLE2[k]["j1_delay_s"], abs=0.01), k
    assert m["NSOMO"]["j2_settle_s"] == pytest.approx(0.10, abs=0.01)
    # SOMO's sigma moves at most Q = 20 N·m/s: a 10 N·m jump cannot settle in less than 0.5 s (closed form;
    # the paper's 0.24 s contradicts this, README), and its J1 IAE stays below the paper's 0.60 (README)
    assert m["SOMO"]["j2_settle_s"] >= 10.0 / 20.0
    assert m["SOMO"]["iae"][0] < 0.60
    # the paper's chattering claim: NSOMO's estimate chatters far less than SOMO's (and than GM's)
    assert m["NSOMO"]["j2_chatter_rms"] < 0.2 * min(m["SOMO"]["j2_chatter_rms"], m["GM"]["j2_chatter_rms"])


def test_result_folder_contents(full_run):
    _, out = full_run
    for f in ("metrics.json", "table.md", "signals.npz", "figure5.png", "config.json"):
        assert (out / f).is_file(), f
    d = json.loads((out / "metrics.json").read_text())
    for k in ("GM", "SOMO", "NSOMO"):
        assert set(d[k]) >= {"iae", "j1_delay_s", "j1_rise_s", "j2_settle_s", "j2_chatter_rms"}
        assert len(d[k]["iae"]) == 2
    assert d["config"]["observers"]["NSOMO"]["mu"] == 0.6
    assert d["config"]["versions"]["numpy"]
    with np.load(out / "signals.npz") as s:
        assert s["nsomo.tau_ext"].shape == (20001, 2)


def test_seed_batch_matches_single_runs(tmp_path):
    cfg = two_dof.load_config(t_final=3.0, seed=4, seeds=3)
    batch = two_dof.run(cfg, progress=False)
    for i, seed in enumerate((4, 5, 6)):
        single = two_dof.run(two_dof.load_config(t_final=3.0, seed=seed), progress=False)
        for k in ("GM", "SOMO", "NSOMO"):
            np.testing.assert_allclose(batch["per_seed"][k][i]["iae"], single["metrics"][k]["iae"],
                                       rtol=1e-12)
    assert "iae_std" in batch["metrics"]["NSOMO"]


def test_cli_run_and_errors(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "paper-2dof", "--out", str(out), "--t-final", "2", "--no-progress"]) == 0
    assert "NSOMO (paper)" in capsys.readouterr().out
    assert main(["run", "paper-2dof", "--out", str(out), "--t-final", "2"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["run", "no-such", "--out", str(tmp_path / "x")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("h = 0.001\nt_final = 2.0\n[observers.NSOMO]\nmu = 1.5\n")
    assert main(["run", "paper-2dof", "--out", str(tmp_path / "y"), "--config", str(bad)]) == 2
    assert "nsomo.mu" in capsys.readouterr().err
    bad.write_text("h = 0.001\nnoise = 3\n")
    assert main(["run", "paper-2dof", "--out", str(tmp_path / "y"), "--config", str(bad)]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_failed_run_leaves_no_folder(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("simulated crash")

    monkeypatch.setattr(two_dof, "_figures_2dof", boom, raising=False)
    from nsomo_cosim.analysis import scenarios

    monkeypatch.setattr(scenarios, "_figures_2dof", boom)
    with pytest.raises(RuntimeError):
        run_scenario("paper-2dof", tmp_path / "z", t_final=2.0, progress=False)
    assert not (tmp_path / "z").exists()
    assert not any(p.name.startswith(".z.partial") for p in tmp_path.iterdir())


def test_help_is_complete(capsys):
    assert main(["--help"]) == 0  # argparse's exit, returned as the command's code
    out = capsys.readouterr().out
    assert "run" in out and "scenarios" in out and "robot-study" in out
    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    for opt in ("--out", "--seed", "--seeds", "--t-final", "--backend", "--overwrite"):
        assert opt in out


@pytest.mark.parametrize("script,args,expect", [
    ("two_dof_by_hand.py", ["3"], "NSOMO IAE"),
    ("observer_on_arrays.py", [], "NSOMO"),
    ("run_paper_2dof.py", ["{tmp}/ex", "2"], "NSOMO J2 IAE"),
    ("panda_compiled_loop.py", ["1.5"], "largest difference, compiled vs Python"),
])
@pytest.mark.slow
def test_examples_run(script, args, expect, tmp_path):
    args = [a.format(tmp=tmp_path) for a in args]
    p = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert expect in p.stdout


def test_open_loop_tail_equals_stepping_every_block():
    """paper-2dof with the sensor, model terms and observers run after the loop (the default) against every
    block stepped: the loop's signals, the noise and the model terms bitwise, the observers (C update on the
    recorded inputs) to 1e-12 N·m."""
    cfg = two_dof.load_config(t_final=2.0)
    m = two_dof.build_master(cfg)
    assert m.deferred() == ["sensor", "model", "gm", "somo", "nsomo"]
    rec = ["plant.q", "ctrl.tau", "sensor.tau_meas", "sensor.q_meas", "model.p", "model.beta",
           "gm.tau_ext", "somo.tau_ext", "nsomo.tau_ext"]
    a = m.run(cfg.t_final, record=rec, progress=False)
    b = two_dof.build_master(cfg).run(cfg.t_final, record=rec, progress=False, defer=False)
    for k in rec[:6]:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in rec[6:]:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=k)


def test_compiled_backend_gives_the_python_blocks_metrics_bit_for_bit(tmp_path):
    """--backend compiled: the closed loop (plant FMU with its built-in PD + gravity controller) in the compiled
    engine, then the same sensor, model terms and observers: every recorded signal and every metric of three seeds
    equals the Python blocks' exactly (the loop has no noise; the C plant and controller do the Python's arithmetic);
    scenarios the loop cannot express are refused in one line."""
    from nsomo_cosim.analysis.cli import main
    from nsomo_cosim.analysis.scenarios import run_scenario

    cfg = two_dof.load_config(None, t_final=4.0, seeds=3)
    a, c = (two_dof.run(cfg, progress=False, backend=b) for b in ("python", "compiled"))
    for k in ("plant.q", "plant.dq", "ctrl.tau", "gm.tau_ext", "somo.tau_ext", "nsomo.tau_ext"):
        assert a["result"][k].shape == c["result"][k].shape == (4001, 3, 2)
        np.testing.assert_array_equal(c["result"][k], a["result"][k])
    assert json.dumps(c["metrics"], sort_keys=True) == json.dumps(a["metrics"], sort_keys=True)  # NaN == NaN here
    assert np.ptp(a["result"]["plant.q"]) > 1.0
    r = run_scenario("paper-2dof", tmp_path / "c", backend="compiled", t_final=4.0, progress=False)
    assert json.loads((tmp_path / "c" / "config.json").read_text())["backend"] == "compiled" and r["table"]
    (tmp_path / "zoh.toml").write_text('disturbance_coupling = "zoh"\n')
    assert main(["run", "paper-2dof", "--backend", "compiled", "--config", str(tmp_path / "zoh.toml"),
                 "--out", str(tmp_path / "z")]) == 2
    assert not (tmp_path / "z").exists()


def test_playback_replays_stepped_or_whole_and_refuses_other_points():
    """Playback gives row k at t_k, stepped (evaluate) or over the whole run (run_trajectory), and refuses points it
    has no sample for or signals of the wrong length."""
    from nsomo_cosim.blocks import Playback

    t = np.arange(5) * 0.1
    x = np.arange(10.0).reshape(5, 2)
    b = Playback("p", t, {"x": x})
    b.evaluate(0.3)
    np.testing.assert_array_equal(b.y["x"], x[3])
    np.testing.assert_array_equal(b.run_trajectory(t, {})["x"], x)
    with pytest.raises(ValueError, match="no recorded sample at t = 0.35"):
        b.evaluate(0.35)
    with pytest.raises(ValueError, match="are not the recorded ones"):
        b.run_trajectory(t[:4], {})
    with pytest.raises(ValueError, match="needs 5 rows"):
        Playback("p", t, {"x": x[:4]})
