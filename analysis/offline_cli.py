"""``nsomo-cosim offline``: detectors for recorded logs (CSV or ROS bags) of any URDF robot: identify, calibrate,
detect, and the one-log ``run``."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from nsomo_cosim._validation import check_safety
from nsomo_cosim.errors import InputError
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.scoring import FALSE_ALARM_BUDGET, describe_delay

from ._options import add_out_options

SUBCOMMANDS = ("run", "identify", "detect", "calibrate")
#: a leave-one-log-out false-alarm fraction above this makes `identify` warn (the standard budget, 0.5 %)
LOO_WARN_FRACTION = FALSE_ALARM_BUDGET


def add_parser(sub):
    top = sub.add_parser(
        "offline", help="recorded logs (CSV or ROS bags) of any URDF robot: identify a detector on free-motion "
        "logs, calibrate it, detect with it (or the one-log 'run')",
        description="Logs: CSV with header t, q1..qn, dq1..dqn, tau1..taun [, ddq1..ddqn] [, label], or a ROS bag "
        "of sensor_msgs/JointState. 'nsomo-cosim offline --urdf ...' without a subcommand is 'offline run'.")
    osub = top.add_subparsers(dest="offline_command", metavar="SUBCOMMAND", required=True)
    _add_identify(osub)
    _add_detect(osub)
    _add_calibrate(osub)
    p = osub.add_parser("run", help="observers, TVDT and detection on one log (identification on part of it)",
                        description="One log: observers, optional TVDT identification on its first fraction, "
                        "detection and scores.")
    p.add_argument("--urdf", required=True, metavar="FILE", help="robot description for the observer's model")
    p.add_argument("--log", required=True, metavar="FILE.csv|BAG")
    _bag_options(p)
    add_out_options(p)
    p.add_argument("--extras", metavar="FILE.json", help="robot extras: armature, payload, torque sign/scale, friction")
    p.add_argument("--friction", metavar="FILE.json", help="a friction model (overrides the extras' friction)")
    p.add_argument("--identify-friction", action="store_true",
                   help="fit viscous + Coulomb + offset friction by least squares on the (collision-free part of "
                   "the) log and write DIR/friction.json")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tvdt", metavar="FILE.json", help="a TVDT threshold file: used for the observer it names (its "
                   "'observer' field), or for all when it names none")
    g.add_argument("--identify", action="store_true", help="identify a TVDT per observer from the log")
    p.add_argument("--identify-fraction", type=float, default=1.0, metavar="F",
                   help="identify on the first F of the log, evaluate on the rest (default 1)")
    p.add_argument("--threshold", default=None, metavar="NM[,NM...]",
                   help="fixed threshold without TVDT: one value (N·m) for all joints or one per joint")
    p.add_argument("--safety", type=float, default=1.2, help="TVDT margin safety factor (default 1.2)")
    p.add_argument("--cutoff", type=float, default=None, metavar="HZ",
                   help="low-pass cutoff of the accelerations (default 20 Hz, or a quarter of the sample rate)")
    p.add_argument("--sort", action="store_true", help="sort non-monotonic time stamps instead of refusing")
    p.add_argument("--accept-implausible", action="store_true",
                   help="accept a log that fails the plausibility check (units, steps, gaps; see the README)")
    p.add_argument("--robot", default="", help="robot name stored in / checked against TVDT files")
    p.set_defaults(func=_cmd)


def _cmd(args):
    from nsomo_cosim._files import load_json
    from nsomo_cosim.friction import friction_from_dict, identify_viscous_coulomb
    from nsomo_cosim.logs import load_robot_log
    from nsomo_cosim.offline import run_offline
    from nsomo_cosim.signals import accelerations
    from nsomo_cosim.thresholds import TVDT

    if not 0 < args.identify_fraction <= 1:
        raise InputError(f"--identify-fraction must be in (0, 1], got {args.identify_fraction}")
    check_safety("--safety", args.safety)
    threshold = None
    if args.threshold is not None:  # checked before the log is read
        try:
            threshold = np.array([float(x) for x in args.threshold.split(",")])
        except ValueError:
            raise InputError(f"--threshold takes numbers (N·m) separated by commas, got {args.threshold!r}") from None
    model, extras, log = load_robot_log(args.urdf, args.log, args.extras, sort=args.sort,
                                        plausible=not args.accept_implausible, topic=args.topic,
                                        label_topic=args.label_topic, labels_csv=args.labels)
    if threshold is not None and (threshold.size not in (1, model.n) or not np.all(np.isfinite(threshold))
                                  or np.any(threshold <= 0)):
        raise InputError(f"--threshold needs 1 or {model.n} finite values > 0 (N·m), got {args.threshold!r}")
    robot = args.robot or extras.robot
    if args.friction:
        extras.friction = friction_from_dict(load_json(args.friction, "friction model file"), model.n,
                                             f"friction model file {args.friction}")
    fitted = None
    if args.identify_friction:
        n_id = int(round(args.identify_fraction * len(log.t)))
        free = slice(0, n_id) if log.label is None else ~log.label[:n_id]
        ddq = log.ddq if log.ddq is not None else accelerations(log.t, log.dq, args.cutoff)
        rb = model.inverse_dynamics(log.q[:n_id], log.dq[:n_id], ddq[:n_id])
        y = extras.corrected_torque(log.tau[:n_id]) - rb
        fitted = identify_viscous_coulomb(log.dq[:n_id][free], y[free])
        extras.friction = fitted
    tvdt = TVDT.load(args.tvdt, robot=robot or None, n=model.n) if args.tvdt else None
    if tvdt is not None and tvdt.observer:  # a file names its observer: use it for that one only
        tvdt = {tvdt.observer: tvdt}
    if not (args.identify or tvdt is not None or threshold is not None):
        print("note: detection is off (no --identify, --tvdt or --threshold): residuals only, no alarms")
    with result_folder(args.out, overwrite=args.overwrite) as tmp:
        r = run_offline(log, model, extras, tvdt=tvdt, identify=args.identify,
                        identify_fraction=args.identify_fraction, safety=args.safety, threshold=threshold,
                        robot=robot, cutoff_hz=args.cutoff)
        np.savez_compressed(tmp / "estimates.npz", t=log.t, **{f"{k}.tau_ext": v for k, v in r["estimates"].items()},
                            **{f"{k}.flags": v for k, v in r["flags"].items()},
                            **({} if r["ddq_offline"] is None else {"ddq_offline": r["ddq_offline"]}))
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
        from .plotting import plot_detection, thin_band

        bands = {}  # per observer its threshold band, thinned at once (a long log's TVDT envelopes are large)
        for k in r["estimates"]:
            T = r["tvdt"].get(k)
            if T is not None:
                bands[k] = thin_band(log.t, *T.envelope(log.q, log.dq, r["ddq_offline"]))
            elif threshold is not None:
                th = np.broadcast_to(np.broadcast_to(threshold, (log.n,)), log.q.shape)
                bands[k] = (-th, th)
        plot_detection(log.t, r["estimates"], bands, log.label, r["flags"], tmp / "residuals.png",
                       title=f"offline run: {Path(args.log).name}")
    for k, m in r["metrics"].items():
        delay = describe_delay(m["median_delay_ms"], m["max_delay_ms"], 1) if "events" in m else ""
        extra = (f", detected {m['detected']}/{m['events']}, {delay}, false-alarm samples {m['false_alarm_samples']} "
                 f"({100 * m['false_alarm_fraction']:.2f} % of label-0 samples)") if "events" in m else ""
        print(f"{k:6s} RMS residual {np.round(m['rms_residual_nm'], 3).tolist()} N·m, alarm events "
              f"{m['alarm_events']}{extra}")
    for note in r["notes"]:
        print("note:", note)
    print(f"wrote {args.out}/")
    return 0


def _bag_options(p):
    p.add_argument("--topic", default="/joint_states", metavar="TOPIC",
                   help="for a bag (ROS 2 folder, .mcap, ROS 1 .bag): the sensor_msgs/JointState topic (default "
                   "/joint_states)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--label-topic", metavar="TOPIC", help="for a bag: a std_msgs/Bool topic of collision labels")
    g.add_argument("--labels", metavar="FILE.csv", help="collision labels as intervals start_s,end_s on the log's time")


def _common(p, log_help, several: bool = False):
    p.add_argument("--log", action="append", required=True, metavar="FILE.csv|BAG", help=log_help)
    _bag_options(p)
    p.add_argument("--extras", action="append", default=[], metavar="FILE.json",
                   help="robot extras (armature, payload, torque sign/scale) of the --log before it; one per --log, "
                   "or one for all" if several else "robot extras (armature, payload, torque sign/scale) of the log")
    p.add_argument("--sort", action="store_true", help="sort non-monotonic time stamps instead of refusing")
    p.add_argument("--accept-implausible", action="store_true",
                   help="accept a log that fails the plausibility check (units, steps, gaps; see the README)")
    add_out_options(p)


def _add_identify(osub):
    p = osub.add_parser("identify", help="detector model from collision-free logs of several sessions: MODEL_DIR",
                        description="Identify the drive model (torque scale, friction) and per-observer thresholds on "
                        "collision-free logs (labelled samples are left out), and report leave-one-log-out false "
                        "alarms and synthetic-pulse detection.")
    p.add_argument("--urdf", required=True, metavar="FILE")
    _common(p, "a collision-free log (repeat for several sessions)", several=True)
    p.add_argument("--config", metavar="OBS.toml", help="observer parameters: tables [GM], [SOMO], [NSOMO] "
                   "(default: gains for the log's sample rate, see the README)")
    p.add_argument("--rule", choices=("fixed", "tvdt", "auto"), default="fixed",
                   help="threshold rule (default fixed: safety x max |r| over the logs; tvdt: the paper's eqs. "
                   "43-46; auto: per observer, the one the logs support when each is left out in turn)")
    p.add_argument("--safety", type=float, default=1.5, help="margin factor on the thresholds (default 1.5)")
    p.add_argument("--peak-quantile", type=float, default=1.0, metavar="Q",
                   help="the fixed rule's peak: this quantile of |r| over the logs' samples instead of the largest "
                   "(default 1: the max; 0.9995 found more slow pulses on all three robots' free logs within the "
                   "0.5 %% budget: docs/detection.md); with --rule auto, the fixed candidate's")
    p.add_argument("--nsomo-discretization", choices=("auto",), default=None,
                   help="auto: NSOMO's update (euler, implicit or exact) the logs support when each is left out in "
                   "turn, judged on slow pulses within the 0.5 %% budget (default: the sample rate's, or --config's)")
    p.add_argument("--robot", default="", help="robot name stored in the model")
    p.set_defaults(func=_cmd_identify)


def _add_detect(osub):
    p = osub.add_parser("detect", help="detect with a saved model: DIR/flags.csv, residuals.csv, metrics.json, figures",
                        description="Run a detector model on a log; with a label column, score it with the standard "
                        "metrics (README).")
    p.add_argument("--model", required=True, metavar="MODEL_DIR")
    _common(p, "the log to run the detector on")
    p.add_argument("--write-bag", metavar="OUT", help="for a bag log: write OUT, the input bag plus per observer "
                   "/nsomo/<obs>/residual, /threshold_lower, /threshold_upper (JointState effort) and /alarm "
                   "(DiagnosticArray), stamped like the input; in the input's storage format (OUT.mcap: one MCAP "
                   "file; OUT.bag for a ROS 1 input; another name: a ROS 2 folder)")
    p.set_defaults(func=_cmd_detect)


def _add_calibrate(osub):
    p = osub.add_parser("calibrate", help="refit the drive model and thresholds on a free run of today's session: "
                        "MODEL_DIR2", description="Calibrate a detector model on a collision-free run of the "
                        "deployment session, on the joints the run covers (refit: the drive model and thresholds "
                        "identified anew on the run where that narrows a threshold or today's run needs it wider; "
                        "friction: friction level, offset and threshold scale only, thresholds never narrowed).")
    p.add_argument("--model", required=True, metavar="MODEL_DIR")
    _common(p, "a collision-free run of the deployment session")
    p.add_argument("--method", choices=("refit", "friction"), default="refit",
                   help="refit (default) or friction (the method before; docs/detection.md compares them)")
    p.add_argument("--min-fraction", type=float, default=None,
                   help="thresholds never drop below this fraction of the identified ones (default: 0 for refit, 1 "
                   "for friction, which then never narrows a threshold)")
    p.add_argument("--safety", type=float, default=None,
                   help="margin over the calibration run's own residuals (default: 1.5 for refit, "
                   "nsomo_cosim.detector_model.REFIT_SAFETY, chosen on the UR10e's same-day trajectory pairs; "
                   "CALIBRATION_SAFETY, 1.3, for friction)")
    p.add_argument("--accept-short", action="store_true",
                   help="calibrate on a run shorter than nsomo_cosim.detector_model.MIN_CALIBRATION_S (20 s)")
    p.add_argument("--region", action="store_true",
                   help="detect with the calibration only inside the configurations the run visited, with the model "
                   "given outside: never worse than it in the studies, less of the calibration's gain "
                   "(docs/detection.md)")
    p.add_argument("--unguarded", action="store_true",
                   help="let the calibrated thresholds flag without the guard: by default the model given always "
                   "flags and the calibration's own flags count while few of them go unconfirmed by it "
                   "(nsomo_cosim.detector_model.GUARD; docs/detection.md)")
    p.set_defaults(func=_cmd_calibrate)


def _pairs(args):
    logs, extras = args.log, args.extras
    if len(extras) not in (0, 1, len(logs)):
        raise InputError(f"give one --extras per --log ({len(logs)}), one for all, or none; got {len(extras)}")
    ex = extras * len(logs) if len(extras) == 1 else (extras or [None] * len(logs))
    return list(zip(logs, ex, strict=True))


def _sessions(urdf, args):
    from nsomo_cosim.detector_model import load_session

    return [load_session(urdf, lg, ex, sort=args.sort, plausible=not args.accept_implausible, topic=args.topic,
                         label_topic=args.label_topic, labels_csv=args.labels) for lg, ex in _pairs(args)]


def _cmd_identify(args):
    from nsomo_cosim.detector_eval import (
        NSOMO_DISCRETIZATIONS,
        describe_score,
        leave_one_out,
        select_discretization,
        select_rule,
    )
    from nsomo_cosim.detector_model import check_peak_quantile, default_observers, identify, load_observer_config

    check_safety("--safety", args.safety)
    q = check_peak_quantile(args.peak_quantile, args.rule)
    sessions = _sessions(args.urdf, args)
    fs = 1.0 / float(np.median(np.concatenate([np.diff(s.t) for s in sessions])))
    observers = load_observer_config(args.config) if args.config else default_observers(fs)
    robot = args.robot or next((s.extras.robot for s in sessions if s.extras.robot), "")
    disc = None
    if args.nsomo_discretization == "auto":  # chosen first, then the rule (auto: on the chosen update)
        if "NSOMO" not in observers:
            raise InputError("--nsomo-discretization auto chooses NSOMO's update; --config has no [NSOMO]")
        observers, disc = select_discretization(args.urdf, sessions, [s.name for s in sessions], observers,
                                                "fixed" if args.rule == "auto" else args.rule, args.safety, robot,
                                                peak_quantile=q)
    with result_folder(args.out, overwrite=args.overwrite) as tmp:
        if args.rule == "auto":  # its leave-one-log-out of both rules is the choice's own report
            m, chosen = select_rule(args.urdf, sessions, [s.name for s in sessions], observers, args.safety, robot,
                                    peak_quantile=q)
            loo = []
        else:
            m = identify(args.urdf, sessions, observers, args.rule, args.safety, robot, peak_quantile=q)
            loo = leave_one_out(args.urdf, sessions, observers, args.rule, args.safety, robot,
                                peak_quantile=q) if len(sessions) > 1 else []
        m.provenance["rule"] = {"threshold": args.rule, "safety": args.safety, "sample_rate_hz": fs,
                                "peak_quantile": q}
        m.provenance["leave_one_log_out"] = loo
        if disc is not None:
            m.provenance["nsomo_discretization_selection"] = disc
        m.save(tmp, args.urdf)
    if disc is not None:
        print(f"NSOMO   update {disc['choice']}: " + ("; ".join(
            f"{d} {disc[d]['detected']}/{disc[d]['pulses']} slow pulses, {disc[d]['median_delay_ms']:.0f} ms, "
            f"{100 * disc[d]['worst_false_alarm_fraction']:.2f} % false alarms at worst"
            for d in NSOMO_DISCRETIZATIONS) if "why" not in disc else disc["why"]))
    if args.rule == "auto":
        for k, v in chosen.items():
            if "fixed" in v:
                f, t = v["fixed"], v["tvdt"]
                print(f"{k:6s} rule {v['rule']}: logs left out in turn, slow pulses: fixed {f['detected']}/"
                      f"{f['pulses']} ({100 * f['worst_false_alarm_fraction']:.2f} % false alarms at worst), tvdt "
                      f"{t['detected']}/{t['pulses']} ({100 * t['worst_false_alarm_fraction']:.2f} %)")
            else:
                print(f"{k:6s} rule {v['rule']}: {v['why']}")
    for k, T in m.thresholds.items():
        print(f"{k:6s} thresholds ({T.rule}, safety {T.safety:g}) {np.round(T.half_width(), 2).tolist()} N·m")
    print(f"torque scale {np.round(m.drive.scale, 3).tolist()}")
    for rec in loo:
        for k, v in rec["observers"].items():
            print(f"left out {rec['left_out']}: {k:6s} {describe_score(v)}")
    print(f"wrote {args.out}/ (model.json, robot.urdf)")
    _theory_line(m, fs)
    worst = max(((v["false_alarm_fraction"], k, rec["left_out"]) for rec in loo for k, v in rec["observers"].items()),
                default=None)
    if worst is not None and worst[0] > LOO_WARN_FRACTION:
        print(f"nsomo-cosim: warning: thresholds from the other logs raise false alarms on {100 * worst[0]:.2f} % of "
              f"{worst[2]}'s samples ({worst[1]}): the sessions differ more than the drive model follows. Check each "
              "log's --extras (armature, payload, torque sign and scale), or calibrate on the deployment day "
              "(offline calibrate)", file=sys.stderr)
    return 0


def _model_and_session(args, what):
    """The saved model, its URDF and the one --log as a session (refused for another robot)."""
    from nsomo_cosim.detector_model import DetectorModel

    m = DetectorModel.load(args.model)
    urdf = Path(args.model) / "robot.urdf"
    if len(args.log) != 1:
        raise InputError(f"{args.offline_command} takes one --log ({what})")
    m.check_robot(urdf, own_copy=True)
    (s,) = _sessions(urdf, args)
    return m, urdf, s


def _cmd_calibrate(args):
    from nsomo_cosim.detector_model import CALIBRATION_SAFETY, MIN_CALIBRATION_S, calibrate, calibrated_from

    m, urdf, s = _model_and_session(args, "a collision-free run of the deployment session")
    span = float(s.t[-1] - s.t[0])
    if span < MIN_CALIBRATION_S and not args.accept_short:
        raise InputError(f"the calibration run {s.name} is {span:.1f} s long; calibrate on at least "
                         f"{MIN_CALIBRATION_S:g} s of free motion covering the working range (shorter runs shrink "
                         "the thresholds too far: docs/detection.md), or pass --accept-short")
    with result_folder(args.out, overwrite=args.overwrite) as tmp:
        safety = args.safety
        if safety is None and args.method == "friction":
            safety = CALIBRATION_SAFETY
        m2, rep = calibrate(m, s, min_fraction=args.min_fraction, safety=safety, method=args.method,
                            region=args.region, guard=not args.unguarded)
        m2.save(tmp, urdf)
    joints = [f"j{j + 1}" for j, c in enumerate(rep["calibrated_joints"]) if c]
    if rep["replaces"] is not None:  # calibrated anew from the model the given one was calibrated from
        print(f"{args.model} was calibrated on {rep['replaces']}: this calibration replaces that one")
        m = calibrated_from(m)[0]  # the model the thresholds below are compared with
    if args.method == "friction":
        print(f"calibrated on {s.name} ({s.t[-1] - s.t[0]:.1f} s), joints {', '.join(joints) or 'none'}: friction "
              f"level {np.round(m2.drive.level, 2).tolist()}, offset {np.round(m2.drive.offset, 2).tolist()} N·m")
    else:
        print(f"calibrated on {s.name} ({s.t[-1] - s.t[0]:.1f} s): drive model refitted on joints "
              f"{', '.join(joints) or 'none'} (torque scale {np.round(m2.drive.scale, 2).tolist()})")
    for k, T in m2.thresholds.items():
        print(f"{k:6s} thresholds {np.round(T.half_width(), 2).tolist()} N·m (safety {T.safety:g}, scale "
              f"{np.round(rep[k]['threshold_scale'], 2).tolist()})")
    cover = rep.get("coverage")
    if cover:
        print("coverage of the identified range: position " + ", ".join(f"j{j + 1} {100 * c:.0f} %" for j, c in
                                                                   enumerate(cover["q"]))
              + "; speed (the direction least covered) "
              + ", ".join(f"j{j + 1} {100 * c:.0f} %" for j, c in enumerate(cover["dq"])))
    if args.region:
        print("region: " + ", ".join(f"j{j + 1} [{a:.2f}, {b:.2f}]" for j, (a, b) in
                                     enumerate(zip(m2.region["q_min"], m2.region["q_max"], strict=True)))
              + " rad; outside it the identified model detects")
    if m2.guard is not None:
        g = m2.guard
        print("guard: the identified model flags too; the calibration's own flags count while those it does not "
              f"confirm within {g['confirm_s']:g} s sum to under {g['level_s']:g} s per joint (forgotten over "
              f"{g['tau_s']:g} s)")
    print(f"wrote {args.out}/")
    _theory_line(m2, m.sample_rate_hz or 1.0 / float(np.median(np.diff(s.t))))
    # a calibration that moves a threshold far from the identified one: say so (identify warns in the same case)
    far = [(k, j, f) for k in m2.thresholds for j, f in enumerate(rep[k]["threshold_scale"])
           if not 1 / CALIBRATION_WARN_FACTOR <= f <= CALIBRATION_WARN_FACTOR]
    if far:
        k, j, f = max(far, key=lambda x: abs(np.log(x[2])))
        a, b = m.thresholds[k].half_width()[j], m2.thresholds[k].half_width()[j]
        print(f"nsomo-cosim: warning: calibration moved {k}'s joint-{j + 1} threshold {a:.3g} -> {b:.3g} N·m "
              f"({f:.2f}x; {len(far)} threshold(s) moved beyond {CALIBRATION_WARN_FACTOR:g}x): the calibration "
              f"run differs from the identification logs more than the drive model follows. Check its --extras "
              "(armature, payload, torque sign and scale)", file=sys.stderr)
    return 0


#: a calibrated threshold this many times above or below the identified one is worth a warning
CALIBRATION_WARN_FACTOR = 2.0


def _theory_line(model, fs: float) -> None:
    """The one-line outcome of ``nsomo-cosim verify --model`` for a model just written (nothing is refused: an
    aggressive observer may be meant, but the user is told)."""
    from .verify_model import check_observers, one_line

    v = check_observers(model.observers, 1.0 / fs, model.drive.n, {k: T.half_width() for k, T in
                                                                   model.thresholds.items()})
    print(f"{one_line(v)} ({fs:.0f} Hz; details: nsomo-cosim verify --model DIR)")


def _write_csv(path, t, cols: dict):
    names = list(cols)
    data = np.column_stack([t] + [cols[k] for k in names])
    with open(path, "w", newline="") as f:
        f.write(",".join(["t"] + names) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.10g")


def _cmd_detect(args):
    from nsomo_cosim.detector_model import detect
    from nsomo_cosim.scoring import detection_scores, detection_scores_with_grace

    if args.write_bag:  # the output bag's name and format, before the work
        from nsomo_cosim.bags import result_bag_format

        result_bag_format(args.log[0], args.write_bag)
    m, urdf, s = _model_and_session(args, "the log to run the detector on")
    out = detect(m, s)
    n = m.drive.n
    with result_folder(args.out, overwrite=args.overwrite) as tmp:
        cols = {}
        for k, f in out["flags"].items():
            cols[k] = f.any(axis=1).astype(int)
        for k, f in out["flags"].items():
            cols.update({f"{k}_j{j + 1}": f[:, j].astype(int) for j in range(n)})
        _write_csv(tmp / "flags.csv", s.t, cols)
        _write_csv(tmp / "residuals.csv", s.t, {f"{k}_r{j + 1}": r[:, j] for k, r in out["residuals"].items()
                                                for j in range(n)})
        metrics = None
        if s.log.label is not None:
            metrics = {k: {"standard": detection_scores(s.t, f, s.log.label),
                           "lenient_grace_0.5s": detection_scores_with_grace(s.t, f, s.log.label, 0.5)}
                       for k, f in out["flags"].items()}
            write_json(tmp / "metrics.json", {"metrics": metrics, "log": s.name, "sha256": s.sha256,
                                              "model": str(args.model), "versions": versions()})
        from .plotting import plot_detection

        plot_detection(s.t, out["residuals"], out["bands"], s.log.label, out["flags"], tmp / "residuals.png",
                       title=f"offline detect: {s.name}")
        if args.write_bag:
            from nsomo_cosim.bags import write_result_bag

            write_result_bag(args.log[0], args.write_bag, s.log.stamps_ns, m.joint_names, out["residuals"],
                             {k: np.hstack(b) for k, b in out["bands"].items()}, out["flags"])
    for k, f in out["flags"].items():
        line = f"{k:6s} flagged samples {int(f.any(axis=1).sum())} of {s.t.size}"
        if metrics:
            d = metrics[k]["standard"]
            delay = describe_delay(d["median_delay_ms"], d["max_delay_ms"])
            line += (f"; detected {d['detected']}/{d['events']}, {delay}, false-alarm samples "
                     f"{d['false_alarm_samples']} ({100 * d['false_alarm_fraction']:.2f} %)")
        print(line)
    print(f"wrote {args.out}/ (flags.csv, residuals.csv{', metrics.json' if metrics else ''}, residuals.png)")
    return 0
