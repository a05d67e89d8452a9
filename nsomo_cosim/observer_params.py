"""The observers' parameters: validated, frozen dataclasses (GM eq. 14, SOMO eq. 15, NSOMO eqs. 17-18) and the
paper's Table 1, in a module of their own so that what describes an observer (the FMU's variable table, scenario
files, detector models) needs no observer code. :mod:`nsomo_cosim.observers` re-exports every name.

**The observer table.** Each parameter class is one row of :data:`OBSERVER_TABLE`: its ``name``, its
``number`` (the FMU's ``observer`` parameter and the C headers' ``OBS_<name>``), its ``discretizations`` and
its ``gains`` (:class:`Gain`: field, unit, rule, description). Everything else is generated from the table:
the registry of :mod:`nsomo_cosim.observers`, the FMU's gain parameters and numbers
(:func:`nsomo_cosim.fmu.spec.observer_spec`), the numbers and the gain layout of the generated
``variables.h`` that the C models compile with, and the gain rows of the whole-log C runs. A new observer is
one row here plus its update code (a :class:`~nsomo_cosim.observers.MomentumObserver` subclass with
``params_type`` set, and its branch of ``fmus/observer/model.c``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ._validation import check_joint_vector, check_open_unit, check_positive
from .errors import InputError
from .reaching_laws import NRL_TABLE_MIN_BETA

__all__ = ["GMParams", "SOMOParams", "NSOMOParams", "PAPER_TABLE1", "QUADRATURES", "Gain", "OBSERVER_TABLE",
           "DISCRETIZATION_NUMBER", "QUADRATURE_NUMBER", "GAIN_ROWS", "gain_rows"]


@dataclass(frozen=True)
class Gain:
    """One gain of an observer's row: its field, FMI unit (``None``: none), rule and the FMU's description.

    ``rule`` is ``"positive"`` (> 0) or ``"open_unit"`` (in (0, 1)); the parameter class checks it, and the
    FMU checks the same rule on every value set."""

    field: str
    unit: str | None
    rule: str
    description: str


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


def _check_gains(params):
    """Every gain of the row, by its rule, frozen (a float or an array per joint or a batch of them)."""
    check = {"positive": _positive_gain, "open_unit": _unit_gain}
    for g in params.gains:
        val = check[g.rule](f"{params.name.lower()}.{g.field}", getattr(params, g.field))
        object.__setattr__(params, g.field, _freeze(val))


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
    number: ClassVar[int] = 1
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "exact", "tustin")
    gains: ClassVar[tuple[Gain, ...]] = (Gain("K", "1/s", "positive", "GM gain, eq. (14)"),)

    def __post_init__(self):
        _check_gains(self)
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
    number: ClassVar[int] = 2
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "implicit")
    gains: ClassVar[tuple[Gain, ...]] = (Gain("T", None, "positive", "SOMO square-root gain, eq. (15)"),
                                         Gain("Q", "N.m/s", "positive", "SOMO integral gain, eq. (15)"))

    def __post_init__(self):
        _check_discretization(self)
        _check_quadrature(self)
        _check_gains(self)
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
    number: ClassVar[int] = 3
    discretizations: ClassVar[tuple[str, ...]] = ("euler", "implicit", "exact")
    gains: ClassVar[tuple[Gain, ...]] = (Gain("k", None, "positive", "NRL gain k, eq. (17)"),
                                         Gain("k2", None, "positive", "NRL far-field weight k2 (eq. 18: 1)"),
                                         Gain("mu", None, "open_unit", "NRL mu in (0, 1)"),
                                         Gain("alpha", "1/(N.m.s)", "positive", "NRL alpha > 0"),
                                         Gain("beta", None, "open_unit", "NRL beta in (0, 1)"))

    def __post_init__(self):
        _check_discretization(self)
        _check_quadrature(self)
        _check_gains(self)
        if self.discretization == "exact" and np.any(np.asarray(self.beta) < NRL_TABLE_MIN_BETA):
            raise InputError(f"NSOMO discretization 'exact' needs beta >= {NRL_TABLE_MIN_BETA} (its tabulated "
                             f"reaching time holds 1e-9 there), got beta = {self.beta}; use 'implicit'")


#: The paper's Table 1 parameters.
PAPER_TABLE1 = {
    "GM": GMParams(K=7.5),
    "SOMO": SOMOParams(T=10.0, Q=20.0),
    "NSOMO": NSOMOParams(k=15.0, mu=0.6, alpha=10.0, beta=0.4, k2=1.0),
}

#: The observer table, one row (parameter class) per observer in the paper's order; see the module docstring.
OBSERVER_TABLE: tuple[type, ...] = (GMParams, SOMOParams, NSOMOParams)

#: ``discretization`` -> the FMU's number (``DISC_<NAME>`` in the generated C header)
DISCRETIZATION_NUMBER = {"euler": 0, "implicit": 1, "exact": 2, "tustin": 3}

#: ``quadrature`` -> the FMU's number (``QUAD_<NAME>``), the order of :data:`QUADRATURES`
QUADRATURE_NUMBER = {q: i for i, q in enumerate(QUADRATURES)}

def gain_rows(table: tuple[type, ...]) -> tuple[tuple[str, str], ...]:
    """The gain layout of the compiled update's per-instance gain rows: ``(observer, field)``, row by row."""
    return tuple((row.name, g.field) for row in table for g in row.gains)


#: the gain layout of :data:`OBSERVER_TABLE`
GAIN_ROWS: tuple[tuple[str, str], ...] = gain_rows(OBSERVER_TABLE)


def _check_table():
    numbers = [row.number for row in OBSERVER_TABLE]
    if len(set(numbers)) != len(numbers) or min(numbers) < 1:
        raise RuntimeError(f"observer numbers must be distinct and >= 1, got {numbers}")
    for row in OBSERVER_TABLE:
        unknown = set(row.discretizations) - set(DISCRETIZATION_NUMBER)
        if unknown or {g.rule for g in row.gains} - {"positive", "open_unit"}:
            raise RuntimeError(f"{row.name}: unknown discretisation or gain rule in its row")


_check_table()
