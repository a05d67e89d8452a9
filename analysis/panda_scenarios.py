"""The paper's Section 6 experiments on the simulated Panda (PyBullet plant, Pinocchio observer model).

Scenarios (``nsomo-cosim run NAME --out DIR``), 30 s at 1 kHz unless stated:

* ``panda-identify``: collision-free runs for threshold identification: two static poses and the
  end-effector "circle" at three speeds (a joint-space approximation of the paper's y-z circle:
  joints 2, 4, 6 and 7 in quadrature, the end joint at 1.02 rad and 0.4 rad/s as in Figure 8).
* ``panda-impact`` (scenario A): during the circle a hand-held soft cushion (a box held by a
  position constraint, contact stiffness 2000 N/m) drops onto the top of link 4 (the elbow) twice,
  at 0.78 then 0.5 m/s.
* ``panda-sine`` (scenario B): a 0.5 kg bottle on an elastic string (spring 40 N/m, damping 0.4 N·s/m,
  rest length 0.2 m) hangs from the flange; its force is applied at the flange.
* ``panda-balloon`` / ``panda-hand-squeeze``: fixed-point control while a soft sphere (balloon:
  radius 0.12 m, 150 N/m, pressed 6 cm; hand: 0.05 m, 1500 N/m, pressed 3 cm) slowly squeezes the
  wrist (link 6) from above and the side, holds and releases, twice.
  Where the objects touch, and why there: :data:`CONTACT_SITES`.
* ``panda-human``: impacts of upper arm, lower arm, back and chest with effective masses and spring
  constants as commonly quoted from ISO/TS 15066 Annex A (upper arm 3 kg, 30 N/mm; lower arm 2 kg,
  40 N/mm; back/shoulders 40 kg, 35 N/mm; chest 40 kg, 25 N/mm; not checked against the standard),
  each in its own 6 s run; the robot holds its position once NSOMO's residual leaves a fixed
  threshold; peak contact force against the packaged ISO/TS 15066 limits
  (``nsomo_cosim/data/iso_ts_15066_limits.json``).

Sensors: 14-bit encoders (2π/2^14 rad) and 13-bit torque sensors (2·87/2^13 and 2·12/2^13 N·m)
with uniform noise whose bound is calibrated on the real Panda log (√3 × the standard deviation of
the signal minus its 25 Hz zero-phase low-pass). Model error: the observer's model has the
identified parameters, the plant 5 % heavier links and 5 % larger inertias; plant joint friction is
the identified sigmoid plus 0.05 N·m·s/rad viscous; the observers compensate the sigmoid (ρ).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from scipy import signal as sps

from nsomo_cosim.blocks import (
    Detector,
    FrictionCompensation,
    ModelTerms,
    ObserverBlock,
    PDGravityController,
    Sensor,
    SensorNoise,
)
from nsomo_cosim.errors import InputError, InputKeyError
from nsomo_cosim.friction import Sigmoid
from nsomo_cosim.master import Master
from nsomo_cosim.metrics import rms, xcorr_delay
from nsomo_cosim.observers import OBSERVERS, PAPER_TABLE1, observer_from_params
from nsomo_cosim.plants.panda.bottle import BottleSpring
from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log
from nsomo_cosim.plants.panda.loop import PandaLoop
from nsomo_cosim.plants.panda.plant import ContactObject, PandaPlant
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
from nsomo_cosim.resources import data_path
from nsomo_cosim.robot_model import URDFModel

Q_HOME = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.7, 0.8])
KP = np.array([400.0, 400.0, 300.0, 300.0, 100.0, 60.0, 30.0])  # ZOH at 1 kHz: spectral radius 0.997 on the circle
KD = np.array([20.0, 20.0, 10.0, 10.0, 3.0, 3.0, 1.5])  # (Franka's 600/50 gains need the rotor inertia this URDF lacks)

#: Table 3 of the paper: (delay s, RMS N·m) per experiment and joint
PAPER_TABLE3 = {
    "panda-impact": {"joint": 2, "GM": (0.10, 3.858), "SOMO": (0.03, 5.501), "NSOMO": (0.01, 3.537)},
    "panda-sine": {"joint": 2, "GM": (0.22, 0.680), "SOMO": (0.18, 0.177), "NSOMO": (0.14, 0.167)},
    "panda-balloon": {"joint": 3, "GM": (0.98, 0.295), "SOMO": (0.52, 0.257), "NSOMO": (0.51, 0.245)},
    "panda-hand-squeeze": {"joint": 3, "GM": (0.35, 0.677), "SOMO": (0.28, 0.570), "NSOMO": (0.20, 0.554)},
}
REPORT_JOINTS = {"panda-impact": [2], "panda-sine": [2, 3], "panda-balloon": [3], "panda-hand-squeeze": [3],
                 "panda-human": [2, 6], "panda-identify": [1, 2, 3, 4]}
BODY = {"upper_arm": (3.0, 30e3), "lower_arm": (2.0, 40e3), "back_shoulders": (40.0, 35e3), "chest": (40.0, 25e3)}


class CircleTrajectory:
    """Joint-space approximation of the paper's end-effector circle (module docstring); ``speed`` scales its
    frequency, ``scale`` its amplitudes ``A`` (rad)."""

    PHASE = np.array([0.0, 0.0, 0.0, 0.5 * np.pi, 0.0, 0.0, 0.0])

    def __init__(self, speed=1.0, static=False, scale=1.0):
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in (speed, scale)):
            raise InputError(f"circle speed and scale must be finite numbers >= 0, got {speed!r}, {scale!r}")
        self.w = 0.4 / 1.02 * speed
        self.A = np.array([0.0, 0.25, 0.0, 0.35, 0.0, 0.3, 1.02]) * (0.0 if static else float(scale))

    @property
    def A(self):
        """The amplitudes (rad, per joint)."""
        return self._A

    @A.setter
    def A(self, value):  # sin(w t + phase) = sin(w t) cos(phase) + cos(w t) sin(phase): two scalar sines per call
        self._A = np.array(value, float)
        self._Ac, self._As = self._A * np.cos(self.PHASE), self._A * np.sin(self.PHASE)

    ramp = 2.0  # s: the amplitude rises as 0.5 (1 - cos(pi t / ramp)), so the motion starts at rest

    def __call__(self, t):
        """``(q_d, dq_d)``: ``Q_HOME + s(t) A sin(w t + phase)`` and its time derivative."""
        if t < self.ramp:
            s, ds = 0.5 * (1 - math.cos(math.pi * t / self.ramp)), 0.5 * math.pi / self.ramp * math.sin(
                math.pi * t / self.ramp)
        else:
            s, ds = 1.0, 0.0
        sw, cw = math.sin(self.w * t), math.cos(self.w * t)
        sww = s * self.w
        return (Q_HOME + (s * sw) * self._Ac + (s * cw) * self._As,
                (ds * sw + sww * cw) * self._Ac + (ds * cw - sww * sw) * self._As)

    def sample(self, t):
        """``(q_d, dq_d)`` at every time of the array ``t``, rows (the formula of ``__call__``, vectorised)."""
        t = np.asarray(t, float)[:, None]
        x = np.pi * t / self.ramp
        ramping = t < self.ramp
        s = np.where(ramping, 0.5 * (1 - np.cos(x)), 1.0)
        ds = np.where(ramping, 0.5 * np.pi / self.ramp * np.sin(x), 0.0)
        sw, cw = np.sin(self.w * t), np.cos(self.w * t)
        sww = s * self.w
        return (Q_HOME + (s * sw) * self._Ac + (s * cw) * self._As,
                (ds * sw + sww * cw) * self._Ac + (ds * cw - sww * sw) * self._As)

    def __repr__(self):
        return f"CircleTrajectory(w={self.w:.4f} rad/s, A={self.A.tolist()}, ramp={self.ramp} s)"


class HoldTrajectory:
    def __call__(self, t):
        return Q_HOME.copy(), np.zeros(7)

    def sample(self, t):
        """``(q_d, dq_d)`` at every time of the array ``t``, rows."""
        q, dq = self(0.0)
        return np.tile(q, (len(t), 1)), np.tile(dq, (len(t), 1))

    def __repr__(self):
        return "HoldTrajectory(Q_HOME)"


class HoldAt(HoldTrajectory):
    """Hold ``Q_HOME + offset``."""

    def __init__(self, offset):
        self.q = Q_HOME + np.asarray(offset, float)

    def __call__(self, t):
        return self.q.copy(), np.zeros(7)

    def __repr__(self):
        return f"HoldAt({self.q.round(3).tolist()})"


def calibrate_noise():
    """Uniform-noise bounds (rad/s, N·m) per joint from the real Panda log (packaged)."""
    log = load_gaz_log()
    h = 1e-3
    tu = np.arange(log.t[0], log.t[-1], h)
    sos = sps.butter(4, 25.0, fs=1 / h, output="sos")
    out = []
    for x in (log.dq, log.tau):
        xu = np.stack([np.interp(tu, log.t, x[:, j]) for j in range(7)], 1)
        out.append(math.sqrt(3) * np.std(xu - sps.sosfiltfilt(sos, xu, axis=0), axis=0))
    return out[0], out[1], "calibrated on the real Panda log"


def panda_urdfs(folder, mass_error=1.05, payload_kg=0.0):
    """The observer's nominal URDF and the plant's: links ``mass_error`` heavier (and inertias), plus a payload
    of ``payload_kg`` at the flange link's centre of mass."""
    P = load_parameters(gaz_dir() / "parameters.json")
    nominal = write_urdf(Path(folder) / "panda_nominal.urdf", P, collision="none")
    ms = np.full(7, mass_error)
    ms[6] += payload_kg / P.mass[6]
    true = write_urdf(Path(folder) / "panda_true.urdf", P.scaled(ms, mass_error), collision="mesh")
    return P, nominal, true


