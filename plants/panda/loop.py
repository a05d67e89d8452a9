"""The simulated Panda's closed loop in one compiled loop: :class:`~nsomo_cosim.plants.panda.plant.PandaPlant` with its
contact objects, its :class:`~nsomo_cosim.blocks.PDGravityController` and, optionally, the
:class:`~.bottle.BottleSpring` on its flange, stepped together in C (``fmus/panda_loop/panda_loop.c``)
with no Python per step.

The C loop drives Bullet through its C client API, which the pybullet extension module exports (it is
opened and its entry points resolved once); it makes the calls pybullet makes for the Python plant's own
calls, in the same order, in a physics server of its own, so both loops step the same world. The
controller's gravity ``g(q)`` is CasADi's generated code for the controller's URDF
(:func:`nsomo_cosim.compiled_terms.compiled_gravity`, equal to Pinocchio's to round-off). The ground truth
``tau_ext = sum J(q)^T F`` of the string force and of every contact force takes the Jacobian's columns
``z_i x (p - o_i)`` from the joint frames' world poses that Bullet reports (the joint axes from the URDF), so it
is a second implementation of what the Python plant gets from Pinocchio.

Contact objects (:class:`~.plant.ContactObject`) are built and moved as the Python plant does, and
each step's contact points are read back for ``f_contact``, ``contact_link`` and the ground truth. The loop has no
inputs; a reaction to a detector (the controller's ``stop``) is closed inside it: :meth:`PandaLoop.react`.

Equal to the stepped blocks (``tests/test_panda_loop.py``): the same commands reach the same Bullet, so the
joint trajectories differ only through the round-off between CasADi's and Pinocchio's ``g(q)`` and NumPy's and
the C library's ``exp``.
"""

from __future__ import annotations

import ctypes
import re
import xml.etree.ElementTree as ET
from functools import cache

import numpy as np

from nsomo_cosim.block import Block
from nsomo_cosim.blocks import Detector, PDGravityController, Sensor
from nsomo_cosim.errors import InputError, InputTypeError, ToolError
from nsomo_cosim.friction import Sigmoid

from .bottle import BottleSpring
from .plant import PandaPlant

__all__ = ["PandaLoop"]

NMAX, OMAX = 16, 8
_I, _D = ctypes.c_int, ctypes.c_double


class _Config(ctypes.Structure):
    """``Config`` of ``panda_loop.c``, field for field."""

    _fields_ = [("n", _I), ("flange", _I), ("joints", _I * NMAX), ("dofs", _I * NMAX),
                ("axis", (_D * 3) * NMAX), ("q0", _D * NMAX), ("h", _D), ("solver_iterations", _I),
                ("gravity", _D), ("kp", _D * NMAX), ("kd", _D * NMAX), ("sigmoid", _I), ("phi1", _D * NMAX),
                ("phi2", _D * NMAX), ("phi3", _D * NMAX), ("viscous", _D * NMAX), ("string", _I),
                ("s_mass", _D), ("s_k", _D), ("s_c", _D), ("s_rest", _D), ("s_pull", _D), ("s_g", _D),
                ("g_fn", ctypes.c_void_p), ("g_sz_arg", ctypes.c_long), ("g_sz_res", ctypes.c_long),
                ("g_sz_iw", ctypes.c_long), ("g_sz_w", ctypes.c_long), ("n_objects", _I), ("o_shape", _I * OMAX),
                ("o_size", (_D * 3) * OMAX), ("o_start", (_D * 3) * OMAX), ("o_mass", _D * OMAX),
                ("o_stiffness", _D * OMAX), ("o_damping", _D * OMAX), ("o_friction", _D * OMAX),
                ("o_max_force", _D * OMAX), ("react", _I), ("resolution", (_D * NMAX) * 3),
                ("terms_fn", ctypes.c_void_p), ("t_sz_arg", ctypes.c_long), ("t_sz_res", ctypes.c_long),
                ("t_sz_iw", ctypes.c_long), ("t_sz_w", ctypes.c_long), ("rho_sigmoid", _I), ("rphi1", _D * NMAX),
                ("rphi2", _D * NMAX), ("rphi3", _D * NMAX), ("observer", ctypes.c_void_p),
                ("observer_residual", ctypes.c_void_p), ("observer_advance", ctypes.c_void_p),
                ("threshold", _D * NMAX), ("debounce", _I)]


