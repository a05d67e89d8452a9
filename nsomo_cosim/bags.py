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
  CSV of intervals ``start_s,end_s`` on the log's time axis. A bag that holds :data:`LABEL_TOPIC`, the topic
  this package writes labels to, has its labels read without being asked (and the log's notes say so).

Written bags (:func:`write_joint_states`, :func:`write_result_bag`) take their form from the name: ``OUT.mcap``
is one MCAP file, ``OUT.bag`` a ROS 1 bag, any other name a ROS 2 bag folder (``metadata.yaml`` and its
storage files: sqlite3 unless MCAP is asked for).

Results go back as topics next to the robot's own (:func:`write_result_bag`), every message stamped in its
header with the stamp of the input message it belongs to, so they open in Foxglove, PlotJuggler or rviz beside
``/joint_states``; per observer:

* ``/nsomo/<obs>/residual``: ``sensor_msgs/JointState``, the estimate of the external torque in ``effort``
  (N·m); ``position`` and ``velocity`` are empty, as ``sensor_msgs/JointState`` says of fields not measured;
* ``/nsomo/<obs>/threshold_lower`` and ``/threshold_upper``: the detection band, as ``JointState`` ``effort``;
* ``/nsomo/<obs>/alarm``: ``diagnostic_msgs/DiagnosticArray`` (ROS's stamped status message): one status named
  ``nsomo/<obs>``, level ERROR while the detector flags a collision (eq. 49) and OK otherwise, with the flagged
  joints and the joint eq. (50) isolates as key-value pairs.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ._files import check_input_file
from .errors import InputError
from .logdata import LogData, labels_from_intervals

__all__ = ["is_bag", "bag_format", "check_bag_name", "result_bag_format", "read_joint_states", "write_joint_states",
           "write_result_bag", "labels_from_intervals", "BAG_FORMATS", "LABEL_TOPIC"]

BAG_FORMATS = ("sqlite3", "mcap", "ros1")
#: the ``std_msgs/Bool`` topic this package writes a log's labels to, and reads them from by default
LABEL_TOPIC = "/collision_label"


def is_bag(path) -> bool:
    """A ROS 2 bag folder, a ``.mcap`` / ``.db3`` file or a ROS 1 ``.bag``."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or p.suffix in (".bag", ".mcap", ".db3")


def bag_format(path) -> str:
    """The storage format of a bag: ``"ros1"`` (``.bag``), ``"mcap"`` (a ``.mcap`` file, or a ROS 2 folder of MCAP
    files) or ``"sqlite3"``."""
    p = Path(path)
    if p.suffix == ".bag":
        return "ros1"
    if p.is_dir():
        return "mcap" if any(p.glob("*.mcap")) else "sqlite3"
    return "mcap" if p.suffix == ".mcap" else "sqlite3"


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
    if not p.is_dir():
        check_input_file(p, "bag")
    try:
        with AnyReader([p], default_typestore=_typestore(False)) as reader:
            yield reader
    except (AnyReaderError, Ros1Error, Ros2Error, UnicodeDecodeError, EOFError) as exc:
        raise InputError(f"bag {p}: unreadable ({type(exc).__name__}: {exc})") from None


def _topic_conns(reader, topic, path):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        raise InputError(f"bag {path} has no topic {topic!r}; it has {have}")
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
        topics = {c.topic for c in reader.connections}
        conns = _topic_conns(reader, topic, path)
        bad = [c.msgtype for c in conns if not c.msgtype.endswith("JointState")]
        if bad:
            raise InputError(f"bag {path}: topic {topic!r} carries {bad[0]}, not sensor_msgs/JointState")
        for k, (conn, recv_ns, raw) in enumerate(reader.messages(connections=conns)):
            m = reader.deserialize(raw, conn.msgtype)
            st = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
            if st == 0:
                st, fallback = int(recv_ns), fallback + 1
            index = {str(nm): i for i, nm in enumerate(m.name)}
            missing = [nm for nm in names if nm not in index]
            if missing:
                raise InputError(f"bag {path}, message {k + 1} on {topic}: the robot's joint(s) {missing} are "
                                 f"missing (the message has {list(index)})")
            extra |= set(index) - set(names)
            sel = [index[nm] for nm in names]
            for arr, dest, what in ((m.position, q, "position"), (m.velocity, dq, "velocity"),
                                    (m.effort, tau, "effort")):
                a = np.asarray(arr, float)
                if a.size != len(index):
                    raise InputError(f"bag {path}, message {k + 1} on {topic}: {a.size} {what} values for "
                                     f"{len(index)} joint names (the pipeline needs position, velocity and effort)")
                dest.append(a[sel])
            stamps.append(st)
    if not stamps:
        raise InputError(f"bag {path}: topic {topic!r} has no messages")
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
        raise InputError("give labels as a topic or as a CSV of intervals, not both")
    if label_topic is None and labels_csv is None and LABEL_TOPIC in topics:
        label_topic = LABEL_TOPIC
        notes.append(f"labels read from {LABEL_TOPIC} (the topic this package writes them to)")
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
                raise InputError(f"bag {path}: label topic {topic!r} carries {conn.msgtype}, not std_msgs/Bool")
            ls.append(int(recv_ns))
            lv.append(bool(m.data))
    order = np.argsort(ls, kind="stable")
    ls, lv = np.array(ls, np.int64)[order], np.array(lv, bool)[order]
    i = np.searchsorted(ls, stamps, side="right") - 1
    return np.where(i >= 0, lv[np.maximum(i, 0)], False)


def _header(ts, ros1, stamp_ns):
    H, T = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    stamp = T(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    return H(seq=0, stamp=stamp, frame_id="") if ros1 else H(stamp=stamp, frame_id="")


def _joint_state(ts, ros1, stamp_ns, names, q, dq, tau):
    """A ``sensor_msgs/JointState``; ``q`` or ``dq`` None leaves that field empty (not measured)."""
    def arr(x):
        return np.zeros(0) if x is None else np.ascontiguousarray(x, float)

    return ts.types["sensor_msgs/msg/JointState"](header=_header(ts, ros1, stamp_ns), name=list(names),
                                                 position=arr(q), velocity=arr(dq), effort=arr(tau))


def check_bag_name(path, fmt):
    """Refuse an output whose name would be read back as another kind of bag than ``fmt``."""
    p = Path(path)
    if (p.suffix == ".bag") != (fmt == "ros1"):
        raise InputError(f"{p}: a ROS 1 bag is written as NAME.bag, and NAME.bag only as ROS 1 (format {fmt})")
    if p.suffix == ".mcap" and fmt != "mcap":
        raise InputError(f"{p}: NAME.mcap is written as one MCAP file; for a ROS 2 {fmt} folder, name it without "
                         ".mcap")
    if p.suffix == ".db3":
        raise InputError(f"{p}: a ROS 2 bag is a folder (metadata.yaml beside its .db3); name it without .db3")


class _BagWriter:
    """One writer for the three formats: ``add(topic, msgtype)``, ``write(conn, stamp_ns, msg)``."""

    def __init__(self, path, fmt):
        if fmt not in BAG_FORMATS:
            raise InputError(f"bag format must be one of {BAG_FORMATS}, got {fmt!r}")
        path = Path(path)
        if path.exists() or path.is_symlink():
            raise FileExistsError(f"{path} exists; choose another output")
        self.path, self.ros1 = path, fmt == "ros1"
        # OUT.mcap is one MCAP file: rosbags writes a ROS 2 folder, whose one .mcap (schemas included) is moved out
        self.folder = path.parent / f".{path.name}.partial-{os.getpid()}" if path.suffix == ".mcap" else None
        self.ts = _typestore(self.ros1)
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(self.folder or path, version=8, storage_plugin=plugin)

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, exc_type, *exc):
        self.w.close()
        if self.folder is not None:
            try:
                if exc_type is None:
                    (inner,) = self.folder.glob("*.mcap")
                    if self.path.exists():
                        raise FileExistsError(f"{self.path} appeared while it was written; nothing was replaced")
                    os.rename(inner, self.path)
            finally:
                shutil.rmtree(self.folder, ignore_errors=True)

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
    check_bag_name(path, fmt)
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


def result_bag_format(in_path, out_path, fmt: str | None = None) -> str:
    """The format :func:`write_result_bag` writes ``out_path`` in for the input bag ``in_path``: the input's family
    and, unless ``fmt`` or the name ``OUT.mcap`` says otherwise, its storage format; a name that would be read back
    as another kind of bag, or an output that exists, is refused (call it before the work)."""
    if not is_bag(in_path):
        raise InputError(f"--write-bag needs a bag as --log ({in_path} is a CSV log)")
    ros1_in = Path(in_path).suffix == ".bag"
    out = Path(out_path)
    fmt = fmt or ("mcap" if out.suffix == ".mcap" and not ros1_in else bag_format(in_path))
    if (fmt == "ros1") != ros1_in:
        raise InputError(f"--write-bag writes a bag of the input's family ({'ROS 1' if ros1_in else 'ROS 2'}); got "
                         f"{out.name} (format {fmt})")
    check_bag_name(out, fmt)
    if out.exists() or out.is_symlink():
        raise FileExistsError(f"{out} exists; choose another output")
    return fmt


def write_result_bag(in_path, out_path, stamps_ns, joint_names, residuals: dict, thresholds: dict, alarms: dict,
                     fmt: str | None = None) -> Path:
    """The input bag's messages (copied byte for byte) plus, per observer, ``/nsomo/<obs>/residual``,
    ``threshold_lower``, ``threshold_upper`` and ``alarm`` (module docstring).

    ``residuals[obs]`` is ``(N, n)``, ``thresholds[obs]`` ``(N, 2n)``: the band's lower bounds of the n joints
    then their upper bounds (N·m), ``alarms[obs]`` ``(N, n)`` per-joint flags (eq. 49) or ``(N,)``; sample k is
    stamped ``stamps_ns[k]``, the stamp of the input message. The output is of the input's family (ROS 1 for a
    ``.bag``, else ROS 2) and, unless ``fmt`` says otherwise, of its storage format; ``OUT.mcap`` is one MCAP file.
    """
    out = Path(out_path)
    fmt = result_bag_format(in_path, out, fmt)
    stamps = np.asarray(stamps_ns, np.int64)
    names = list(joint_names)
    with _BagWriter(out, fmt) as bw, _reader(in_path) as reader:
        Array, Status, KV = (bw.ts.types[f"diagnostic_msgs/msg/{k}"]
                             for k in ("DiagnosticArray", "DiagnosticStatus", "KeyValue"))
        copies = {c.id: bw.add(c.topic, c.msgtype, typestore=reader.typestore) for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            bw.write_raw(copies[conn.id], t_ns, raw)
        for obs in residuals:
            base = f"/nsomo/{obs.lower()}"
            cr, cl, cu = (bw.add(f"{base}/{k}", "sensor_msgs/msg/JointState")
                          for k in ("residual", "threshold_lower", "threshold_upper"))
            ca = bw.add(f"{base}/alarm", "diagnostic_msgs/msg/DiagnosticArray")
            r, th, al = np.asarray(residuals[obs]), np.asarray(thresholds[obs]), np.asarray(alarms[obs], bool)
            n = r.shape[1]
            per_joint = al.reshape(al.shape[0], -1)
            for k, st in enumerate(stamps):
                bw.write(cr, st, _joint_state(bw.ts, bw.ros1, st, names, None, None, r[k]))
                bw.write(cl, st, _joint_state(bw.ts, bw.ros1, st, names, None, None, th[k, :n]))
                bw.write(cu, st, _joint_state(bw.ts, bw.ros1, st, names, None, None, th[k, n:]))
                flagged = [names[j] for j in np.flatnonzero(per_joint[k])] if per_joint.shape[1] == n else []
                hit = bool(per_joint[k].any())
                values = [KV(key="collision", value="true" if hit else "false")]
                if flagged:
                    values += [KV(key="flagged_joints", value=",".join(flagged)),
                               KV(key="isolated_joint", value=flagged[-1])]  # eq. (50): the highest flagged joint
                status = Status(level=Status.ERROR if hit else Status.OK, name=f"nsomo/{obs.lower()}",
                                message="collision" if hit else "no collision", hardware_id="", values=values)
                bw.write(ca, st, Array(header=_header(bw.ts, bw.ros1, st), status=[status]))
    return out