#: the physics engines a Panda scenario runs on (``--engine``); PyBullet is the default, the one the package is
#: specified on
ENGINES = ("pybullet", "mujoco")


def build(name, folder, objects=(), trajectory=None, bottle=False, detector=None, model_error=True,
          friction=True, noise=True, observers=None, friction_scale=1.0, payload_kg=0.0, backend="python",
          engine="pybullet"):
    """The simulated Panda loop. ``friction_scale`` multiplies the plant's joint friction (sigmoid and viscous)
    and ``payload_kg`` adds a mass at the flange link: what changes between two sessions of a real arm.

    ``backend="compiled"``: the plant (with its contact objects), its controller and the bottle run as one compiled
    loop (:class:`~nsomo_cosim.plants.panda.loop.PandaLoop`,
    block ``plant``; the same signals to round-off); the sensors, model
    terms and observers are the same blocks, run after it. With a ``detector``, the loop also runs the detection
    chain per sample (:meth:`~nsomo_cosim.plants.panda.loop.PandaLoop.react`:
    the robot holds from the first stop), and the
    detector block runs after it on the recorded residual: the same decisions, a second computation of them.

    ``engine="mujoco"``: the plant is
    :class:`~nsomo_cosim.plants.panda.mujoco_plant.MujocoPandaPlant` (the same URDF, objects,
    ports and ground truth; Python blocks only)."""
    if backend not in ("python", "compiled"):
        raise InputError(f"the Panda scenarios run with backend 'python' or 'compiled', got {backend!r}")
    if engine not in ENGINES:
        raise InputError(f"--engine must be one of {list(ENGINES)}, got {engine!r}")
    if engine == "mujoco" and backend == "compiled":
        raise InputError("the compiled Panda loop runs on Bullet's C API; with --engine mujoco use --backend python")
    P, nominal, true = panda_urdfs(folder, 1.05 if model_error else 1.0, payload_kg)
    fr = Sigmoid(friction_scale * P.phi1, P.phi2, P.phi3) if friction else None
    if engine == "mujoco":
        from nsomo_cosim.plants.panda.mujoco_plant import MujocoPandaPlant

        plant = MujocoPandaPlant("plant", true, Q_HOME, friction=fr, viscous=0.05 * friction_scale if friction else 0.0,
                                 objects=objects)
    else:
        plant = PandaPlant("plant", true, Q_HOME, friction=fr, viscous=0.05 * friction_scale if friction else 0.0,
                           objects=objects)
    model = URDFModel(nominal)
    m = Master(1e-3)
    ctrl = PDGravityController("ctrl", model, trajectory or CircleTrajectory(), KP, KD)
    dq_b, tau_b, how = calibrate_noise() if noise else (np.zeros(7), np.zeros(7), "none")
    enc = 2 * np.pi / 2**14 if noise else 0.0
    tres = (np.array([2 * 87.0] * 4 + [2 * 12.0] * 3) / 2**13) if noise else 0.0
    sensor = Sensor("sensor", 7, q=SensorNoise(0.0, enc), dq=SensorNoise(dq_b, 0.0), tau=SensorNoise(tau_b, tres),
                    seed=0)
    terms = ModelTerms("model", model)
    string = BottleSpring("bottle") if bottle else None
    if backend == "compiled":  # the closed loop's blocks as one, under the plant's name
        loop = PandaLoop("plant", plant, ctrl, string)
        if detector is not None:  # its reaction inside the loop: the detection chain on NSOMO, per sample
            prm = (observers or PAPER_TABLE1).get("NSOMO")
            if prm is None:
                raise InputError(f"{name}: the detector decides on NSOMO's residual; the observers have no NSOMO")
            loop.react(sensor, model, observer_from_params(prm, 7), fr, detector)
        m.add(loop)
    else:
        m.add(plant, ctrl, *([string] if string else []))
    m.add(sensor, terms)
    wires = [("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq")]
    if fr is not None:
        m.add(FrictionCompensation("rho", fr))
        wires.append(("sensor.dq_meas", "rho.dq"))
    for k, prm in (observers or PAPER_TABLE1).items():
        m.add(ObserverBlock(k.lower(), observer_from_params(prm, 7)))
        wires += [("sensor.tau_meas", f"{k.lower()}.tau"), ("model.p", f"{k.lower()}.p"),
                  ("model.beta", f"{k.lower()}.beta")]
    if detector is not None:
        m.add(detector)
        wires += [("nsomo.tau_ext", f"{detector.name}.r"), ("sensor.q_meas", f"{detector.name}.q"),
                  ("sensor.dq_meas", f"{detector.name}.dq")]
    m.interconnect(wires)  # by name: plant.q -> ctrl.q, rho.rho -> gm.rho, bottle.f_ext -> plant.f_ext ...
    return m, {"noise": how, "dq_noise_bound": np.asarray(dq_b).tolist(), "tau_noise_bound": np.asarray(tau_b).tolist(),
               "encoder_resolution_rad": enc, "torque_resolution_nm": np.asarray(tres).tolist(),
               "model_error": "plant masses and inertias x1.05" if model_error else "none"}


