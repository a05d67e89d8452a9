"""Recorded-log pipeline: the 2-DOF arm as a URDF (a robot other than the Panda), bad logs, the real Panda log."""

import json

import numpy as np
import pytest

from nsomo_cosim import Master, TwoLinkArm
from nsomo_cosim.analysis.cli import main
from nsomo_cosim.blocks import PDGravityController, Sensor, SensorNoise, SineTrajectory, TorqueSource
from nsomo_cosim.disturbances import JointProfiles, Profile, Pulse, Zero
from nsomo_cosim.logs import read_log, write_log
from nsomo_cosim.plants.two_link import TwoLinkPlant, two_link_urdf
from nsomo_cosim.robot_model import URDFModel


class Sum(Profile):
    def __init__(self, parts):
        self.parts = parts

    def value(self, t, tref=None):
        return sum(p.value(t, tref) for p in self.parts)


@pytest.fixture(scope="module")
def arm_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    (d / "arm.urdf").write_text(two_link_urdf())
    pulses = [Pulse(on, on + 0.4, 2.0, "hann") for on in (6.3, 7.6, 9.1)]
    ext = JointProfiles([Zero(), Sum(pulses)])
    arm = TwoLinkArm()
    m = Master(1e-3)
    nz = SensorNoise(1e-4)
    m.add(TwoLinkPlant("plant"), PDGravityController("ctrl", arm, SineTrajectory(0.8, 1.3), [100, 50], [8, 1.3]),
          TorqueSource("ext", ext), Sensor("s", 2, nz, nz, nz, seed=3))
    m.interconnect([("ext.tau_ext", "plant.tau_ext_in")])  # the rest by name: plant.q -> ctrl.q, s.q ...
    r = m.run(10.5, record=["s.q_meas", "s.dq_meas", "s.tau_meas", "ext.tau_ext"], progress=False)
    label = np.abs(r["ext.tau_ext"][:, 1]) > 1e-9
    write_log(d / "log.csv", r.t, r["s.q_meas"], r["s.dq_meas"], r["s.tau_meas"], label=label)
    return d


def test_urdf_model_equals_eq52():
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
        f.write(two_link_urdf())
    u, a = URDFModel(f.name), TwoLinkArm()
    rng = np.random.default_rng(0)
    q, dq = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    p, b = u.terms(q, dq)
    np.testing.assert_allclose(p, a.momentum(q, dq), atol=1e-8)  # the URDF's links carry 1e-9 kg m^2
    np.testing.assert_allclose(b, a.beta(q, dq), atol=1e-12)
    np.testing.assert_allclose(u.mass_matrix(q[0]), a.mass_matrix(q[0]), atol=1e-8)


def test_offline_cli_on_labelled_two_link_log(arm_log, tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["offline", "--urdf", str(arm_log / "arm.urdf"), "--log", str(arm_log / "log.csv"), "--out", str(out),
               "--identify", "--identify-fraction", "0.55"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    for k in ("GM", "SOMO", "NSOMO"):
        assert m[k]["events"] == 3 and m[k]["variant"] == "standard"
        assert {"delay_ms", "missed", "false_alarm_events", "false_alarm_fraction"} <= set(m[k])
    # false alarms sample by sample outside the labels: a detector that flags everything fails here (fraction
    # 1.0). GM with the paper's 2-DOF gain (K = 7.5) is not held to it: its TVDT from the first 55 % flags
    # 78 % of the label-0 samples of the rest (measured), which the old 0.5 s grace window hid.
    for k in ("SOMO", "NSOMO"):
        assert m[k]["false_alarm_fraction"] < 0.01, (k, m[k]["false_alarm_fraction"])
    assert m["NSOMO"]["detected"] == 3 and m["GM"]["detected"] == 3
    assert all(0 <= d < 400 for k in ("GM", "NSOMO") for d in m[k]["delay_ms"])  # within the 0.4 s pulses
    assert (out / "tvdt_NSOMO.json").is_file() and (out / "estimates.npz").is_file()
    ev = json.loads((out / "events.json").read_text())
    assert any(e["link"] == 2 for e in ev["NSOMO"])


def test_bad_logs_named(arm_log, tmp_path):
    text = (arm_log / "log.csv").read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([text[0].replace("tau2", "torque2")] + text[1:50]))
    with pytest.raises(ValueError, match="missing column"):
        read_log(bad)
    rows = text[1:50]
    cells = rows[10].split(",")
    cells[3] = "nan"
    rows[10] = ",".join(cells)
    bad.write_text("\n".join([text[0]] + rows))
    with pytest.raises(ValueError, match="row 12"):
        read_log(bad)
    rows = text[1:50]
    rows[5], rows[6] = rows[6], rows[5]
    bad.write_text("\n".join([text[0]] + rows))
    with pytest.raises(ValueError, match="not strictly increasing at row 8"):
        read_log(bad)
    assert "sorted: 2 rows moved" in read_log(bad, sort=True).notes[0]
    with pytest.raises(ValueError, match="robot model has 7"):
        read_log(arm_log / "log.csv", n=7)


def test_log_read_in_blocks_equals_one_parse(arm_log, tmp_path, monkeypatch):
    """Blocks of 7 rows (a boundary inside the data, blank lines included) give what one np.loadtxt gives, and a
    NaN in a later block is named by its row in the file."""
    import nsomo_cosim.logs as L

    ref = np.loadtxt(arm_log / "log.csv", delimiter=",", skiprows=1)
    header = (arm_log / "log.csv").read_text().splitlines()[0].split(",")
    monkeypatch.setattr(L, "CHUNK_ROWS", 7)
    log = read_log(arm_log / "log.csv")
    for name, arr in (("q", log.q), ("dq", log.dq), ("tau", log.tau)):
        cols = [header.index(f"{name}{i + 1}") for i in range(arr.shape[1])]
        np.testing.assert_array_equal(arr, ref[:, cols])
    np.testing.assert_array_equal(log.t, ref[:, 0])
    lines = (arm_log / "log.csv").read_text().splitlines()[:60]
    lines.insert(20, "")
    cells = lines[40].split(",")
    cells[2] = "inf"
    lines[40] = ",".join(cells)
    bad = tmp_path / "blocks.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=f"row 41, column {header[2]!r} \\(1 bad row"):
        read_log(bad)


@pytest.mark.slow
def test_real_panda_log(tmp_path):
    from nsomo_cosim.analysis.panda_log import run_panda_log

    summaries, meta = run_panda_log(tmp_path / "p")
    cv = summaries["cross_validated"]
    for k in ("GM", "SOMO", "NSOMO"):
        assert cv[k]["heldout_alarm_events"] == 0  # identified on 60 %, no alarm on the held-out 40 %
        assert cv[k]["pulses"]["events"] == 12 and cv[k]["pulses"]["delay_ms"]
    log = read_log(tmp_path / "p" / "panda_log.csv", n=7)
    assert log.t.size == 20544
    # the identified model fits the log as parameters.json's README says (in-sample RMS torque error)
    assert max(cv["GM"]["rms_residual_train_nm"]) < 1.0
