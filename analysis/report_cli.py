"""Subcommands that the analysis package adds to ``nsomo-cosim``: verify, bandwidth."""

from __future__ import annotations

from nsomo_cosim.errors import InputError

from ._options import add_out_options, add_report_command


def _verify(args):
    if args.model or args.config or args.rate is not None or args.step is not None:  # the user's own observers
        from .verify_model import one_line, verify_model

        if args.quick:
            raise InputError("--quick is for the paper's grid; --model / --config check one set of gains")
        r = verify_model(args.out, model=args.model, config=args.config, rate_hz=args.rate, step_nm=args.step,
                         overwrite=args.overwrite)
        n_false = sum(not v["holds"] for v in r["verdicts"])
        print(one_line(r["verdicts"]))
        print(f"{len(r['verdicts'])} verdicts at {r['sample_rate_hz']:g} Hz, {n_false} not holding; wrote "
              f"{args.out}/report.md, report.html, verdicts.json in {r['wall_s']:.1f} s")
        return 0
    from .verify import run_verify

    verdicts, wall = run_verify(args.out, quick=args.quick, overwrite=args.overwrite,
                                progress=not args.no_progress)
    n_false = sum(not v["holds"] for v in verdicts)
    print(f"{len(verdicts)} verdicts, {n_false} find the claim false; wrote {args.out}/report.md, report.html, "
          f"verdicts.json in {wall:.1f} s")
    return 0


def _bandwidth(args):
    from .bandwidth_report import run_bandwidth

    d = run_bandwidth(args.out, overwrite=args.overwrite, t_final=args.t_final, progress=not args.no_progress)
    print(f"wrote {args.out}/report.md, report.html, bandwidth.json and figures in {d['wall_s']:.1f} s")
    return 0


def _panda_log(args):
    from .panda_log import run_panda_log

    summaries, meta = run_panda_log(args.out, data_dir=args.data, overwrite=args.overwrite)
    for key, summary in summaries.items():
        for k, s in summary.items():
            p = s["pulses"]
            print(f"{key:16s} {k:6s} safety {s['safety']:.2f}: held-out alarms {s['heldout_alarm_events']}, pulses "
                  f"detected {p['detected']}/{p['events']}, mean delay {p['mean_delay_ms']:.1f} ms")
    print(f"wrote {args.out}/report.md, report.html, metrics.json, panda_log.csv, figures in {meta['wall_s']:.1f} s")
    return 0


def _detect(args):
    from .detect import run_detect

    if not 5.0 <= args.t_final <= 600.0:  # also refuses nan
        raise InputError(f"--t-final must be between 5 and 600 s, got {args.t_final}")
    results, wall = run_detect(args.out, overwrite=args.overwrite, t_final=args.t_final, backend=args.backend,
                               engine=args.engine)
    for o, r in results.items():
        fa = sum(v["alarm_events"] for v in r["tvdt"]["free"].values())
        col = r["tvdt"]["collision"]
        print(f"{o:6s} TVDT: false alarms on {len(r['tvdt']['free'])} collision-free runs: {fa}; "
              + "; ".join(f"{n}: {d['detected']}/{d['events']} detected, {d['mean_delay_ms']:.1f} ms"
                          for n, d in col.items()))
    print(f"wrote {args.out}/report.md, table.md, metrics.json, tvdt_*.json, roc.png in {wall:.0f} s")
    return 0


def _isolability(args):
    from .isolability import run_isolability

    if not 0 <= args.poses <= 10000:
        raise InputError(f"--poses must be between 0 and 10000, got {args.poses}")
    if not all(0 < f < 1e5 for f in args.force):  # also refuses nan
        raise InputError(f"--force takes push forces in (0, 1e5) N, got {args.force}")

    results, wall = run_isolability(args.out, forces=tuple(args.force), n_poses=args.poses, tvdt=args.tvdt,
                                    seed=args.seed, overwrite=args.overwrite)
    for f, per in results.items():
        print(f"{f:>5s} push: eq. (50) names the touched link on " + ", ".join(
            f"link {k[4:]} {100 * v['right']:.0f} %" for k, v in per.items()) + " of the surface")
    print(f"wrote {args.out}/report.md, report.html, isolability.json, isolability.png in {wall:.1f} s")
    return 0