def _link_point(model: URDFModel, q, joint_id):
    return model.placement(q, joint_id)[1]


def strike_path(target, direction, t_hit, approach=0.25, depth=0.03, speed=0.5, dwell=0.15):
    """A hand-held object: waits ``approach`` m away along ``direction``, moves at ``speed`` (m/s) to ``depth``
    m into ``target``, stays ``dwell`` s, moves back."""
    target, u = np.asarray(target, float), np.asarray(direction, float) / np.linalg.norm(direction)
    travel = (approach + depth) / speed
    rest = tuple(target + u * approach)  # where it waits: the same tuple every step (the plant skips re-setting it)

    def path(t):
        t1 = t_hit - travel
        if t < t1 or t >= t_hit + dwell + travel:
            return rest
        if t < t_hit:
            s = (t - t1) / travel
        elif t < t_hit + dwell:
            s = 1.0
        else:
            s = 1.0 - (t - t_hit - dwell) / travel
        return tuple(target + u * (approach - s * (approach + depth)))

    return path


def squeeze_path(target, direction, t_on, radius, ramp=4.0, hold=3.0, depth=0.03):
    """A slow squeeze: the sphere's surface starts 0.3 m from ``target`` (a point of the link's surface),
    comes ``depth`` m into it along ``direction`` with a raised-cosine ramp, holds, and withdraws."""
    target, u = np.asarray(target, float), np.asarray(direction, float) / np.linalg.norm(direction)
    start = 0.3

    rest = tuple(target + u * (radius + start))  # where it waits: the same tuple every step

    def path(t):
        dt = t - t_on
        if dt < 0 or dt >= 2 * ramp + hold:
            return rest
        if dt < ramp:
            s = 0.5 * (1 - math.cos(math.pi * dt / ramp))
        elif dt < ramp + hold:
            s = 1.0
        else:
            s = 0.5 * (1 + math.cos(math.pi * (dt - ramp - hold) / ramp))
        return tuple(target + u * (radius + start - s * (start + depth)))

    return path


