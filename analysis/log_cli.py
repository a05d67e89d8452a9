"""``nsomo-cosim log convert IN OUT``: CSV logs and ROS bags of ``sensor_msgs/JointState``, both ways."""

from __future__ import annotations

from pathlib import Path

from nsomo_cosim.errors import InputError


def _joint_names(args, n=None):
    if args.urdf:
        from nsomo_cosim.robot_model import URDFModel

        names = URDFModel(args.urdf).joint_names
    elif args.joints:
        names = [x.strip() for x in args.joints.split(",") if x.strip()]
    else:
        raise InputError("name the joints: --urdf FILE (its joint names) or --joints a,b,c")
    if n is not None and len(names) != n:
        raise InputError(f"{len(names)} joint names for a log of {n} joints")
    return names


def _convert(args):
    from nsomo_cosim.bags import LABEL_TOPIC, check_bag_name, is_bag, read_joint_states, write_joint_states
    from nsomo_cosim.logs import read_log, write_log

    src, dst = Path(args.src), Path(args.dst)
    if dst.exists():
        raise FileExistsError(f"{dst} exists; choose another output")
    if is_bag(src):
        if is_bag(dst) or dst.suffix != ".csv":
            raise InputError(f"a bag converts to a .csv log, got {dst}")
        log = read_joint_states(src, _joint_names(args), topic=args.topic, label_topic=args.label_topic)
        write_log(dst, log.t, log.q, log.dq, log.tau, label=log.label)
        what = f"{log.t.size} samples of {log.n} joints"
    else:
        if dst.suffix == ".csv":
            raise InputError(f"a CSV log converts to a bag; {dst} ends in .csv")
        fmt = args.format or {".bag": "ros1", ".mcap": "mcap"}.get(dst.suffix, "sqlite3")
        check_bag_name(dst, fmt)  # before reading: an output read back as another kind is refused
        log = read_log(src)
        write_joint_states(dst, log, _joint_names(args, log.n), topic=args.topic, fmt=fmt,
                           label_topic=(args.label_topic or LABEL_TOPIC) if log.label is not None else None)
        what = f"{log.t.size} messages on {args.topic} ({fmt})"
    for note in log.notes:
        print("note:", note)
    print(f"wrote {dst}: {what}")
    return 0


def register(sub):
    p = sub.add_parser("log", help="convert logs between the CSV format and ROS bags", description="Log tools.")
    ls = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND", required=True)
    c = ls.add_parser("convert", help="CSV -> bag (OUT.mcap: one MCAP file; OUT.bag: ROS 1; another name: a ROS 2 "
                      "folder) or bag -> CSV",
                      description="Convert a log. Joint names come from --urdf or --joints (a bag's joints are "
                      "matched by name; a CSV's columns are in that order).")
    c.add_argument("src", metavar="IN")
    c.add_argument("dst", metavar="OUT")
    c.add_argument("--urdf", metavar="FILE", help="take the joint names from this URDF")
    c.add_argument("--joints", metavar="A,B,...", help="the joint names, in the CSV's column order")
    c.add_argument("--topic", default="/joint_states", help="the JointState topic (default /joint_states)")
    c.add_argument("--label-topic", metavar="TOPIC", help="std_msgs/Bool labels: read from / written to this topic "
                   "(default /collision_label: written when the CSV has a label column, read when the bag has it)")
    c.add_argument("--format", choices=("sqlite3", "mcap", "ros1"), help="bag format for CSV -> bag (default "
                   "ros1 for OUT.bag, one MCAP file for OUT.mcap, else a ROS 2 sqlite3 folder; mcap with another "
                   "name: a ROS 2 MCAP folder)")
    c.set_defaults(func=_convert)
