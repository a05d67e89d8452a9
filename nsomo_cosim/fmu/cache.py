"""Built FMUs cached by content (``$NSOMO_FMU_CACHE``, default ``~/.cache/nsomo-cosim/fmus``), and the
observer FMU's parameters from a Python observer's parameter dataclass."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..cbuild import cache_dir
from ..resources import fmu_sources
from .build import build_observer_fmu, build_plant2dof_fmu
from .spec import modelDescription, observer_spec, plant2dof_spec

__all__ = ["cached_fmu", "observer_parameters", "OBSERVER_NUMBER", "DISCRETIZATION_NUMBER", "QUADRATURE_NUMBER"]

OBSERVER_NUMBER = {"GM": 1, "SOMO": 2, "NSOMO": 3}
#: the FMU's ``discretization`` parameter (see ``fmus/observer/config.h``)
DISCRETIZATION_NUMBER = {"euler": 0, "implicit": 1, "exact": 2, "tustin": 3}
#: the FMU's ``quadrature`` parameter (``nsomo_cosim.observers.QUADRATURES``)
QUADRATURE_NUMBER = {"rectangle": 0, "held-torque": 1, "trapezoid": 2}




def cached_fmu(kind: str, n: int = 2) -> Path:
    """Build (once) and return the FMU ``kind`` ('observer' or 'plant2dof'); the cache key is
    the hash of the C sources and of the model description."""
    spec = observer_spec(n) if kind == "observer" else plant2dof_spec()
    h = hashlib.sha256(modelDescription(spec).encode())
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
    """FMU parameters of an observer from its Python parameter dataclass."""
    d = {"observer": OBSERVER_NUMBER[name], "discretization": DISCRETIZATION_NUMBER[params.discretization],
         "quadrature": QUADRATURE_NUMBER[params.quadrature]}
    if name == "GM":
        d["gm.K"] = params.K
    elif name == "SOMO":
        d.update({"somo.T": params.T, "somo.Q": params.Q, "somo.full_residual": params.residual == "full"})
    else:
        d.update({"nsomo.k": params.k, "nsomo.mu": params.mu, "nsomo.alpha": params.alpha,
                  "nsomo.beta": params.beta, "nsomo.k2": params.k2})
    return {k: np.asarray(v, dtype=float) for k, v in d.items()}
