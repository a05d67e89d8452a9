"""``nsomo-cosim fmu ...``: build the FMUs and write the closed loop for other FMI tools."""

from __future__ import annotations

from pathlib import Path

from nsomo_cosim.errors import InputError


def _build(args):
    from nsomo_cosim.fmu.build import build_modelica_fmu, build_observer_fmu, build_plant2dof_fmu

    if args.from_modelica:
        if args.model != "observer":
            raise InputError("--from-modelica builds an observer model; drop --model")
        path = build_modelica_fmu(args.from_modelica, args.out, n=args.joints, overwrite=args.overwrite)
    elif args.model == "observer":
        path = build_observer_fmu(args.joints, args.out, overwrite=args.overwrite)
    else:
        if args.joints not in (None, 2):
            raise InputError("the plant2dof FMU has 2 joints; drop --joints or pass 2")
        path = build_plant2dof_fmu(args.out, overwrite=args.overwrite)
    print(f"built {path}")
    return 0


def _variables(args):
    from nsomo_cosim.fmu.spec import observer_spec, plant2dof_spec, variables_markdown

    text = "\n".join([variables_markdown(observer_spec(args.joints)), variables_markdown(plant2dof_spec())])
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def _system(args):
    from .osp import write_system

    path = write_system(args.out)
    print(f"wrote {path} with plant2dof.fmu and observer.fmu (run it with libcosim: 'nsomo-cosim fmu run-osp "
          f"{args.out}')")
    return 0


def _run_osp(args):
    import numpy as np

    from .osp import run_libcosim, run_master

    a = run_libcosim(args.folder, args.t_final)
    b = run_master(args.folder, args.t_final)
    for k in ("gm", "somo", "nsomo"):
        print(f"{k:6s} max |libcosim - project master| = {np.max(np.abs(a[k] - b[k])):.3g} N·m over "
              f"{a[k].shape[0]} steps")
    return 0


def register(sub):
    p = sub.add_parser("fmu", help="build the observer / plant FMUs (FMI 2.0 co-simulation, C) and OSP systems",
                       description="Build native FMI 2.0 co-simulation FMUs with the system C compiler.")
    fs = p.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND", required=True)
    b = fs.add_parser("build", help="build an FMU: PATH.fmu", description="Generate modelDescription.xml, "
                      "compile into binaries/<platform>/ and include sources/.")
    b.add_argument("--model", choices=("observer", "plant2dof"), default="observer")
    b.add_argument("--joints", type=int, default=None, help="number of joints of the observer FMU (default 7)")
    b.add_argument("--from-modelica", choices=("GM", "SOMO", "NSOMO"), metavar="MODEL",
                   help="generate the FMU from NsomoCosim.MODEL of the Modelica source (GM, SOMO or NSOMO; pymoca, "
                   "CasADi C code, explicit Euler at the step) instead of the hand-written observer")
    b.add_argument("--out", required=True, metavar="PATH.fmu")
    b.add_argument("--overwrite", action="store_true", help="replace PATH.fmu if it exists")
    b.set_defaults(func=lambda a: _build(_default_joints(a)))
    v = fs.add_parser("variables", help="the FMUs' variable tables as Markdown (from the spec that writes "
                      "modelDescription.xml)", description="Print or write the observer and plant FMU variables.")
    v.add_argument("--joints", type=int, default=2, help="observer joints (default 2)")
    v.add_argument("--out", metavar="FILE.md", help="write to a file instead of printing")
    v.set_defaults(func=_variables)
    s = fs.add_parser("osp-system", help="write the closed loop (plant + GM, SOMO, NSOMO) as an OSP system "
                      "structure with its FMUs", description="Write DIR/OspSystemStructure.xml and the FMUs.")
    s.add_argument("--out", required=True, metavar="DIR")
    s.set_defaults(func=_system)
    r = fs.add_parser("run-osp", help="run an OSP system folder with libcosim and with this project's master, "
                      "and compare", description="Compare libcosim and the project's master on the same FMUs.")
    r.add_argument("folder", metavar="DIR")
    r.add_argument("--t-final", type=float, default=20.0, metavar="S")
    r.set_defaults(func=_run_osp)


def _default_joints(a):
    if a.model == "observer" and a.joints is None:
        a.joints = 7
    return a
