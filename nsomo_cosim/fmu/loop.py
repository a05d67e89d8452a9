"""The paper-2dof loop with the plant and the observers as FMUs (``--backend fmu``).

The controller, sensor and model-term blocks stay in Python; the plant FMU applies the
Section 5 disturbance inside its integrator (``disturbance.paper``), exactly as the
Python plant does, so the two backends give the same signals to round-off.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from ..resources import fmu_sources
from .build import build_observer_fmu, build_plant2dof_fmu
from .spec import modelDescription, observer_spec, plant2dof_spec

__all__ = ["cached_fmu", "build_fmu_master", "OBSERVER_NUMBER"]

OBSERVER_NUMBER = {"GM": 1, "SOMO": 2, "NSOMO": 3}


def _cache_dir() -> Path:
    d = Path(os.environ.get("NSOMO_FMU_CACHE", Path.home() / ".cache" / "nsomo-cosim" / "fmus"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def cached_fmu(kind: str, n: int = 2) -> Path:
    """Build (once) and return the FMU ``kind`` ('observer' or 'plant2dof'); the cache key is
    the hash of the C sources and of the model description."""
    spec = observer_spec(n) if kind == "observer" else plant2dof_spec()
    h = hashlib.sha256(modelDescription(spec).encode())
    src = fmu_sources()
    for f in sorted(src.rglob("*")):
        if f.is_file() and f.suffix in (".c", ".h"):
            h.update(f.read_bytes())
    path = _cache_dir() / f"{spec.name}_{n}_{h.hexdigest()[:16]}.fmu"
    if not path.exists():
        if kind == "observer":
            build_observer_fmu(n, path)
        else:
            build_plant2dof_fmu(path)
    return path


def observer_parameters(name: str, params) -> dict:
    """FMU parameters of an observer from its Python parameter dataclass."""
    d = {"observer": OBSERVER_NUMBER[name]}
    if name == "GM":
        d["gm.K"] = params.K
    elif name == "SOMO":
        d.update({"somo.T": params.T, "somo.Q": params.Q, "somo.full_residual": params.residual == "full"})
    else:
        d.update({"nsomo.k": params.k, "nsomo.mu": params.mu, "nsomo.alpha": params.alpha,
                  "nsomo.beta": params.beta, "nsomo.k2": params.k2})
    return {k: np.asarray(v, dtype=float) for k, v in d.items()}


def build_fmu_master(cfg, seeds=None):
    from ..blocks import ModelTerms, PDGravityController, Sensor, SensorNoise, SineTrajectory, TorqueSource
    from ..disturbances import paper_2dof_disturbance
    from ..master import Master
    from ..robot_model import TwoLinkArm
    from .block import FMUBlock

    seeds = [cfg.seed] if seeds is None else list(seeds)
    batch = len(seeds) if len(seeds) > 1 else None
    exact = cfg.disturbance_coupling == "exact"
    arm = TwoLinkArm()
    plant = FMUBlock("plant", cached_fmu("plant2dof"), batch=batch, feedthrough=False,
                     parameters={"substeps": cfg.substeps, "disturbance.paper": exact})
    ctrl = PDGravityController("ctrl", arm, SineTrajectory(cfg.trajectory.amplitude, cfg.trajectory.omega),
                               np.array(cfg.controller.Kp), np.array(cfg.controller.Kd))
    nz = SensorNoise(cfg.noise_bound)
    sensor = Sensor("sensor", 2, nz, nz, nz, seed=seeds if batch else seeds[0])
    model = ModelTerms("model", arm)
    m = Master(cfg.h)
    m.add(plant, ctrl, sensor, model)
    if not exact:
        m.add(TorqueSource("ext", paper_2dof_disturbance()))
        m.connect("ext.tau_ext", "plant.tau_ext_applied")
    for a, b in (("plant.q", "ctrl.q"), ("plant.dq", "ctrl.dq"), ("ctrl.tau", "plant.tau"),
                 ("plant.q", "sensor.q"), ("plant.dq", "sensor.dq"), ("ctrl.tau", "sensor.tau"),
                 ("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq")):
        m.connect(a, b)
    obs_fmu = cached_fmu("observer", 2)
    for name, p in cfg.observers.items():
        b = FMUBlock(name.lower(), obs_fmu, parameters=observer_parameters(name, p), batch=batch)
        m.add(b)
        m.connect("sensor.tau_meas", f"{b.name}.tau")
        m.connect("model.p", f"{b.name}.p")
        m.connect("model.beta", f"{b.name}.beta")
        m.connect("sensor.q_meas", f"{b.name}.q")
        m.connect("sensor.dq_meas", f"{b.name}.dq")
    return m