def surface_point(model: URDFModel, q, link: int, direction) -> np.ndarray:
    """The point of link ``link``'s collision mesh farthest along ``direction`` at configuration ``q``
    (world, m): where an object coming from ``direction`` touches that link first (the mean of the
    mesh vertices within 3 mm of the extreme, so a flat face gives its middle)."""
    from nsomo_cosim.plants.panda.urdf import collision_mesh

    R, o = model.placement(q, link)
    W = collision_mesh(link)[0] @ R.T + o
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    s = W @ u
    return W[s > s.max() - 3e-3].mean(axis=0)


#: where the contact scenarios touch the robot: (link, approach direction in the world frame).
#: A collision on link i shows in joint i's torque only if the force has a moment about joint i's
#: axis; without it eq. (50), and any joint-torque isolation, names a lower link. Earlier versions
#: pushed along world y, which is parallel to joints 2, 4 and 6 at these poses, at the joint-4 frame
#: origin (impact: 0.77 N·m on joint 4 under 571 N, a 1.3 mm lever) and through joint 5's axis
#: (squeeze of link 5: 0.18 N·m under 21 N); no observer could isolate those. ``nsomo-cosim
#: isolability`` measures how common such contacts are on the Panda's surface. The scenarios now
#: touch off-axis: the cushion drops onto the top of link 4 (the elbow, about 8 cm from joint 4's
#: axis); the balloon and the hand press link 6 (the wrist) from above and the side, 7-9 cm from
#: joint 6's axis, so that joints 1-6 are all loaded (joint 3 too, the joint the paper's Table 3
#: reports for these experiments).
CONTACT_SITES = {"panda-impact": (4, (0.0, 0.0, 1.0)), "panda-balloon": (6, (0.0, 0.6, 0.8)),
                 "panda-hand-squeeze": (6, (0.0, 0.6, 0.8))}


