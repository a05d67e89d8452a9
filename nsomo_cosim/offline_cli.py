"""``nsomo-cosim offline``: observers, TVDT and detection on a recorded log (any URDF robot)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .results import result_folder, versions, write_json


def add_parser(sub):
    p = sub.add_parser(
        "offline", help="run GM/SOMO/NSOMO and the detector on a recorded CSV log of any URDF robot",
        description="Log format: CSV with header t, q1..qn, dq1..dqn, tau1..taun [, ddq1..ddqn] [, label]. "
        "See the README (section 'Recorded logs').")
    p.add_argument("--urdf", required=True, metavar="FILE", help="robot description for the observer's model")
    p.add_argument("--log", required=True, metavar="FILE.csv")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--extras", metavar="FILE.json", help="robot extras: armature, payload, torque sign/scale, friction")
    p.add_argument("--friction", metavar="FILE.json", help="a friction model (overrides the extras' friction)")
    p.add_argument("--identify-friction", action="store_true",
                   help="fit viscous + Coulomb + offset friction by least squares on the (collision-free part of "
                   "the) log and write DIR/friction.json")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tvdt", metavar="FILE.json", help="a TVDT threshold file (one for all observers)")
    g.add_argument("--identify", action="store_true", help="identify a TVDT per observer from the log")
    p.add_argument("--identify-fraction", type=float, default=1.0, metavar="F",
                   help="identify on the first F of the log, evaluate on the rest (default 1)")
    p.add_argument("--threshold", type=float, default=None, metavar="NM", help="fixed threshold without TVDT")
    p.add_argument("--safety", type=float, default=1.2, help="TVDT margin safety factor (default 1.2)")
    p.add_argument("--sort", action="store_true", help="sort non-monotonic time stamps instead of refusing")
    p.add_argument("--robot", default="", help="robot name stored in / checked against TVDT files")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_cmd)


def _cmd(args):
    from .detection import TVDT
    from .friction import friction_from_dict, identify_viscous_coulomb
    from .offline import RobotExtras, accelerations, read_log, run_offline
    from .robot_model import URDFModel

    if not 0 < args.identify_fraction <= 1:
        raise ValueError(f"--identify-fraction must be in (0, 1], got {args.identify_fraction}")
    model = URDFModel(args.urdf)
    extras = RobotExtras.load(args.extras, model.n) if args.extras else RobotExtras()
    if extras.armature is not None or extras.payload is not None:  # what a URDF does not hold
        model = URDFModel(args.urdf, armature=extras.armature, payload=extras.payload)
    robot = args.robot or extras.robot
    log = read_log(args.log, n=model.n, sort=args.sort)
    if args.friction:
        extras.friction = friction_from_dict(json.loads(Path(args.friction).read_text()), model.n)
    fitted = None
    if args.identify_friction:
        n_id = int(round(args.identify_fraction * len(log.t)))
        free = slice(0, n_id) if log.label is None else ~log.label[:n_id]
        ddq = log.ddq if log.ddq is not None else accelerations(log.t, log.dq)
        rb = model.inverse_dynamics(log.q[:n_id], log.dq[:n_id], ddq[:n_id])
        y = extras.corrected_torque(log.tau[:n_id]) - rb
        fitted = identify_viscous_coulomb(log.dq[:n_id][free], y[free])
        extras.friction = fitted
    tvdt = TVDT.load(args.tvdt, robot=robot or None, n=model.n) if args.tvdt else None
    with result_folder(args.out, overwrite=args.overwrite) as tmp:
        r = run_offline(log, model, extras, tvdt=tvdt, identify=args.identify,
                        identify_fraction=args.identify_fraction, safety=args.safety, threshold=args.threshold,
                        robot=robot)
        np.savez_compressed(tmp / "estimates.npz", t=log.t, **{f"{k}.tau_ext": v for k, v in r["estimates"].items()},
                            **{f"{k}.flags": v for k, v in r["flags"].items()}, ddq_offline=r["ddq_offline"],
                            ddq_online=r["ddq_online"])
        write_json(tmp / "events.json", r["events"])
        for k, T in r["tvdt"].items():
            if args.identify:
                T.save(tmp / f"tvdt_{k}.json")
        if fitted is not None:
            write_json(tmp / "friction.json", fitted.to_dict())
        write_json(tmp / "metrics.json", {"metrics": r["metrics"], "notes": r["notes"],
                                          "ddq_online_vs_offline_rms": r["ddq_online_vs_offline_rms"],
                                          "config": {k: v for k, v in vars(args).items() if k != "func"},
                                          "versions": versions()})
        from .plotting import plot_estimates

        n = log.n
        plot_estimates(log.t, np.zeros((len(log.t), n)) if log.label is None else log.label[:, None] * np.ones(n),
                       r["estimates"], tmp / "residuals.png", joints=list(range(min(n, 4))),
                       title=f"offline: {Path(args.log).name}", truth_label="label" if log.label is not None else "0")
    for k, m in r["metrics"].items():
        extra = (f", detected {m['detected']}/{m['contacts']}, mean delay {m['mean_delay_ms']:.1f} ms, "
                 f"false alarms {m['false_alarm_events']}") if "contacts" in m else ""
        print(f"{k:6s} RMS residual {np.round(m['rms_residual_nm'], 3).tolist()} N·m, alarm events "
              f"{m['alarm_events']}{extra}")
    for note in r["notes"]:
        print("note:", note)
    print(f"wrote {args.out}/")
    return 0
