"""Scenario ``paper-2dof``: the paper's Section 5 study (Tables 1-2, Figure 5).

The loop, all blocks stepped at ``h = 1 ms`` by the :class:`~nsomo_cosim.master.Master`::

    ctrl (PD + g, ZOH) --tau--> plant (eq. 51, RK4, tau_ext inside) --q,dq--> ctrl
    plant.q, plant.dq, ctrl.tau --> sensor (U(±6e-4)) --> model (p, beta) --> GM, SOMO, NSOMO

All three observers run side by side on the same measured signals.

Controller gains (the paper does not give them): with a zero-order hold at
1 kHz, a PD loop is stable only while ``Kd h / lambda_min(M)`` is well below 2;
eq. (52)'s ``M`` has ``lambda_min ≈ 1.6e-3 kg·m²`` near ``q2 = 0``, so
``Kd = 20`` diverges (measured: J2 IAE > 2000). We use ``Kp = [100, 50]``,
``Kd = [8, 1.3]``: joint-wise damping ratio ≈ 0.7, tracking error < 0.11 rad
under the ±5 N·m disturbances, and a ZOH loop spectral radius < 1 at every
``q2`` (:func:`zoh_pd_spectral_radius`). The observers do not depend on how
well the arm tracks; they see the same torques either way.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from nsomo_cosim._files import load_toml
from nsomo_cosim._validation import check_joint_vector, check_nonnegative, check_positive
from nsomo_cosim.blocks import (
    ModelTerms,
    ObserverBlock,
    PDGravityController,
    Playback,
    Sensor,
    SensorNoise,
    SineTrajectory,
    TorqueSource,
)
from nsomo_cosim.disturbances import SignOfSine, paper_2dof_disturbance
from nsomo_cosim.errors import InputError
from nsomo_cosim.master import Master, Result
from nsomo_cosim.metrics import hold_rms, iae, rise_time, settling_times, xcorr_delay
from nsomo_cosim.observers import (
    OBSERVERS,
    PARAMS,
    GMParams,
    NSOMOParams,
    SOMOParams,
    observer_from_params,
    params_to_dict,
)
from nsomo_cosim.plants.two_link import TwoLinkPlant
from nsomo_cosim.robot_model import TwoLinkArm

__all__ = [
    "TwoDofConfig",
    "load_config",
    "build_master",
    "run",
    "compute_metrics",
    "PAPER_TABLE2",
    "zoh_pd_spectral_radius",
]


#: Table 2 of the paper: J1 IAE, J2 IAE (printed "Nm"; N·m·s), J1 delay (s),
#: J1 rise time (s), J2 regulation time (s).
PAPER_TABLE2 = {
    "GM": {"iae": [8.49, 8.67], "j1_delay_s": 0.15, "j1_rise_s": 1.5, "j2_settle_s": 0.70},
    "SOMO": {"iae": [0.60, 16.01], "j1_delay_s": 0.01, "j1_rise_s": 1.33, "j2_settle_s": 0.24},
    "NSOMO": {"iae": [1.05, 1.06], "j1_delay_s": 0.02, "j1_rise_s": 1.35, "j2_settle_s": 0.10},
}

_CONFIG_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ControllerConfig:
    Kp: tuple = (100.0, 50.0)
    Kd: tuple = (8.0, 1.3)

    def __post_init__(self):
        for k in ("Kp", "Kd"):
            v = check_positive(f"controller.{k}", check_joint_vector(f"controller.{k}", getattr(self, k), 2))
            object.__setattr__(self, k, tuple(np.broadcast_to(v, (2,)).tolist()))


@dataclass(frozen=True)
class TrajectoryConfig:
    amplitude: float = 1.0
    omega: float = 1.0

    def __post_init__(self):
        check_nonnegative("trajectory.amplitude", self.amplitude)
        check_positive("trajectory.omega", self.omega)
        if self.amplitude > 2 * np.pi:
            raise InputError(f"trajectory.amplitude is an angle (rad) of at most 2 pi, got {self.amplitude!r}")


#: plant blocks a scenario file may name (nothing else is imported from a file's string)
PLANTS = {"two_link": TwoLinkPlant}


@dataclass(frozen=True)
class TwoDofConfig:
    """Every parameter of the ``paper-2dof`` scenario (defaults: the paper's)."""

    description: str = ""
    h: float = 1e-3
    t_final: float = 20.0
    seed: int = 0
    seeds: int = 1
    plant: str = "two_link"
    substeps: int = 4
    noise_bound: float = 6.0e-4
    disturbance_coupling: str = "exact"
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    observers: dict = field(default_factory=lambda: {
        "GM": GMParams(), "SOMO": SOMOParams(), "NSOMO": NSOMOParams()})

    def __post_init__(self):
        check_positive("h", self.h)
        check_positive("t_final", self.t_final)
        if self.t_final < 1.0 + 0.5 + self.h:
            raise InputError(f"t_final must be at least 1.5 s for the delay metric, got {self.t_final}")
        def integer(x):
            return isinstance(x, int) and not isinstance(x, bool)

        if not integer(self.seeds) or self.seeds < 1:
            raise InputError(f"seeds must be a positive integer, got {self.seeds!r}")
        if not integer(self.seed) or self.seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not integer(self.substeps) or self.substeps < 1:
            raise InputError(f"substeps must be a positive integer, got {self.substeps!r}")
        check_nonnegative("noise_bound", self.noise_bound)
        if self.noise_bound > MAX_NOISE_BOUND:
            raise InputError(f"noise_bound is the half-width of the sensor noise on q (rad), dq (rad/s) and tau (N·m) "
                             f"alike: at most {MAX_NOISE_BOUND:g}, got {self.noise_bound!r} (the paper's is 6e-4)")
        if self.disturbance_coupling not in ("exact", "zoh"):
            raise InputError(
                f"disturbance_coupling must be 'exact' or 'zoh', got {self.disturbance_coupling!r}")
        unknown = set(self.observers) - set(OBSERVERS)
        if unknown:
            raise InputError(f"unknown observers {sorted(unknown)}; choose from {list(OBSERVERS)}")
        if not self.observers:
            raise InputError(f"[observers] is empty; name at least one of {list(OBSERVERS)}")
        if self.plant not in PLANTS:
            raise InputError(f"plant must be one of {list(PLANTS)}, got {self.plant!r} (a scenario file does not "
                             "import arbitrary modules)")
        for k in ("description", "disturbance_coupling"):
            if not isinstance(getattr(self, k), str):
                raise InputError(f"{k} must be a string, got {getattr(self, k)!r}")

    def work_estimate(self) -> dict:
        """What a run will cost before it starts: steps, recorded bytes (float64 values per step and seed): the
        recorded signals, and what the open-loop tail holds while it runs after the loop (the sensor's inputs,
        noise and outputs, 18 values; the model terms, 4; see :meth:`nsomo_cosim.master.Master.deferred`)."""
        steps = int(math.ceil(self.t_final / self.h))
        signals = 6 + 2 * len(self.observers) + 18 + 4
        return {"steps": steps, "seeds": self.seeds, "bytes": 8 * steps * self.seeds * signals}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["observers"] = {k: params_to_dict(v) for k, v in self.observers.items()}
        return d




def _build(cls, data, where):
    if not isinstance(data, dict):
        raise InputError(f"{where} must be a table of keys (e.g. [{where.strip('[]')}] with key = value lines), got "
                         f"{type(data).__name__} {data!r:.40}")
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise InputError(f"unknown key(s) {sorted(unknown)} in {where}; allowed: {sorted(names)}")
    return cls(**data)


def config_from_dict(data: dict) -> TwoDofConfig:
    """Build a validated config from a (TOML) mapping; unknown keys are refused."""
    data = dict(data)
    data.pop("name", None)
    if "controller" in data:
        data["controller"] = _build(ControllerConfig, data["controller"], "[controller]")
    if "trajectory" in data:
        data["trajectory"] = _build(TrajectoryConfig, data["trajectory"], "[trajectory]")
    if "observers" in data:
        obs = {}
        if not isinstance(data["observers"], dict):
            raise InputError(f"[observers] must be a table of [observers.NAME] tables, got {data['observers']!r:.40}")
        for k, v in data["observers"].items():
            if k not in PARAMS:
                raise InputError(f"unknown observer [observers.{k}]; choose from {list(OBSERVERS)}")
            obs[k] = _build(PARAMS[k], v, f"[observers.{k}]")
        data["observers"] = obs
    return _build(TwoDofConfig, data, "the scenario file")


def load_config(path: str | Path | None = None, **overrides) -> TwoDofConfig:
    """Load ``paper-2dof.toml`` (or ``path``) and apply keyword overrides."""
    path = Path(path) if path is not None else _CONFIG_DIR / "paper-2dof.toml"
    data = load_toml(path, "scenario file")
    data.update({k: v for k, v in overrides.items() if v is not None})
    return config_from_dict(data)


def build_master(cfg: TwoDofConfig, seeds=None, observers=None, backend: str = "python", disturbance=None) -> Master:
    """Build the closed loop of the scenario: one wiring for both backends.

    Parameters
    ----------
    seeds : list of int, optional
        Noise seeds; more than one runs a batch (leading axis) in one pass.
    observers : dict name -> MomentumObserver, optional
        Override the observers built from ``cfg.observers`` (Python backend).
    disturbance : JointProfiles, optional
        The external torque (default: Section 5's), integrated exactly at its jumps by the Python plant
        (``disturbance_coupling = "exact"``) or sampled and held; the FMU plant has only Section 5's.
    backend : {"python", "fmu", "compiled"}
        The plant and the observers as Python blocks, or as the native FMUs (``--backend fmu``): the
        controller, sensor and model-term blocks stay in Python; the plant FMU applies the Section 5
        disturbance inside its integrator (``disturbance.paper``), exactly as the Python plant does, so
        the two backends give the same signals to round-off. ``"compiled"``: the closed loop (the plant FMU
        with its built-in PD + gravity controller, the Section 5 disturbance inside its integrator) runs in the
        compiled engine (:func:`nsomo_cosim.fmu.engine.run_system`) for the whole horizon first; its recorded
        ``plant.q``, ``plant.dq`` and ``ctrl.tau`` then feed the same sensor, model-term and observer blocks
        (:class:`~nsomo_cosim.blocks.Playback`), which run over the whole run at once. The loop has no noise (the
        controller reads the true state), so one engine run serves every seed. It needs
        ``t_final`` (``compiled_horizon``).
    """
    if backend not in ("python", "fmu", "compiled"):
        raise InputError(f"unknown backend {backend!r}; choose 'python', 'fmu' or 'compiled'")
    seeds = [cfg.seed] if seeds is None else list(seeds)
    batch = len(seeds) > 1
    exact = cfg.disturbance_coupling == "exact"
    arm = TwoLinkArm()  # the observer's and controller's model: exact, as in the paper's Section 5
    if disturbance is not None and backend != "python":
        raise InputError("a disturbance other than Section 5's needs backend='python' (the plant FMU has only "
                         "that one)")
    dist = paper_2dof_disturbance() if disturbance is None else disturbance
    if backend == "compiled":
        check_compiled(cfg, disturbance)
        loop = compiled_loop(cfg, len(seeds) if batch else None)
        plant = Playback("plant", loop["t"], {"q": loop["q"], "dq": loop["dq"]})
    elif backend == "python":
        q0 = np.zeros((len(seeds), 2)) if batch else np.zeros(2)
        plant = PLANTS[cfg.plant]("plant", disturbance=dist if exact else None, substeps=cfg.substeps, q0=q0,
                                  dq0=np.zeros_like(q0))
    else:
        from nsomo_cosim.fmu.block import FMUBlock
        from nsomo_cosim.fmu.cache import cached_fmu, observer_parameters

        plant = FMUBlock("plant", cached_fmu("plant2dof"), batch=len(seeds) if batch else None, feedthrough=False,
                         parameters={"substeps": cfg.substeps, "disturbance.paper": exact})
    traj = SineTrajectory(cfg.trajectory.amplitude, cfg.trajectory.omega)
    if backend == "compiled":
        ctrl = Playback("ctrl", loop["t"], {"tau": loop["tau"]})
    else:
        ctrl = PDGravityController("ctrl", arm, traj, np.array(cfg.controller.Kp), np.array(cfg.controller.Kd))
    sensor = paper_sensor(cfg, seeds)
    m = Master(cfg.h)
    m.add(plant, ctrl, sensor, ModelTerms("model", arm))
    wires = [("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq")]
    keep = []
    if not exact:
        m.add(TorqueSource("ext", dist))
        wires.append(("ext.tau_ext", "plant.tau_ext_in"))
    if backend in ("python", "compiled"):
        if observers is None:
            observers = {k: observer_from_params(p, 2) for k, p in cfg.observers.items()}
        blocks = [ObserverBlock(name.lower(), obs) for name, obs in observers.items()]
    else:
        fmu = cached_fmu("observer", 2)
        blocks = [FMUBlock(name.lower(), fmu, parameters=observer_parameters(name, p), batch=len(seeds) if batch
                           else None) for name, p in cfg.observers.items()]
    for b in blocks:
        m.add(b)
        wires += [("sensor.tau_meas", f"{b.name}.tau"), ("model.p", f"{b.name}.p"), ("model.beta", f"{b.name}.beta")]
        if backend == "fmu":  # the FMU also takes the motion for its TVDT (unused here; ddq keeps its default)
            wires += [("sensor.q_meas", f"{b.name}.q"), ("sensor.dq_meas", f"{b.name}.dq")]
            keep.append(f"{b.name}.ddq")
    return m.interconnect(wires, keep_default=keep)  # the same-named rest by name: plant.q -> ctrl.q ...


def paper_sensor(cfg: TwoDofConfig, seeds: list[int]) -> Sensor:
    """The scenario's sensor: uniform noise of ``noise_bound`` on q, dq and tau, one seed or a batch of them."""
    nz = SensorNoise(cfg.noise_bound)
    return Sensor("sensor", 2, nz, nz, nz, seed=seeds if len(seeds) > 1 else seeds[0])


def check_compiled(cfg: TwoDofConfig, disturbance=None) -> None:
    """Refuse, in one line, a scenario the compiled loop cannot express: it has the plant FMU's own arm, its
    built-in controller (one sine for both joints) and Section 5's disturbance inside its integrator."""
    why = []
    if cfg.plant != "two_link":
        why.append(f"plant {cfg.plant!r} (the loop is the plant FMU's 2-link arm)")
    if cfg.disturbance_coupling != "exact":
        why.append(f"disturbance_coupling {cfg.disturbance_coupling!r} (the FMU integrates Section 5's inside)")
    if disturbance is not None:
        why.append("another disturbance than Section 5's")
    if why:
        raise InputError("--backend compiled cannot run this scenario: " + "; ".join(why) + "; use --backend python")


def compiled_loop(cfg: TwoDofConfig, batch: int | None = None) -> dict:
    """The closed loop in the compiled engine: the plant FMU with its built-in PD + gravity controller and the
    Section 5 disturbance, recorded at every ``t_k`` from 0 to ``t_final``: ``t`` (N + 1,), ``q``, ``dq``, ``tau``
    (N + 1, 2), or (N + 1, batch, 2) broadcast over a batch (the loop has no noise)."""
    from nsomo_cosim.fmu.cache import cached_fmu
    from nsomo_cosim.fmu.engine import run_system

    params = {"substeps": cfg.substeps, "disturbance.paper": True, "controller.enabled": True,
              "controller.Kp": list(cfg.controller.Kp), "controller.Kd": list(cfg.controller.Kd),
              "trajectory.amplitude": cfg.trajectory.amplitude, "trajectory.omega": cfg.trajectory.omega}
    rec = [("plant", f"{v}[{i}]") for v in ("q", "dq", "tau_cmd") for i in (1, 2)]
    r = run_system({"plant": (cached_fmu("plant2dof"), params)}, [], rec, cfg.h, cfg.t_final, include_start=True)
    out = {"t": r["t"]}
    for v, key in (("q", "q"), ("dq", "dq"), ("tau_cmd", "tau")):
        x = np.stack([r[("plant", f"{v}[{i}]")] for i in (1, 2)], -1)
        out[key] = x if batch is None else np.broadcast_to(x[:, None, :], (x.shape[0], batch, 2))
    return out


def simulate_compiled(cfg: TwoDofConfig, seeds: list[int]) -> Result:
    """``--backend compiled``: the closed loop in the compiled engine (:func:`compiled_loop`), then the Section 5
    sensor, the model terms and the observers over it in one compiled pass per seed
    (:func:`nsomo_cosim.fmu.native.observe_2dof`): the signals :func:`build_master` with ``backend="compiled"``
    gives through its sensor, model-term and observer blocks, bit for bit (tests), without the signals between
    them (the measured state, ``p`` and ``beta`` are not kept)."""
    from nsomo_cosim.fmu.native import observe_2dof

    check_compiled(cfg)
    batch = len(seeds) > 1
    loop = compiled_loop(cfg, len(seeds) if batch else None)
    run = [loop[k][:, 0] if batch else loop[k] for k in ("q", "dq", "tau")]  # no noise: one run serves every seed
    est = observe_2dof(TwoLinkArm(), loop["t"], *run, paper_sensor(cfg, seeds), cfg.observers)
    signals = {"plant.q": loop["q"], "plant.dq": loop["dq"], "ctrl.tau": loop["tau"]}
    return Result(t=loop["t"], signals=signals | {f"{k.lower()}.tau_ext": v for k, v in est.items()}, h=cfg.h)


def truth_signal(t) -> np.ndarray:
    """``tau_ext`` at the sample times (N·m), shape ``(N, 2)``."""
    return paper_2dof_disturbance().sample(t)


def _delay_window(t, h):
    """``(i0, i1)``: the whole periods of the J1 sine after 1 s, as :func:`compute_metrics` correlates them."""
    t_end = t[-1]
    period = 2 * math.pi
    n_per = int((t_end - 1.0 - 0.5) // period)
    i0 = int(round(1.0 / h))
    i1 = i0 + int(round(max(n_per, 0) * period / h)) if n_per >= 1 else len(t) - int(round(0.5 / h))
    return i0, i1


def compute_metrics(t, h, truth, est, j1_delay_s=None) -> dict:
    """Table 2 metrics for one estimate ``est`` of shape ``(N, 2)`` (see :mod:`metrics`); ``j1_delay_s``: its J1
    delay when computed already (a batch of seeds in one correlation)."""
    t = np.asarray(t)
    t_end = t[-1]
    sq = SignOfSine(5.0, 1.0)
    jumps = sq.step_times(0.0, t_end + h)
    if j1_delay_s is None:
        i0, i1 = _delay_window(t, h)
        j1_delay_s = xcorr_delay(est[:, 0], truth[:, 0], h, i0, i1, max_lag_s=0.5)
    full_jumps = [j for j in jumps if j > 0]
    settle = settling_times(est[:, 1], truth[:, 1], t, full_jumps, band=0.05)
    finite = [s for s in settle if np.isfinite(s)]
    return {
        "iae": iae(est, truth, h).tolist(),
        "j1_delay_s": float(j1_delay_s),
        "j1_rise_s": rise_time(est[:, 0], t, 5.0, 0.97, 0.05),
        "j2_settle_s": float(np.mean(finite)) if finite else float("nan"),
        "j2_settle_per_step_s": settle,
        "j2_chatter_rms": hold_rms(est[:, 1], truth[:, 1], t, jumps, t_end=t_end + h),
    }


def _aggregate(per_seed: list[dict]) -> dict:
    keys = ("iae", "j1_delay_s", "j1_rise_s", "j2_settle_s", "j2_chatter_rms")
    out = {}
    for k in keys:
        vals = np.array([d[k] for d in per_seed], float)
        out[k] = vals.mean(axis=0).tolist()
        if len(per_seed) > 1:
            out[k + "_std"] = vals.std(axis=0, ddof=1).tolist()
    if len(per_seed) == 1:
        out["j2_settle_per_step_s"] = per_seed[0]["j2_settle_per_step_s"]
    return out


def simulate(cfg: TwoDofConfig, progress=None, backend: str = "python") -> tuple[Result, list[int]]:
    """The scenario's recorded signals (``plant.q``, ``plant.dq``, ``ctrl.tau`` and each observer's ``tau_ext``)
    and its seeds. ``"compiled"``: :func:`simulate_compiled`; the others: the master of :func:`build_master`."""
    seeds = list(range(cfg.seed, cfg.seed + cfg.seeds))
    if backend == "compiled":
        return simulate_compiled(cfg, seeds), seeds
    m = build_master(cfg, seeds=seeds, backend=backend)
    rec = ["plant.q", "plant.dq", "ctrl.tau"] + [f"{k.lower()}.tau_ext" for k in cfg.observers]
    res = m.run(cfg.t_final, record=rec, progress=progress)
    return res, seeds


def prepare(backend: str) -> None:
    """What a backend loads once per process, before a run is timed: for ``"compiled"`` the plant FMU (built
    and cached on first use), the compiled engine, the observers' library and the plant's, which runs the sensor,
    model terms and observers (the benchmark's rule: a compile or a library load is not the simulation)."""
    if backend == "compiled":
        from nsomo_cosim.fmu import engine, native
        from nsomo_cosim.fmu.block import read_fmu
        from nsomo_cosim.fmu.cache import cached_fmu

        read_fmu(cached_fmu("plant2dof"))  # fmpy and the model description, which the engine run reads
        engine.load()
        native.load(2)
        native.load_plant()


def run(cfg: TwoDofConfig, progress=None, backend: str = "python") -> dict:
    """Simulate and compute the metrics. Returns ``{"result", "metrics", "per_seed", "wall_s", "setup_s"}``:
    ``wall_s`` the simulation, ``setup_s`` what :func:`prepare` loaded before it."""
    t_setup = time.perf_counter()
    prepare(backend)
    t0 = time.perf_counter()
    res, seeds = simulate(cfg, progress=progress, backend=backend)
    wall = time.perf_counter() - t0
    truth = truth_signal(res.t)
    res.signals["truth.tau_ext"] = truth
    metrics, per_seed = {}, {}
    i0, i1 = _delay_window(res.t, cfg.h)
    for name in cfg.observers:
        est = res[f"{name.lower()}.tau_ext"]
        ests = [est] if est.ndim == 2 else [est[:, b] for b in range(est.shape[1])]
        # every seed's J1 delay in one batched correlation
        delays = np.atleast_1d(xcorr_delay(est[..., 0], truth[:, 0], cfg.h, i0, i1, max_lag_s=0.5))
        per = [compute_metrics(res.t, cfg.h, truth, e, d) for e, d in zip(ests, delays, strict=True)]
        per_seed[name] = per
        metrics[name] = _aggregate(per)
    return {"result": res, "metrics": metrics, "per_seed": per_seed, "wall_s": wall, "setup_s": t0 - t_setup,
            "seeds": seeds}


def _fmt(v, std=None, nd=2):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    s = f"{v:.{nd}f}"
    if std is not None:
        s += f" ± {std:.{nd}f}"
    return s


#: the largest sensor-noise half-width a scenario takes (rad, rad/s, N·m): beyond it the arm's signals drown
MAX_NOISE_BOUND = 1.0

#: the horizon of the paper's Table 2 (s): its figures are comparable with a run of this length only
PAPER_T_FINAL = 20.0


def table_markdown(metrics: dict, seeds: int = 1, t_final: float = PAPER_T_FINAL) -> str:
    """Table 2, ours beside the paper's (whose rows hold for its 20-s run only: a note says so for another
    ``t_final``)."""
    lines = [
        "| Observer | J1 IAE (N·m·s) | J2 IAE (N·m·s) | J1 delay (s) | J1 rise (s) | J2 settling (s) "
        "| J2 chatter RMS (N·m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in metrics.items():
        def sd(k, m=m):
            return m.get(k + "_std") if seeds > 1 else None

        iae_sd = sd("iae") or [None, None]
        p = PAPER_TABLE2.get(name, {})
        lines.append(
            f"| {name} (ours) | {_fmt(m['iae'][0], iae_sd[0])} | {_fmt(m['iae'][1], iae_sd[1])} | "
            f"{_fmt(m['j1_delay_s'], sd('j1_delay_s'), 3)} | {_fmt(m['j1_rise_s'], sd('j1_rise_s'), 3)} | "
            f"{_fmt(m['j2_settle_s'], sd('j2_settle_s'), 3)} | "
            f"{_fmt(m['j2_chatter_rms'], sd('j2_chatter_rms'), 4)} |"
        )
        if p:
            lines.append(
                f"| {name} (paper) | {p['iae'][0]:.2f} | {p['iae'][1]:.2f} | {p['j1_delay_s']:.2f} | "
                f"{p['j1_rise_s']:.2f} | {p['j2_settle_s']:.2f} | — |"
            )
    if t_final != PAPER_T_FINAL:
        lines += ["", f"Note: this run is {t_final:g} s long and the paper's rows are its {PAPER_T_FINAL:g}-s run. IAE "
                  "integrates over the horizon, and the settling time and chatter RMS are taken over the "
                  "sign-of-sine steps the horizon holds (their number and the share of the run near a jump change "
                  "with it), so only the delay and rise time compare with the paper here; run 20 s for Table 2."]
    return "\n".join(lines) + "\n"


def zoh_pd_spectral_radius(Kp, Kd, h, q2_grid=None, arm=None) -> float:
    """Largest spectral radius over ``q2`` of the linearised ZOH PD loop.

    With gravity compensated and Coriolis terms neglected near rest, each step is
    ``a_k = -M^{-1}(Kp x_k + Kd v_k)``, ``x_{k+1} = x_k + h v_k + h²/2 a_k``,
    ``v_{k+1} = v_k + h a_k`` (exact ZOH of the double integrator).
    Below 1: the sampled loop is stable at that configuration.
    """
    arm = arm or TwoLinkArm()
    q2_grid = np.linspace(-np.pi, np.pi, 73) if q2_grid is None else q2_grid
    Kp, Kd = np.diag(np.broadcast_to(Kp, (2,))), np.diag(np.broadcast_to(Kd, (2,)))
    worst = 0.0
    for q2 in q2_grid:
        Minv = np.linalg.inv(arm.mass_matrix(np.array([0.0, q2])))
        A = np.block([[np.eye(2) - 0.5 * h * h * Minv @ Kp, h * np.eye(2) - 0.5 * h * h * Minv @ Kd],
                      [-h * Minv @ Kp, np.eye(2) - h * Minv @ Kd]])
        worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(A)))))
    return worst
