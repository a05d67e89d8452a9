"""Recorded logs of any robot: the CSV format, reading and writing it, plausibility, and robot extras.

Log format (CSV with a header row; one row per sample; SI units)::

    t, q1..qn, dq1..dqn, tau1..taun [, ddq1..ddqn] [, label]

``t`` in s (irregular steps allowed: the observers use the actual step), ``q`` rad,
``dq`` rad/s, ``tau`` the measured joint torque N·m, optional ``ddq`` rad/s² and
``label`` (1 during a collision, 0 otherwise). Missing columns, NaN cells, and
non-monotonic time stamps are refused with the row or column named (``sort=True``
sorts instead, and says how many rows moved); nothing is dropped silently.

Robot extras (JSON) hold what a URDF does not::

    {"robot": "panda", "armature": [...n] kg m^2, "payload": {"mass": kg, "com": [x, y, z] m},
     "torque_sign": [...n], "torque_scale": [...n],
     "friction": {"model": "sigmoid", "phi1": [...], "phi2": [...], "phi3": [...]}
               | {"model": "viscous_coulomb", "viscous": [...], "coulomb": [...], "offset": [...]}}

The measured torque enters the observers as ``sign * scale * tau``; the friction model is
the known internal disturbance ``rho`` (eq. 4) the observers compensate.
"""

from __future__ import annotations

import csv
import gzip
import itertools
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._files import check_input_file, load_json
from ._validation import as_float_array, check_finite, check_positive
from .errors import InputError
from .friction import friction_from_dict
from .logdata import LogData, labels_from_intervals
from .resources import open_text

__all__ = ["LogData", "read_log", "read_any", "write_log", "check_plausible", "PLAUSIBLE", "RobotExtras"]


#: what a plausible log of a robot arm stays within (SI units); beyond it :func:`check_plausible` refuses
PLAUSIBLE = {"min_rows": 50, "q_abs_rad": 4 * np.pi, "dq_abs_rad_s": 20.0, "tau_abs_nm": 1e4,
             "step_s": (1e-5, 1.0), "gap_steps": 100}


def check_plausible(log: LogData, where: str = "log") -> None:
    """Refuse a log that is probably in other units or broken (one line naming the problem): fewer than 50
    rows; joint angles beyond ±4π rad (degrees?); speeds beyond 20 rad/s; torques beyond 10⁴ N·m; a median
    step outside [10 µs, 1 s] (milliseconds for seconds?); a gap of more than 100 median steps. The CLI's
    ``--accept-implausible`` skips this check."""
    P = PLAUSIBLE
    if log.t.size < P["min_rows"]:
        raise InputError(f"{where} has {log.t.size} rows; at least {P['min_rows']} are needed")
    for name, x, lim, hint in (("q", log.q, P["q_abs_rad"], "angles in degrees?"),
                               ("dq", log.dq, P["dq_abs_rad_s"], "speeds in deg/s?"),
                               ("tau", log.tau, P["tau_abs_nm"], "torques in N·mm or raw units?")):
        m = float(np.abs(x).max())
        if m > lim:
            j = int(np.unravel_index(np.argmax(np.abs(x)), x.shape)[1]) + 1
            raise InputError(f"{where}: |{name}{j}| reaches {m:.4g}, beyond {lim:.4g} ({hint}); pass "
                             "--accept-implausible if it is right")
    dt = np.diff(log.t)
    h = float(np.median(dt))
    if not P["step_s"][0] <= h <= P["step_s"][1]:
        raise InputError(f"{where}: median time step {h:.4g} s is outside [{P['step_s'][0]:g}, {P['step_s'][1]:g}] s "
                         "(time in ms?); pass --accept-implausible if it is right")
    k = int(np.argmax(dt))
    if dt[k] > P["gap_steps"] * h:
        raise InputError(f"{where}: a gap of {dt[k]:.4g} s ({dt[k] / h:.0f} median steps) at t = {log.t[k]:.4g} s; "
                         "split the log there, or pass --accept-implausible")


#: rows parsed at a time by :func:`read_log` (numpy's C parser on each block; the columns are filled in place)
CHUNK_ROWS = 65536


