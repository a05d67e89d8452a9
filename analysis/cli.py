"""Command line: ``nsomo-cosim <command> ...`` (``nsomo-cosim --help`` lists every command).

The CLI is the top of the layers: it composes the library (``nsomo_cosim``), the plants and the
experiments of this package; nothing below imports it.
"""

from __future__ import annotations

import argparse
import os
import sys

from nsomo_cosim import __version__
from nsomo_cosim.errors import DivergedError, NsomoError

from ._options import add_out_options

EPILOG = """examples:
  nsomo-cosim run paper-2dof --out runs/paper2dof
  nsomo-cosim run paper-2dof --out runs/p5 --seeds 5 --t-final 10
  nsomo-cosim scenarios
  nsomo-cosim verify --out runs/verify
  nsomo-cosim bandwidth --out runs/bandwidth
"""


def _add_run(sub):
    from .scenarios import SCENARIOS

    p = sub.add_parser(
        "run",
        help="run a scenario and write DIR/metrics.json, table.md, signals.npz and figures",
        description="Run a named scenario. Scenarios: "
        + "; ".join(f"{k}: {v}" for k, v in SCENARIOS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", help="scenario name (see 'nsomo-cosim scenarios')")
    add_out_options(p)
    p.add_argument("--seed", type=int, default=None, help="first noise seed (default: the scenario's, 0)")
    p.add_argument("--seeds", type=int, default=None,
                   help="number of noise seeds run as one batch; tables then show mean ± std")
    p.add_argument("--t-final", type=float, default=None, metavar="S", help="horizon in seconds")
    p.add_argument("--config", default=None, metavar="FILE.toml",
                   help="scenario file replacing the built-in one (same keys)")
    p.add_argument("--backend", choices=("python", "fmu", "compiled"), default="python",
                   help="python blocks; paper-2dof: the observer and plant as FMUs (fmu), or the closed loop "
                        "(plant FMU with its PD + gravity controller) in the compiled engine, then the same sensor, "
                        "model-term and observer blocks: the same metrics (compiled); the Panda scenarios: the plant, "
                        "controller, bottle, contact objects and, for panda-human, the detection chain as one "
                        "compiled loop (compiled)")
    p.add_argument("--engine", choices=("pybullet", "mujoco"), default="pybullet",
                   help="the Panda scenarios' physics engine (default pybullet; mujoco: the same URDF, objects and "
                        "ports on MuJoCo, python backend; docs/panda.md, 'Two engines')")
    p.add_argument("--force", action="store_true", help="start a run over the work limit (2 GiB of recorded signals)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args):
    from .scenarios import run_scenario

    r = run_scenario(args.scenario, args.out, config=args.config, overwrite=args.overwrite,
                     progress=False if args.no_progress else None, backend=args.backend, force=args.force,
                     engine=args.engine, seed=args.seed, seeds=args.seeds, t_final=args.t_final)
    print(r["table"])
    print(f"wrote {r['out']}/ (metrics.json, table.md, signals.npz, figures) in {r['wall_s']:.2f} s")
    return 0


def _cmd_scenarios(args):
    from .scenarios import SCENARIOS

    for k, v in SCENARIOS.items():
        print(f"{k:20s} {v}")
    return 0


#: the commands this module defines itself
CORE_COMMANDS = ("run", "scenarios")
#: the other commands: the module (of this package) that adds each one's parser, and the function that does, in
#: the order of the help. For a command named on the command line only its module is imported (the others' imports
#: cost 0.2 s); tests/test_analysis_cli.py checks this table against what the modules register
COMMAND_MODULES = {
    "offline": ("offline_cli", "add_parser"), "bench": ("bench", "add_parser"), "sweep": ("sweep", "add_parser"),
    "fmu": ("fmu_cli", "register"), "log": ("log_cli", "register"),
    **{c: ("report_cli", "register") for c in ("verify", "bandwidth", "detect", "discretization", "isolability",
                                               "m0609-study", "panda-log", "panda-sessions", "ssp")},
    "robot-study": ("robot_study", "register"), "engines": ("engines", "register"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``nsomo-cosim`` parser; ``only``: a command (of :data:`CORE_COMMANDS` or :data:`COMMAND_MODULES`) whose
    parser alone is then built, with those its module adds beside it (it parses that command's arguments as the
    whole parser does)."""
    parser = _Parser(
        prog="nsomo-cosim",
        description="Sensorless collision detection: GM, SOMO and NSOMO momentum observers, "
        "TVDT thresholds, co-simulation and theorem checks.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"nsomo-cosim {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of any error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_run(sub)
    p = sub.add_parser("scenarios", help="list the scenarios", description="List the scenarios.")
    p.set_defaults(func=_cmd_scenarios)
    if only in CORE_COMMANDS:
        return parser
    import importlib

    wanted = [COMMAND_MODULES[only]] if only in COMMAND_MODULES else dict.fromkeys(COMMAND_MODULES.values())
    for module, func in wanted:  # each module once (one adds several commands)
        getattr(importlib.import_module(f"{__package__}.{module}"), func)(sub)
    return parser


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its usage errors in one line (with where to read the usage) like the package's own."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see '{self.prog} --help')\n")


def main(argv=None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")  # the command line draws to files; a script keeps its own backend
    from nsomo_cosim.results import Terminated

    from .offline_cli import SUBCOMMANDS

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["offline"] and len(argv) > 1 and argv[1] not in (*SUBCOMMANDS, "-h", "--help"):
        argv.insert(1, "run")  # 'offline --urdf ...' (the one-log command before subcommands) is 'offline run'
    parser = build_parser(only=argv[0] if argv[:1] and (argv[0] in CORE_COMMANDS or argv[0] in COMMAND_MODULES)
                          else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, one line): the code, as from a command
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:  # bad input or environment: one line (bugs raise on, with their traceback)
        if args.debug:
            raise
        msg = exc
        if isinstance(exc, DivergedError):
            msg = f"the computation diverged ({exc}); check the step size and gains"
        elif isinstance(exc, OSError) and exc.filename and str(exc.filename) not in str(exc):
            msg = f"{exc} ({exc.filename})"
        print(f"nsomo-cosim: error: {' '.join(str(msg).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("nsomo-cosim: interrupted; nothing was written", file=sys.stderr)
        return 130
    except Terminated:
        print("nsomo-cosim: terminated (SIGTERM); nothing was written", file=sys.stderr)
        return 143


#: what a user can cause: the package's own errors (bad values, files of the wrong structure, FMUs, compilers,
#: connections, diverging runs: nsomo_cosim.errors) and the file system's; anything else is a bug: a traceback
USER_ERRORS = (NsomoError, OSError)


def console() -> None:  # pragma: no cover - the executable; tests call main()
    """The ``nsomo-cosim`` executable: :func:`main`, then the exit handlers, the streams flushed, and an
    immediate exit. Every file a command writes is closed by then; what is skipped is the interpreter's
    teardown of every loaded module (scipy, matplotlib, Pinocchio, casadi), about 0.3 s of a short
    command's wall time on this project's 2-core machine."""
    import atexit

    code = main()
    atexit._run_exitfuncs()  # what the interpreter runs at exit: temporary folders' finalizers, tqdm, logging
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, OSError):  # a reader that has gone (| head): nothing left to tell it
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console()
