"""The paper-2dof loop with the plant and the observers as FMUs (``--backend fmu``).

The controller, sensor and model-term blocks stay in Python; the plant FMU applies the
Section 5 disturbance inside its integrator (``disturbance.paper``), exactly as the
Python plant does, so the two backends give the same signals to round-off.
"""

from __future__ import annotations

import numpy as np

from nsomo_cosim.fmu.cache import cached_fmu, observer_parameters

__all__ = ["build_fmu_master"]


def build_fmu_master(cfg, seeds=None):
    from nsomo_cosim.blocks import ModelTerms, PDGravityController, Sensor, SensorNoise, SineTrajectory, TorqueSource
    from nsomo_cosim.disturbances import paper_2dof_disturbance
    from nsomo_cosim.fmu.block import FMUBlock
    from nsomo_cosim.master import Master
    from nsomo_cosim.robot_model import TwoLinkArm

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
    wires = [("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq")]
    if not exact:
        m.add(TorqueSource("ext", paper_2dof_disturbance()))
        wires.append(("ext.tau_ext", "plant.tau_ext_in"))
    obs_fmu = cached_fmu("observer", 2)
    for name, p in cfg.observers.items():
        b = FMUBlock(name.lower(), obs_fmu, parameters=observer_parameters(name, p), batch=batch)
        m.add(b)
        wires += [("sensor.tau_meas", f"{b.name}.tau"), ("model.p", f"{b.name}.p"), ("model.beta", f"{b.name}.beta"),
                  ("sensor.q_meas", f"{b.name}.q"), ("sensor.dq_meas", f"{b.name}.dq")]
    # the same-named rest by name (plant.q -> ctrl.q, ctrl.tau -> plant.tau ...); the observers' ddq input
    # (TVDT only, which this loop does not use) keeps its default instead of the plant's true acceleration
    return m.interconnect(wires, keep_default=[f"{k.lower()}.ddq" for k in cfg.observers])