@cache
def _library() -> ctypes.CDLL:
    """``panda_loop.c`` built once (cached beside the FMUs) and bound to the pybullet module's Bullet C API."""
    import pybullet

    from nsomo_cosim.cbuild import build_library
    from nsomo_cosim.resources import fmu_sources

    src = fmu_sources() / "panda_loop"
    lib = ctypes.CDLL(str(build_library("nsomo_panda_loop", [src / "panda_loop.c"], [src])))
    d, c = ctypes.POINTER(ctypes.c_double), ctypes.c_char_p
    lib.nsomo_panda_bind.argtypes, lib.nsomo_panda_bind.restype = [c, c, ctypes.c_long], ctypes.c_int
    lib.nsomo_panda_open.argtypes = [ctypes.POINTER(_Config), c, c, ctypes.c_long]
    lib.nsomo_panda_open.restype = ctypes.c_void_p
    lib.nsomo_panda_run.argtypes = [ctypes.c_void_p, ctypes.c_long, d, d, d, d, d, d, c, ctypes.c_long]
    lib.nsomo_panda_run.restype = ctypes.c_long
    lib.nsomo_panda_close.argtypes = [ctypes.c_void_p]
    lib.nsomo_panda_physics_s.argtypes, lib.nsomo_panda_physics_s.restype = [ctypes.c_void_p], ctypes.c_double
    lib.nsomo_panda_steps.argtypes, lib.nsomo_panda_steps.restype = [ctypes.c_void_p], ctypes.c_long
    if lib.nsomo_panda_config_size() != ctypes.sizeof(_Config):
        raise RuntimeError(f"panda_loop.c's Config has {lib.nsomo_panda_config_size()} bytes, the Python layout "
                           f"{ctypes.sizeof(_Config)}")
    err = ctypes.create_string_buffer(400)
    if lib.nsomo_panda_bind(pybullet.__file__.encode(), err, len(err)):
        raise ToolError(err.value.decode())
    return lib


def _urdf_axes(urdf: str, names: list[str]) -> np.ndarray:
    """The axis (unit, in the child link's frame) of each named joint of the URDF (URDF default: x)."""
    joints = {j.get("name"): j for j in ET.parse(urdf).getroot().iter("joint")}
    out = []
    for name in names:
        ax = joints[name].find("axis")
        a = np.array([float(x) for x in ax.get("xyz").split()]) if ax is not None else np.array([1.0, 0.0, 0.0])
        out.append(a / np.linalg.norm(a))
    return np.array(out)