def register(sub):
    from .discretization import register as _discretization
    from .m0609 import register as _m0609
    from .panda_sessions import register as _panda_sessions
    from .ssp import register as _ssp

    _m0609(sub)
    _discretization(sub)
    _ssp(sub)
    _panda_sessions(sub)
    p = sub.add_parser("isolability", help="where on the Panda eq. (50) can name the touched link at all "
                       "(exact torques of normal pushes on the collision meshes)",
                       description="Apply eq. (50) to the exact external torque of a normal push at every "
                       "triangle of every link's collision mesh, over random poses.")
    add_out_options(p)
    p.add_argument("--force", type=float, nargs="+", default=[10.0, 50.0], metavar="N", help="push forces (N)")
    p.add_argument("--poses", type=int, default=100, help="random poses besides the home pose")
    p.add_argument("--tvdt", metavar="FILE", help="thresholds = the half-widths of this TVDT (default: fixed)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_isolability)

    p = sub.add_parser("detect", help="identify TVDTs on collision-free Panda runs and evaluate detection on "
                       "unseen runs (false alarms, misses, delays, isolation, ROC)",
                       description="Threshold identification and detection evaluation on the simulated Panda.")
    add_out_options(p)
    p.add_argument("--t-final", type=float, default=30.0, metavar="S", help="length of the collision runs (s)")
    p.add_argument("--backend", choices=("python", "compiled"), default="python",
                   help="the simulated Panda as Python blocks, or the plant, objects and controller as one compiled "
                        "loop (the same runs to round-off)")
    p.add_argument("--engine", choices=("pybullet", "mujoco"), default="pybullet",
                   help="the Panda's physics engine (mujoco: python backend only)")
    p.set_defaults(func=_detect)

    p = sub.add_parser("panda-log", help="observers, TVDT (identified on 60 %%, tested on 40 %%) and synthetic-pulse "
                       "detection on the real Panda log", description="Run the detection pipeline on the real "
                       "Panda log of Gaz et al. (2019) that the package carries (or a copy given by --data).")
    add_out_options(p)
    p.add_argument("--data", metavar="DIR", help="folder with the log's four exciting_traj_*.txt[.gz] files "
                   "(default: the packaged copy)")
    p.set_defaults(func=_panda_log)

    p = add_report_command(sub, "verify", "verify the paper's Theorems 1-3 and the discrete-time behaviour (casadi, "
                           "scipy): DIR/report.md, report.html, verdicts.json",
                           "Decide every quantitative claim of Section 3.2 by computation, with counterexamples and "
                           "corrected bounds that are verified the same way.",
                           quick="a coarser parameter grid (for tests)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--model", metavar="MODEL_DIR", help="check a detector model's observers instead of the paper's "
                   "grid: stability at its sample rate, step answer, disturbance bound, chatter band, smallest "
                   "detectable torque per joint (analysis/verify_model.py)")
    p.add_argument("--config", metavar="OBS.toml",
                   help="check the observers of a [GM]/[SOMO]/[NSOMO] file (with --rate)")
    p.add_argument("--rate", type=float, metavar="HZ", help="the sample rate the observers run at (default for "
                   "--model: the rate it was identified at)")
    p.add_argument("--step", type=float, metavar="NM", help="the torque step to answer (default: 2 x each joint's "
                   "threshold, or 10 N·m without thresholds)")
    p.set_defaults(func=_verify)

    p = add_report_command(sub, "bandwidth", "GM bandwidth (python-control), SOMO/NSOMO describing functions, "
                           "equal-bandwidth tuning: DIR/report.md, report.html, bandwidth.json",
                           "Observer bandwidth and noise analysis with python-control.")
    p.add_argument("--t-final", type=float, default=20.0, metavar="S",
                   help="horizon of the paper-2dof reruns at equal bandwidth (s)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_bandwidth)
