"""The observers' parameters: validated, frozen dataclasses (GM eq. 14, SOMO eq. 15, NSOMO eqs. 17-18) and the
paper's Table 1, in a module of their own so that what describes an observer (the FMU's variable table, scenario
files, detector models) needs no observer code. :mod:`nsomo_cosim.observers` re-exports every name."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ._validation import check_joint_vector, check_open_unit, check_positive
from .errors import InputError

__all__ = ["GMParams", "SOMOParams", "NSOMOParams", "PAPER_TABLE1", "QUADRATURES"]


def _positive_gain(name, value):
    arr = check_joint_vector(name, value) if np.ndim(value) <= 1 else np.asarray(value, float)
    check_positive(name, arr)
    return arr


def _unit_gain(name, value):
    arr = check_joint_vector(name, value) if np.ndim(value) <= 1 else np.asarray(value, float)
    check_open_unit(name, arr)
    return arr


def _check_discretization(params):
    d = params.discretization
    if not isinstance(d, str) or d not in params.discretizations:
        raise InputError(f"{params.name.lower()}.discretization must be one of "
                         f"{', '.join(map(repr, params.discretizations))}, got {d!r}")


#: ``quadrature`` -> (weight of ``tau_k``, weight of ``beta_k + rho_k``) in the step's sample-k part
QUADRATURES = {"rectangle": (1.0, 1.0), "held-torque": (1.0, 0.5), "trapezoid": (0.5, 0.5)}


def _check_quadrature(params):
    q = params.quadrature
    if not isinstance(q, str) or q not in QUADRATURES:
        raise InputError(f"{params.name.lower()}.quadrature must be one of {', '.join(map(repr, QUADRATURES))}, "
                         f"got {q!r}")
    if getattr(params, "discretization", None) == "tustin" and q != "rectangle":
        raise InputError(f"gm.quadrature: discretization 'tustin' is trapezoidal in every input already; "
                         f"quadrature must be 'rectangle', got {q!r}")


def _freeze(arr):
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class GMParams:
    """Generalized-momentum observer, eq. (14).

    Parameters
    ----------
    K : float or array_like, shape (n,)
        Observer gain, ``K > 0`` (1/s); the residual is a first-order filter
        ``r/tau_ext = K/(s + K)`` of bandwidth ``K`` rad/s.
    discretization : {"euler", "exact", "tustin"}
        ``"euler"``: eq. (14) by explicit Euler (the paper's; stable for ``h K < 2``).
        ``"exact"``: the zero-order-hold equivalent of ``K/(s + K)``, i.e. Euler with the gain
        ``(1 - exp(-K h))/h``: ``r_{k+1} = e^{-K h} r_k + (1 - e^{-K h}) tau_ext_k`` exactly.
        ``"tustin"``: the trapezoidal rule on the momentum (bilinear ``K/(s + K)``; the residual
        at sample k then also depends on ``tau_k`` and ``beta_k``).
    quadrature : {"rectangle", "held-torque", "trapezoid"}
        How ``tau``, ``beta`` and ``rho`` enter the momentum over a step (see the module docstring):
        ``"rectangle"`` (the paper's), ``"held-torque"`` (an observer at the rate the torque is held) or
        ``"trapezoid"`` (a log sampled slower than its loop).
    """

    K: object = 7.5
    discretization: str = "euler"
    quadrature: str = "rectangle"
    name: ClassVar[str] = "GM"
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "exact", "tustin")

    def __post_init__(self):
        object.__setattr__(self, "K", _freeze(_positive_gain("gm.K", self.K)))
        _check_discretization(self)
        _check_quadrature(self)


@dataclass(frozen=True)
class SOMOParams:
    """Super-twisting sliding-mode momentum observer, eq. (15).

    Parameters
    ----------
    T : float or array_like, shape (n,)
        Proportional (square-root) gain, ``T > 0`` (N·m / (N·m·s)^(1/2)).
    Q : float or array_like, shape (n,)
        Integral gain, ``Q > 0`` (N·m/s): the largest rate of change of ``sigma``.
    residual : {"sigma", "full"}
        ``"sigma"`` (paper: ``sigma ≈ tau_ext``) or ``"full"`` (``u_k``).
    discretization : {"euler", "implicit"}
        ``"euler"``: eq. (15) explicit (the paper's). ``"implicit"``: the super-twisting law
        evaluated at the new error with the set-valued sign resolved exactly (Brogliato, Polyakov
        & Efimov 2020), in closed form; see :class:`SOMO`.
    quadrature : {"rectangle", "held-torque", "trapezoid"}
        How ``tau``, ``beta`` and ``rho`` enter the momentum over a step (see the module docstring):
        ``"rectangle"`` (the paper's), ``"held-torque"`` (an observer at the rate the torque is held) or
        ``"trapezoid"`` (a log sampled slower than its loop).
    """

    T: object = 10.0
    Q: object = 20.0
    residual: str = "sigma"
    discretization: str = "euler"
    quadrature: str = "rectangle"
    name: ClassVar[str] = "SOMO"
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "implicit")

    def __post_init__(self):
        _check_discretization(self)
        _check_quadrature(self)
        object.__setattr__(self, "T", _freeze(_positive_gain("somo.T", self.T)))
        object.__setattr__(self, "Q", _freeze(_positive_gain("somo.Q", self.Q)))
        if self.residual not in ("sigma", "full"):
            raise InputError(f"somo.residual must be 'sigma' or 'full', got {self.residual!r}")


@dataclass(frozen=True)
class NSOMOParams:
    """Novel sliding-mode momentum observer built on the NRL, eqs. (17)-(18).

    Parameters
    ----------
    k : float or array_like, shape (n,)
        Gain, ``k > 0``; the NRL gain varies in ``[k, k/mu]``.
    mu : float or array_like
        ``0 < mu < 1``.
    alpha : float or array_like
        ``alpha > 0`` (1/(N·m·s)).
    beta : float or array_like
        ``0 < beta < 1``.
    k2 : float or array_like, default 1
        Weight of the ``|p_tilde|^(1+beta)`` term; eq. (18) is ``k2 = 1``.
    discretization : {"euler", "implicit", "exact"}
        ``"euler"``: eq. (18) explicit (the paper's). ``"implicit"``: the NRL evaluated at the new
        error, solved per joint from a monotone scalar equation. ``"exact"``: the NRL's own flow over the
        step (the error moved by the continuous law for ``h`` seconds); see :class:`NSOMO`.
    quadrature : {"rectangle", "held-torque", "trapezoid"}
        How ``tau``, ``beta`` and ``rho`` enter the momentum over a step (see the module docstring):
        ``"rectangle"`` (the paper's), ``"held-torque"`` (an observer at the rate the torque is held) or
        ``"trapezoid"`` (a log sampled slower than its loop).
    """

    k: object = 15.0
    mu: object = 0.6
    alpha: object = 10.0
    beta: object = 0.4
    k2: object = 1.0
    discretization: str = "euler"
    quadrature: str = "rectangle"
    name: ClassVar[str] = "NSOMO"
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "implicit", "exact")

    def __post_init__(self):
        _check_discretization(self)
        _check_quadrature(self)
        for fname in ("k", "alpha", "k2"):
            val = _positive_gain(f"nsomo.{fname}", getattr(self, fname))
            object.__setattr__(self, fname, _freeze(val))
        for fname in ("mu", "beta"):
            val = _unit_gain(f"nsomo.{fname}", getattr(self, fname))
            object.__setattr__(self, fname, _freeze(val))


#: The paper's Table 1 parameters.
PAPER_TABLE1 = {
    "GM": GMParams(K=7.5),
    "SOMO": SOMOParams(T=10.0, Q=20.0),
    "NSOMO": NSOMOParams(k=15.0, mu=0.6, alpha=10.0, beta=0.4, k2=1.0),
}
