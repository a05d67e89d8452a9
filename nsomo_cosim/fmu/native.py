"""The FMUs' own C models as native libraries, called through ctypes without the FMI glue.

- ``fmus/observer/log_run.c`` steps the observer FMU's ``model.c`` over a recorded series and a batch of
  instances (:func:`run_log`, for ``run_observer(..., backend="c")``);
- ``fmus/plant2dof/step_run.c`` steps the plant FMU's ``model.c`` one communication step for a batch of arms
  (:class:`PlantStepper`, for ``TwoLinkPlant(backend="c")``);
- ``fmus/plant2dof/observe_run.c`` runs the Section 5 sensor, the plant's model terms and the observers over a
  recorded 2-DOF run in one pass per noise member (:func:`observe_2dof`, for ``run paper-2dof --backend
  compiled``).

:func:`nsomo_cosim.cbuild.build_library` compiles each library on first use and caches it beside the FMUs
(``$NSOMO_FMU_CACHE``), keyed by the hash of its C sources, headers and generated variable table. Without a C
compiler :func:`available` is False and building raises ``FileNotFoundError``.
"""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np

from ..cbuild import build_library, compiler
from ..errors import DivergedError, InputError, ToolError
from ..observer_params import GAIN_ROWS
from ..resources import fmu_sources
from .cache import DISCRETIZATION_NUMBER, OBSERVER_NUMBER, QUADRATURE_NUMBER
from .spec import c_header, observer_spec

__all__ = ["available", "load", "run_log", "GAIN_ROWS", "load_plant", "PlantStepper",
           "ObserverInstance", "observe_2dof"]


def available() -> bool:
    """A C compiler is on the path (the library can be built)."""
    try:
        compiler()
    except FileNotFoundError:
        return False
    return True


@cache
def load(n: int) -> ctypes.CDLL:
    """The library for ``n`` joints, built once and cached."""
    src = fmu_sources()
    path = build_library(f"nsomo_log_{n}", [src / "observer" / "log_run.c", src / "observer" / "model.c",
                                                     src / "common" / "native_log.c"],
                         [src / "common", src / "observer"], {"variables.h": c_header(observer_spec(n))})
    lib = ctypes.CDLL(str(path))
    d = ctypes.POINTER(ctypes.c_double)
    lib.nsomo_run_log.restype = ctypes.c_long
    lib.nsomo_run_log.argtypes = [ctypes.c_long, ctypes.c_long, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                  d, d,
                                  ctypes.POINTER(ctypes.c_int), d, d, d, d, d, ctypes.c_char_p, ctypes.c_long]
    if lib.nsomo_log_joints() != n:
        raise ToolError(f"{path} was built for {lib.nsomo_log_joints()} joints, not {n}")
    lib.nsomo_observer_new.restype = ctypes.c_void_p
    lib.nsomo_observer_new.argtypes = [ctypes.c_int] * 4 + [d, ctypes.c_char_p, ctypes.c_long]
    lib.nsomo_observer_free.argtypes = [ctypes.c_void_p]
    lib.native_log_to.restype = None
    lib.native_log_to.argtypes = [ctypes.c_char_p, ctypes.c_long]
    return lib


def _gains(params, batch: tuple, n: int) -> np.ndarray:
    """The C update's gain rows (:data:`~nsomo_cosim.observer_params.GAIN_ROWS`, the generated header's
    ``GAIN_ROW_VRS``) of ``params`` for a batch, ``(B, rows, n)``: this observer's rows broadcast to
    ``(*batch, n)``; the other observers' rows (zero) are never read by its update."""
    B = int(np.prod(batch, dtype=int))
    gains = np.zeros((B, len(GAIN_ROWS), n))
    for row, (kind, name) in enumerate(GAIN_ROWS):
        if params.name == kind:
            gains[:, row, :] = np.broadcast_to(np.asarray(getattr(params, name), float), (*batch, n)).reshape(B, n)
    return gains


def _kinds(params) -> tuple:
    """The C update's observer, discretisation, quadrature and residual-kind numbers of ``params``."""
    return (OBSERVER_NUMBER[params.name], DISCRETIZATION_NUMBER[params.discretization],
            QUADRATURE_NUMBER[params.quadrature], int(getattr(params, "residual", "sigma") == "full"))


class ObserverInstance:
    """One observer's C update (the FMU's ``model.c``) as an object for a compiled loop to step: ``address``,
    ``residual`` and ``advance`` are the instance and its two functions' addresses (``log_run.c``), kept valid
    while this object lives."""

    def __init__(self, params, n: int):
        lib = self._lib = load(n)
        gains = _gains(params, (), n)[0]
        self.err = ctypes.create_string_buffer(512)  # the model's messages, for as long as the instance lives
        self.address = lib.nsomo_observer_new(*_kinds(params), _ptr(gains), self.err, len(self.err))
        if not self.address:
            raise InputError(f"{params.name} (C): {self.err.value.decode(errors='replace')}")
        self.residual = ctypes.cast(lib.nsomo_observer_residual, ctypes.c_void_p).value
        self.advance = ctypes.cast(lib.nsomo_observer_advance, ctypes.c_void_p).value

    def __del__(self):
        if getattr(self, "address", None):
            self._lib.nsomo_observer_free(self.address)
            self.address = None