def _impact(name, model):
    traj = CircleTrajectory()
    link, u = CONTACT_SITES[name]
    objects = []
    for t_hit, speed in ((9.0, 0.78), (21.0, 0.5)):  # cushion speeds (m/s)
        target = surface_point(model, traj(t_hit)[0], link, u)
        objects.append(ContactObject(f"cushion@{t_hit}", "box", [0.05, 0.05, 0.05],
                                     strike_path(target, u, t_hit, 0.25, 0.03, speed),
                                     stiffness=2000.0, damping=40.0, mass=0.5))
    return objects, traj, False


def _sine(name, model):
    return [], CircleTrajectory(), True


def _squeeze(name, model):
    link, u = CONTACT_SITES[name]
    target = surface_point(model, Q_HOME, link, u)
    # balloon: 0.12 m, 150 N/m, pressed 6 cm (about 10 N); hand: 0.05 m, 1500 N/m, pressed 3 cm (about 15 N)
    radius, k, c, depth = (0.12, 150.0, 10.0, 0.06) if name == "panda-balloon" else (0.05, 1500.0, 40.0, 0.03)
    objects = [ContactObject(f"squeeze{i}", "sphere", radius, squeeze_path(target, u, t_on, radius, depth=depth),
                             stiffness=k, damping=c, mass=0.3) for i, t_on in enumerate((4.0, 17.0))]
    return objects, HoldTrajectory(), False


#: the contact scenarios' builders: name -> ``(name, model) -> (objects, trajectory, bottle)``
CONTACT_BUILDERS = {"panda-impact": _impact, "panda-sine": _sine, "panda-balloon": _squeeze,
                    "panda-hand-squeeze": _squeeze}


def contact_setup(name, model: URDFModel):
    """``(objects, trajectory, bottle)`` of a contact scenario (impact, sine, balloon, hand-squeeze); ``model``
    places the objects on the reference trajectory's links (:data:`CONTACT_SITES`)."""
    if name not in CONTACT_BUILDERS:
        raise InputKeyError(f"unknown Panda scenario {name!r}")
    return CONTACT_BUILDERS[name](name, model)


def _contact_metrics(res, joints, h):
    truth = res["plant.tau_ext"]
    out = {}
    active = np.abs(truth).max(axis=1) > 0.05 * max(np.abs(truth).max(), 1e-9)
    idx = np.nonzero(active)[0]
    if idx.size == 0:
        return {k: {"delay_s": {}, "rms_nm": {}} for k in OBSERVERS}, (0, 0)
    pad = int(0.5 / h)
    i0, i1 = max(idx[0] - pad, int(0.5 / h)), min(idx[-1] + pad, truth.shape[0] - int(0.5 / h))
    for k in OBSERVERS:
        est = res[f"{k.lower()}.tau_ext"]
        d, r = {}, {}
        for j in joints:
            d[f"joint{j}"] = float(xcorr_delay(est[:, j - 1], truth[:, j - 1], h, i0, i1, max_lag_s=0.5))
            r[f"joint{j}"] = float(rms(est[i0:i1, j - 1] - truth[i0:i1, j - 1]))
        out[k] = {"delay_s": d, "rms_nm": r}
    return out, (i0 * h, i1 * h)


