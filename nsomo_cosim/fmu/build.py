"""Build the FMUs: generate ``modelDescription.xml`` and ``variables.h`` from
:mod:`nsomo_cosim.fmu.spec`, compile the C sources of ``fmus/`` with the system C
compiler into ``binaries/linux64/``, and pack the FMU with its ``sources/``.

No network and no cmake: one ``cc`` call per FMU.
"""

from __future__ import annotations

import platform
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from .._files import check_output_file, install_atomically
from ..cbuild import compiler, shared_suffix
from ..errors import InputError, ToolError
from ..resources import fmu_sources
from .spec import ModelSpec, c_header, modelDescription, observer_spec, plant2dof_spec

__all__ = ["build_fmu", "build_observer_fmu", "build_plant2dof_fmu", "build_modelica_fmu", "platform_dir"]


def platform_dir() -> str:
    """The FMI 2.0 platform folder name of ``binaries/`` for this machine (``linux64``, ``darwin64``, ``win64``)."""
    system = platform.system()
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    if system == "Linux":
        return f"linux{bits}"
    if system == "Darwin":
        return "darwin64"
    if system == "Windows":
        return f"win{bits}"
    raise OSError(f"unsupported platform {system}")




def _check_binary(lib: Path, cc: str) -> None:
    """Refuse a build whose compiler exited 0 without writing a loadable library that exports the FMI 2.0
    co-simulation calls (``CC=true``, a wrapper that does nothing)."""
    import ctypes

    if not lib.is_file() or lib.stat().st_size == 0:
        raise ToolError(f"the C compiler {cc!r} exited 0 but wrote no library ({lib.name}); set CC to a C "
                           "compiler (gcc, clang)")
    try:
        handle = ctypes.CDLL(str(lib))
    except OSError as exc:
        raise ToolError(f"the library {cc!r} built does not load ({exc})") from None
    missing = [f for f in ("fmi2Instantiate", "fmi2DoStep", "fmi2FreeInstance") if not hasattr(handle, f)]
    if missing:
        raise ToolError(f"the library {cc!r} built lacks {missing}; set CC to a C compiler (gcc, clang)")


def build_fmu(spec: ModelSpec, model_dir: str, out, extra_cflags=(), overwrite: bool = True,
              generated: dict | None = None) -> Path:
    """Build one FMU from ``fmus/<model_dir>/model.c`` and return its path.

    The archive is written under a unique temporary name beside ``out`` and renamed onto it, so
    concurrent builds to one path never see each other's half-written file. ``overwrite=False``
    refuses an existing ``out``.
    """
    src = fmu_sources()
    out = check_output_file(out, ".fmu", overwrite)
    with tempfile.TemporaryDirectory(prefix="nsomo-fmu-") as tmp:
        root = Path(tmp)
        sources = root / "sources"
        sources.mkdir()
        for f in (src / "include").glob("fmi2*.h"):
            shutil.copy(f, sources / f.name)
        for f in ("glue.h", "fmi2_glue.c"):
            shutil.copy(src / "common" / f, sources / f)
        for f in ("model.c", "config.h"):
            shutil.copy(src / model_dir / f, sources / f)
        (sources / "variables.h").write_text(c_header(spec))
        for fname, text in (generated or {}).items():  # generated sources (the Modelica models' C code)
            (sources / fname).write_text(text)
        (root / "modelDescription.xml").write_text(modelDescription(spec), encoding="utf-8")
        bindir = root / "binaries" / platform_dir()
        bindir.mkdir(parents=True)
        ext = shared_suffix()
        lib = bindir / f"{spec.name}{ext}"
        cmd = [compiler(), "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Wno-unused-parameter",
               f"-I{sources}", *extra_cflags, str(sources / "fmi2_glue.c"), str(sources / "model.c"),
               *(str(sources / f) for f in (generated or {}) if f.endswith(".c")), "-o", str(lib), "-lm"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise ToolError(f"compiling {spec.name} failed:\n{' '.join(cmd)}\n{p.stderr}")
        if p.stderr.strip():
            raise ToolError(f"compiling {spec.name} gave warnings (treated as errors):\n{p.stderr}")
        _check_binary(lib, cmd[0])
        def archive(name):
            with zipfile.ZipFile(name, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(root.rglob("*")):
                    if f.is_file():
                        z.write(f, f.relative_to(root).as_posix())

        install_atomically(out, archive)
    return out


def build_observer_fmu(n: int, out, overwrite: bool = True) -> Path:
    """The observer FMU (GM/SOMO/NSOMO + TVDT) for ``n`` joints."""
    return build_fmu(observer_spec(n), "observer", out, overwrite=overwrite)


def build_plant2dof_fmu(out, overwrite: bool = True) -> Path:
    """The 2-DOF plant FMU of eqs. (51)-(52)."""
    return build_fmu(plant2dof_spec(), "plant2dof", out, overwrite=overwrite)


def build_modelica_fmu(name: str, out, n: int = 2, overwrite: bool = True) -> Path:
    """An FMU of ``NsomoCosim.<name>`` generated from the Modelica source: pymoca -> CasADi -> C, behind the
    shared FMI glue (``fmus/modelica/model.c``: explicit Euler at the communication step)."""
    from ..modelica import fmu_parts
    from .spec import modelica_map_header, modelica_spec

    if name not in ("GM", "SOMO", "NSOMO"):
        raise InputError(f"an FMU is generated for the observer models GM, SOMO, NSOMO; got {name!r}")
    if not isinstance(n, int) or not 1 <= n <= 512:
        raise InputError(f"number of joints must be an integer in [1, 512], got {n!r}")
    parts = fmu_parts(name, n)
    spec = modelica_spec(parts)
    return build_fmu(spec, "modelica", out, overwrite=overwrite, extra_cflags=("-Wno-unused-function",),
                     generated={"model_map.h": modelica_map_header(spec, parts), "model_gen.h": parts["h"],
                                "model_gen.c": parts["c"]})
