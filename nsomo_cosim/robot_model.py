"""Robot model terms: the observer's model of the robot.

The observers need only two terms of the rigid-body model (eq. 1),

* the generalised momentum ``p = M(q) dq``  (N·m·s), eq. (12), and
* ``beta = g(q) - C(q, dq)^T dq``            (N·m), from eq. (13),

so that ``dp/dt = tau - beta + tau_ext`` (De Luca's convention, using
Property 1, ``dM/dt = C + C^T``). A :class:`RobotModel` supplies them; it is
always a separate object from the plant, so model error is explicit.

:class:`TwoLinkArm` is the paper's 2-DOF arm of eqs. (51)-(52). The 7-DOF
Panda model (Pinocchio, from a URDF) lives in :mod:`nsomo_cosim.plants.panda`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Protocol, runtime_checkable

import numpy as np

from ._stderr import captured_stderr
from ._validation import check_backend, check_positive, check_signal
from .errors import InputError

__all__ = ["RobotModel", "TwoLinkArm", "TwoLinkParams", "URDFModel", "check_urdf"]


@runtime_checkable
class RobotModel(Protocol):
    """What an observer needs of a robot: ``n``, ``momentum`` and ``beta``, and both in one pass (``terms``)."""

    n: int

    def terms(self, q, dq, backend: str = "python") -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """``(momentum(q, dq), beta(q, dq))``; ``backend`` ``"auto"`` takes a compiled path where the model has one."""

    def momentum(self, q, dq) -> np.ndarray:  # pragma: no cover - protocol
        """``p = M(q) dq``, shape ``(..., n)``."""

    def beta(self, q, dq) -> np.ndarray:  # pragma: no cover - protocol
        """``g(q) - C(q, dq)^T dq``, shape ``(..., n)``."""


@dataclass(frozen=True)
class TwoLinkParams:
    """Parameters of the 2-DOF arm of eq. (52); defaults are the paper's values.

    Parameters
    ----------
    m1, m2 : float
        Link masses (kg).
    rc1, rc2 : float
        Distances from each joint to its link's centre of mass (m).
    r1, r2 : float
        Link lengths (m); ``r2`` does not enter eq. (52).
    g : float
        Gravitational acceleration (m/s²); ``g = 0`` gives a horizontal arm.

    Notes
    -----
    Eq. (52) has no link inertia about the centre of mass: the links are point
    masses. The paper calls the arm "horizontal" (Figure 4) yet has gravity
    terms ``g cos q``; we keep eq. (52) as written (gravity in the plane of motion).
    """

    m1: float = 0.55
    m2: float = 0.55
    rc1: float = 0.18
    rc2: float = 0.18
    r1: float = 0.36
    r2: float = 0.36
    g: float = 9.81

    def __post_init__(self):
        for name in ("m1", "m2", "rc1", "rc2", "r1", "r2"):
            check_positive(f"two_link.{name}", getattr(self, name))
        if not np.isfinite(self.g) or self.g < 0:
            raise InputError(f"two_link.g must be finite and >= 0, got {self.g!r}")


class TwoLinkArm:
    """The paper's 2-DOF arm, eqs. (51)-(52), vectorised over leading axes.

    All methods take ``q, dq`` of shape ``(..., 2)``.
    """

    n = 2

    def __init__(self, params: TwoLinkParams | None = None):
        self.params = params or TwoLinkParams()
        P = self.params
        self._a = P.m1 * P.rc1**2 + P.m2 * (P.r1**2 + P.rc2**2)
        self._b = P.m2 * P.r1 * P.rc2
        self._d = P.m2 * P.rc2**2
        self._g1 = (P.m1 * P.rc1 + P.m2 * P.r1) * P.g
        self._g2 = P.m2 * P.rc2 * P.g

    def _check(self, q, dq=None):
        q = check_signal("q", q, 2)
        if dq is None:
            return q
        dq = check_signal("dq", dq, 2)
        return q, dq

    def mass_matrix(self, q) -> np.ndarray:
        """``M(q)``, eq. (52), shape ``(..., 2, 2)`` (kg·m²)."""
        q = self._check(q)
        c2 = np.cos(q[..., 1])
        m11 = self._a + 2.0 * self._b * c2
        m12 = self._d + self._b * c2
        m22 = np.full_like(m11, self._d)
        return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)

    def coriolis_matrix(self, q, dq) -> np.ndarray:
        """``C(q, dq)`` of eq. (51), shape ``(..., 2, 2)``; satisfies ``dM/dt = C + C^T``."""
        q, dq = self._check(q, dq)
        c0 = self._b * np.sin(q[..., 1])
        z = np.zeros_like(c0)
        row1 = np.stack([-c0 * dq[..., 1], -c0 * (dq[..., 0] + dq[..., 1])], -1)
        row2 = np.stack([c0 * dq[..., 0], z], -1)
        return np.stack([row1, row2], -2)

    def _gravity(self, q):
        """``(g1, g2)`` of eq. (52) for a validated ``q`` (N·m)."""
        g2 = self._g2 * np.cos(q[..., 0] + q[..., 1])
        return self._g1 * np.cos(q[..., 0]) + g2, g2

    def gravity(self, q) -> np.ndarray:
        """``g(q)``, eq. (52), shape ``(..., 2)`` (N·m)."""
        return np.stack(self._gravity(self._check(q)), -1)

    @property
    def term_constants(self) -> tuple[float, float, float, float, float]:
        """``(a, b, d, g1, g2)`` of eq. (52) as :meth:`terms` uses them: ``M = [[a + 2 b cos q2, d + b cos q2],
        [d + b cos q2, d]]``, ``g = [g1 cos q1 + g2 cos(q1 + q2), g2 cos(q1 + q2)]``; what the C copy of the terms
        (``fmus/plant2dof/model.c``) is given."""
        return self._a, self._b, self._d, self._g1, self._g2

    def terms(self, q, dq, backend: str = "python") -> tuple[np.ndarray, np.ndarray]:
        """``(p, beta)``: ``p = M(q) dq`` (N·m·s) and ``beta = g(q) - C^T(q, dq) dq`` (N·m), eq. (52), with one
        validation and shared trigonometry. For eq. (51), ``C^T dq = [0, -C0 dq1 (dq1 + dq2)]``.

        ``backend``: ``"python"`` or ``"auto"`` (the closed forms; there is no compiled path for this arm)."""
        if backend not in ("python", "auto"):
            raise InputError(f"backend must be 'python' or 'auto' for the 2-DOF arm (closed forms), got {backend!r}")
        q, dq = self._check(q, dq)
        q2, v1, v2 = q[..., 1], dq[..., 0], dq[..., 1]
        c2 = np.cos(q2)
        m11 = self._a + 2.0 * self._b * c2
        m12 = self._d + self._b * c2
        g1, g2 = self._gravity(q)
        ctq2 = -(self._b * np.sin(q2)) * v1 * (v1 + v2)
        return np.stack([m11 * v1 + m12 * v2, m12 * v1 + self._d * v2], -1), np.stack([g1, g2 - ctq2], -1)

    def momentum(self, q, dq) -> np.ndarray:
        """``p = M(q) dq`` (N·m·s)."""
        return self.terms(q, dq)[0]

    def beta(self, q, dq) -> np.ndarray:
        """``beta = g(q) - C^T(q, dq) dq`` (N·m)."""
        return self.terms(q, dq)[1]

    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        """``ddq = M^{-1} (tau - C dq - g)``, eq. (51), closed-form 2x2 inverse (:meth:`accelerations`).

        Not validated (hot path of the plant integrator).
        """
        dd1, dd2 = self.accelerations(q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], tau[..., 0], tau[..., 1], np)
        return np.stack([dd1, dd2], -1)

    def accelerations(self, q1, q2, v1, v2, t1, t2, m=math):
        """Eq. (51) in components, ``(ddq1, ddq2)``; ``m`` is ``math`` (scalars, the plant's RK4 stages) or
        ``numpy`` (arrays, any leading shape)."""
        c2, s2 = m.cos(q2), m.sin(q2)
        m11 = self._a + 2.0 * self._b * c2
        m12 = self._d + self._b * c2
        m22 = self._d
        c0 = self._b * s2
        g2 = self._g2 * m.cos(q1 + q2)
        r1 = t1 + c0 * v2 * (2.0 * v1 + v2) - self._g1 * m.cos(q1) - g2
        r2 = t2 - c0 * v1 * v1 - g2
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def kinetic_energy(self, q, dq) -> np.ndarray:
        """``0.5 dq^T M dq`` (J)."""
        return 0.5 * np.sum(dq * self.momentum(q, dq), axis=-1)

    def potential_energy(self, q) -> np.ndarray:
        """Potential energy whose gradient is ``g(q)`` (J)."""
        q = self._check(q)
        return self._g1 * np.sin(q[..., 0]) + self._g2 * np.sin(q[..., 0] + q[..., 1])


def _urdf_number(where, element, attr, default=None) -> float:
    """The finite number in attribute ``attr`` of a URDF element (``default`` where it may be absent)."""
    text = element.get(attr) if element is not None else None
    if text is None:
        if default is None:
            raise InputError(f"{where}: <{element.tag if element is not None else 'inertial'}> has no {attr}")
        return default
    try:
        x = float(text)
    except ValueError:
        raise InputError(f"{where}: {attr} = {text!r} is not a number") from None
    if not np.isfinite(x):
        raise InputError(f"{where}: {attr} = {text!r} is not finite")
    return x


def check_urdf(path) -> None:
    """Refuse a URDF whose links' inertial elements are not physical, naming the link: a mass that is not a finite
    number >= 0, an inertia with a non-finite element, not positive semi-definite, or whose principal moments break
    the triangle inequality (I1 + I2 >= I3). Pinocchio's URDF parser drops an inertial it cannot read and accepts a
    negative mass, so a model built without this check can be silently wrong."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(f"malformed URDF {path}: not XML ({exc})") from None
    if root.tag != "robot":
        raise InputError(f"malformed URDF {path}: the root element is <{root.tag}>, not <robot>")
    for link in root.iter("link"):
        name = link.get("name", "?")
        inertial = link.find("inertial")
        if inertial is None:
            continue
        where = f"URDF {path}, link {name!r}"
        number = partial(_urdf_number, where)
        mass = number(inertial.find("mass"), "value")
        if mass < 0:
            raise InputError(f"{where}: mass {mass:g} kg is negative")
        el = inertial.find("inertia")
        if el is None:
            continue
        ixx, iyy, izz = (number(el, k, 0.0) for k in ("ixx", "iyy", "izz"))
        ixy, ixz, iyz = (number(el, k, 0.0) for k in ("ixy", "ixz", "iyz"))
        eig = np.linalg.eigvalsh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
        tol = 1e-9 * max(float(np.abs(eig).max()), 1e-300)
        if eig[0] < -tol:
            raise InputError(f"{where}: the inertia is not positive semi-definite (principal moments "
                             f"{np.round(eig, 12).tolist()} kg·m²)")
        if eig[0] + eig[1] < eig[2] - tol:
            raise InputError(f"{where}: the principal moments {np.round(eig, 12).tolist()} kg·m² break the triangle "
                             "inequality I1 + I2 >= I3 (no rigid body has them)")


class URDFModel:
    """The observer's model of any fixed-base robot from a URDF, with Pinocchio.

    ``p = M(q) dq`` (with the reflected rotor inertia, ``armature``, on M's diagonal) and
    ``beta = g(q) - C(q, dq)^T dq`` with Pinocchio's Coriolis matrix (which satisfies
    ``dM/dt = C + C^T``). Signals ``(..., n)``; a leading batch is looped over (Pinocchio
    evaluates one configuration at a time).

    Parameters
    ----------
    urdf : path to a URDF file.
    armature : (n,) kg·m², optional.
    payload : (mass kg, (x, y, z) m in the last link frame), optional point mass.
    gravity : float, m/s² along -z of the base.
    """

    def __init__(self, urdf, armature=None, payload=None, gravity=9.81):
        try:
            import pinocchio as pin
        except ImportError as exc:  # pragma: no cover
            raise ImportError("URDFModel needs Pinocchio: pip install pin") from exc
        from pathlib import Path

        path = Path(urdf)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        check_urdf(path)
        with captured_stderr() as said:  # urdfdom writes its findings to the C stderr, line by line
            try:
                self.model = pin.buildModelFromUrdf(str(path))
            except (ValueError, RuntimeError) as exc:
                raise InputError(f"malformed URDF {path}: {' '.join(str(exc).split())}") from None
        errors = [line.strip() for line in said() if line.lstrip().startswith("Error:")]
        if errors:  # urdfdom reports and drops what it cannot parse; a model without it would be wrong
            raise InputError(f"malformed URDF {path}: urdfdom: {errors[0][len('Error:'):].strip()}")
        if self.model.nq != self.model.nv:
            raise InputError(f"{path}: only revolute/prismatic joints are supported (nq {self.model.nq} != nv "
                             f"{self.model.nv})")
        self.n = self.model.nv
        if self.n < 1:
            raise InputError(f"{path}: the URDF has no moving joint")
        self.urdf = str(path)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self.model.gravity.linear[:] = [0.0, 0.0, -float(gravity)]
        if armature is not None:
            arm = np.broadcast_to(np.asarray(armature, float), (self.n,))
            if np.any(arm < 0) or not np.all(np.isfinite(arm)):
                raise InputError(f"armature must be finite and >= 0, got {armature}")
            self.model.armature[:] = arm  # crba adds it to the diagonal of M
        if payload is not None:
            m, com = payload
            if not m > 0:
                raise InputError(f"payload mass must be > 0, got {m}")
            jid = self.model.njoints - 1
            self.model.inertias[jid] = self.model.inertias[jid] + pin.Inertia(
                float(m), np.asarray(com, float), np.eye(3) * 1e-9)
        self.data = self.model.createData()
        self._pin = pin
        self.params = {"urdf": self.urdf, "n": self.n}
        self._compiled_key = None if payload is not None else (
            self.urdf, tuple(self.joint_names), tuple(float(a) for a in self.model.armature), float(gravity))

    @property
    def codegen_key(self) -> tuple | None:
        """``(urdf, joint_names, armature, gravity)``: what generated code of this model's terms depends on; ``None``
        for a model with a payload (which the URDF alone does not describe)."""
        return self._compiled_key

    def _each(self, fn, *arrays):
        a = arrays[0]
        if len(arrays) == 1 and type(a) is np.ndarray and a.shape == (self.n,) and a.dtype.char == "d" and np.isfinite(
                a).all():  # one float64 sample (a controller's call at every step): straight to the algorithm
            return np.asarray(fn(a))
        arrays = [check_signal(nm, a, self.n) for nm, a in zip(("q", "dq"), arrays, strict=False)]
        shape = arrays[0].shape
        if any(a.shape != shape for a in arrays[1:]):  # else a longer dq would be cut to q's rows without a word
            raise InputError(f"q {shape} and dq {arrays[1].shape} do not match (one sample each per row)")
        if len(shape) == 1:  # one sample (a controller's call at every step)
            return np.asarray(fn(*arrays))
        flat = [a.reshape(-1, self.n) for a in arrays]
        out = np.array([fn(*(f[k] for f in flat)) for k in range(flat[0].shape[0])])
        return out.reshape(shape[:-1] + out.shape[1:])

    def mass_matrix(self, q):
        pin, m, d = self._pin, self.model, self.data

        def M(qk):
            A = pin.crba(m, d, qk)
            return np.triu(A) + np.triu(A, 1).T

        return self._each(M, q)

    def gravity(self, q):
        return self._each(lambda qk: self._pin.computeGeneralizedGravity(self.model, self.data, qk).copy(), q)

    def coriolis_matrix(self, q, dq):
        return self._each(lambda a, b: self._pin.computeCoriolisMatrix(self.model, self.data, a, b).copy(), q, dq)

    def terms(self, q, dq, backend: str = "python"):
        """``(p, beta)`` in one pass, each ``(..., n)``.

        ``backend="c"``: all samples in one compiled call (:mod:`nsomo_cosim.compiled_terms`; built on first use
        for this URDF and cached), equal to the Pinocchio path to 1e-10; not for a model with a payload (the
        compiled terms come from the URDF alone). ``"auto"``: compiled where it applies and a compiler is there.
        """
        check_backend(backend)
        if backend != "python":
            from .fmu.native import available

            usable = self._compiled_key is not None and available()
            if backend == "c" and not usable:
                raise InputError("terms(backend='c') needs a C compiler and a model without a payload; "
                                 "backend='auto' falls back to Pinocchio")
            if usable:
                from .compiled_terms import compiled_terms

                q, dq = check_signal("q", q, self.n), check_signal("dq", dq, self.n)
                if q.shape != dq.shape:  # as the per-sample path: one sample of each per row, never broadcast
                    raise InputError(f"q {q.shape} and dq {dq.shape} do not match (one sample each per row)")
                shape = q.shape
                q2, dq2 = (np.ascontiguousarray(a.reshape(-1, self.n)) for a in (q, dq))
                p, b = compiled_terms(*self._compiled_key)(q2, dq2)
                return p.reshape(shape), b.reshape(shape)
        pin, m, d = self._pin, self.model, self.data

        def both(qk, vk):
            A = pin.crba(m, d, qk)
            M = np.triu(A) + np.triu(A, 1).T
            C = pin.computeCoriolisMatrix(m, d, qk, vk)
            g = pin.computeGeneralizedGravity(m, d, qk)
            return np.stack([M @ vk, g - C.T @ vk])

        out = self._each(both, q, dq)
        return out[..., 0, :], out[..., 1, :]

    def momentum(self, q, dq):
        return self.terms(q, dq)[0]

    def beta(self, q, dq):
        return self.terms(q, dq)[1]

    def placement(self, q, joint_id: int):
        """World rotation (3, 3) and origin (3,) (m) of joint ``joint_id``'s frame (1-based) at ``q``."""
        self._pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        M = self.data.oMi[joint_id]
        return M.rotation.copy(), M.translation.copy()

    def contact_torques(self, q, joint_id: int, points, forces):
        """``tau = J(p)^T F`` (N·m), shape (K, n): world forces ``forces`` (K, 3, N) at world points
        ``points`` (K, 3, m) fixed to the body moved by joint ``joint_id`` (1-based), at ``q``.

        With ``J(p) = Jv - [p - o]x Jw`` (``v_p = v_o + w x (p - o)``, Jacobian in the world-aligned
        frame of joint ``joint_id``), ``J(p)^T F = Jv^T F + Jw^T ((p - o) x F)``.
        """
        pin, m, d = self._pin, self.model, self.data
        pin.computeJointJacobians(m, d, np.asarray(q, float))
        J = pin.getJointJacobian(m, d, joint_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = np.asarray(points, float) - d.oMi[joint_id].translation
        F = np.asarray(forces, float)
        if r.shape == F.shape == (1, 3):  # one force (a plant's step): the wrench (F, r x F) in floats, one product
            (r0, r1, r2), (f0, f1, f2) = r[0].tolist(), F[0].tolist()
            return (np.array([f0, f1, f2, r1 * f2 - r2 * f1, r2 * f0 - r0 * f2, r0 * f1 - r1 * f0]) @ J)[None]
        r0, r1, r2, f0, f1, f2 = r[..., 0], r[..., 1], r[..., 2], F[..., 0], F[..., 1], F[..., 2]
        return np.stack([f0, f1, f2, r1 * f2 - r2 * f1, r2 * f0 - r0 * f2, r0 * f1 - r1 * f0], -1) @ J  # (F, r x F)

    def inverse_dynamics(self, q, dq, ddq):
        """``M ddq + C dq + g`` (N·m), Pinocchio's RNEA (armature included)."""
        pin, m, d = self._pin, self.model, self.data
        q = check_signal("q", q, self.n)
        dq = check_signal("dq", dq, self.n)
        ddq = check_signal("ddq", ddq, self.n)
        if not q.shape == dq.shape == ddq.shape:
            raise InputError(f"q {q.shape}, dq {dq.shape} and ddq {ddq.shape} do not match (one sample each per row)")
        fl = [x.reshape(-1, self.n) for x in (q, dq, ddq)]
        out = np.array([pin.rnea(m, d, fl[0][k], fl[1][k], fl[2][k]) for k in range(fl[0].shape[0])])
        return out.reshape(q.shape)
