"""Where the package's compiled code is built: the one C compiler lookup, the one cache folder, the one
shared-library suffix, used by every build (the FMUs, the whole-log observer library, the compiled engine, the
compiled robot-model terms, the benchmark harnesses).

The cache is ``$NSOMO_FMU_CACHE`` (default ``~/.cache/nsomo-cosim/fmus``); each artefact is named by the hash of
what it is built from, so a change of a source builds anew and concurrent first uses see a whole file or none
(:func:`nsomo_cosim._files.install_atomically`).
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

from ._files import install_atomically
from .errors import ToolError
from .resources import fmu_sources

__all__ = ["compiler", "cache_dir", "shared_suffix", "build_library"]


def compiler() -> str:
    """The C compiler: ``$CC`` if it is on the path, else ``cc``, ``gcc`` or ``clang``."""
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    raise FileNotFoundError("no C compiler found (set CC, or install gcc)")


def cache_dir() -> Path:
    """The folder compiled artefacts are cached in (created on first use)."""
    d = Path(os.environ.get("NSOMO_FMU_CACHE", Path.home() / ".cache" / "nsomo-cosim" / "fmus"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def shared_suffix() -> str:
    """The file suffix of a shared library on this system."""
    return {"Linux": ".so", "Darwin": ".dylib", "Windows": ".dll"}[platform.system()]


def build_library(stem: str, sources: list, include_dirs: list, generated: dict | None = None) -> Path:
    """A shared library of C ``sources`` (with ``generated`` headers, name -> text, written beside them),
    compiled once with -O2 -Wall -Wextra (a warning is an error, as for the FMUs) and cached as ``<stem>_<hash>``
    (the hash of every source, header and generated text)."""
    src = fmu_sources()
    h = hashlib.sha256()
    for text in (generated or {}).values():
        h.update(text.encode())
    for f in [*sources, *(p for d in include_dirs for p in sorted(Path(d).glob("*.h")))]:
        h.update(Path(f).read_bytes())
    ext = shared_suffix()
    path = cache_dir() / f"{stem}_{h.hexdigest()[:16]}{ext}"
    if not path.exists():
        with tempfile.TemporaryDirectory(prefix=f"{stem}-") as tmp:
            for name, text in (generated or {}).items():
                (Path(tmp) / name).write_text(text)
            part = Path(tmp) / f"lib{ext}"
            cmd = [compiler(), "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Wno-unused-parameter",
                   f"-I{tmp}", f"-I{src / 'include'}", *(f"-I{d}" for d in include_dirs), *(str(f) for f in sources),
                   "-o", str(part), "-lm"]
            if platform.system() == "Linux":
                cmd.append("-ldl")
            p = subprocess.run(cmd, capture_output=True, text=True)
            if p.returncode != 0:
                raise ToolError(f"compiling {stem} failed:\n{p.stderr.strip()}")
            if p.stderr.strip():  # as for the FMUs: the sources compile clean, or not at all
                raise ToolError(f"compiling {stem} gave warnings (treated as errors):\n{p.stderr.strip()}")
            install_atomically(path, part)  # concurrent first uses see a whole library or none
    return path
