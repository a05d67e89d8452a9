"""A compiled co-simulation engine: a system of FMI 2.0 co-simulation FMUs stepped inside C.

``fmus/engine/engine.c`` loads each FMU's binary, instantiates the system, sets the parameters, transfers
the connections once in initialisation mode and then steps every instance with libcosim's fixed-step
(Jacobi) algorithm on an integer-nanosecond clock: per step, inputs set from the outputs read after the
previous step, ``fmi2DoStep`` on every instance, outputs read. No Python runs per step, so a system of
small FMUs runs at the cost of its FMUs and of plain FMI calls. The library is compiled on first use and
cached like the FMUs (``$NSOMO_FMU_CACHE``).

The system is the one :mod:`nsomo_cosim.analysis.osp`-style descriptions give: instances named with their FMU and
parameters (a vector parameter by its base name, as ``FMUBlock`` takes them), scalar Real connections
``((src, "var[i]"), (dst, "var[i]"))``, and the outputs to record.
"""

from __future__ import annotations

import ctypes
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

from ..cbuild import build_library
from ..errors import InputError, InputKeyError, ToolError
from ..resources import fmu_sources

__all__ = ["run_system", "scalar_parameters", "xml_value", "load"]


@cache
def load() -> ctypes.CDLL:
    """The compiled engine (``fmus/engine/engine.c``) as a library, built once and cached."""
    src = fmu_sources()
    lib = ctypes.CDLL(str(build_library("nsomo_engine", [src / "engine" / "engine.c"], [])))
    i, u, d, s = ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_uint), ctypes.POINTER(ctypes.c_double), \
        ctypes.POINTER(ctypes.c_char_p)
    lib.nsomo_engine_run.restype = ctypes.c_long
    lib.nsomo_engine_run.argtypes = [ctypes.c_int, s, s, s, ctypes.c_int, i, s, ctypes.c_int, i, u, i, d,
                                     ctypes.c_int, i, u, i, u, ctypes.c_int, i, u, ctypes.c_longlong,
                                     ctypes.c_longlong, ctypes.c_long, ctypes.c_int, d, ctypes.c_char_p, ctypes.c_long]
    return lib


def scalar_parameters(params: dict, md) -> list[tuple[str, float, str]]:
    """``(scalar name, value, FMI type)`` of ``params`` for an FMU (its model description, or the ``.fmu``
    path): a vector parameter given by its base name is expanded to ``name[1]``, ``name[2]`` ... (one value or one
    per element; an unknown name is refused)."""
    if not hasattr(md, "modelVariables"):
        from .block import read_fmu

        md = read_fmu(md)
    types = {v.name: v.type for v in md.modelVariables}
    out = []
    for k, val in params.items():
        arr = np.asarray(val, dtype=float).ravel()
        size = 0
        while f"{k}[{size + 1}]" in types:
            size += 1
        names = [k] if k in types else [f"{k}[{i + 1}]" for i in range(size)]
        if not names:
            raise InputKeyError(f"{md.modelName} has no variable {k}")
        if arr.size not in (1, len(names)):
            raise InputError(f"{md.modelName}: {k} takes 1 or {len(names)} values, got {arr.size}")
        for name, x in zip(names, np.broadcast_to(arr, (len(names),)), strict=True):
            out.append((name, float(x), types[name]))
    return out


def xml_value(x: float, typ: str) -> str:
    """A parameter value as FMI/SSP XML writes it for its type (``true``/``false``, an integer, a real)."""
    return ("true" if x else "false") if typ == "Boolean" else (str(int(x)) if typ == "Integer" else repr(x))


def _array(ctype, values):
    return (ctype * max(1, len(values)))(*values)


