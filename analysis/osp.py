"""The closed loop as FMUs only, for an independent engine (Open Simulation Platform's
libcosim, through ``libcosimpy``) and for this project's master, from one description.

The loop: the 2-DOF plant FMU with its built-in PD + gravity controller and the
Section 5 disturbance, feeding three observer FMUs (GM, SOMO, NSOMO) with ``tau_cmd``,
``p``, ``beta``, ``q``, ``dq``. No noise (the noise source is a Python block). The plant
has no direct feedthrough and the observers are sinks, so a Jacobi master (libcosim's
fixed-step algorithm) and the project's Gauss-Seidel master see the same signals.

``write_system(folder)`` writes ``OspSystemStructure.xml`` beside copies of the FMUs;
``run_libcosim(folder, t_final)``, ``run_master(folder, t_final)`` and ``run_compiled(folder, t_final)`` (the
package's compiled engine, :mod:`nsomo_cosim.fmu.engine`) return the observers' ``tau_ext`` at every
communication point.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from nsomo_cosim.errors import InputError, ToolError
from nsomo_cosim.fmu.cache import cached_fmu, observer_parameters
from nsomo_cosim.fmu.engine import run_system, scalar_parameters, xml_value
from nsomo_cosim.observers import OBSERVERS, PAPER_TABLE1

__all__ = ["SYSTEM", "write_system", "require_libcosim", "run_libcosim", "run_master", "run_compiled", "osp_xml",
           "collect_observers"]

H = 1e-3
N = 2
PLANT_PARAMS = {"controller.enabled": True, "disturbance.paper": True, "substeps": 4,
                "controller.Kp": [100.0, 50.0], "controller.Kd": [8.0, 1.3]}
SIGNALS = (("tau_cmd", "tau"), ("p", "p"), ("beta", "beta"), ("q", "q"), ("dq", "dq"))

SYSTEM = {
    "step": H,
    "simulators": {"plant": ("plant2dof.fmu", PLANT_PARAMS),
                   **{o.lower(): ("observer.fmu", observer_parameters(o, PAPER_TABLE1[o])) for o in OBSERVERS}},
    "connections": [(("plant", f"{s}[{i + 1}]"), (o.lower(), f"{d}[{i + 1}]"))
                    for o in OBSERVERS for s, d in SIGNALS for i in range(N)],
    "outputs": {o.lower(): [f"tau_ext[{i + 1}]" for i in range(N)] for o in OBSERVERS},
}


def osp_xml(system: dict, folder: Path) -> str:
    lines = ['<?xml version="1.0" encoding="utf-8"?>',
             '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
             "  <StartTime>0.0</StartTime>", f"  <BaseStepSize>{system['step']!r}</BaseStepSize>",
             "  <Algorithm>fixedStep</Algorithm>", "  <Simulators>"]
    for name, (src, params) in system["simulators"].items():
        lines.append(f'    <Simulator name={quoteattr(name)} source={quoteattr(src)} stepSize="{system["step"]!r}">')
        lines.append("      <InitialValues>")
        for var, x, typ in scalar_parameters(params, folder / src):
            lines.append(f'        <InitialValue variable={quoteattr(var)}><{typ} value="{xml_value(x, typ)}"/>'
                         "</InitialValue>")
        lines.append("      </InitialValues>")
        lines.append("    </Simulator>")
    lines += ["  </Simulators>", "  <Connections>"]
    for (s, sv), (d, dv) in system["connections"]:
        lines += ["    <VariableConnection>", f'      <Variable simulator="{s}" name="{sv}"/>',
                  f'      <Variable simulator="{d}" name="{dv}"/>', "    </VariableConnection>"]
    lines += ["  </Connections>", "</OspSystemStructure>", ""]
    return "\n".join(lines)


def write_system(folder, system: dict = SYSTEM) -> Path:
    """Copy the FMUs into ``folder`` and write ``OspSystemStructure.xml`` there."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(cached_fmu("plant2dof"), folder / "plant2dof.fmu")
    shutil.copy(cached_fmu("observer", N), folder / "observer.fmu")
    path = folder / "OspSystemStructure.xml"
    path.write_text(osp_xml(system, folder), encoding="utf-8")
    return path


