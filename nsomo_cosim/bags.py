"""Logs as robots record them: ROS 1 and ROS 2 bags (sqlite3 or MCAP) of ``sensor_msgs/JointState``.

Read with ``rosbags`` (pure Python; no ROS installation): a ROS 2 bag folder (``metadata.yaml`` with
``.db3`` or ``.mcap`` files), a bare ``.mcap`` file, or a ROS 1 ``.bag``.

* Joints are mapped to the robot **by name**: joints the messages carry but the robot does not have (a
  gripper) are ignored and listed; a robot joint missing from a message is an error naming it.
* Time comes from the header stamps (integer nanoseconds), as seconds from the first message; messages with
  an unset stamp take their receive time, and the log's notes say how many did. Messages out of order are
  sorted and duplicated stamps keep the first message, both reported; dropped messages are gaps, which the
  observers sub-step (:func:`nsomo_cosim.observers.run_observer`).
* ``effort`` is the measured joint torque (the extras' ``torque_sign`` and ``torque_scale`` apply as for CSV).
* Labels (optional): a ``std_msgs/Bool`` topic (the last value at or before each joint-state stamp), or a
  CSV of intervals ``start_s,end_s`` on the log's time axis.

Results go back as topics next to the robot's own (:func:`write_result_bag`): per observer
``/nsomo/<obs>/residual`` (``sensor_msgs/JointState``, residual in ``effort``), ``/nsomo/<obs>/threshold``
(``std_msgs/Float64MultiArray``: the n lower then the n upper bounds) and ``/nsomo/<obs>/alarm``
(``std_msgs/Bool``), stamped like the input messages, so they open in Foxglove, PlotJuggler or rviz
beside ``/joint_states``.
"""

from __future__ import annotations

import csv
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .logs import LogData

__all__ = ["is_bag", "read_joint_states", "write_joint_states", "write_result_bag", "labels_from_intervals",
           "BAG_FORMATS"]

BAG_FORMATS = ("sqlite3", "mcap", "ros1")


def is_bag(path) -> bool:
    """A ROS 2 bag folder, a ``.mcap`` / ``.db3`` file or a ROS 1 ``.bag``."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or p.suffix in (".bag", ".mcap", ".db3")


def _typestore(ros1: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


@contextmanager
def _reader(path):
    """An open ``AnyReader`` of the bag; what rosbags cannot read (a damaged, empty or foreign file) is a ValueError
    naming the bag."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"bag not found: {p}")
    try:
        with AnyReader([p], default_typestore=_typestore(False)) as reader:
            yield reader
    except (AnyReaderError, Ros1Error, Ros2Error, UnicodeDecodeError, EOFError) as exc:
        raise ValueError(f"bag {p}: unreadable ({type(exc).__name__}: {exc})") from None


def _topic_conns(reader, topic, path):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        raise ValueError(f"bag {path} has no topic {topic!r}; it has {have}")
    return conns


