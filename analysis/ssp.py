"""The closed loop as an SSP 1.0 package (System Structure and Parameterization) that FMI tools open.

``nsomo-cosim ssp build paper-2dof --out paper-2dof.ssp`` writes a zip with ``SystemStructure.ssd`` and the FMUs
under ``resources/``: the 2-DOF plant FMU with its built-in PD + gravity controller and the Section 5
disturbance, feeding the GM, SOMO and NSOMO observer FMUs (the system of :mod:`nsomo_cosim.analysis.osp`, from the same
description: ``osp.SYSTEM``). ``nsomo-cosim ssp run FILE.ssp`` runs it in libcosim and in this project's master and
compares.

Parameter values, so that SSP tools run the same system:

- each component binds an inline parameter set (SSV), and every component's set carries **the same name**, the
  system's (``paper-2dof``). SSP 1.0 lets a component hold several named sets; tools that select one by name
  apply, in every component, the set of that name. libcosim applies the inline sets as they are; Ecos applies
  the sets named at ``init(parameter_set="paper-2dof")`` (and none without a name);
- fmpy's ``simulate_ssp`` applies no binding of the SSD, only the one parameter set its caller passes, whose
  names carry the component path (``nsomo.observer``). The package ships that set as
  ``resources/paper-2dof.ssv``: ``simulate_ssp(path, ..., parameter_set=read_ssv(path, "resources/paper-2dof.ssv"))``.
  fmpy sets a Boolean from the SSV's text with ``value != 0.0``, which is true for ``"false"`` too, so that file
  holds only the values that differ from the FMU's own start values, and a false Boolean that differs from a
  true start value is refused when the package is written.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from nsomo_cosim._files import check_output_file, install_atomically
from nsomo_cosim.errors import InputError, ToolError
from nsomo_cosim.fmu.block import read_fmu
from nsomo_cosim.fmu.cache import cached_fmu
from nsomo_cosim.fmu.engine import scalar_parameters, xml_value
from nsomo_cosim.fmu.ssp_run import extracted
from nsomo_cosim.observers import OBSERVERS
from nsomo_cosim.results import result_folder

from . import osp
from ._options import add_out_options

__all__ = ["ssd_xml", "ssv_xml", "write_ssp", "run_libcosim_ssp", "run_ecos_ssp", "run_fmpy_ssp", "run_master_ssp",
           "SYSTEMS", "SSV"]

#: the systems an SSP package can be built of
SYSTEMS = {"paper-2dof": osp.SYSTEM}
FMU_FILES = {"plant2dof.fmu": ("plant2dof", None), "observer.fmu": ("observer", osp.N)}


def SSV(name: str) -> str:
    """The resource path of the system's flat parameter set (component-path names) inside the package."""
    return f"resources/{name}.ssv"


def _parameters(system: dict, folder: Path):
    """Per component ``(name, model description, [(variable, value, FMI type), ...])``."""
    for comp, (src, params) in system["simulators"].items():
        md = read_fmu(folder / src)
        yield comp, md, scalar_parameters(params, md)


