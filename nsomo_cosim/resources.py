"""The one place that finds what the package carries: its data sets and the FMU C sources.

Everything a command or a test reads ships inside the installed package (a wheel or an editable
checkout alike) and is found with :mod:`importlib.resources`; no module computes a path from
``__file__`` that leaves the package. Paths a user gives (``--data DIR``, ``--urdf FILE``) are
used as given.

Data sets (``nsomo_cosim/data/``, provenance and licence in each folder's ``README.md``, the
sha256 of every decompressed file in ``MANIFEST.json``):

* ``panda_gaz2019/``: the real Franka Panda log of Gaz et al. (2019), collision-free, about 1 kHz
  (four gzipped text files), and the identified parameters and friction (``parameters.json``);
* ``doosan_m0609/``: two real collision-free Doosan M0609 logs (6-DOF, 100 Hz) with the
  controller's own residual and auxiliary signals (gzipped CSV), URDF and ``robot.json``;
* ``iso_ts_15066_limits.json``: body-region force limits.

FMU C sources: the top-level ``fmus`` folder, installed as a resource-only package (override:
``$NSOMO_FMU_SOURCES``).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
from importlib import resources
from pathlib import Path

from .errors import InputError

__all__ = ["data_path", "datasets", "manifest", "verify_data", "fmu_sources", "open_text"]


def _data_root() -> Path:
    return Path(str(resources.files(__package__).joinpath("data")))


def data_path(*parts: str) -> Path:
    """Path of a packaged data file or folder, e.g. ``data_path("panda_gaz2019", "parameters.json")``.

    Raises
    ------
    FileNotFoundError
        Naming the resource and listing what is there, if it does not exist.
    """
    p = _data_root().joinpath(*parts)
    if not p.exists():
        have = sorted(manifest())
        raise FileNotFoundError(f"packaged data {'/'.join(parts)!r} not found in {_data_root()}; it holds {have}")
    return p


def datasets() -> list[str]:
    """Names of the packaged data-set folders."""
    return sorted(p.name for p in _data_root().iterdir() if p.is_dir() and not p.name.startswith(("_", ".")))


def manifest() -> dict:
    """``{relative path: {"sha256_of_content", "bytes"}}`` of every packaged data file."""
    return json.loads((_data_root() / "MANIFEST.json").read_text())


def _content(path: Path) -> bytes:
    raw = path.read_bytes()
    return gzip.decompress(raw) if path.suffix == ".gz" else raw


def open_text(path):
    """Open a text file, decompressing it if its name ends in ``.gz``."""
    path = Path(path)
    return gzip.open(path, "rt", encoding="utf-8", newline="") if path.suffix == ".gz" else open(
        path, encoding="utf-8", newline="")


def verify_data() -> dict:
    """Check every packaged file against ``MANIFEST.json``; returns ``{path: True}`` or raises ValueError."""
    out = {}
    for rel, rec in manifest().items():
        content = _content(data_path(*rel.split("/")))
        digest = hashlib.sha256(content).hexdigest()
        if digest != rec["sha256_of_content"] or len(content) != rec["bytes"]:
            raise InputError(f"packaged data file {rel} is corrupt: sha256 {digest[:16]}…, "
                             f"expected {rec['sha256_of_content'][:16]}…")
        out[rel] = True
    return out


def fmu_sources() -> Path:
    """The FMU C sources: ``$NSOMO_FMU_SOURCES`` or the installed ``nsomo_cosim.fmus`` resource package."""
    env = os.environ.get("NSOMO_FMU_SOURCES")
    d = Path(env) if env else Path(str(resources.files("nsomo_cosim.fmus")))
    if not (d / "common" / "fmi2_glue.c").is_file():
        raise FileNotFoundError(f"FMU C sources not found at {d} (no common/fmi2_glue.c); reinstall nsomo-cosim, "
                                "or set NSOMO_FMU_SOURCES to a copy of the fmus/ folder")
    return d
