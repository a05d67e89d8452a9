"""Built FMUs cached by content (``$NSOMO_FMU_CACHE``, default ``~/.cache/nsomo-cosim/fmus``), and the
observer FMU's parameters from a Python observer's parameter dataclass."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..cbuild import cache_dir
from ..observer_params import DISCRETIZATION_NUMBER, OBSERVER_TABLE, QUADRATURE_NUMBER
from ..resources import fmu_sources
from .build import build_observer_fmu, build_plant2dof_fmu
from .spec import c_header, modelDescription, observer_spec, plant2dof_spec

__all__ = ["cached_fmu", "observer_parameters", "OBSERVER_NUMBER", "DISCRETIZATION_NUMBER", "QUADRATURE_NUMBER"]

#: the FMU's ``observer`` parameter, from the observer table
OBSERVER_NUMBER = {row.name: row.number for row in OBSERVER_TABLE}




def cached_fmu(kind: str, n: int = 2) -> Path:
    """Build (once) and return the FMU ``kind`` ('observer' or 'plant2dof'); the cache key is
    the hash of the C sources and of the model description."""
    spec = observer_spec(n) if kind == "observer" else plant2dof_spec()
    h = hashlib.sha256(modelDescription(spec).encode())
    h.update(c_header(spec).encode())  # the generated numbers and gain layout, which the description does not hold
    src = fmu_sources()
    for f in sorted(src.rglob("*")):
        if f.is_file() and f.suffix in (".c", ".h"):
            h.update(f.read_bytes())
    path = cache_dir() / f"{spec.name}_{n}_{h.hexdigest()[:16]}.fmu"
    if not path.exists():
        if kind == "observer":
            build_observer_fmu(n, path)
        else:
            build_plant2dof_fmu(path)
    return path


def observer_parameters(name: str, params) -> dict:
    """FMU parameters of an observer from its Python parameter dataclass (its row of the observer table)."""
    d = {"observer": OBSERVER_NUMBER[name], "discretization": DISCRETIZATION_NUMBER[params.discretization],
         "quadrature": QUADRATURE_NUMBER[params.quadrature]}
    d.update({f"{name.lower()}.{g.field}": getattr(params, g.field) for g in params.gains})
    if hasattr(params, "residual"):  # SOMO's residual kind
        d[f"{name.lower()}.full_residual"] = params.residual == "full"
    return {k: np.asarray(v, dtype=float) for k, v in d.items()}