def _sample(trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(q_d, dq_d)`` at every ``t`` (rows): the trajectory's own ``sample`` where it has one, else call by call."""
    if hasattr(trajectory, "sample"):
        return trajectory.sample(t)
    rows = [trajectory(float(tk)) for tk in t]
    return np.array([r[0] for r in rows], float), np.array([r[1] for r in rows], float)


def _path(obj, t: np.ndarray) -> np.ndarray:
    """A contact object's positions at the times ``t``, (len(t), 3) m, checked."""
    try:
        x = np.array([obj.path(float(tk)) for tk in t], float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"contact object {obj.name!r}: its path must give 3 coordinates (m): {exc}") from None
    if x.shape != (t.size, 3) or not np.isfinite(x).all():
        bad = x.shape[1:] != (3,)
        raise InputError(f"contact object {obj.name!r}: its path must give 3 finite coordinates (m), got "
                         + (f"{x.shape[1:] or 'a scalar'} per time" if bad else
                            f"a non-finite value at t = {t[np.argmax(~np.isfinite(x).all(axis=1))]:g} s"))
    return x


class PandaLoop(Block):
    """``plant`` + ``controller`` (+ ``string``) as one block, stepped in compiled code.

    Outputs: the plant's (``q``, ``dq``, ``tau_meas``, ``tau_link``, ``tau_ext``, ``f_contact``, ``contact_link``,
    ``flange_pos``, ``flange_vel``; see :class:`~nsomo_cosim.plants.panda.plant.PandaPlant`), the controller's ``tau``
    (N·m) and the string's ``f_ext`` (N, world; zero without a string). No inputs, so a master runs it after
    its loop through :meth:`run_trajectory`, in one call for the whole run (it can be stepped too).

    Parameters
    ----------
    plant : PandaPlant (at most 8 contact objects); its friction ``None`` or :class:`~nsomo_cosim.friction.Sigmoid`.
    controller : PDGravityController on a :class:`~nsomo_cosim.robot_model.URDFModel` without a payload.
    string : BottleSpring, optional (wired as in ``panda-sine``: flange pose in, ``f_ext`` on the flange).
    """

    inputs = ()
    outputs = PandaPlant.outputs + ("tau", "f_ext", "stop", "link", "r_detect")

    def __init__(self, name, plant: PandaPlant, controller: PDGravityController, string: BottleSpring | None = None):
        super().__init__(name)
        if not isinstance(plant, PandaPlant):
            raise InputTypeError(f"plant must be a PandaPlant, got {type(plant).__name__}")
        if not isinstance(controller, PDGravityController):
            raise InputTypeError(f"controller must be a PDGravityController, got {type(controller).__name__}")
        if string is not None and not isinstance(string, BottleSpring):
            raise InputTypeError(f"string must be a BottleSpring or None, got {type(string).__name__}")
        if len(plant.objects) > OMAX:
            raise InputError(f"PandaLoop takes at most {OMAX} contact objects, got {len(plant.objects)}")
        if plant.friction is not None and type(plant.friction) is not Sigmoid:
            raise InputError(f"PandaLoop compiles the Sigmoid joint friction only, got {type(plant.friction).__name__}")
        key = getattr(controller.model, "codegen_key", None)
        if key is None:
            raise InputError("PandaLoop's controller needs a URDFModel without a payload (its g(q) is generated "
                             "from the URDF)")
        self.plant, self.controller, self.string = plant, controller, string
        self._joints = self._joint_table(plant.urdf)  # once: the world is rebuilt from it at every setup
        self.h = plant.h
        self._react = None
        self._handle = None
        self.physics_s, self.steps = 0.0, 0

    # -- the configuration ------------------------------------------------------------------------
    @staticmethod
    def _joint_table(urdf: str) -> tuple:
        """``(number of joints, [(joint index, velocity index, axis in the child frame)] of the revolute joints)``, as
        PyBullet numbers them (``getJointInfo``) and the URDF gives the axes."""
        import pybullet as pb

        cid = pb.connect(pb.DIRECT)
        try:
            body = pb.loadURDF(urdf, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
            nj = pb.getNumJoints(body, physicsClientId=cid)
            info = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(nj)]
        finally:
            pb.disconnect(physicsClientId=cid)
        rev = [i for i in info if i[2] == pb.JOINT_REVOLUTE]
        if len(rev) != 7:
            raise InputError(f"PyBullet found {len(rev)} revolute joints in {urdf}, expected 7")
        axes = _urdf_axes(urdf, [i[1].decode() for i in rev])
        return nj, [(i[0], i[4], a) for i, a in zip(rev, axes, strict=True)]

    def _config(self) -> _Config:
        from nsomo_cosim.compiled_terms import compiled_gravity

        plant, ctrl, s = self.plant, self.controller, self.string
        nj, joints = self._joints
        n = len(joints)
        c = _Config()
        c.n, c.flange = n, nj - 1
        for k, (joint, dof, axis) in enumerate(joints):
            c.joints[k], c.dofs[k] = joint, dof
            c.axis[k][:] = axis
        c.q0[:n] = plant.q0
        c.h, c.solver_iterations, c.gravity = plant.h, plant.solver_iterations, 9.81
        c.kp[:n] = np.broadcast_to(ctrl.Kp, (n,))
        c.kd[:n] = np.broadcast_to(ctrl.Kd, (n,))
        fr = plant.friction
        c.sigmoid = fr is not None
        if fr is not None:
            for k in ("phi1", "phi2", "phi3"):
                getattr(c, k)[:n] = np.broadcast_to(getattr(fr, k), (n,))
        c.viscous[:n] = plant.viscous
        c.string = s is not None
        if s is not None:
            c.s_mass, c.s_k, c.s_c, c.s_rest, c.s_pull, c.s_g = s.m, s.k, s.c, s.rest, s.pull, s.g
        c.n_objects = len(plant.objects)
        for o, obj in enumerate(plant.objects):
            c.o_shape[o] = 0 if obj.shape == "sphere" else 1
            c.o_size[o][:] = np.broadcast_to(np.asarray(obj.size, float), (3,))
            c.o_start[o][:] = _path(obj, np.array([self._t0]))[0]
            c.o_mass[o], c.o_stiffness[o], c.o_damping[o] = obj.mass, obj.stiffness, obj.damping
            c.o_friction[o], c.o_max_force[o] = obj.lateral_friction, obj.max_force
        self._gravity = compiled_gravity(*key_gravity(ctrl.model))  # the library stays loaded with the block
        if self._react is not None:
            from nsomo_cosim.compiled_terms import compiled_terms_one
            from nsomo_cosim.fmu.native import ObserverInstance

            sensor, model, observer, friction, detector = self._react
            c.react = 1
            for i, row in enumerate(sensor.resolutions):
                c.resolution[i][:n] = row
            self._terms = compiled_terms_one(*model.codegen_key)
            c.terms_fn = self._terms[1]
            c.t_sz_arg, c.t_sz_res, c.t_sz_iw, c.t_sz_w = self._terms[2]
            c.rho_sigmoid = friction is not None
            if friction is not None:
                for k in ("phi1", "phi2", "phi3"):
                    getattr(c, "r" + k)[:n] = np.broadcast_to(getattr(friction, k), (n,))
            self._observer = ObserverInstance(observer.params, n)  # a fresh state for every run
            c.observer, c.observer_residual, c.observer_advance = (self._observer.address, self._observer.residual,
                                                                   self._observer.advance)
            c.threshold[:n] = detector.threshold
            c.debounce = detector.debounce
            self._noise = sensor.noise_stream()
            self._bounds = sensor.bounds
            self._e_now = None  # the current point's noise (drawn with it)
        c.g_fn = self._gravity[1]
        c.g_sz_arg, c.g_sz_res, c.g_sz_iw, c.g_sz_w = self._gravity[2]
        return c

    # -- lifetime ---------------------------------------------------------------------------------
    def setup(self, t0):
        self.terminate()
        lib = _library()
        err = ctypes.create_string_buffer(400)
        self._t0 = t0
        handle = lib.nsomo_panda_open(ctypes.byref(self._config()), self.plant.urdf.encode(), err, len(err))
        if not handle:
            msg = re.sub(r"contact object #(\d+)", lambda g: f"contact object {self.plant.objects[int(g[1])].name!r}",
                         err.value.decode())
            raise (ValueError if "touches the robot" in msg else RuntimeError)(f"{self.name}: {msg}")
        self._handle = handle
        self.t = t0
        self._emit(self._run(np.array([float(t0)]))[-1])

    def terminate(self):
        if self._handle is not None:
            _library().nsomo_panda_close(self._handle)
            self._handle = None

    def __del__(self):
        try:
            self.terminate()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def react(self, sensor: Sensor, model, observer, friction, detector: Detector) -> PandaLoop:
        """Close the reaction loop inside the compiled loop: at every sample the ``sensor`` (its noise and
        quantisation), the ``model``'s terms ``p``, ``beta`` of the measured state (generated code), ``rho`` from the
        ``friction`` model of the measured velocity (a Sigmoid, or None), the ``observer``'s residual (its C update)
        and the ``detector``'s fixed thresholds and debounce; from its first stop the controller holds the position
        it has there (``"hold"``), as the stepped blocks do with ``detector.stop`` wired to ``controller.stop``.
        Outputs ``stop``, ``link`` (eq. 50) and ``r_detect`` (the residual it decided on). Returns the block."""
        from nsomo_cosim.observers import OBSERVERS

        if not isinstance(sensor, Sensor) or sensor.batch or sensor.n != 7:
            raise InputTypeError("react needs the Sensor block of one 7-joint run")
        if not isinstance(detector, Detector) or detector.tvdt is not None:
            raise InputError("the compiled reaction takes a Detector with fixed thresholds (a TVDT's acceleration "
                             "filter is not compiled)")
        if self.controller.reaction != "hold":
            raise InputError("the compiled reaction holds the position; the controller's reaction is "
                             f"{self.controller.reaction!r}")
        if type(observer).__name__ not in OBSERVERS:
            raise InputTypeError(f"the observer must be one of the package's {', '.join(OBSERVERS)}, got "
                            f"{type(observer).__name__}")
        if friction is not None and type(friction) is not Sigmoid:
            raise InputError("the compiled reaction's rho takes a Sigmoid friction model, got "
                             f"{type(friction).__name__}")
        if getattr(model, "codegen_key", None) is None:
            raise InputError("the compiled reaction's model terms need a URDFModel without a payload")
        self._react = (sensor, model, observer, friction, detector)
        return self

    # -- running ----------------------------------------------------------------------------------
    def _run(self, t: np.ndarray) -> np.ndarray:
        """Rows of outputs at the points ``t`` (the first is the current point), stepping ``len(t) - 1`` times."""
        if self._handle is None:
            raise RuntimeError(f"{self.name}: setup() was not called")
        lib = _library()
        t = np.ascontiguousarray(t, float)
        if t.size > 1 and np.abs(np.diff(t) - self.h).max() > 1e-9:
            raise InputError(f"{self.name}: the communication step {np.diff(t).max():g} s is not the plant's Bullet "
                             f"step {self.h:g} s")
        qd, dqd = (np.ascontiguousarray(a, float) for a in _sample(self.controller.trajectory, t))
        n = 7
        if qd.shape != (t.size, n) or dqd.shape != (t.size, n):
            raise InputError(f"{self.name}: the trajectory gave q_d {qd.shape}, dq_d {dqd.shape} for {t.size} points")
        objects = self.plant.objects
        pivots = np.empty((t.size - 1, len(objects), 3))  # each object's position at the end of each step
        for o, obj in enumerate(objects if t.size > 1 else ()):
            pivots[:, o] = _path(obj, t[:-1] + np.diff(t))  # t_k + h_k, as the master steps
        noise = None
        if self._react is not None:  # the current point's draw (made with it), then one per new point
            rows = [self._e_now] if self._e_now is not None else []
            rows += [self._noise.next()[0] * self._bounds for _ in range(t.size - len(rows))]
            noise = np.ascontiguousarray(rows)
            self._e_now = noise[-1]
        out = np.empty((t.size, 7 * n + 13))
        err = ctypes.create_string_buffer(400)
        d = ctypes.POINTER(ctypes.c_double)
        rc = lib.nsomo_panda_run(self._handle, t.size - 1, *(a.ctypes.data_as(d) for a in (t, qd, dqd, pivots)),
                                 None if noise is None else noise.ctypes.data_as(d), out.ctypes.data_as(d), err,
                                 len(err))
        self.physics_s, self.steps = lib.nsomo_panda_physics_s(self._handle), lib.nsomo_panda_steps(self._handle)
        if rc:
            raise InputError(f"{self.name}: {err.value.decode()}")
        return out

    @staticmethod
    def _split(out: np.ndarray) -> dict:
        n = 7
        cols = {"q": (0, n), "dq": (n, 2 * n), "tau_meas": (2 * n, 3 * n), "tau_link": (3 * n, 4 * n),
                "tau_ext": (4 * n, 5 * n), "f_contact": (5 * n, None), "contact_link": (5 * n + 1, None),
                "flange_pos": (5 * n + 2, 5 * n + 5), "flange_vel": (5 * n + 5, 5 * n + 8),
                "tau": (5 * n + 8, 6 * n + 8), "f_ext": (6 * n + 8, 6 * n + 11), "stop": (6 * n + 11, None),
                "link": (6 * n + 12, None), "r_detect": (6 * n + 13, 7 * n + 13)}
        return {k: out[..., a] if b is None else out[..., a:b] for k, (a, b) in cols.items()}  # views: one copy held

    def _emit(self, row):
        self.y.update(self._split(row))

    def evaluate(self, t):
        pass

    def do_step(self, t, h):
        self._emit(self._run(np.array([t, t + h]))[-1])
        self.t = t + h

    def run_trajectory(self, t, u):
        """The whole run in one compiled call; ``t`` starts at the current point (as after ``setup``)."""
        return self._split(self._run(t))


def key_gravity(model) -> tuple:
    """``(urdf, joint_names, gravity)`` of a :class:`~nsomo_cosim.robot_model.URDFModel` for its generated ``g(q)``."""
    urdf, names, _armature, gravity = model.codegen_key
    return urdf, names, gravity
