"""Joint friction models (the paper's ρ, eq. 2/4) and their least-squares identification.

* ``ViscousCoulomb``: ``tau_f = viscous dq + coulomb sgn(dq) + offset`` (eq. 2: ``B dq`` and
  ``T_k sign(dq)``, plus a constant offset that torque sensors often have).
* ``Sigmoid``: the model of Gaz et al. (2019),
  ``tau_f = phi1/(1+e^{-phi2 (dq+phi3)}) - phi1/(1+e^{-phi2 phi3})``.

Both are vectorised over joints (last axis) and time.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from ._validation import check_finite, check_nonnegative
from .errors import InputError

__all__ = ["ViscousCoulomb", "Sigmoid", "friction_from_dict", "identify_viscous_coulomb"]


@dataclass(frozen=True)
class _FrictionModel:
    """Per-joint coefficient arrays (every field), finite, at least 1-D; ``to_dict`` for files."""

    model: ClassVar[str] = ""
    #: the fields that must be ``>= 0``
    nonnegative: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self):
        for f in fields(self):
            object.__setattr__(self, f.name, np.atleast_1d(check_finite(f"friction.{f.name}", getattr(self, f.name))))
        for name in self.nonnegative:
            check_nonnegative(f"friction.{name}", getattr(self, name))

    def __call__(self, dq):
        """Friction torque (N·m, per joint) at the joint velocity ``dq`` (rad/s, shape ``(..., n)``)."""
        return self._torque(np.asarray(dq, float))

    def to_dict(self):
        return {"model": self.model, **{f.name: getattr(self, f.name).tolist() for f in fields(self)}}


@dataclass(frozen=True)
class ViscousCoulomb(_FrictionModel):
    """``viscous dq + coulomb sgn(dq) + offset`` (N·m): viscous in N·m·s/rad, coulomb >= 0."""

    viscous: np.ndarray
    coulomb: np.ndarray
    offset: np.ndarray
    model: ClassVar[str] = "viscous_coulomb"
    nonnegative: ClassVar[tuple[str, ...]] = ("viscous", "coulomb")

    def _torque(self, dq):
        return self.viscous * dq + self.coulomb * np.sign(dq) + self.offset


@dataclass(frozen=True)
class Sigmoid(_FrictionModel):
    """Gaz et al. (2019): ``phi1 / (1 + exp(-phi2 (dq + phi3))) - phi1 / (1 + exp(-phi2 phi3))`` (N·m),
    shifted so that it is zero at rest."""

    phi1: np.ndarray
    phi2: np.ndarray
    phi3: np.ndarray
    model: ClassVar[str] = "sigmoid"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "_at_zero", self.phi1 / (1 + np.exp(-self.phi2 * self.phi3)))  # once, not per call

    def _torque(self, dq):
        return self.phi1 / (1 + np.exp(-self.phi2 * (dq + self.phi3))) - self._at_zero


def friction_from_dict(d: dict, n: int, where: str = "friction"):
    """Build a friction model from a robot-extras or parameters mapping; checks the structure (an object with
    ``model`` and that model's keys) and the joint count, naming ``where``."""
    if not isinstance(d, dict):
        raise InputError(f"{where} must be a JSON object such as {{\"model\": \"viscous_coulomb\", \"viscous\": [...], "
                         f"\"coulomb\": [...]}}, got {type(d).__name__} {d!r:.60}")
    model = d.get("model")
    keys = {"sigmoid": {"phi1", "phi2", "phi3"}, "viscous_coulomb": {"viscous", "coulomb", "offset"},
            "viscous+coulomb": {"viscous", "coulomb", "offset"}}.get(model)
    if keys is not None:
        unknown = set(d) - keys - {"model", "comment"}
        if unknown:
            raise InputError(f"{where}: unknown key(s) {sorted(unknown)} for model {model!r}; it takes {sorted(keys)}")
        if model == "sigmoid" and not keys <= set(d):
            raise InputError(f"{where}: the sigmoid model needs {sorted(keys - set(d))}")
    if model == "sigmoid":
        f = Sigmoid(d["phi1"], d["phi2"], d["phi3"])
        sizes = {f.phi1.size, f.phi2.size, f.phi3.size}
    elif model in ("viscous_coulomb", "viscous+coulomb"):
        f = ViscousCoulomb(d.get("viscous", 0.0), d.get("coulomb", 0.0), d.get("offset", 0.0))
        sizes = {f.viscous.size, f.coulomb.size, f.offset.size}
    else:
        raise InputError(f"{where}: unknown friction model {model!r}; use 'sigmoid' or 'viscous_coulomb'")
    if not sizes <= {1, n}:
        raise InputError(f"friction parameters have {sorted(sizes)} entries, the robot has {n} joints")
    return f


def identify_viscous_coulomb(dq, residual_torque, dead_band: float = 1e-3) -> ViscousCoulomb:
    """Least-squares fit of ``residual_torque ≈ B dq + T_k sgn(dq) + c`` per joint
    (``residual_torque`` = measured torque minus rigid-body torque, on collision-free data).

    Samples with ``|dq| < dead_band`` are left out of the Coulomb regressor's sign.
    """
    dq = np.asarray(dq, float)
    y = np.asarray(residual_torque, float)
    if dq.shape != y.shape or dq.ndim != 2:
        raise InputError(f"dq and residual torque must both be (N, n), got {dq.shape}, {y.shape}")
    n = dq.shape[1]
    B, T, c = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(n):
        s = np.where(np.abs(dq[:, i]) < dead_band, 0.0, np.sign(dq[:, i]))
        A = np.stack([dq[:, i], s, np.ones_like(s)], 1)
        sol, *_ = np.linalg.lstsq(A, y[:, i], rcond=None)
        B[i], T[i], c[i] = max(sol[0], 0.0), max(sol[1], 0.0), sol[2]
    return ViscousCoulomb(B, T, c)