def read_joint_states(path, joint_names, topic: str = "/joint_states", label_topic: str | None = None,
                      labels_csv=None) -> LogData:
    """Read a ``sensor_msgs/JointState`` topic as a log of the robot's joints (module docstring).

    Returns a :class:`~nsomo_cosim.logs.LogData` whose ``t`` is seconds from the first message and whose
    ``stamps_ns`` are the messages' own stamps (for writing results back).
    """
    names = list(joint_names)
    stamps, q, dq, tau, extra, fallback = [], [], [], [], set(), 0
    with _reader(path) as reader:
        conns = _topic_conns(reader, topic, path)
        bad = [c.msgtype for c in conns if not c.msgtype.endswith("JointState")]
        if bad:
            raise ValueError(f"bag {path}: topic {topic!r} carries {bad[0]}, not sensor_msgs/JointState")
        for k, (conn, recv_ns, raw) in enumerate(reader.messages(connections=conns)):
            m = reader.deserialize(raw, conn.msgtype)
            st = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
            if st == 0:
                st, fallback = int(recv_ns), fallback + 1
            index = {str(nm): i for i, nm in enumerate(m.name)}
            missing = [nm for nm in names if nm not in index]
            if missing:
                raise ValueError(f"bag {path}, message {k + 1} on {topic}: the robot's joint(s) {missing} are "
                                 f"missing (the message has {list(index)})")
            extra |= set(index) - set(names)
            sel = [index[nm] for nm in names]
            for arr, dest, what in ((m.position, q, "position"), (m.velocity, dq, "velocity"),
                                    (m.effort, tau, "effort")):
                a = np.asarray(arr, float)
                if a.size != len(index):
                    raise ValueError(f"bag {path}, message {k + 1} on {topic}: {a.size} {what} values for "
                                     f"{len(index)} joint names (the pipeline needs position, velocity and effort)")
                dest.append(a[sel])
            stamps.append(st)
    if not stamps:
        raise ValueError(f"bag {path}: topic {topic!r} has no messages")
    stamps = np.array(stamps, np.int64)
    notes = []
    if extra:
        notes.append(f"ignored joint(s) not in the robot: {sorted(extra)}")
    if fallback:
        notes.append(f"{fallback} message(s) without a header stamp: their receive time is used")
    order = np.argsort(stamps, kind="stable")
    if np.any(order != np.arange(order.size)):
        notes.append(f"sorted: {int(np.sum(order != np.arange(order.size)))} message(s) out of order by stamp")
    stamps = stamps[order]
    keep = np.r_[True, np.diff(stamps) > 0]
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} message(s) with a duplicated stamp (the first is kept)")
    idx = order[keep]
    stamps = stamps[keep]
    t = (stamps - stamps[0]) / 1e9
    Q, DQ, TAU = (np.array(x)[idx] for x in (q, dq, tau))
    label = None
    if label_topic is not None and labels_csv is not None:
        raise ValueError("give labels as a topic or as a CSV of intervals, not both")
    if label_topic is not None:
        label = _labels_from_topic(path, label_topic, stamps)
    elif labels_csv is not None:
        label = labels_from_intervals(labels_csv, t)
    return LogData(t, Q, DQ, TAU, None, label, notes, stamps)


def _labels_from_topic(path, topic, stamps):
    ls, lv = [], []
    with _reader(path) as reader:
        conns = _topic_conns(reader, topic, path)
        for conn, recv_ns, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            if not hasattr(m, "data"):
                raise ValueError(f"bag {path}: label topic {topic!r} carries {conn.msgtype}, not std_msgs/Bool")
            ls.append(int(recv_ns))
            lv.append(bool(m.data))
    order = np.argsort(ls, kind="stable")
    ls, lv = np.array(ls, np.int64)[order], np.array(lv, bool)[order]
    i = np.searchsorted(ls, stamps, side="right") - 1
    return np.where(i >= 0, lv[np.maximum(i, 0)], False)


def labels_from_intervals(path, t):
    """Labels on the time axis ``t`` from a CSV of intervals ``start_s,end_s`` (inclusive; a header row allowed)."""
    label = np.zeros(t.size, bool)
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except FileNotFoundError:
        raise FileNotFoundError(f"label intervals file not found: {path}") from None
    for i, r in enumerate(rows):
        try:
            a, b = float(r[0]), float(r[1])
        except (ValueError, IndexError):
            if i == 0:
                continue  # a header row
            raise ValueError(f"label intervals {path}, row {i + 1}: expected start_s,end_s, got {r}") from None
        if not a <= b:
            raise ValueError(f"label intervals {path}, row {i + 1}: start {a} after end {b}")
        inside = (t >= a) & (t <= b)
        if not inside.any():  # an event no sample can show would vanish from the scores without a word
            raise ValueError(f"label intervals {path}, row {i + 1}: [{a}, {b}] s holds no sample of the log "
                             f"(t from {t[0]} to {t[-1]} s; the intervals are on the log's own time axis)")
        label |= inside
    return label


def _joint_state(ts, ros1, stamp_ns, names, q, dq, tau):
    JS, H, T = (ts.types[k] for k in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                      "builtin_interfaces/msg/Time"))
    stamp = T(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    header = H(seq=0, stamp=stamp, frame_id="") if ros1 else H(stamp=stamp, frame_id="")
    return JS(header=header, name=list(names), position=np.ascontiguousarray(q, float),
              velocity=np.ascontiguousarray(dq, float), effort=np.ascontiguousarray(tau, float))


class _BagWriter:
    """One writer for the three formats: ``add(topic, msgtype)``, ``write(conn, stamp_ns, msg)``."""

    def __init__(self, path, fmt):
        if fmt not in BAG_FORMATS:
            raise ValueError(f"bag format must be one of {BAG_FORMATS}, got {fmt!r}")
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists; choose another output")
        self.ros1 = fmt == "ros1"
        self.ts = _typestore(self.ros1)
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=8, storage_plugin=plugin)

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def add(self, topic, msgtype, typestore=None):
        return self.w.add_connection(topic, msgtype, typestore=typestore or self.ts)

    def write(self, conn, stamp_ns, msg):
        data = self.ts.serialize_ros1(msg, conn.msgtype) if self.ros1 else self.ts.serialize_cdr(msg, conn.msgtype)
        self.w.write(conn, int(stamp_ns), data)

    def write_raw(self, conn, stamp_ns, data):
        self.w.write(conn, int(stamp_ns), data)