def _ptr(a):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


@cache
def load_plant() -> ctypes.CDLL:
    """The 2-DOF plant FMU's integrator as a library (``fmus/plant2dof/step_run.c`` + its ``model.c``), built once."""
    from .spec import plant2dof_spec

    src = fmu_sources()
    path = build_library("nsomo_plant2dof_step", [src / "plant2dof" / "step_run.c", src / "plant2dof" / "model.c",
                                                           src / "plant2dof" / "observe_run.c",
                                                           src / "common" / "native_log.c"],
                         [src / "common", src / "plant2dof"], {"variables.h": c_header(plant2dof_spec())})
    lib = ctypes.CDLL(str(path))
    d = ctypes.POINTER(ctypes.c_double)
    lib.nsomo_plant_step.restype = ctypes.c_long
    lib.nsomo_plant_step.argtypes = [d, ctypes.c_int, ctypes.c_int, ctypes.c_long, ctypes.c_double,
                                     ctypes.c_double, d, d, d, ctypes.c_char_p, ctypes.c_long]
    lib.nsomo_2dof_observe.restype = ctypes.c_long
    lib.nsomo_2dof_observe.argtypes = [ctypes.c_long, d, d, d, d, d, d, d, d, ctypes.c_int,
                                       ctypes.POINTER(ctypes.c_void_p), ctypes.c_void_p, ctypes.c_void_p,
                                       ctypes.c_long, ctypes.c_long, d]
    return lib


class PlantStepper:
    """``B`` arms of eq. (51)-(52) stepped by the plant FMU's own RK4 (``model.c``) through ctypes, the buffers
    bound once: set :attr:`x` (B, 4: q, dq) and :attr:`tau` (B, 2), call :meth:`step`, read :attr:`out`
    (B, 12: q, dq, ddq, p, beta, tau_ext after the step).

    ``params``: m1, m2, rc1, rc2, r1, g (eq. 52) and the Section 5 disturbance's amplitude and frequency, which
    ``paper_disturbance`` applies inside the integrator (split at its jumps) as the FMU does."""

    def __init__(self, params, substeps: int, paper_disturbance: bool, B: int):
        self._lib = load_plant()
        self._params = np.ascontiguousarray(params, float)
        if self._params.shape != (8,) or not np.all(np.isfinite(self._params)):
            raise InputError(f"plant parameters: 8 finite values expected, got {params}")
        self.x, self.tau, self.out = np.zeros((B, 4)), np.zeros((B, 2)), np.zeros((B, 12))
        self._err = ctypes.create_string_buffer(256)
        self._args = (_ptr(self._params), int(substeps), int(bool(paper_disturbance)), int(B))
        self._bufs = (_ptr(self.tau), _ptr(self.x), _ptr(self.out), self._err, len(self._err))

    def step(self, t: float, h: float) -> None:
        rc = self._lib.nsomo_plant_step(*self._args, t, h, *self._bufs)
        if rc != 0:
            raise DivergedError(f"plant (C): {self._err.value.decode(errors='replace')} (arm {rc - 1})")


def run_log(params, dt, subs, tau, p, beta, rho=None) -> np.ndarray:
    """Residuals, shaped like ``p`` ``(N, ..., n)``, of the observer that ``params`` describes (gains broadcast to
    the batch) on recorded ``tau``, ``p``, ``beta``; ``dt`` ``(N-1,)`` are the steps and ``subs`` their
    sub-step counts; ``rho`` the known internal disturbance (or None)."""
    shape = p.shape
    N, n = shape[0], shape[-1]
    batch = shape[1:-1]
    B = int(np.prod(batch, dtype=int))
    lib = load(n)
    gains = _gains(params, batch, n)
    arrays = [np.ascontiguousarray(np.asarray(x, float).reshape(N, B, n)) for x in (tau, p, beta)]
    rho_arr = None if rho is None else np.ascontiguousarray(np.asarray(rho, float).reshape(N, B, n))
    dt = np.ascontiguousarray(dt, dtype=float)
    subs = np.ascontiguousarray(subs, dtype=np.intc)
    out = np.empty((N, B, n))
    err = ctypes.create_string_buffer(512)
    rc = lib.nsomo_run_log(N, B, *_kinds(params), _ptr(gains), _ptr(dt),
                           subs.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), *(_ptr(a) for a in arrays),
                           None if rho_arr is None else _ptr(rho_arr), _ptr(out), err, len(err))
    if rc != 0:
        raise InputError(f"{params.name} (C): {err.value.decode(errors='replace')} (at sample {rc - 1})")
    return out.reshape(shape)