def require_libcosim() -> None:
    """Refuse, in one line naming the extra to install, a command that runs libcosim where libcosimpy is absent
    (it is an optional dependency: ``pip install 'nsomo-cosim[libcosim]'``)."""
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        raise ToolError("this command runs libcosim, which is not installed: pip install 'nsomo-cosim[libcosim]' "
                           "(or pip install libcosimpy)") from None


def run_libcosim(folder, t_final: float) -> dict:
    """Run the system with libcosim; returns ``{"t": (K,), "gm": (K, n), ...}`` where row k is
    the observers' output after the step from ``t_k`` (their ``r_k``), ``k = 0 .. K-1``."""
    require_libcosim()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    folder = Path(folder)
    description = folder / "OspSystemStructure.xml"
    if not folder.is_dir() or not description.is_file():
        raise InputError(f"{folder} is not an OSP system folder (no OspSystemStructure.xml; write one with "
                         "'nsomo-cosim fmu osp-system')")
    try:
        ex = CosimExecution.from_osp_config_file(osp_path=str(description))
    except AssertionError as exc:  # libcosimpy reports a refused configuration by assert
        raise InputError(f"libcosim refused {description}: {' '.join(str(exc).split())}") from None
    return collect_observers(ex, folder / "observer.fmu", t_final)


def collect_observers(ex, observer_fmu, t_final: float) -> dict:
    """Step a libcosim execution of this system and read the observers' ``tau_ext`` after every step."""
    from libcosimpy.CosimObserver import CosimObserver

    from nsomo_cosim.fmu.block import read_fmu

    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    md = read_fmu(observer_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    idx = {o.lower(): ex.slave_index_from_instance_name(o.lower()) for o in OBSERVERS}
    steps = int(round(t_final / H))
    out = {o.lower(): np.empty((steps, N)) for o in OBSERVERS}
    refs = [vr[f"tau_ext[{i + 1}]"] for i in range(N)]
    for k in range(steps):
        ex.step(1)
        for o in OBSERVERS:
            out[o.lower()][k] = obs.last_real_values(slave_index=idx[o.lower()], variable_references=refs)
    out["t"] = H * np.arange(steps)
    return out


def run_master(folder, t_final: float, system: dict = SYSTEM) -> dict:
    """The same system on this project's master (fmpy); same layout as :func:`run_libcosim`."""
    from nsomo_cosim.fmu.block import FMUBlock
    from nsomo_cosim.master import Master

    folder = Path(folder)
    m = Master(system["step"])
    for name, (src, params) in system["simulators"].items():
        m.add(FMUBlock(name, folder / src, parameters=params))
    vector_links = dict.fromkeys((f"{s}.{sv.split('[')[0]}", f"{d}.{dv.split('[')[0]}")
                                 for (s, sv), (d, dv) in system["connections"])
    # the scalar connections of OSP become vector port connections here, exactly those (no joining by name)
    m.interconnect(vector_links, auto=False)
    steps = int(round(t_final / system["step"]))
    res = m.run(steps * system["step"], record=[f"{o.lower()}.tau_ext" for o in OBSERVERS], progress=False)
    out = {o.lower(): res[f"{o.lower()}.tau_ext"][:steps] for o in OBSERVERS}
    out["t"] = res.t[:steps]
    return out


def run_compiled(folder, t_final: float, system: dict = SYSTEM) -> dict:
    """The same system in the compiled engine (:func:`nsomo_cosim.fmu.engine.run_system`); same layout as
    :func:`run_libcosim`."""
    folder = Path(folder)
    sims = {name: (folder / src, params) for name, (src, params) in system["simulators"].items()}
    rec = [(inst, var) for inst, vars_ in system["outputs"].items() for var in vars_]
    r = run_system(sims, system["connections"], rec, system["step"], t_final)
    out = {inst: np.column_stack([r[(inst, var)] for var in vars_]) for inst, vars_ in system["outputs"].items()}
    out["t"] = r["t"]
    return out