def _malformed_row(path, header: list):
    """Raise the error that names the first malformed row of a CSV log (a pass that streams the rows)."""
    ncols = len(header)
    with open_text(path) as f:
        f.readline()
        try:
            _first_bad_cell(path, header, ncols, csv.reader(f))
        except csv.Error as exc:
            raise InputError(f"log {path}: a row is not CSV ({exc})") from None
    raise InputError(f"log {path}: cannot be read as numbers (no row found at fault)")


def _first_bad_cell(path, header, ncols, reader):
    """Raise the error naming the first row of ``reader`` with a wrong cell count or a cell that is no number."""
    for r, row in enumerate(reader):
        if not row:
            continue
        if len(row) != ncols:
            raise InputError(f"log {path}: row {r + 2} has {len(row)} cells, the header has {ncols}")
        for name, cell in zip(header, row, strict=True):
            try:
                float(cell)
            except ValueError:
                raise InputError(f"log {path}: row {r + 2}, column {name!r}: {cell!r} is not a number") from None


def _parse_rows(path, header: list, groups: dict) -> dict:
    """The data rows of a CSV log into one array per group (``name -> column indices``), in two streaming passes
    (count the rows, then parse blocks of :data:`CHUNK_ROWS` with numpy's C parser and copy each group's columns
    into place): memory is the output arrays plus one block, whatever the log's length."""
    ncols = len(header)
    with open_text(path) as f:
        f.readline()
        N = sum(1 for line in f if line.strip())
    out = {k: np.empty((N, len(c))) for k, c in groups.items()}
    first_bad, bad_rows, i = None, 0, 0
    with open_text(path) as f:
        f.readline()
        line_no = 1  # of the header
        while True:
            lines = [x for x in itertools.islice(f, CHUNK_ROWS)]
            if not lines:
                break
            kept = [x for x in lines if x.strip()]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    block = (np.loadtxt(kept, delimiter=",", ndmin=2, dtype=float, comments=None) if kept
                             else np.empty((0, ncols)))
            except ValueError:
                _malformed_row(path, header)
            if block.shape[1] != ncols or i + len(block) > N:
                _malformed_row(path, header)
            fin = np.isfinite(block)
            if not fin.all():
                rows = np.nonzero(~fin.all(axis=1))[0]
                bad_rows += rows.size
                if first_bad is None:
                    rows_in_file = [line_no + 1 + j for j, x in enumerate(lines) if x.strip()]
                    first_bad = (rows_in_file[rows[0]], header[int(np.argmin(fin[rows[0]]))])
            for k, c in groups.items():
                out[k][i:i + len(block)] = block[:, c]
            i += len(block)
            line_no += len(lines)
    if first_bad is not None:
        raise InputError(f"log {path}: NaN or inf at row {first_bad[0]}, column {first_bad[1]!r} "
                         f"({bad_rows} bad row(s) in all)")
    return {k: v[:i] for k, v in out.items()}