def write_joint_states(path, log: LogData, joint_names, topic: str = "/joint_states", fmt: str = "sqlite3",
                       t0_ns: int = 1_000_000_000, label_topic: str | None = None) -> Path:
    """Write a log as a bag of ``sensor_msgs/JointState`` (and its label as ``std_msgs/Bool``). A log read from
    a bag keeps its stamps; a CSV's ``t`` is stamped from ``t0_ns`` (1 s: a zero stamp means "unset" in ROS)."""
    stamps = getattr(log, "stamps_ns", None)
    stamps = np.asarray(stamps, np.int64) if stamps is not None else t0_ns + np.round(log.t * 1e9).astype(np.int64)
    with _BagWriter(path, fmt) as bw:
        c = bw.add(topic, "sensor_msgs/msg/JointState")
        cl = bw.add(label_topic, "std_msgs/msg/Bool") if label_topic and log.label is not None else None
        Bool = bw.ts.types["std_msgs/msg/Bool"]
        for k, st in enumerate(stamps):
            bw.write(c, st, _joint_state(bw.ts, bw.ros1, st, joint_names, log.q[k], log.dq[k], log.tau[k]))
            if cl is not None:
                bw.write(cl, st, Bool(data=bool(log.label[k])))
    return Path(path)


def write_result_bag(in_path, out_path, stamps_ns, joint_names, residuals: dict, thresholds: dict, alarms: dict,
                     fmt: str | None = None) -> Path:
    """The input bag's messages (copied byte for byte) plus, per observer, ``/nsomo/<obs>/residual``,
    ``threshold`` and ``alarm``.

    ``residuals[obs]`` is ``(N, n)``, ``thresholds[obs]`` ``(N, 2n)``: the band's lower bounds of the n joints
    then their upper bounds (N·m), ``alarms[obs]`` ``(N,)``; sample k is stamped ``stamps_ns[k]``, the stamp
    of the input message. The output is of the input's family (ROS 1 for a ``.bag``, else a ROS 2 folder;
    ``fmt`` "sqlite3" or "mcap").
    """
    ros1_in = Path(in_path).suffix == ".bag"
    fmt = fmt or ("ros1" if ros1_in else "sqlite3")
    if (fmt == "ros1") != ros1_in:
        raise ValueError(f"--write-bag writes a bag of the input's family ({'ROS 1' if ros1_in else 'ROS 2'}); got "
                         f"format {fmt!r}")
    stamps = np.asarray(stamps_ns, np.int64)
    with _BagWriter(out_path, fmt) as bw, _reader(in_path) as reader:
        Bool, F64 = bw.ts.types["std_msgs/msg/Bool"], bw.ts.types["std_msgs/msg/Float64MultiArray"]
        Layout = bw.ts.types["std_msgs/msg/MultiArrayLayout"]
        copies = {c.id: bw.add(c.topic, c.msgtype, typestore=reader.typestore) for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            bw.write_raw(copies[conn.id], t_ns, raw)
        for obs in residuals:
            base = f"/nsomo/{obs.lower()}"
            cr = bw.add(f"{base}/residual", "sensor_msgs/msg/JointState")
            ct = bw.add(f"{base}/threshold", "std_msgs/msg/Float64MultiArray")
            ca = bw.add(f"{base}/alarm", "std_msgs/msg/Bool")
            r, th, al = np.asarray(residuals[obs]), np.asarray(thresholds[obs]), np.asarray(alarms[obs], bool)
            zeros = np.zeros(r.shape[1])
            for k, st in enumerate(stamps):
                bw.write(cr, st, _joint_state(bw.ts, bw.ros1, st, joint_names, zeros, zeros, r[k]))
                bw.write(ct, st, F64(layout=Layout(dim=[], data_offset=0), data=np.ascontiguousarray(th[k], float)))
                bw.write(ca, st, Bool(data=bool(al[k])))
    return Path(out_path)
