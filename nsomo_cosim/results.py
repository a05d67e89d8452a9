"""Result folders that are either complete or absent.

A run writes everything into a temporary sibling folder and renames it to its
final name only when every file is written, so a crash or Ctrl-C never leaves a
folder that looks complete. An existing folder is replaced only with
``overwrite=True``, and then only after the new one is complete.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["result_folder", "write_json", "versions"]


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path, obj) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=2, default=_default, allow_nan=True)
        f.write("\n")


@contextmanager
def result_folder(out, overwrite: bool = False):
    """Yield a temporary folder; on success rename it to ``out``.

    Raises
    ------
    FileExistsError
        If ``out`` exists and ``overwrite`` is false (checked before the run).
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"result folder {out} exists; pass --overwrite to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def versions() -> dict:
    """Versions of the packages a result depends on."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version(), "machine": platform.machine()}
    for pkg in ("nsomo-cosim", "numpy", "scipy", "fmpy", "control", "casadi", "pybullet", "pin"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out