def read_log(path, n: int | None = None, sort: bool = False) -> LogData:
    """Read a CSV log (see the module docstring); ``n`` = expected joint count. Any length: the rows are parsed
    in blocks straight into the output arrays. A file that is not UTF-8 text, or a damaged or cut ``.gz``, is
    refused with its name (a ValueError)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"log {path} is a folder without metadata.yaml: neither a CSV log nor a ROS 2 bag")
    try:
        return _read_log(path, n, sort)
    except (UnicodeDecodeError, EOFError, gzip.BadGzipFile, zlib.error) as exc:
        what = "a damaged or truncated gzip file" if path.suffix == ".gz" else "not a UTF-8 text file"
        raise InputError(f"log {path}: {what} ({type(exc).__name__}: {exc})") from None


#: the longest header line a CSV log may have (a 512-joint log's header is about 10 KiB)
MAX_HEADER_BYTES = 1 << 20


def _read_log(path: Path, n, sort) -> LogData:
    check_input_file(path, "log file")
    with open_text(path) as f:  # plain or gzipped CSV
        line = f.readline(MAX_HEADER_BYTES + 1)
    if len(line) > MAX_HEADER_BYTES:
        raise InputError(f"log {path}: the header line is over {MAX_HEADER_BYTES:,} characters (not a CSV log?)")
    try:
        header = [h.strip().lstrip("\ufeff") for h in next(csv.reader([line]), [])]
    except csv.Error as exc:
        raise InputError(f"log {path}: the header line is not CSV ({exc})") from None
    if not header or header == [""]:
        raise InputError(f"log file {path} is empty")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"log {path}: column(s) {dup} appear more than once in the header; which one is meant?")
    if "t" not in header:
        raise InputError(f"log {path}: missing column 't'")
    nq = sum(1 for h in header if h.startswith("q") and h[1:].isdigit())
    if nq == 0:
        raise InputError(f"log {path}: no q1..qn columns")
    if n is not None and nq != n:
        raise InputError(f"log {path} has {nq} joints (q1..q{nq}) but the robot model has {n}")
    need = [f"{p}{i}" for p in ("q", "dq", "tau") for i in range(1, nq + 1)]
    missing = [c for c in need if c not in header]
    if missing:
        raise InputError(f"log {path}: missing column(s) {missing}")
    has_ddq = all(f"ddq{i}" in header for i in range(1, nq + 1))
    idx = {h: i for i, h in enumerate(header)}
    groups = {"t": [idx["t"]], **{p: [idx[f"{p}{i}"] for i in range(1, nq + 1)]
                                   for p in ("q", "dq", "tau", *(("ddq",) if has_ddq else ()))}}
    if "label" in idx:
        groups["label"] = [idx["label"]]
    data = _parse_rows(path, header, groups)
    t = data["t"][:, 0]
    if len(t) < 2:
        raise InputError(f"log {path}: at least two samples are needed")
    notes = []
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        if not sort:
            raise InputError(f"log {path}: time stamps not strictly increasing at row {k + 3} "
                             f"(t = {t[k + 1]} after {t[k]}); pass sort=True (--sort) to sort them")
        order = np.argsort(t, kind="stable")
        moved = int(np.sum(order != np.arange(len(t))))
        data = {k: v[order] for k, v in data.items()}
        t = data["t"][:, 0]
        if np.any(np.diff(t) == 0):
            dup = int(np.sum(np.diff(t) == 0))
            raise InputError(f"log {path}: {dup} duplicate time stamp(s) after sorting; refusing to guess")
        notes.append(f"sorted: {moved} rows moved to make t increasing")
    label = data["label"][:, 0] if "label" in data else None
    if label is not None and not np.all(np.isin(label, (0.0, 1.0))):
        raise InputError(f"log {path}: the label column must hold 0 or 1")
    return LogData(np.ascontiguousarray(t), data["q"], data["dq"], data["tau"], data.get("ddq"),
                   None if label is None else label.astype(bool), notes)


def read_any(path, joint_names, sort: bool = False, topic: str = "/joint_states", label_topic: str | None = None,
             labels_csv=None) -> LogData:
    """A CSV log (:func:`read_log`) or a ROS bag of ``sensor_msgs/JointState`` (:mod:`nsomo_cosim.bags`), for the
    robot whose joints are ``joint_names`` (a bag's joints are matched by name, a CSV's by column order)."""
    from .bags import is_bag, read_joint_states

    if is_bag(path):  # a bag is always put in stamp order (and says so), whatever ``sort``
        return read_joint_states(path, joint_names, topic=topic, label_topic=label_topic, labels_csv=labels_csv)
    if label_topic is not None:
        raise InputError(f"--label-topic is for bags; {path} is a CSV log (give it a label column)")
    log = read_log(path, n=len(joint_names), sort=sort)
    if labels_csv is not None:
        log.label = labels_from_intervals(labels_csv, log.t)
    return log


def load_robot_log(urdf, log_path, extras_path=None, *, sort: bool = False, plausible: bool = True,
                   topic: str = "/joint_states", label_topic: str | None = None, labels_csv=None):
    """The load step of every recorded-log command: the robot model of ``urdf`` with the extras' armature and
    payload (what a URDF does not hold), the extras (:class:`RobotExtras`, empty without a file), and the log read
    by :func:`read_any`, checked by :func:`check_plausible` unless ``plausible`` is false. Returns
    ``(model, extras, log)``; the log's torque is as recorded (``extras.corrected_torque`` applies sign and scale).
    """
    from .robot_model import URDFModel

    base = URDFModel(urdf)
    extras = RobotExtras.load(extras_path, base.n) if extras_path else RobotExtras()
    model = URDFModel(urdf, armature=extras.armature, payload=extras.payload) if (
        extras.armature is not None or extras.payload is not None) else base
    log = read_any(log_path, model.joint_names, sort=sort, topic=topic, label_topic=label_topic,
                   labels_csv=labels_csv)
    if plausible:
        check_plausible(log, where=f"log {Path(log_path).name}")
    return model, extras, log


def write_log(path, t, q, dq, tau, ddq=None, label=None) -> Path:
    """Write a log in the CSV format of the module docstring (``ddq`` and ``label`` columns where given)."""
    path = Path(path)
    q = np.asarray(q)
    n = q.shape[1]
    header = ["t"] + [f"{p}{i}" for p in ("q", "dq", "tau") for i in range(1, n + 1)]
    cols = [np.asarray(t)[:, None], q, dq, tau]
    if ddq is not None:
        header += [f"ddq{i}" for i in range(1, n + 1)]
        cols.append(ddq)
    if label is not None:
        header.append("label")
        cols.append(np.asarray(label, float)[:, None])
    data = np.hstack(cols)
    with open(path, "w", newline="") as f:
        f.write(",".join(header) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.10g")
    return path


@dataclass
class RobotExtras:
    robot: str = ""
    armature: np.ndarray | None = None
    payload: tuple | None = None
    torque_sign: np.ndarray | None = None
    torque_scale: np.ndarray | None = None
    friction: object = None

    @classmethod
    def load(cls, path, n: int) -> RobotExtras:
        d = load_json(path, "robot extras file")
        if not isinstance(d, dict):
            raise InputError(f"robot extras file {path} must hold a JSON object, got {type(d).__name__}")
        allowed = {"robot", "armature", "payload", "torque_sign", "torque_scale", "friction", "comment"}
        unknown = set(d) - allowed
        if unknown:
            raise InputError(f"robot extras file {path}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")

        def vec(k):
            if k not in d:
                return None
            v = as_float_array(f"robot extras {k}", d[k])
            if v.size not in (1, n) or v.ndim > 1:
                raise InputError(f"robot extras {k} has {v.size} entries, the robot has {n} joints")
            return check_finite(f"robot extras {k}", np.broadcast_to(v, (n,)).copy())

        arm, sign, scale = vec("armature"), vec("torque_sign"), vec("torque_scale")
        if arm is not None and np.any(arm < 0):
            raise InputError(f"robot extras armature must be >= 0 (kg m^2), got {arm.tolist()}")
        if sign is not None and not np.all(np.isin(sign, (-1.0, 1.0))):
            raise InputError(f"robot extras torque_sign must be +1 or -1 per joint, got {sign.tolist()}")
        if scale is not None and np.any(scale <= 0):
            raise InputError(f"robot extras torque_scale must be > 0 per joint (a sign goes in torque_sign), got "
                             f"{scale.tolist()}")
        payload = None
        if "payload" in d:
            pl = d["payload"]
            if not isinstance(pl, dict) or "mass" not in pl or set(pl) - {"mass", "com"}:
                raise InputError(f"robot extras payload must be {{\"mass\": kg, \"com\": [x, y, z] m}}, got {pl!r}")
            mass = check_positive("robot extras payload mass (kg)", as_float_array("payload mass", pl["mass"]))
            com = check_finite("robot extras payload com (m)", pl.get("com", (0.0, 0.0, 0.0)))
            if np.ndim(mass) != 0 or np.shape(com) != (3,):
                raise InputError(f"robot extras payload: mass must be one number and com three, got {pl!r}")
            payload = (float(mass), tuple(float(c) for c in com))
        try:
            fr = friction_from_dict(d["friction"], n, f"robot extras {path} friction") if "friction" in d else None
        except KeyError as exc:
            raise InputError(f"robot extras friction lacks {exc}") from None
        if "robot" in d and not isinstance(d["robot"], str):
            raise InputError(f"robot extras robot must be a name (string), got {d['robot']!r}")
        return cls(d.get("robot", ""), arm, payload, sign, scale, fr)

    def corrected_torque(self, tau):
        tau = np.asarray(tau, float)
        if self.torque_sign is not None:
            tau = tau * self.torque_sign
        if self.torque_scale is not None:
            tau = tau * self.torque_scale
        return tau
