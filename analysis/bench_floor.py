"""Pinocchio's C++ floor for the model terms: ``fmus/bench/pinocchio_floor.cpp`` built against the ``pin`` wheel
(once, cached beside the FMUs) and run on a model's samples, so that ``bench`` can set the compiled terms against
the same quantities computed by Pinocchio itself in the same run."""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from nsomo_cosim.errors import ToolError
from nsomo_cosim.resources import fmu_sources

__all__ = ["PINOCCHIO_DEFINES", "pinocchio_floor"]


#: what Pinocchio's CMake package asks of its users (lib/cmake/pinocchio: INTERFACE_COMPILE_DEFINITIONS)
PINOCCHIO_DEFINES = ("BOOST_MPL_LIMIT_LIST_SIZE=30", "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
                     "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "BOOST_FUSION_INVOKE_MAX_ARITY=12",
                     "PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION")


def _pinocchio_floor_exe() -> Path:
    """``fmus/bench/pinocchio_floor.cpp`` built against the ``pin`` wheel's headers and libraries (Eigen from the
    casadi wheel, which the ``pin`` wheel lacks), once (about a minute) and cached beside the FMUs."""
    import hashlib
    import shutil

    import casadi
    import pinocchio

    from nsomo_cosim.cbuild import cache_dir

    prefix = next(p for p in Path(pinocchio.__file__).parents if p.name == "cmeel.prefix")
    eigen = Path(casadi.__file__).parent / "include" / "eigen3"
    src = fmu_sources() / "bench" / "pinocchio_floor.cpp"
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if cxx is None or not (prefix / "include" / "pinocchio").is_dir() or not eigen.is_dir():
        raise FileNotFoundError("the Pinocchio floor needs a C++ compiler, the pin wheel's headers and casadi's Eigen")
    key = hashlib.sha256(src.read_bytes() + str(prefix).encode() + pinocchio.__version__.encode()).hexdigest()[:16]
    exe = cache_dir() / f"pinocchio_floor_{key}"
    if not exe.exists():
        part = exe.with_name(exe.name + f".{os.getpid()}.part")
        cmd = [cxx, "-O2", "-DNDEBUG", "-std=c++17", *(f"-D{d}" for d in PINOCCHIO_DEFINES), f"-I{prefix / 'include'}",
               f"-I{eigen}", str(src), "-o", str(part), f"-L{prefix / 'lib'}", "-lpinocchio_default",
               "-lboost_serialization", f"-Wl,-rpath,{prefix / 'lib'}"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise ToolError(f"compiling the Pinocchio floor failed: {p.stderr.strip()[-500:]}")
        os.replace(part, exe)
    return exe


def pinocchio_floor(model, q, dq, repeats: int = 1) -> dict:
    """Pinocchio's C++ cost per sample for ``p`` and ``beta`` of ``model`` (a ``URDFModel``) on ``q, dq`` (N, n),
    ``repeats`` runs on the same files, and the largest difference of its first sample's terms from
    ``model.terms`` (the same quantities?)."""
    exe = _pinocchio_floor_exe()
    with tempfile.TemporaryDirectory(prefix="nsomo-floor-") as d:
        d = Path(d)
        model.model.saveToText(str(d / "model.txt"))
        np.ascontiguousarray(q, float).tofile(d / "q.bin")
        np.ascontiguousarray(dq, float).tofile(d / "v.bin")
        cmd = [str(exe), str(d / "model.txt"), str(len(q)), str(d / "q.bin"), str(d / "v.bin"), str(d / "first.bin")]
        us = [float(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()[0])
              for _ in range(repeats)]
        first = np.fromfile(d / "first.bin")
    p, beta = model.terms(q[:1], dq[:1])
    n = q.shape[1]
    return {"us_per_sample": us,
            "first_sample_max_abs_diff": float(max(np.abs(first[:n] - p[0]).max(), np.abs(first[n:] - beta[0]).max()))}
