"""Every FMU the package ships rebuilds from its own ``sources/`` with fmpy's source build (``fmpy compile``,
CMake, the file list of ``<SourceFiles>``), and the rebuilt binary gives the shipped binary's outputs.

This is what a user on another platform does; fmpy validate and fmutool do not check that the listed
sources exist.
"""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from nsomo_cosim.fmu.build import build_modelica_fmu, build_observer_fmu, build_plant2dof_fmu

FMUS = {  # name: (builder, fmpy compile's extra flags)
    "observer3": (lambda p: build_observer_fmu(3, p), ("--all-warnings", "--warning-as-error")),
    "plant2dof": (build_plant2dof_fmu, ("--all-warnings", "--warning-as-error")),
    # CasADi's generated C leaves unused arguments: the package builds it with -Wno-unused-parameter
    "modelica_nsomo": (lambda p: build_modelica_fmu("NSOMO", p, n=2), ()),
}


def _without_binaries(src: Path, dst: Path) -> None:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zo:
        for item in zi.infolist():
            if not item.filename.startswith("binaries/"):
                zo.writestr(item, zi.read(item))


def _inputs(path: Path, N: int = 1500, h: float = 1e-3):
    """A structured input array for every Real input of the FMU: smooth signals with jumps, seeded."""
    md = fmpy.read_model_description(str(path))
    names = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    if not names:
        return None
    rng = np.random.default_rng(7)
    t = h * np.arange(N)
    cols = [("time", np.float64)] + [(n, np.float64) for n in names]
    sig = np.zeros(N, dtype=cols)
    sig["time"] = t
    for i, n in enumerate(names):
        a, w, jump = rng.normal(0, 2), rng.uniform(1, 8), rng.uniform(0.2, 1.2)
        sig[n] = a * np.sin(w * t + i) + 3.0 * (t >= jump)
    return sig


def _simulate(path: Path, start_values: dict):
    return fmpy.simulate_fmu(str(path), stop_time=1.5, step_size=1e-3, output_interval=1e-3,
                             input=_inputs(path), start_values=start_values, validate=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FMUS))
def test_fmpy_source_build_equals_the_shipped_binary(name, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed (the [test] extra brings it through fmpy's build dependencies)")
    build, flags = FMUS[name]
    shipped = build(tmp_path / f"{name}.fmu")
    with zipfile.ZipFile(shipped) as z:
        listed = fmpy.read_model_description(str(shipped)).buildConfigurations[0].sourceFileSets[0].sourceFiles
        archived = set(z.namelist())
    assert listed and all(f"sources/{f}" in archived for f in listed), (listed, sorted(archived))
    rebuilt = tmp_path / f"{name}_from_sources.fmu"
    _without_binaries(shipped, rebuilt)
    p = subprocess.run([sys.executable, "-m", "fmpy.cli", *flags, "compile", str(rebuilt)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    with zipfile.ZipFile(rebuilt) as z:
        assert any(n.startswith("binaries/") and n.endswith((".so", ".dll", ".dylib")) for n in z.namelist())
    start = {"controller.enabled": True, "disturbance.paper": True} if name == "plant2dof" else {}
    if name == "observer3":
        start = {"observer": 3}
    a, b = _simulate(shipped, start), _simulate(rebuilt, start)
    outs = [n for n in a.dtype.names if n != "time"]
    assert outs
    for n in outs:
        assert np.array_equal(a[n], b[n]), n
    assert max(float(np.max(np.abs(a[n]))) for n in outs) > 0.1  # the run did something