def observe_2dof(arm, t, q, dq, tau, sensor, observers: dict, parts: int | None = None) -> dict:
    """The observers' residuals on a recorded 2-DOF run measured by ``sensor``, in one compiled pass per noise
    member (``fmus/plant2dof/observe_run.c``): what :class:`~nsomo_cosim.blocks.Sensor`,
    :class:`~nsomo_cosim.blocks.ModelTerms` and one :class:`~nsomo_cosim.blocks.ObserverBlock` per observer give
    over the whole run, the same operations in the same order, without the signals between them.

    Parameters
    ----------
    arm : TwoLinkArm
        The observers' model (its :attr:`~nsomo_cosim.robot_model.TwoLinkArm.term_constants`).
    t : (N,) increasing times (s); q, dq, tau : (N, 2) the true run (rad, rad/s, N·m), shared by every member.
    sensor : Sensor
        Its seeds (the members), bounds and resolutions; its generators are fresh ones (``noise_stream``), so
        member ``b`` draws what a run with seed ``seeds[b]`` draws.
    observers : dict name -> observer parameters
        GM, SOMO and NSOMO parameters (:mod:`~nsomo_cosim.observer_params`), run by their C update, gains shared
        by the members.
    parts : int, optional
        Threads the members are split over (default :data:`~nsomo_cosim.block.BATCH_PARTS`).

    Returns
    -------
    dict name -> (N, B, 2) residuals (N·m), or (N, 2) for a sensor of one seed.
    """
    from .._validation import check_finite, check_increasing, check_signal
    from ..block import run_batch_spans

    t = check_finite("t", t)
    run = [np.ascontiguousarray(check_signal(name, x, 2)) for name, x in (("q", q), ("dq", dq), ("tau", tau))]
    N = t.shape[0] if t.ndim == 1 else 0
    if N < 2 or any(x.shape != (N, 2) for x in run):
        raise InputError(f"observe_2dof needs t (N,) and q, dq, tau (N, 2) with N >= 2, got t {t.shape}, "
                         f"{', '.join(str(x.shape) for x in run)}")
    h = np.ascontiguousarray(check_increasing(t))
    if getattr(sensor, "n", None) != 2:
        raise InputError(f"observe_2dof needs a sensor of 2 joints, got {getattr(sensor, 'n', None)}")
    for name, params in observers.items():
        if getattr(params, "name", None) not in OBSERVER_NUMBER:
            raise InputError(f"observer {name!r}: observe_2dof takes GM, SOMO or NSOMO parameters, got "
                             f"{type(params).__name__}")
    if not hasattr(arm, "term_constants"):
        raise InputError(f"observe_2dof needs the 2-DOF arm's model (TwoLinkArm), got {type(arm).__name__}")
    lib, names = load_plant(), list(observers)
    k = np.ascontiguousarray(arm.term_constants, dtype=float)
    bounds, res = (np.ascontiguousarray(x, dtype=float) for x in (sensor.bounds, sensor.resolutions))
    B = len(sensor.seeds)
    out = np.empty((len(names), N, B, 2))
    stream = sensor.noise_stream()
    chunks = -(-N // stream.chunk)
    obs_lib = load(2)
    residual = ctypes.cast(obs_lib.nsomo_observer_residual, ctypes.c_void_p).value
    advance = ctypes.cast(obs_lib.nsomo_observer_advance, ctypes.c_void_p).value

    def member(b, buf):
        noise = stream.member_chunk(b, chunks, out=buf)  # its first N rows are read
        inst = [ObserverInstance(observers[name], 2) for name in names]
        addr = (ctypes.c_void_p * len(inst))(*[i.address for i in inst])
        msg = ctypes.create_string_buffer(512)
        obs_lib.native_log_to(msg, len(msg))  # this thread's observer messages, whichever instance refuses
        try:
            rc = lib.nsomo_2dof_observe(N, _ptr(k), *(_ptr(x) for x in run), _ptr(noise), _ptr(bounds), _ptr(res),
                                        _ptr(h), len(inst), addr, residual, advance, B, b, _ptr(out))
        finally:
            obs_lib.native_log_to(None, 0)  # no pointer left to this buffer once it is gone
        if rc < 0:
            raise MemoryError("observe_2dof (C): out of memory")
        if rc != 0:
            i, o = divmod(rc - 1, len(inst))
            raise InputError(f"{observers[names[o]].name} (C): {msg.value.decode(errors='replace')} (at sample {i})")

    def members(a, b):  # consecutive members per thread: their rows share cache lines only at the edges
        buf = np.empty((chunks * stream.chunk, 3, 2))
        for j in range(a, b):
            member(j, buf)

    run_batch_spans(members, B, parts)
    single = not sensor.batch
    return {name: (out[o, :, 0] if single else out[o]) for o, name in enumerate(names)}
