"""The real Panda log of Gaz et al. (2019) that the package carries (``nsomo_cosim/data/panda_gaz2019``).

Four text files, one number per line (time; positions, velocities and measured torques with the
7 joints of a sample on consecutive lines), gzipped in the package; a folder of the uncompressed
originals (``--data DIR``) reads the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nsomo_cosim.errors import InputError
from nsomo_cosim.logs import LogData
from nsomo_cosim.resources import data_path

__all__ = ["gaz_dir", "load_gaz_log"]


def gaz_dir() -> Path:
    """The packaged copy of the log and of the identified parameters."""
    return data_path("panda_gaz2019")


def _file(folder: Path, stem: str) -> Path:
    for name in (f"{stem}.txt", f"{stem}.txt.gz"):
        if (folder / name).is_file():
            return folder / name
    raise FileNotFoundError(f"Panda log file missing: {folder / stem}.txt (or .txt.gz)")


def load_gaz_log(folder=None) -> LogData:
    """Read the log (SI units: s, rad, rad/s, N·m) from ``folder`` (default: the packaged copy)."""
    folder = Path(folder) if folder is not None else gaz_dir()
    files = {k: _file(folder, f"exciting_traj_{k}") for k in ("time", "positions", "velocity", "torques")}
    t = np.loadtxt(files["time"])
    arrs = {}
    for k in ("positions", "velocity", "torques"):
        x = np.loadtxt(files[k])
        if x.size != 7 * t.size:
            raise InputError(f"{files[k].name} has {x.size} numbers, expected 7 x {t.size}")
        arrs[k] = x.reshape(t.size, 7)
    if np.any(np.diff(t) <= 0):
        raise InputError("Panda log time stamps are not strictly increasing")
    return LogData(t, arrs["positions"], arrs["velocity"], arrs["torques"])
