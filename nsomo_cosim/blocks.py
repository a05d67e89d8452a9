"""The library of Python blocks, in data-flow order.

plant → :class:`Sensor` → :class:`ModelTerms` (p, β) → :class:`ObserverBlock`
→ detector (:mod:`nsomo_cosim.detection`) → :class:`PDGravityController`.

Plants are blocks too; they live in the top-level ``plants`` package.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ._validation import check_finite, check_nonnegative, check_positive
from .block import Block
from .disturbances import JointProfiles
from .observers import MomentumObserver
from .robot_model import RobotModel

__all__ = [
    "TorqueSource",
    "Sensor",
    "SensorNoise",
    "ModelTerms",
    "ObserverBlock",
    "SineTrajectory",
    "PDGravityController",
]


class TorqueSource(Block):
    """Samples a :class:`~nsomo_cosim.disturbances.JointProfiles` at each point.

    Output ``tau_ext`` (N·m), shape ``(n,)``. Connected to a plant's
    ``tau_ext_in`` it is held over the step (zero-order hold); for exact jumps
    give the profile to the plant itself instead.
    """

    outputs = ("tau_ext",)

    def __init__(self, name: str, profile: JointProfiles):
        super().__init__(name)
        self.profile = profile

    def evaluate(self, t):
        self.y["tau_ext"] = self.profile.value(t)

    def parameters(self):
        return {"profile": self.profile.describe()}


@dataclass(frozen=True)
class SensorNoise:
    """Measurement model of one signal: uniform noise, then quantisation.

    Parameters
    ----------
    bound : float
        Half-width of the uniform noise ``U(-bound, bound)`` (signal units); 0 for none.
    resolution : float
        Quantisation step (signal units); 0 for none.
    """

    bound: float = 0.0
    resolution: float = 0.0

    def __post_init__(self):
        check_nonnegative("noise.bound", self.bound)
        check_nonnegative("noise.resolution", self.resolution)


class _NoiseStream:
    """Uniform noise for a batch of seeds, drawn in chunks.

    Each batch member ``b`` has its own generator seeded with ``seeds[b]`` and
    draws ``(chunk, n_signals, n)`` values at a time, so member ``b`` of a batch
    sees exactly the noise of a single run with seed ``seeds[b]``.
    """

    def __init__(self, seeds, n_signals, n, chunk=1024):
        self.seeds = [int(s) for s in seeds]
        self.n_signals, self.n, self.chunk = n_signals, n, chunk
        self.rngs = [np.random.default_rng(s) for s in self.seeds]
        self._buf = None
        self._i = chunk

    def next(self) -> np.ndarray:
        """Unit-bound noise, shape ``(B, n_signals, n)``."""
        if self._i >= self.chunk:
            self._buf = np.stack(
                [r.uniform(-1.0, 1.0, size=(self.chunk, self.n_signals, self.n)) for r in self.rngs],
                axis=1,
            )
            self._i = 0
        out = self._buf[self._i]
        self._i += 1
        return out


class Sensor(Block):
    """Adds seeded uniform noise (and quantisation) to ``q``, ``dq`` and ``tau``.

    Inputs ``q`` (rad), ``dq`` (rad/s), ``tau`` (N·m); outputs ``q_meas``,
    ``dq_meas``, ``tau_meas``, shape ``(n,)`` or ``(B, n)``.

    Parameters
    ----------
    n : int
        Number of joints.
    q, dq, tau : SensorNoise
        Measurement model per signal. The paper's Section 5 uses uniform noise
        of bound 6.0e-4 on all three.
    seed : int or sequence of int
        One seed, or one per batch member (then the signals must have a
        leading batch axis of that length).
    """

    inputs = ("q", "dq", "tau")
    outputs = ("q_meas", "dq_meas", "tau_meas")
    feedthrough = True

    def __init__(self, name, n, q=SensorNoise(), dq=SensorNoise(), tau=SensorNoise(), seed=0):
        super().__init__(name)
        self.n = int(n)
        self.models = (q, dq, tau)
        self.batch = not np.isscalar(seed)
        self.seeds = list(seed) if self.batch else [seed]
        self._bounds = np.array([m.bound for m in self.models])[:, None]
        self._res = [m.resolution for m in self.models]

    def setup(self, t0):
        self._noise = _NoiseStream(self.seeds, 3, self.n)

    def evaluate(self, t):
        e = self._noise.next() * self._bounds  # (B, 3, n)
        if not self.batch:
            e = e[0]
        for i, (src, dst) in enumerate(zip(self.inputs, self.outputs, strict=True)):
            x = self.u[src] + e[..., i, :]
            if self._res[i] > 0:
                x = np.round(x / self._res[i]) * self._res[i]
            self.y[dst] = x

    def parameters(self):
        return {
            "noise": {k: vars(m) for k, m in zip(self.inputs, self.models, strict=True)},
            "seed": self.seeds if self.batch else self.seeds[0],
        }


class ModelTerms(Block):
    """Computes the observer's model terms from the measured state.

    Inputs ``q`` (rad), ``dq`` (rad/s); outputs ``p = M(q) dq`` (N·m·s) and
    ``beta = g(q) - C^T(q, dq) dq`` (N·m), from the observer's own
    :class:`~nsomo_cosim.robot_model.RobotModel`.
    """

    inputs = ("q", "dq")
    outputs = ("p", "beta")
    feedthrough = True

    def __init__(self, name, model: RobotModel):
        super().__init__(name)
        self.model = model

    def evaluate(self, t):
        q, dq = self.u["q"], self.u["dq"]
        self.y["p"] = self.model.momentum(q, dq)
        self.y["beta"] = self.model.beta(q, dq)

    def parameters(self):
        return {"model": type(self.model).__name__,
                "model_params": vars(getattr(self.model, "params", None) or {})}


class ObserverBlock(Block):
    """A momentum observer as a block.

    Inputs ``tau`` (N·m), ``p`` (N·m·s), ``beta`` (N·m), optional ``rho`` (N·m,
    default 0); output ``tau_ext`` = the residual ``r_k`` (N·m). ``evaluate``
    gives ``r_k`` from ``p_k`` (the first call initialises ``p_hat = p_0``);
    ``do_step`` advances the observer with ``tau_k``, ``beta_k`` and the step.
    """

    inputs = ("tau", "p", "beta", "rho")
    outputs = ("tau_ext",)
    feedthrough = True
    input_defaults = {"rho": 0.0}

    def __init__(self, name, observer: MomentumObserver):
        super().__init__(name)
        self.observer = observer

    def setup(self, t0):
        self.observer.p_hat = None  # re-initialise from the first p

    def evaluate(self, t):
        self.y["tau_ext"] = self.observer.residual(self.u["p"])

    def do_step(self, t, h):
        rho = self.u["rho"]
        no_rho = np.ndim(rho) == 0 and rho == 0
        self.observer.advance(self.u["tau"], self.u["beta"], h, None if no_rho else rho)

    def parameters(self):
        P = self.observer.params
        return {"observer": P.name, **{f.name: _jsonable(getattr(P, f.name)) for f in fields(P)}}


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.item() if v.ndim == 0 else v.tolist()
    return v


@dataclass(frozen=True)
class SineTrajectory:
    """Joint reference ``q_d = amplitude sin(omega t + phase) + offset`` (rad)."""

    amplitude: object = 1.0
    omega: object = 1.0
    phase: object = 0.0
    offset: object = 0.0

    def __post_init__(self):
        for k in ("amplitude", "omega", "phase", "offset"):
            object.__setattr__(self, k, check_finite(f"trajectory.{k}", getattr(self, k)))

    def __call__(self, t):
        """Return ``(q_d, dq_d)`` at ``t``."""
        a = self.omega * t + self.phase
        return self.amplitude * np.sin(a) + self.offset, self.amplitude * self.omega * np.cos(a)


class PDGravityController(Block):
    """PD control with gravity compensation: ``tau = g(q) + Kp (q_d - q) + Kd (dq_d - dq)``.

    Inputs ``q`` (rad), ``dq`` (rad/s), optional ``stop`` (1 = reaction active:
    hold the position latched at the first stop sample, or go to zero-gravity
    mode, see ``reaction``); output ``tau`` (N·m), held over the step (a
    digital controller at the communication rate).

    Parameters
    ----------
    model : RobotModel with ``gravity(q)``
        The controller's model, for gravity compensation.
    trajectory : callable ``t -> (q_d, dq_d)``
    Kp, Kd : float or array_like (n,)
        Gains (N·m/rad, N·m·s/rad). With a zero-order hold at step ``h`` the
        loop is stable only while ``Kd h / lambda_min(M)`` stays well below 2:
        see :func:`nsomo_cosim.scenarios.two_dof.zoh_pd_spectral_radius`.
    reaction : {"hold", "zero_gravity"}
        What the controller does once ``stop`` becomes 1.
    """

    inputs = ("q", "dq", "stop")
    outputs = ("tau",)
    feedthrough = True
    input_defaults = {"stop": 0.0}

    def __init__(self, name, model, trajectory, Kp, Kd, reaction="hold", n=None):
        super().__init__(name)
        self.model = model
        self.trajectory = trajectory
        self.Kp = check_positive("controller.Kp", Kp)
        self.Kd = check_positive("controller.Kd", Kd)
        if reaction not in ("hold", "zero_gravity"):
            raise ValueError(f"controller.reaction must be 'hold' or 'zero_gravity', got {reaction!r}")
        self.reaction = reaction

    def setup(self, t0):
        self._hold = None

    def evaluate(self, t):
        q, dq = self.u["q"], self.u["dq"]
        stop = np.any(np.asarray(self.u["stop"]) > 0.5)
        if stop and self._hold is None:
            self._hold = np.array(q, copy=True)
        if self._hold is not None:
            if self.reaction == "zero_gravity":
                self.y["tau"] = self.model.gravity(q)
                return
            qd, dqd = self._hold, 0.0
        else:
            qd, dqd = self.trajectory(t)
        self.y["tau"] = self.model.gravity(q) + self.Kp * (qd - q) + self.Kd * (dqd - dq)

    @property
    def stopped_at(self):
        return self._hold

    def parameters(self):
        return {"Kp": _jsonable(np.asarray(self.Kp)), "Kd": _jsonable(np.asarray(self.Kd)),
                "reaction": self.reaction, "trajectory": repr(self.trajectory)}