def ssv_xml(system: dict, folder: Path, name: str) -> str:
    """``NAME.ssv`` (SSP 1.0 parameter values): every component's parameters that differ from the FMU's start
    value, named ``component.variable``, for fmpy's ``simulate_ssp(..., parameter_set=...)``."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"',
             f'    version="1.0" name={quoteattr(name)}>', "  <ssv:Parameters>"]
    for comp, md, params in _parameters(system, folder):
        start = {v.name: v.start for v in md.modelVariables}
        for var, x, typ in params:
            default = start.get(var)
            if default is not None and float({"true": 1, "false": 0}.get(str(default), default)) == x:
                continue  # the FMU starts there anyway
            if typ == "Boolean" and not x:
                raise InputError(f"{comp}.{var} = false differs from its start value; fmpy's simulate_ssp would set "
                                 "it true (it compares the text with 0.0), so this system has no fmpy parameter set")
            lines.append(f'    <ssv:Parameter name={quoteattr(f"{comp}.{var}")}><ssv:{typ} '
                         f'value="{xml_value(x, typ)}"/></ssv:Parameter>')
    lines += ["  </ssv:Parameters>", "</ssv:ParameterSet>", ""]
    return "\n".join(lines)


def ssd_xml(system: dict, folder: Path, name: str) -> str:
    """``SystemStructure.ssd`` (SSP 1.0) of ``system`` whose FMUs are in ``folder``."""
    used: dict = {}
    for (s, sv), (d, dv) in system["connections"]:
        used.setdefault(s, []).append(sv)
        used.setdefault(d, []).append(dv)
    for comp, outs in system.get("outputs", {}).items():  # the system's results: connectors a tool records
        used.setdefault(comp, []).extend(outs)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"',
             '    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"',
             f'    version="1.0" name={quoteattr(name)} generationTool="nsomo-cosim">',
             f'  <ssd:System name={quoteattr(name)}>', "    <ssd:Elements>"]
    for comp, md, params in _parameters(system, folder):
        src = system["simulators"][comp][0]
        types = {v.name: (v.causality, v.type) for v in md.modelVariables}
        lines.append(f'      <ssd:Component name={quoteattr(comp)} type="application/x-fmu-sharedlibrary" '
                     f'source="resources/{src}">')
        lines.append("        <ssd:Connectors>")
        for var in dict.fromkeys(used.get(comp, [])):
            causality, typ = types[var]
            lines.append(f'          <ssd:Connector name={quoteattr(var)} kind="{causality}"><ssc:{typ}/>'
                         "</ssd:Connector>")
        lines += ["        </ssd:Connectors>", "        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                  "            <ssd:ParameterValues>",
                  f'              <ssv:ParameterSet version="1.0" name={quoteattr(name)}>',  # one name: see above
                  "                <ssv:Parameters>"]
        for var, x, typ in params:
            lines.append(f'                  <ssv:Parameter name={quoteattr(var)}><ssv:{typ} '
                         f'value="{xml_value(x, typ)}"/></ssv:Parameter>')
        lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                  "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>",
                  "        </ssd:ParameterBindings>", "      </ssd:Component>"]
    lines += ["    </ssd:Elements>", "    <ssd:Connections>"]
    for (s, sv), (d, dv) in system["connections"]:
        lines.append(f'      <ssd:Connection startElement="{s}" startConnector={quoteattr(sv)} endElement="{d}" '
                     f'endConnector={quoteattr(dv)}/>')
    lines += ["    </ssd:Connections>", "  </ssd:System>",
              '  <ssd:DefaultExperiment startTime="0.0" stopTime="20.0"/>', "</ssd:SystemStructureDescription>", ""]
    return "\n".join(lines)


def write_ssp(name: str, out, overwrite: bool = False) -> Path:
    """Write the SSP package of the system ``name`` (see :data:`SYSTEMS`) to ``out`` (``.ssp``), atomically."""
    if name not in SYSTEMS:
        raise InputError(f"unknown system {name!r}; choose one of {sorted(SYSTEMS)}")
    out = check_output_file(out, ".ssp", overwrite)
    with tempfile.TemporaryDirectory(prefix="nsomo-ssp-") as tmp:
        res = Path(tmp) / "resources"
        res.mkdir()
        for f, (kind, n) in FMU_FILES.items():
            shutil.copy(cached_fmu(kind, n) if n else cached_fmu(kind), res / f)
        ssd = ssd_xml(SYSTEMS[name], res, name)
        ssv = ssv_xml(SYSTEMS[name], res, name)

        def archive(path):
            with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr("SystemStructure.ssd", ssd)
                for f in sorted(res.iterdir()):
                    z.write(f, f"resources/{f.name}")
                z.writestr(SSV(name), ssv)

        install_atomically(out, archive)
    return out


def run_libcosim_ssp(path, t_final: float) -> dict:
    """Run the package in libcosim (``CosimExecution.from_ssp_file``); the layout of :func:`osp.run_libcosim`."""
    osp.require_libcosim()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    with extracted(path) as tmp:
        try:
            ex = CosimExecution.from_ssp_file(ssp_path=str(tmp), step_size=int(round(osp.H * 1e9)))  # integer ns
        except AssertionError as exc:  # libcosimpy reports a refused package by assert
            raise InputError(f"libcosim refused {path}: {' '.join(str(exc).split())}") from None
        return osp.collect_observers(ex, tmp / "resources" / "observer.fmu", t_final)


def run_ecos_ssp(path, t_final: float, name: str = "paper-2dof") -> dict:
    """Run the package in Ecos (``ecospy``), selecting the parameter set ``name`` at ``init``; the layout of
    :func:`osp.run_libcosim` (row k: the observers' ``tau_ext`` after the step from ``t_k``).

    Ecos's fixed-step algorithm hands the plant's outputs after its step to the observers of the same step
    (the plant is stepped first), where libcosim and this master hand over the values at the step's start: its
    observers run one step ahead of theirs."""
    try:
        from ecospy import EcosSimulation
    except (ImportError, OSError) as exc:  # the package, or its libtbb.so.12 (Debian: libtbb12)
        raise ToolError(f"Ecos cannot be loaded ({exc}); pip install ecospy, and apt-get install libtbb12") from None
    steps = int(round(t_final / osp.H))
    sim = EcosSimulation(ssp_path=str(path), step_size=osp.H)
    try:
        sim.init(parameter_set=name)
        out = {o.lower(): np.empty((steps, osp.N)) for o in OBSERVERS}
        names = {o: [f"{o}::tau_ext[{i + 1}]" for i in range(osp.N)] for o in out}
        for k in range(steps):
            sim.step()
            for o, row in out.items():
                row[k] = [sim.get_real(v) for v in names[o]]
        sim.terminate()
    finally:
        sim.free()
    out["t"] = osp.H * np.arange(steps)
    return out


def run_fmpy_ssp(path, t_final: float, name: str = "paper-2dof") -> dict:
    """Run the package in fmpy's ``simulate_ssp`` with the parameter set the package ships for it
    (:func:`SSV`), the one call a user makes; the layout of :func:`osp.run_libcosim`.

    fmpy's master starts every connector at 0.0 rather than at the FMUs' initial outputs, so its observers see
    zeros in their first step and then converge onto this master's run at their own rate."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv

    steps = int(round(t_final / osp.H))
    r = simulate_ssp(str(path), stop_time=t_final, step_size=osp.H, parameter_set=read_ssv(str(path), SSV(name)))
    out = {o.lower(): np.column_stack([r[f"{o.lower()}.tau_ext[{i + 1}]"][:steps] for i in range(osp.N)])
           for o in OBSERVERS}
    out["t"] = r["time"][:steps]
    return out


def run_master_ssp(path, t_final: float, name: str = "paper-2dof", engine: str = "master") -> dict:
    """The same system on this project's master (``engine="master"``) or in its compiled engine
    (``"compiled"``, :mod:`nsomo_cosim.fmu.engine`), from the package's FMUs."""
    run = {"master": osp.run_master, "compiled": osp.run_compiled}[engine]
    with extracted(path) as tmp:
        return run(tmp / "resources", t_final, SYSTEMS[name])


def register(sub):
    p = sub.add_parser("ssp", help="the closed loop as an SSP 1.0 package (SystemStructure.ssd + FMUs) for FMI tools",
                       description="Build or run an SSP package of the closed loop.")
    ssub = p.add_subparsers(dest="ssp_cmd", required=True)
    b = ssub.add_parser("build", help="write SYSTEM.ssp", description="Write the SSP package of a system.")
    b.add_argument("system", choices=sorted(SYSTEMS))
    b.add_argument("--out", required=True, metavar="FILE.ssp")
    b.add_argument("--overwrite", action="store_true", help="replace FILE.ssp if it exists")

    def _build(args):
        path = write_ssp(args.system, args.out, overwrite=args.overwrite)
        print(f"wrote {path} (SystemStructure.ssd, resources/plant2dof.fmu, resources/observer.fmu, "
              f"{SSV(args.system)}); run it with 'nsomo-cosim ssp run {path}' or open it in an SSP tool (parameter "
              f"set '{args.system}'; docs/fmu.md)")
        return 0

    b.set_defaults(func=_build)
    r = ssub.add_parser("run", help="run FILE.ssp in libcosim, Ecos, fmpy, this master and the compiled engine; "
                        "compare", description="Run an SSP package of this project with libcosim, Ecos (if ecospy "
                        "loads), fmpy's simulate_ssp, this project's master and its compiled engine, and compare.")
    r.add_argument("package", metavar="FILE.ssp")
    r.add_argument("--t-final", type=float, default=5.0, metavar="S")

    def _run(args):
        if not 0 < args.t_final <= 3600:
            raise InputError(f"--t-final must be in (0, 3600] s, got {args.t_final}")
        osp.require_libcosim()  # before any work
        b_ = run_master_ssp(args.package, args.t_final)
        runs = {"libcosim": run_libcosim_ssp(args.package, args.t_final),
                "the compiled engine": run_master_ssp(args.package, args.t_final, engine="compiled"),
                "fmpy simulate_ssp (with resources/paper-2dof.ssv)": run_fmpy_ssp(args.package, args.t_final)}
        try:
            runs["Ecos (parameter set 'paper-2dof')"] = run_ecos_ssp(args.package, args.t_final)
        except RuntimeError as exc:
            print(f"Ecos: not run ({exc})")

        def worst(a, b, rows=slice(None)):
            return max(float(np.max(np.abs(a[o.lower()][rows] - b[o.lower()][rows]))) for o in OBSERVERS)

        half = slice(b_["gm"].shape[0] // 2, None)
        for label, a in runs.items():
            line = f"{label} vs this master over {args.t_final} s: largest difference of tau_ext {worst(a, b_):.3g} N·m"
            if label.startswith("Ecos"):  # its observers take the plant's outputs after the plant's step
                ahead = {k: v[:-1] for k, v in a.items()}
                later = {k: v[1:] for k, v in b_.items()}
                line += f"; {worst(ahead, later):.3g} N·m one step shifted (Ecos hands outputs on within the step)"
            elif label.startswith("fmpy"):  # its connectors start at 0.0
                line += f"; {worst(a, b_, half):.3g} N·m over the second half (fmpy starts connectors at 0)"
            print(line)
        return 0

    r.set_defaults(func=_run)
    m = ssub.add_parser("simulate", help="run any SSP 1.0 package of FMI 2.0 co-simulation FMUs in the compiled "
                        "engine: DIR/results.csv", description="Run an SSP package (a flat system of FMU components, "
                        "inline parameter sets, Real connections) in the compiled fixed-step engine and write the "
                        "system's output connectors (or every Real output) to DIR/results.csv: one row per step, "
                        "the outputs after the step that ends at t.")
    m.add_argument("package", metavar="FILE.ssp")
    m.add_argument("--t-final", type=float, required=True, metavar="S")
    m.add_argument("--step", type=float, required=True, metavar="S", help="communication step (s)")
    add_out_options(m)

    def _simulate(args):
        from nsomo_cosim.fmu.ssp_run import run_ssp

        if not (np.isfinite(args.t_final) and 0 < args.t_final <= 3600):
            raise InputError(f"--t-final must be in (0, 3600] s, got {args.t_final}")
        if not (np.isfinite(args.step) and 0 < args.step <= args.t_final):
            raise InputError(f"--step must be in (0, --t-final], got {args.step}")
        t0 = time.perf_counter()
        r = run_ssp(args.package, args.t_final, args.step)
        wall = time.perf_counter() - t0
        keys = [k for k in r if k != "t"]
        t_end = np.arange(1, r["t"].size + 1) * int(round(args.step * 1e9)) / 1e9  # the time the outputs hold at
        with result_folder(args.out, overwrite=args.overwrite) as tmp:
            with open(tmp / "results.csv", "w", newline="") as f:
                f.write(",".join(["t"] + [f"{c}.{v}" for c, v in keys]) + "\n")
                np.savetxt(f, np.column_stack([t_end] + [r[k] for k in keys]), delimiter=",", fmt="%.17g")
        print(f"{len(keys)} signals, {r['t'].size} steps of {args.step:g} s in {wall:.2f} s wall "
              f"({args.t_final / wall:.0f}x real time); wrote {args.out}/results.csv")
        return 0

    m.set_defaults(func=_simulate)
