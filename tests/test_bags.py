"""ROS bags in and out: the pipeline on a bag equals the pipeline on the equivalent CSV, to 1e-12."""

import gzip
import json

import numpy as np
import pytest

from nsomo_cosim import detector_model as DM
from nsomo_cosim.analysis.cli import main
from nsomo_cosim.bags import _BagWriter, _joint_state, read_joint_states
from nsomo_cosim.logs import read_any, read_log, write_log
from nsomo_cosim.resources import data_path

M0609 = data_path("doosan_m0609")
URDF = M0609 / "m0609.urdf"
NAMES = [f"joint{i}" for i in range(1, 7)]
T0 = 1_700_000_000_000_000_000  # ns, a realistic epoch stamp
DROP, DUP = 300, 700  # one message dropped, one duplicated


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The first 15 s of M0609 free_random as a CSV, and the same data as bags in three formats with the
    joints in a different order in every message, an extra gripper joint, one message dropped (so the
    equivalent CSV lacks that row) and one duplicated."""
    d = tmp_path_factory.mktemp("bags")
    lines = gzip.decompress((M0609 / "free_random.csv.gz").read_bytes()).decode().splitlines()[:1501]
    (d / "full.csv").write_text("\n".join(lines) + "\n")
    full = read_log(d / "full.csv", n=6)
    keep = np.ones(full.t.size, bool)
    keep[DROP] = False
    write_log(d / "equiv.csv", full.t[keep], full.q[keep], full.dq[keep], full.tau[keep], label=full.label[keep])
    label = np.zeros(full.t.size, bool)
    label[900:950] = True  # a labelled interval, as a Bool topic
    rng = np.random.default_rng(0)
    for fmt, name in (("sqlite3", "r2"), ("mcap", "r2m"), ("ros1", "r1.bag")):
        with _BagWriter(d / name, fmt) as bw:
            c = bw.add("/joint_states", "sensor_msgs/msg/JointState")
            cl = bw.add("/collision", "std_msgs/msg/Bool")
            Bool = bw.ts.types["std_msgs/msg/Bool"]
            for k in range(full.t.size):
                if k == DROP:
                    continue
                st = T0 + int(round(full.t[k] * 1e9))
                perm = rng.permutation(7)  # 6 arm joints and a gripper, shuffled
                names = (NAMES + ["gripper_finger"])
                pos, vel, eff = (np.r_[x[k], 0.04] for x in (full.q, full.dq, full.tau))
                msg = _joint_state(bw.ts, bw.ros1, st, [names[i] for i in perm], pos[perm], vel[perm], eff[perm])
                for _ in range(2 if k == DUP else 1):
                    bw.write(c, st, msg)
                bw.write(cl, st, Bool(data=bool(label[k])))
    return d, label[keep]


@pytest.mark.parametrize("bag", ["r2", "r2m", "r1.bag", "r2m/r2m.mcap"])
def test_bag_reads_as_the_equivalent_csv(logs, bag):
    d, _ = logs
    a = read_log(d / "equiv.csv", n=6)
    b = read_joint_states(d / bag, NAMES)
    for k in ("t", "q", "dq", "tau"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert any("gripper_finger" in n for n in b.notes)
    assert any("duplicated stamp" in n for n in b.notes)
    assert b.stamps_ns[0] == T0


def test_pipeline_on_bag_equals_csv(logs):
    d, label = logs
    s_csv = DM.load_session(URDF, d / "equiv.csv", M0609 / "extras_free_random.json")
    model = DM.identify(URDF, [s_csv], DM.default_observers(100.0), "fixed", 1.5)
    ref = DM.detect(model, s_csv)
    for bag in ("r2", "r2m", "r1.bag"):
        s_bag = DM.load_session(URDF, d / bag, M0609 / "extras_free_random.json", label_topic="/collision")
        out = DM.detect(model, s_bag)
        for k in ref["residuals"]:
            np.testing.assert_allclose(out["residuals"][k], ref["residuals"][k], rtol=0, atol=1e-12)
            np.testing.assert_array_equal(out["flags"][k], ref["flags"][k])
        np.testing.assert_array_equal(s_bag.log.label, label)


def _mcap_topics(path):
    """Topic -> (schema name, message count) of an MCAP file, read with the ``mcap`` library (not rosbags)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        chans = {c.id: (c.topic, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
    return {topic: (schema, counts[cid]) for cid, (topic, schema) in chans.items()}


@pytest.mark.parametrize("src, out", [("r2", "out"), ("r2m", "out"), ("r2m/r2m.mcap", "out.mcap"),
                                      ("r2", "out.mcap"), ("r1.bag", "out.bag")])
@pytest.mark.slow
def test_detect_writes_a_bag_next_to_the_robots_topics(logs, tmp_path, src, out):
    """Residuals and bands as JointState effort (position, velocity empty), alarms as stamped DiagnosticArray, every
    message stamped like its input message; the output keeps the input's storage format, OUT.mcap is one MCAP
    file that the mcap reader opens, and the input's messages are copied unchanged."""
    from rosbags.highlevel import AnyReader

    from nsomo_cosim.bags import bag_format

    d, _ = logs
    ex = str(M0609 / "extras_free_random.json")
    model = tmp_path / "m"
    assert main(["offline", "identify", "--urdf", str(URDF), "--log", str(d / "r2"), "--extras", ex,
                 "--out", str(model)]) == 0
    assert main(["offline", "detect", "--model", str(model), "--log", str(d / src), "--extras", ex,
                 "--label-topic", "/collision", "--out", str(tmp_path / "o"),
                 "--write-bag", str(tmp_path / out)]) == 0
    written = tmp_path / out
    assert bag_format(written) == ("mcap" if out.endswith(".mcap") else bag_format(d / src))
    if out.endswith(".mcap"):
        assert written.is_file()
        topics = _mcap_topics(written)
        assert topics["/nsomo/nsomo/residual"] == ("sensor_msgs/msg/JointState", 1499)
        assert topics["/nsomo/gm/alarm"] == ("diagnostic_msgs/msg/DiagnosticArray", 1499)
        assert topics["/joint_states"][1] == 1500
    stamps_in = read_joint_states(d / src, NAMES).stamps_ns
    flags = np.loadtxt(tmp_path / "o" / "flags.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "o" / "flags.csv").read_text().splitlines()[0].split(",")
    with AnyReader([written]) as r:
        topics = {c.topic: c for c in r.connections}
        for obs in ("gm", "somo", "nsomo"):
            for kind in ("residual", "threshold_lower", "threshold_upper", "alarm"):
                conns = [topics[f"/nsomo/{obs}/{kind}"]]
                got = [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]
                assert [t for t, _ in got] == stamps_in.tolist()
                st = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in got]
                assert st == stamps_in.tolist(), kind  # the header carries the input's stamp
                m = got[0][1]
                if kind == "alarm":
                    (status,) = m.status
                    assert status.name == f"nsomo/{obs}"
                    levels = np.array([g.status[0].level for _, g in got])
                    flagged = flags[:, header.index(obs.upper())].astype(bool)
                    np.testing.assert_array_equal(levels == 2, flagged)  # ERROR exactly where flags.csv flags
                    assert set(levels.tolist()) <= {0, 2}
                else:
                    assert list(m.name) == NAMES and m.effort.size == 6
                    assert m.position.size == 0 and m.velocity.size == 0  # not measured: empty, not zeros
            lower = [r.deserialize(raw, c.msgtype).effort for c, _, raw in
                     r.messages(connections=[topics[f"/nsomo/{obs}/threshold_lower"]])]
            upper = [r.deserialize(raw, c.msgtype).effort for c, _, raw in
                     r.messages(connections=[topics[f"/nsomo/{obs}/threshold_upper"]])]
            assert np.all(np.array(lower) < np.array(upper))
        assert "/joint_states" in topics and "/collision" in topics
        n_in = sum(1 for _ in r.messages(connections=[topics["/joint_states"]]))
    assert n_in == 1500  # the input's messages, duplicate included, copied unchanged
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["metrics"]
    assert m["NSOMO"]["standard"]["events"] == 1


def test_write_bag_names_are_checked_before_the_work(logs, tmp_path, capsys):
    d, _ = logs
    ex = str(M0609 / "extras_free_random.json")
    for src, out, why in (("r2", "x.bag", "NAME.bag only as ROS 1"), ("r1.bag", "x.mcap", "NAME.bag only as ROS 1"),
                          ("r2", "x.db3", "without .db3"), ("equiv.csv", "x", "needs a bag")):
        assert main(["offline", "detect", "--model", str(tmp_path / "nomodel"), "--log", str(d / src), "--extras",
                     ex, "--out", str(tmp_path / "o"), "--write-bag", str(tmp_path / out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0], err  # refused before the (missing) model is even read
        assert not (tmp_path / out).exists() and not (tmp_path / "o").exists()


def test_bad_bags_named(logs, tmp_path, capsys):
    d, _ = logs
    with pytest.raises(ValueError, match=r"joint\(s\) \['wrist9'\] are missing"):
        read_joint_states(d / "r2", NAMES[:5] + ["wrist9"])
    with pytest.raises(ValueError, match="has no topic '/js'"):
        read_joint_states(d / "r2", NAMES, topic="/js")
    with pytest.raises(ValueError, match="not sensor_msgs/JointState"):
        read_joint_states(d / "r2", NAMES, topic="/collision")
    with pytest.raises(FileNotFoundError, match="bag not found"):
        read_joint_states(tmp_path / "nope.bag", NAMES)
    assert main(["offline", "detect", "--model", str(tmp_path), "--log", str(d / "equiv.csv"), "--out",
                 str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("damage", ["cut ros1", "cut mcap", "foreign mcap", "empty ros1", "folder"])
def test_damaged_bags_are_refused_by_name(logs, tmp_path, damage):
    """What rosbags cannot read is one ValueError naming the bag (it was rosbags' own exception, or a codec
    error), and a folder that is no bag is named as such."""
    import shutil

    d, _ = logs
    if damage == "cut ros1":
        bad = tmp_path / "cut.bag"
        bad.write_bytes((d / "r1.bag").read_bytes()[:200_000])
    elif damage == "cut mcap":
        bad = tmp_path / "cut"
        shutil.copytree(d / "r2m", bad)
        (bad / "r2m.mcap").write_bytes((d / "r2m" / "r2m.mcap").read_bytes()[:200_000])
    elif damage == "foreign mcap":
        bad = tmp_path / "x.mcap"
        bad.write_bytes(bytes(range(256)) * 8)
    elif damage == "empty ros1":
        bad = tmp_path / "empty.bag"
        bad.write_bytes(b"")
    else:
        bad = tmp_path / "notabag"
        bad.mkdir()
    with pytest.raises(ValueError, match="unreadable|neither a CSV log nor a ROS 2 bag") as err:
        read_any(bad, NAMES)
    assert str(bad) in str(err.value)


def test_log_convert_both_ways(logs, tmp_path):
    d, _ = logs
    assert main(["log", "convert", str(d / "equiv.csv"), str(tmp_path / "b"), "--urdf", str(URDF), "--format",
                 "mcap"]) == 0
    assert main(["log", "convert", str(tmp_path / "b"), str(tmp_path / "back.csv"), "--urdf", str(URDF),
                 "--label-topic", "/collision_label"]) == 0
    a, b = np.loadtxt(d / "equiv.csv", delimiter=",", skiprows=1), np.loadtxt(tmp_path / "back.csv", delimiter=",",
                                                                            skiprows=1)
    np.testing.assert_array_equal(a, b)
    assert main(["log", "convert", str(d / "equiv.csv"), str(tmp_path / "x.bag"), "--joints", "a,b"]) == 2
    # an output the reader would not take back as what was asked is refused before anything is written
    for out, extra in (("c.csv", []), ("c", ["--format", "ros1"]), ("c.bag", ["--format", "mcap"])):
        assert main(["log", "convert", str(d / "equiv.csv"), str(tmp_path / out), "--urdf", str(URDF), *extra]) == 2
        assert not (tmp_path / out).exists()
    assert main(["log", "convert", str(d / "equiv.csv"), str(tmp_path / "m.mcap"), "--urdf", str(URDF)]) == 0
    assert (tmp_path / "m.mcap").is_file()  # OUT.mcap is one MCAP file, as the mcap reader expects
    assert _mcap_topics(tmp_path / "m.mcap") == {"/joint_states": ("sensor_msgs/msg/JointState", 1499),
                                                 "/collision_label": ("std_msgs/msg/Bool", 1499)}
    assert not list(tmp_path.glob(".m.mcap.partial-*"))
    back = read_joint_states(tmp_path / "m.mcap", NAMES)
    np.testing.assert_array_equal(back.q, read_log(d / "equiv.csv", n=6).q)
    # the labels the package wrote come back without --label-topic, and the log says where from
    np.testing.assert_array_equal(back.label, read_log(d / "equiv.csv", n=6).label)
    assert any("/collision_label" in n for n in back.notes)
    assert main(["log", "convert", str(tmp_path / "m.mcap"), str(tmp_path / "m.csv"), "--urdf", str(URDF)]) == 0
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "m.csv", delimiter=",", skiprows=1), a)
    assert main(["log", "convert", str(d / "equiv.csv"), str(tmp_path / "s.mcap"), "--urdf", str(URDF),
                 "--format", "sqlite3"]) == 2  # a folder named .mcap would not be what the name says


def test_labels_from_intervals(logs, tmp_path):
    d, _ = logs
    f = tmp_path / "lab.csv"
    f.write_text("start_s,end_s\n2.0,2.5\n10,10.2\n")
    log = read_joint_states(d / "r2", NAMES, labels_csv=f)
    assert log.label.any() and np.all(log.t[log.label] >= 2.0)
    f.write_text("start_s,end_s\n3,2\n")
    with pytest.raises(ValueError, match="start 3.0 after end 2.0"):
        read_joint_states(d / "r2", NAMES, labels_csv=f)


def test_unset_stamps_take_the_receive_time(tmp_path):
    """A recorder that leaves header.stamp at zero: time comes from the bag's receive times, and the log says so."""
    with _BagWriter(tmp_path / "b", "sqlite3") as bw:
        c = bw.add("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(60):
            bw.write(c, 5_000_000_000 + 2_000_000 * k, _joint_state(bw.ts, bw.ros1, 0, NAMES, np.zeros(6),
                                                                     np.zeros(6), np.zeros(6)))
    log = read_joint_states(tmp_path / "b", NAMES)
    np.testing.assert_allclose(log.t, np.arange(60) * 2e-3, rtol=0, atol=1e-15)
    assert log.stamps_ns[0] == 5_000_000_000 and any("without a header stamp" in n for n in log.notes)
