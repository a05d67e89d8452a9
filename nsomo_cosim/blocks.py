"""The library of Python blocks, in data-flow order.

plant → :class:`Sensor` → :class:`ModelTerms` (p, β) → :class:`ObserverBlock`
→ detector (:mod:`nsomo_cosim.detection`) → :class:`PDGravityController`.

Plants are blocks too; they live in the top-level ``plants`` package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ._validation import check_backend, check_finite, check_nonnegative, check_positive
from .block import Block, run_batch_parts
from .detection import isolate
from .disturbances import JointProfiles
from .errors import InputError
from .observers import MomentumObserver, observer_from_params, run_observer
from .robot_model import RobotModel

__all__ = [
    "Playback",
    "TorqueSource",
    "Sensor",
    "SensorNoise",
    "ModelTerms",
    "ObserverBlock",
    "SineTrajectory",
    "PDGravityController",
    "FrictionCompensation",
    "Detector",
]


class Playback(Block):
    """Signals recorded elsewhere, replayed as a block's outputs: the closed loop run by the compiled engine
    (:mod:`nsomo_cosim.fmu.engine`) feeding the sensor, model terms and observers that run after it.

    Parameters
    ----------
    t : array_like, shape (N + 1,)
        The points the signals were recorded at (s): the master's ``t_k``.
    signals : dict[str, array_like]
        Per output port its values, shape ``(N + 1, ...)`` (row ``k`` at ``t_k``).
    """

    inputs = ()

    def __init__(self, name, t, signals: dict):
        super().__init__(name)
        self.t = np.asarray(t, float)
        if self.t.ndim != 1 or self.t.size < 2 or not np.all(np.diff(self.t) > 0):
            raise InputError(f"{name}: playback times must be increasing, shape (N + 1,), got {self.t.shape}")
        self.signals = {k: np.asarray(v) for k, v in signals.items()}
        bad = {k: v.shape for k, v in self.signals.items() if v.shape[:1] != self.t.shape}
        if not self.signals or bad:
            raise InputError(f"{name}: every playback signal needs {self.t.size} rows, got {bad or 'no signal'}")
        self.outputs = tuple(self.signals)

    def _index(self, t) -> int:
        k = int(np.searchsorted(self.t, t - 1e-12))
        if k >= self.t.size or abs(self.t[k] - t) > 1e-9:
            raise InputError(f"{self.name}: no recorded sample at t = {t:g} s (recorded {self.t[0]:g} to "
                             f"{self.t[-1]:g} s)")
        return k

    def evaluate(self, t):
        k = self._index(t)
        for port, v in self.signals.items():
            self.y[port] = v[k]

    def run_trajectory(self, t, u):
        t = np.asarray(t, float)
        if t.shape != self.t.shape or np.abs(t - self.t).max() > 1e-9:
            raise InputError(f"{self.name}: the run's points ({t.size}) are not the recorded ones ({self.t.size})")
        return dict(self.signals)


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

    def next_chunk(self, chunks: int = 1, members=None) -> np.ndarray:
        """The next ``chunks`` chunks of draws at once, shape ``(chunks * chunk, B, n_signals, n)``: one call per
        generator, the same values in the same order as ``chunks`` calls of one chunk (a generator's uniform draws
        are consecutive in its stream). ``members``: those batch members' generators only (each draws once)."""
        members = range(len(self.rngs)) if members is None else members
        return np.stack([self.member_chunk(b, chunks) for b in members], axis=1)

    def member_chunk(self, b: int, chunks: int = 1, out: np.ndarray | None = None) -> np.ndarray:
        """Member ``b``'s next ``chunks`` chunks of draws, ``(chunks * chunk, n_signals, n)``, into ``out`` when
        given (a buffer reused: no fresh pages to fault in). ``2 U - 1`` of the generator's ``random()``, which
        is ``uniform(-1, 1)``'s ``-1 + 2 U`` bitwise."""
        shape = (chunks * self.chunk, self.n_signals, self.n)
        if out is None:
            out = np.empty(shape)
        elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise InputError(f"member_chunk: out must be a C-ordered float64 array of shape {shape}, got "
                             f"{out.shape} {out.dtype}")
        self.rngs[b].random(out=out)
        out *= 2.0
        out -= 1.0
        return out

    def next(self) -> np.ndarray:
        """Unit-bound noise, shape ``(B, n_signals, n)``."""
        if self._i >= self.chunk:
            self._buf = self.next_chunk()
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

    parallel_trajectory = True

    inputs = ("q", "dq", "tau")
    outputs = ("q_meas", "dq_meas", "tau_meas")
    feedthrough = True

    def __init__(self, name, n, q=SensorNoise(), dq=SensorNoise(), tau=SensorNoise(), seed=0):
        super().__init__(name)
        self.n = int(n)
        self.models = (q, dq, tau)
        self.batch = not np.isscalar(seed)
        self.seeds = list(seed) if self.batch else [seed]
        # per signal and joint: bounds (3, n) and resolutions (3, n); scalars or per-joint vectors
        self._bounds = np.stack([np.broadcast_to(np.asarray(m.bound, float), (self.n,)) for m in self.models])
        self._res = np.stack([np.broadcast_to(np.asarray(m.resolution, float), (self.n,)) for m in self.models])

    def setup(self, t0):
        self._noise = self.noise_stream()

    def noise_stream(self):
        """A fresh stream of this sensor's draws: ``next()`` gives the unit-bound noise of one sample, ``(B, 3, n)``
        (q, dq, tau), in the order a run draws them; times :attr:`bounds` it is what the run adds."""
        return _NoiseStream(self.seeds, 3, self.n)

    @property
    def bounds(self) -> np.ndarray:
        """The noise bounds (3, n): q, dq, tau."""
        return self._bounds.copy()

    @property
    def resolutions(self) -> np.ndarray:
        """The quantisation steps (3, n): q, dq, tau; 0 for none."""
        return self._res.copy()

    def evaluate(self, t):
        e = self._noise.next() * self._bounds  # (B, 3, n)
        if not self.batch:
            e = e[0]
        for i, (src, dst) in enumerate(zip(self.inputs, self.outputs, strict=True)):
            self.y[dst] = self._measure(i, self.u[src] + e[..., i, :])

    def _measure(self, i, x):
        res = self._res[i]
        if np.any(res > 0):
            x = np.where(res > 0, np.round(x / np.where(res > 0, res, 1.0)) * res, x)
        return x

    def run_trajectory(self, t, u):
        """The whole run at once: the same draws as stepping (chunk by chunk), so bitwise the same signals; a
        batch's members in threads, each member's generator drawing in one of them."""
        chunks = -(-t.shape[0] // self._noise.chunk)
        if not self.batch:
            e = self._noise.next_chunk(chunks)[:t.shape[0], 0] * self._bounds  # (N + 1, 3, n)
            return {dst: self._measure(i, u[src] + e[..., i, :])
                    for i, (src, dst) in enumerate(zip(self.inputs, self.outputs, strict=True))}

        def part(v):
            e = self._noise.next_chunk(chunks, v["member"][0, :, 0])[:t.shape[0]] * self._bounds  # (N + 1, b, 3, n)
            return {dst: self._measure(i, v[src] + e[..., i, :])
                    for i, (src, dst) in enumerate(zip(self.inputs, self.outputs, strict=True))}

        member = np.arange(len(self.seeds))[None, :, None]  # which generators a part draws from
        return run_batch_parts(part, {**{k: u[k] for k in self.inputs}, "member": member})


class ModelTerms(Block):
    """Computes the observer's model terms from the measured state.

    Inputs ``q`` (rad), ``dq`` (rad/s); outputs ``p = M(q) dq`` (N·m·s) and
    ``beta = g(q) - C^T(q, dq) dq`` (N·m), from the observer's own
    :class:`~nsomo_cosim.robot_model.RobotModel`.
    """

    parallel_trajectory = True

    inputs = ("q", "dq")
    outputs = ("p", "beta")
    feedthrough = True

    def __init__(self, name, model: RobotModel, backend: str = "auto"):
        super().__init__(name)
        self.model = model
        self.backend = check_backend(backend, name)

    def evaluate(self, t):
        self.y["p"], self.y["beta"] = self.model.terms(self.u["q"], self.u["dq"])

    def run_trajectory(self, t, u):
        """Every sample in one call of the model's terms with this block's ``backend`` (``"auto"``: the
        compiled terms of a URDF where they apply, equal to the per-sample Pinocchio path to 1e-10)."""
        def part(v):
            p, beta = self.model.terms(v["q"], v["dq"], backend=self.backend)
            return {"p": p, "beta": beta}

        return run_batch_parts(part, u)  # a batch's members in threads: the terms are per sample


class ObserverBlock(Block):
    """A momentum observer as a block.

    Inputs ``tau`` (N·m), ``p`` (N·m·s), ``beta`` (N·m), optional ``rho`` (N·m,
    default 0); output ``tau_ext`` = the residual ``r_k`` (N·m). ``evaluate``
    gives ``r_k`` from ``p_k`` (the first call initialises ``p_hat = p_0``);
    ``do_step`` advances the observer with ``tau_k``, ``beta_k`` and the step.
    """

    parallel_trajectory = True

    inputs = ("tau", "p", "beta", "rho")
    outputs = ("tau_ext",)
    feedthrough = True
    input_defaults = {"rho": 0.0}

    def __init__(self, name, observer: MomentumObserver, backend: str = "auto"):
        super().__init__(name)
        self.observer = observer
        self.backend = check_backend(backend, name)
        self._same_instant = observer.output_needs_inputs  # r_k depends on tau_k, beta_k, rho_k too

    def setup(self, t0):
        self.observer.p_hat = None  # re-initialise from the first p

    def _rho(self):
        rho = self.u["rho"]
        return None if np.ndim(rho) == 0 and rho == 0 else rho

    def evaluate(self, t):
        u = self.u
        if self._same_instant:
            self.y["tau_ext"] = self.observer.residual(u["p"], u["tau"], u["beta"], self._rho())
        else:
            self.y["tau_ext"] = self.observer.residual(u["p"])

    def do_step(self, t, h):
        self.observer.advance(self.u["tau"], self.u["beta"], h, self._rho())

    def run_trajectory(self, t, u):
        """The whole run through :func:`~nsomo_cosim.observers.run_observer` with this block's ``backend``
        (``"auto"``: the C update where there is a compiler, equal to stepping to round-off; the observer
        object is then left as its reset left it)."""
        rho = u["rho"]
        rho = None if not np.any(rho) else rho
        params = self.observer.params
        if self.backend == "python" or any(np.ndim(getattr(params, f.name)) > 1 for f in fields(params)):
            return {"tau_ext": run_observer(self.observer, t, u["tau"], u["p"], u["beta"], rho, backend=self.backend)}

        def part(v):  # a batch's members in threads (gains shared by the batch): one observer per part
            obs = observer_from_params(params, self.observer.n)
            return {"tau_ext": run_observer(obs, t, v["tau"], v["p"], v["beta"], v.get("rho"), backend=self.backend)}

        out = run_batch_parts(part, {"tau": u["tau"], "p": u["p"], "beta": u["beta"], **({} if rho is None else
                                                                                           {"rho": rho})})
        self.observer.reset(u["p"][0])  # as run_observer leaves it
        return out


class FrictionCompensation(Block):
    """The known internal disturbance ``rho`` (eq. 4) from a friction model of the measured velocity.

    Input ``dq`` (rad/s); output ``rho`` (N·m), to connect to the observers' ``rho``.
    """

    parallel_trajectory = True

    inputs = ("dq",)
    outputs = ("rho",)
    feedthrough = True

    def __init__(self, name, friction):
        super().__init__(name)
        self.friction = friction

    def evaluate(self, t):
        self.y["rho"] = self.friction(self.u["dq"])

    def run_trajectory(self, t, u):
        """Every sample in one call of the (vectorised) friction model."""
        return {"rho": self.friction(u["dq"])}


class Detector(Block):
    """Collision detection on a residual: fixed thresholds or a TVDT (eq. 49), isolation (eq. 50).

    Inputs ``r`` (N·m), ``q``, ``dq``; outputs ``flags`` (0/1 per joint), ``link`` (eq. 50, 0 = none),
    ``stop`` (1 from the first detection on; latches). The TVDT needs accelerations: a causal first-order
    low-pass (``ddq_tau`` s) of the backward difference of ``dq``. ``debounce`` samples in a row are needed
    to raise a flag. The outputs at ``t_k`` are the decision on the inputs of ``t_{k-1}`` (a unit delay, as a
    digital safety loop has), so the loop controller -> observer -> detector -> controller has no algebraic loop.
    """

    parallel_trajectory = True

    inputs = ("r", "q", "dq")
    outputs = ("flags", "link", "stop")
    feedthrough = False

    def __init__(self, name, n, threshold=None, tvdt=None, debounce=1, ddq_tau=0.02):
        super().__init__(name)
        if (threshold is None) == (tvdt is None):
            raise InputError("give exactly one of threshold and tvdt")
        self.n = n
        self.threshold = None if threshold is None else np.broadcast_to(np.asarray(threshold, float), (n,))
        self.tvdt = tvdt
        self.debounce = int(debounce)
        self.ddq_tau = ddq_tau

    def setup(self, t0):
        self._prev_dq = None
        self._ddq = np.zeros(self.n)
        self._count = np.zeros(self.n, int)
        self._stop = 0.0
        self._t = t0
        self.y.update(flags=np.zeros(self.n), link=np.array(0.0), stop=np.array(0.0))

    def evaluate(self, t):
        pass  # outputs were set by the last do_step (the decision on the previous sample)

    def do_step(self, t, h):
        from .detection import indicator

        r, q, dq = (np.asarray(self.u[k], float) for k in ("r", "q", "dq"))
        if self._prev_dq is not None and t > self._t:
            h = t - self._t
            a = h / (self.ddq_tau + h)
            self._ddq = self._ddq + a * ((dq - self._prev_dq) / h - self._ddq)
        self._prev_dq, self._t = dq.copy(), t
        if self.tvdt is not None:
            lo, up = self.tvdt.envelope(q, dq, self._ddq)
            raw = indicator(r, lo, up)
        else:
            raw = np.abs(r) > self.threshold
        self._count = np.where(raw, self._count + 1, 0)
        flags = self._count >= self.debounce
        if flags.any():
            self._stop = 1.0
        self.y["flags"] = flags.astype(float)
        self.y["link"] = np.array(float(isolate(flags)))
        self.y["stop"] = np.array(self._stop)

    def run_trajectory(self, t, u):
        """The decisions over a whole run, equal to stepping: row ``k`` is the decision on the inputs of
        ``t_{k-1}`` (row 0: none). Fixed thresholds: vectorised (:func:`~nsomo_cosim.detection.debounce`); a TVDT:
        stepped through :meth:`do_step` (its acceleration filter is a recursion). Run after the loop only where
        its ``stop`` reaches no stepped block (no reaction)."""
        from .detection import debounce

        r = np.asarray(u["r"], float)
        N = r.shape[0]
        if r.shape != (N, self.n):
            raise InputError(f"detector {self.name!r}: r must be (samples, {self.n}), got {r.shape}")
        flags = np.zeros((N, self.n))
        if self.tvdt is None:
            flags[1:] = debounce(np.abs(r) > self.threshold, self.debounce)[:-1]
        else:
            self.setup(float(t[0]))
            for k in range(N - 1):
                self.u.update(r=r[k], q=u["q"][k], dq=u["dq"][k])
                self.do_step(float(t[k]), float(t[k + 1] - t[k]))
                flags[k + 1] = self.y["flags"]
        return {"flags": flags, "link": isolate(flags).astype(float),
                "stop": np.maximum.accumulate(flags.any(axis=1)).astype(float)}


class SineTrajectory:
    """Joint reference ``q_d = amplitude sin(omega t + phase) + offset`` (rad), and its rate.

    Each parameter is a scalar or a per-joint array (finite); ``omega`` in rad/s.
    """

    def __init__(self, amplitude=1.0, omega=1.0, phase=0.0, offset=0.0):
        given = {"amplitude": amplitude, "omega": omega, "phase": phase, "offset": offset}
        self.amplitude, self.omega, self.phase, self.offset = (check_finite(f"trajectory.{k}", v)
                                                               for k, v in given.items())
        self._scalar = all(np.ndim(v) == 0 for v in (self.amplitude, self.omega, self.phase, self.offset))
        if self._scalar:
            self.amplitude, self.omega, self.phase, self.offset = (
                float(v) for v in (self.amplitude, self.omega, self.phase, self.offset))

    def __repr__(self):
        return (f"SineTrajectory(amplitude={self.amplitude!r}, omega={self.omega!r}, phase={self.phase!r}, "
                f"offset={self.offset!r})")

    def __call__(self, t):
        """Return ``(q_d, dq_d)`` at ``t``."""
        a = self.omega * t + self.phase
        if self._scalar and np.ndim(t) == 0:  # the controller's call at every step: floats, no array overhead
            return self.amplitude * math.sin(a) + self.offset, self.amplitude * self.omega * math.cos(a)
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
        see ``zoh_pd_spectral_radius`` in the paper-2dof scenario (``analysis/scenarios/two_dof.py``).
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
            raise InputError(f"controller.reaction must be 'hold' or 'zero_gravity', got {reaction!r}")
        self.reaction = reaction

    def setup(self, t0):
        self._hold = None

    def evaluate(self, t):
        q, dq = self.u["q"], self.u["dq"]
        stop = (np.asarray(self.u["stop"]) > 0.5).any()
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