def _plot(res, joints, path, title):
    from nsomo_cosim.analysis.plotting import plot_estimates

    ests = {k: res[f"{k.lower()}.tau_ext"] for k in OBSERVERS}
    plot_estimates(res.t, res["plant.tau_ext"], ests, path, joints=[j - 1 for j in joints], title=title,
                   truth_label="ground truth Σ Jᵀ F")


REC = ["plant.tau_ext", "plant.f_contact", "plant.q", "plant.dq", "gm.tau_ext", "somo.tau_ext", "nsomo.tau_ext"]


def run_panda(name, out_dir, t_final=None, progress=None, backend="python", engine="pybullet"):
    """Run one Panda scenario into ``out_dir`` (already created, temporary); returns (metrics, table_md)."""
    run = {"panda-identify": _run_identify, "panda-human": _run_human}.get(name, _run_contact)
    return run(name, Path(out_dir), 30.0 if t_final is None else float(t_final), progress, backend, engine)


def _run_identify(name, out_dir, t_final, progress, backend, engine):
    """panda-identify: the collision-free runs thresholds are identified on."""
    wall0 = time.perf_counter()
    info = {}
    runs = {"static": HoldTrajectory(), "static_pose2": HoldAt([0.4, -0.2, 0.3, 0.2, -0.2, 0.2, -0.5]),
            "circle_x0.5": CircleTrajectory(0.5), "circle_x1": CircleTrajectory(1.0),
            "circle_x1.5": CircleTrajectory(1.5)}
    metrics = {}
    per = max(t_final / len(runs), 2.0)
    for rn, traj in runs.items():
        m, info = build(name, out_dir, trajectory=traj, backend=backend, engine=engine)
        res = m.run(per, record=REC + ["sensor.q_meas", "sensor.dq_meas"], progress=progress)
        np.savez_compressed(out_dir / f"identify_{rn}.npz", t=res.t, **{k: v for k, v in res.signals.items()})
        metrics[rn] = {k: {"rms_residual_nm": rms(res[f"{k.lower()}.tau_ext"]).tolist()}
                       for k in OBSERVERS}
        if rn == "circle_x1":
            _plot(res, REPORT_JOINTS[name], out_dir / "identify_circle.png",
                  "panda-identify: collision-free circle")
    wall = time.perf_counter() - wall0
    rows = ["| run | " + " | ".join(f"{k} RMS residual joints 1-7 (N·m)" for k in OBSERVERS) + " |",
            "|---|---|---|---|"]
    for rn, mm in metrics.items():
        rows.append(f"| {rn} | " + " | ".join(", ".join(f"{x:.3f}" for x in mm[k]["rms_residual_nm"])
                                              for k in OBSERVERS) + " |")
    return {"runs": metrics, "sensors": info, "wall_s": wall, "sim_s": per * len(runs)}, "\n".join(rows) + "\n"


def _run_contact(name, out_dir, t_final, progress, backend, engine):
    """A contact scenario of :data:`CONTACT_BUILDERS`: the run, its metrics against the ground truth and Table 3."""
    h = 1e-3
    wall0 = time.perf_counter()
    model = URDFModel(panda_urdfs(out_dir)[1])
    objects, traj, bottle = contact_setup(name, model)
    m, info = build(name, out_dir, objects=objects, trajectory=traj, bottle=bottle, backend=backend, engine=engine)
    res = m.run(t_final, record=REC, progress=progress)
    wall = time.perf_counter() - wall0
    joints = REPORT_JOINTS[name]
    metrics, window = _contact_metrics(res, joints, h)
    res.save_npz(out_dir / "signals.npz")
    _plot(res, joints, out_dir / "estimates.png", f"{name}: estimates vs ground truth")
    paper = PAPER_TABLE3.get(name)
    rows = ["| observer | " + " | ".join(f"delay j{j} (s) | RMS j{j} (N·m)" for j in joints) + " | paper delay (s) | "
            "paper RMS (N·m) |", "|---|" + "---|---|" * len(joints) + "---|---|"]
    for k in OBSERVERS:
        cells = " | ".join(f"{metrics[k]['delay_s'][f'joint{j}']:.3f} | {metrics[k]['rms_nm'][f'joint{j}']:.3f}"
                           for j in joints)
        pd, pr = paper[k] if paper else ("—", "—")
        rows.append(f"| {k} | {cells} | {pd} | {pr} |")
    out = {**metrics, "contact_window_s": list(window), "peak_contact_force_n": float(res["plant.f_contact"].max()),
           "sensors": info, "wall_s": wall, "sim_s": t_final, "paper_table3": paper}
    return out, "\n".join(rows) + "\n"