def run_system(simulators: dict, connections, record, step: float, t_final: float, t0: float = 0.0,
               include_start: bool = False) -> dict:
    """Run a system of FMUs in the compiled engine.

    Parameters
    ----------
    simulators : dict name -> (fmu_path, parameters)
    connections : iterable of ``((src, src_var), (dst, dst_var))``, scalar Real variables.
    record : iterable of ``(instance, var)``: the outputs to return.
    step : communication step (s); t_final, t0 : horizon (s).

    Returns
    -------
    dict with ``t`` (K,) and, per ``(instance, var)``, the output read after the step from ``t_k`` (K,),
    ``K = round((t_final - t0) / step)`` (the layout of :func:`nsomo_cosim.analysis.osp.run_libcosim`). With
    ``include_start``: ``K + 1`` rows, the outputs at ``t_0`` (as initialisation left them) first, then after each
    step, at ``t = t_0 ... t_K`` (the layout of :class:`nsomo_cosim.master.Master`'s recorder).
    """
    from fmpy import extract, platform, sharedLibraryExtension

    from .block import read_fmu

    if not (np.isfinite(step) and step > 0 and np.isfinite(t_final) and t_final > t0):
        raise InputError(f"need step > 0 and t_final > t0, got step {step}, t0 {t0}, t_final {t_final}")
    h_ns, t0_ns = int(round(step * 1e9)), int(round(t0 * 1e9))
    steps = int(round((t_final - t0) / step))
    if h_ns <= 0 or steps < 1:
        raise InputError(f"the step {step} s must be at least 1 ns and the horizon at least one step")
    lib = load()
    names = list(simulators)
    with tempfile.TemporaryDirectory(prefix="nsomo-engine-") as tmp:
        fmu_index, libs, guids, resources, mds = {}, [], [], [], []
        for name in names:
            path = str(Path(simulators[name][0]).resolve())
            if path in fmu_index:
                continue
            md = read_fmu(path, f"instance {name!r}'s FMU")
            if md.coSimulation is None:
                raise InputError(f"{path} is not a co-simulation FMU")
            where = Path(extract(path, unzipdir=str(Path(tmp) / f"fmu{len(libs)}")))
            binary = where / "binaries" / platform / (md.coSimulation.modelIdentifier + sharedLibraryExtension)
            if not binary.is_file():
                raise FileNotFoundError(f"{path} has no binary for {platform} ({binary.name})")
            fmu_index[path] = len(libs)
            libs.append(str(binary).encode())
            guids.append(md.guid.encode())
            resources.append((where / "resources").as_uri().encode())
            mds.append(md)
        inst_fmu = [fmu_index[str(Path(simulators[n][0]).resolve())] for n in names]
        vrs = [{v.name: (v.valueReference, v.type) for v in mds[f].modelVariables} for f in inst_fmu]

        def ref(inst, var, what):
            if inst not in names:
                raise InputKeyError(f"{what}: no instance {inst!r} (instances: {names})")
            i = names.index(inst)
            if var not in vrs[i]:
                raise InputKeyError(f"{what}: {inst} has no variable {var!r}")
            vr, typ = vrs[i][var]
            if typ != "Real":
                raise InputError(f"{what}: {inst}.{var} is {typ}; the engine connects and records Reals")
            return i, vr

        par = [(i, *vrs[i][var], x) for i, n in enumerate(names)
               for var, x, _ in scalar_parameters(simulators[n][1], mds[inst_fmu[i]])]
        conns = [(*ref(s, sv, "connection"), *ref(d, dv, "connection")) for (s, sv), (d, dv) in connections]
        rec = [ref(inst, var, "record") for inst, var in record]
        out = np.empty((steps + int(include_start), max(1, len(rec))))
        err = ctypes.create_string_buffer(1024)
        type_code = {"Real": 0, "Integer": 1, "Boolean": 2}
        strs = lambda xs: _array(ctypes.c_char_p, xs)  # noqa: E731
        rc = lib.nsomo_engine_run(
            len(libs), strs(libs), strs(guids), strs(resources), len(names), _array(ctypes.c_int, inst_fmu),
            strs([n.encode() for n in names]), len(par), _array(ctypes.c_int, [p[0] for p in par]),
            _array(ctypes.c_uint, [p[1] for p in par]), _array(ctypes.c_int, [type_code[p[2]] for p in par]),
            _array(ctypes.c_double, [p[3] for p in par]), len(conns), _array(ctypes.c_int, [c[0] for c in conns]),
            _array(ctypes.c_uint, [c[1] for c in conns]), _array(ctypes.c_int, [c[2] for c in conns]),
            _array(ctypes.c_uint, [c[3] for c in conns]), len(rec), _array(ctypes.c_int, [r[0] for r in rec]),
            _array(ctypes.c_uint, [r[1] for r in rec]), t0_ns, h_ns, steps, int(bool(include_start)),
            out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), err, len(err))
    if rc != 0:
        where = "setting up the system" if rc == steps + 1 else f"step {rc - 1} (t = {t0 + (rc - 1) * step:g} s)"
        raise ToolError(f"compiled engine, {where}: {err.value.decode(errors='replace')}")
    res = {"t": (t0_ns + h_ns * np.arange(steps + int(include_start), dtype=np.int64)) / 1e9}
    for j, key in enumerate(record):
        res[tuple(key)] = out[:, j].copy()
    return res