def human_setup(part: str, model: URDFModel, traj):
    """panda-human's body part ``part`` (:data:`BODY`) and detector: the part stands still where the moving flange
    will be at 3 s, 0.13 m along its motion (a box of its effective mass and stiffness, damping ratio 0.2), and the
    robot runs into it; NSOMO's residual against fixed thresholds, three samples in a row."""
    mass, k = BODY[part]
    q_hit, dq_hit = traj(3.0)
    p0 = _link_point(model, q_hit, 7)
    v = (_link_point(model, q_hit + 1e-4 * dq_hit, 7) - p0) / 1e-4
    centre = tuple(p0 + v / np.linalg.norm(v) * 0.13)
    obj = ContactObject(part, "box", [0.06, 0.06, 0.06], lambda t: centre, stiffness=k,
                        damping=2 * 0.2 * math.sqrt(k * mass), mass=mass, max_force=2000.0)
    return obj, Detector("det", 7, threshold=np.array([4.0, 6.0, 4.0, 4.0, 2.0, 2.0, 1.0]), debounce=3)


def _run_human(name, out_dir, t_final, progress, backend="python", engine="pybullet"):
    """panda-human: each body part struck in turn, the robot stopping on detection (its own durations: ``t_final``
    does not apply), forces against ISO/TS 15066."""
    limits = json.loads(data_path("iso_ts_15066_limits.json").read_text())
    wall0 = time.perf_counter()
    traj = CircleTrajectory(1.5)
    model = URDFModel(panda_urdfs(out_dir)[1])
    results = {}
    for i, (part, (mass, k)) in enumerate(BODY.items()):
        obj, det = human_setup(part, model, traj)
        m, info = build("panda-human", out_dir, objects=[obj], trajectory=traj, detector=det, backend=backend,
                        engine=engine)
        res = m.run(6.0, record=REC + ["det.stop", "det.link"], progress=progress)
        stop = res["det.stop"]
        t_det = float(res.t[np.argmax(stop > 0)]) if np.any(stop > 0) else None
        f = res["plant.f_contact"]
        t_c = float(res.t[np.argmax(f > 0)]) if np.any(f > 0) else None
        key = {"upper_arm": "upper_arm", "lower_arm": "lower_arm", "back_shoulders": "back_shoulders",
               "chest": "chest"}[part]
        lim = limits["quasi_static_force_N"][key]
        peak = float(f.max())
        results[part] = {"effective_mass_kg": mass, "stiffness_n_per_m": k, "contact_s": t_c, "detected_s": t_det,
                         "detection_delay_ms": None if (t_c is None or t_det is None) else 1e3 * (t_det - t_c),
                         "peak_force_n": peak, "iso_quasi_static_limit_n": lim,
                         "iso_transient_limit_n": lim * limits["transient_factor"],
                         "below_transient_limit": peak < lim * limits["transient_factor"],
                         "peak_residual_nm": {f"joint{j}": float(np.abs(res["nsomo.tau_ext"][:, j - 1]).max())
                                              for j in (2, 6)}}
        if i == 0:
            _plot(res, [2, 6], out_dir / "human_upper_arm.png",
                  "panda-human: upper arm impact, robot stops on detection")
    rows = ["| body part | m (kg) | k (N/mm) | detection delay (ms) | peak force (N) | ISO quasi-static (N) | "
            "ISO transient (N) |", "|---|---|---|---|---|---|---|"]
    for part, r in results.items():
        dd = "missed" if r["detection_delay_ms"] is None else f"{r['detection_delay_ms']:.0f}"
        rows.append(f"| {part} | {r['effective_mass_kg']:g} | {r['stiffness_n_per_m'] / 1e3:g} | {dd} | "
                    f"{r['peak_force_n']:.1f} | {r['iso_quasi_static_limit_n']} | {r['iso_transient_limit_n']:g} |")
    return {"parts": results, "wall_s": time.perf_counter() - wall0, "sim_s": 6.0 * len(BODY)}, "\n".join(rows) + "\n"
