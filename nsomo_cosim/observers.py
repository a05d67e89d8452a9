"""Momentum observers of the external joint torque: GM, SOMO and NSOMO.

All three share one discrete-time form, explicit Euler at the step ``h``
(fixed, or the actual step of an irregular log). With
``beta = g(q) - C(q, dq)^T dq`` and ``p = M(q) dq`` (De Luca's convention,
so that eq. (13) reads ``dp/dt = tau - beta + tau_ext``), at sample ``k``::

    p_tilde_k = p_k - p_hat_k
    r_k       = residual of the observer            (the estimate of tau_ext)
    p_hat_{k+1} = p_hat_k + h_k * (tau_k - rho_k - beta_k + u_k)

with the correction ``u_k`` and residual ``r_k`` per observer:

======  ===============================================  ==========================
GM      ``u_k = K p_tilde_k``                  eq. (14)  ``r_k = u_k``
SOMO    ``u_k = T |p_tilde_k|^(1/2) sgn(p_tilde_k) + sigma_k``  ``r_k = sigma_k`` (or
        ``sigma_{k+1} = sigma_k + h_k Q sgn(p_tilde_k)`` eq. (15)  ``u_k`` with
                                                                  ``residual="full"``)
NSOMO   ``u_k = -nrl(p_tilde_k)`` (eq. (17) with S = p_tilde)     ``r_k = u_k``
        eq. (18) is ``k2 = 1``
======  ===============================================  ==========================

The inputs' quadrature over the step (``quadrature``, every observer and discretisation; GM
``"tustin"`` is trapezoidal in all its inputs already and takes only the default):

* ``"rectangle"`` (default, the paper's): ``tau_k - rho_k - beta_k`` held over the step, as above;
* ``"held-torque"``: ``h_k (tau_k - (rho_k + beta_k + rho_{k+1} + beta_{k+1})/2)``: the torque held
  (zero-order hold, as a drive holds the command over its control period) and ``beta``, ``rho``
  (functions of the evolving state) by the trapezoid. Exact to ``O(h^3)`` per step for an observer
  running at the rate its torque command is held; on the 2-DOF loop at 1 kHz it removes the
  ``(h/2) d(beta)/dt`` floor every observer otherwise shares (see docs/discretization.md);
* ``"trapezoid"``: ``tau`` by the trapezoid too, for a log sampled slower than the loop that held it.

The ``k+1`` terms are known only at sample ``k+1``: ``advance`` adds the sample-``k`` part and
``residual`` the rest, with the step that led to the sample, before forming ``p_tilde_{k+1}``.

Initialisation: ``p_hat_0 = p_0`` (the first measured momentum), ``sigma_0 = 0``,
and ``sgn(0) = 0``. The residual at sample ``k`` therefore uses only inputs up
to sample ``k`` and ``r_0 = 0`` for GM and NSOMO. ``rho`` is an optional known
internal disturbance (e.g. friction compensation, the paper's ρ), zero by default.
The C implementation in ``fmus/`` follows this exact update to round-off.

Shapes: every signal is ``(..., n)``: joints last, any leading batch axes.
Gains are scalars or per-joint vectors of shape ``(n,)``, or, to sweep
parameters in one batch, arrays broadcastable to the batch shape ``(..., n)``.

Interpretation notes (the paper is silent or ambiguous):

* The paper writes ``G(q_dot)`` in eqs. (14) and (18); it is ``G(q)``.
* For SOMO the paper states ``sigma ≈ tau_ext`` (below eq. 15); that is the
  default residual. Adding the ``T`` term (``residual="full"``) gives the full
  correction ``u_k``, which is noisier but has no integrator lag.
* ``T`` and ``Q`` are matrices in the paper; here they are diagonal (per joint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from ._validation import (
    check_backend,
    check_increasing,
    check_positive,
    check_signal,
)
from .errors import InputError, InputTypeError
from .observer_params import OBSERVER_TABLE, PAPER_TABLE1, QUADRATURES, GMParams, NSOMOParams, SOMOParams
from .reaching_laws import nrl_exact, nrl_implicit

__all__ = [
    "GMParams",
    "SOMOParams",
    "NSOMOParams",
    "MomentumObserver",
    "GM",
    "SOMO",
    "NSOMO",
    "make_observer",
    "observer_from_params",
    "run_observer",
    "PAPER_TABLE1",
    "PARAMS",
    "QUADRATURES",
    "OBSERVERS",
    "params_to_dict",
]


@dataclass
class MomentumObserver:
    """Common discrete-time momentum observer (see the module docstring).

    Use :meth:`reset` with the first momentum, then :meth:`step` once per
    sample, or :meth:`residual` and :meth:`advance` separately (the block
    contract of :mod:`nsomo_cosim.blocks`: evaluate the output at ``t_k``,
    then advance to ``t_{k+1}``).

    The discretisations other than ``"euler"`` need the step at the time of the output, before
    :meth:`advance` is told it: they use the step ``h_{k-1}`` that led to sample ``k`` (the same
    on a fixed-rate loop, where the scheme is then exactly the one named). Before the first
    step ``p_tilde_0 = 0`` and every correction is 0, as for ``"euler"``.

    Parameters
    ----------
    params : GMParams, SOMOParams or NSOMOParams
    n : int
        Number of joints.
    """

    params: object
    n: int
    #: the row of the observer table (a parameter class) whose update the class implements; the registry
    #: (:data:`PARAMS`, :func:`make_observer`) is this module's classes that set it
    params_type: ClassVar[type | None] = None
    p_hat: np.ndarray | None = field(default=None, init=False, repr=False)
    sigma: np.ndarray | None = field(default=None, init=False, repr=False)
    _u: np.ndarray | None = field(default=None, init=False, repr=False)
    _ptilde: np.ndarray | None = field(default=None, init=False, repr=False)
    _h: float | None = field(default=None, init=False, repr=False)  # the last step taken (s)
    #: the estimate before the correction is ``p_hat`` itself (False: a quadrature other than the rectangle, or
    #: GM tustin; see ``_prior``)
    _plain: bool = field(default=True, init=False, repr=False)

    def __post_init__(self):
        q = getattr(self.params, "quadrature", "rectangle")
        # weights of tau_k, of beta_k + rho_k and of u_k in a step's sample-k part; the rest of each is added at
        # sample k+1 (inputs, in _prior) or at sample k's own correction (u, in _corrected: GM tustin only)
        self._wt, self._wb = QUADRATURES[q]
        self._wu = 1.0
        self._plain = q == "rectangle"
        self._needs = f"quadrature {q!r}"  # what makes the output need the sample's inputs, for the message
        if not isinstance(self.n, int | np.integer) or self.n < 1:
            raise InputError(f"n (number of joints) must be a positive integer, got {self.n!r}")
        for fname in getattr(self.params, "__dataclass_fields__", {}):
            val = getattr(self.params, fname)
            if isinstance(val, np.ndarray) and val.ndim >= 1 and val.shape[-1] not in (1, self.n):
                raise InputError(
                    f"{self.params.name.lower()}.{fname} has {val.shape[-1]} entries "
                    f"but the observer has n = {self.n} joints"
                )

    @property
    def name(self) -> str:
        return self.params.name

    @property
    def discretization(self) -> str:
        return self.params.discretization

    @property
    def output_needs_inputs(self) -> bool:
        """Whether ``r_k`` depends on ``tau_k``, ``beta_k`` and ``rho_k`` as well as ``p_k`` (a quadrature other
        than ``"rectangle"``, or GM ``"tustin"``): then :meth:`residual` must be given them."""
        return not self._plain

    # --- state -----------------------------------------------------------------
    def reset(self, p0):
        """Initialise with the first measured momentum ``p0`` (shape ``(..., n)``)."""
        p0 = check_signal("p", p0, self.n)
        self.p_hat = np.array(p0, dtype=float, copy=True)
        self.sigma = np.zeros_like(self.p_hat)
        self._u = None
        self._h = None
        return self

    @property
    def initialised(self) -> bool:
        return self.p_hat is not None

    # --- the update ---------------------------------------------------------------
    def _correction(self, ptilde):
        """Return ``(u_k, r_k)`` for the momentum error ``ptilde``."""
        raise NotImplementedError

    def _prior(self, tau, beta, rho):
        """The momentum estimate ``p_hat_k`` before this sample's correction: ``p_hat`` plus the sample-k part of
        the last step's quadrature (kept as ``_p_k``, where the next step starts)."""
        if self._h is None:
            self._p_k = self.p_hat
            return self.p_hat
        if tau is None or beta is None:
            raise InputError(f"{self.name} {self._needs}: residual(p, tau, beta[, rho]) needs this sample's tau and "
                             "beta")
        self._p_k = self.p_hat + self._h * _weighted(tau, beta, rho, 1.0 - self._wt, 1.0 - self._wb)
        return self._p_k

    def residual(self, p, tau=None, beta=None, rho=None):
        """Residual ``r_k`` (N·m) for the momentum ``p_k``, without advancing.

        ``tau``, ``beta`` and ``rho`` at the same sample are needed only by GM ``"tustin"`` (its
        output depends on them directly). Initialises ``p_hat = p`` on the first call if
        :meth:`reset` was not called.
        """
        if not self.initialised:
            self.reset(p)
        if not isinstance(p, np.ndarray) or p.dtype != np.float64:
            p = np.asarray(p, dtype=float)
        if p.shape[-1:] != (self.n,):
            raise InputError(f"signal p must have shape (..., {self.n}), got {p.shape}")
        ptilde = p - (self.p_hat if self._plain else self._prior(tau, beta, rho))
        u, r = self._correction(ptilde)
        if not math.isfinite(u.sum()):  # one reduction: the sum is finite iff every entry is
            raise InputError(
                f"{self.name}: signal p contains NaN or inf (or the state diverged); "
                "no step was taken"
            )
        self._ptilde, self._u = ptilde, u
        if not self._plain:
            self._corrected(u)
        return r

    def _corrected(self, u):
        """After the correction: the part ``(1 - wu) h u_k`` of the step that led here (GM tustin's trapezoid)."""
        if self._wu != 1.0 and self._h is not None:
            self._p_k = self._p_k + ((1.0 - self._wu) * self._h) * u

    def advance(self, tau, beta, h, rho=None):
        """Advance ``p_hat`` (and ``sigma``) from sample k to k+1.

        Uses the correction computed by the last :meth:`residual` call.

        Parameters
        ----------
        tau : array_like, (..., n)
            Joint torque at sample k (N·m).
        beta : array_like, (..., n)
            ``g(q) - C^T(q, dq) dq`` at sample k (N·m).
        h : float
            Step to the next sample (s), ``> 0``.
        rho : array_like, (..., n), optional
            Known internal disturbance to compensate (N·m).
        """
        if self._u is None:
            raise RuntimeError(f"{self.name}: call residual(p_k) before advance()")
        if not (h > 0 and math.isfinite(h)):
            raise InputError(f"step h must be a finite number > 0, got {h!r}")
        rate = tau - beta + self._u if isinstance(tau, np.ndarray) and isinstance(beta, np.ndarray) else (
            np.asarray(tau, dtype=float) - np.asarray(beta, dtype=float) + self._u)
        if rho is not None:
            rate = rate - np.asarray(rho, dtype=float)
        if rate.shape != self._u.shape or not math.isfinite(rate.sum()):
            _explain_bad("tau", tau, self.n)
            _explain_bad("beta", beta, self.n)
            if rho is not None:
                _explain_bad("rho", rho, self.n)
            if rate.shape == self._u.shape:  # each input finite, their sum not: it overflowed
                raise InputError(f"{self.name}: tau - beta + the correction overflows (largest |tau| "
                                 f"{np.max(np.abs(tau)):.3g} N·m); no step was taken")
            raise InputError(f"{self.name}: inputs have incompatible shapes {rate.shape}")
        # eq. (14)/(15)/(18), explicit Euler (another quadrature, GM tustin: from the estimate at sample k)
        self.p_hat = self.p_hat + h * rate if self._plain else self._advance_momentum(tau, beta, rho, rate, h)
        self._advance_extra(h)
        self._h = h
        self._u = None

    def _advance_momentum(self, tau, beta, rho, rate, h):
        """``p_hat_k`` plus the sample-k part of the step's quadrature (the rest is added by :meth:`_prior`)."""
        return self._p_k + h * (_weighted(tau, beta, rho, self._wt, self._wb) + self._wu * self._u)

    def _advance_extra(self, h):
        pass

    def step(self, tau, p, beta, h, rho=None):
        """``r_k = residual(p_k)`` then ``advance(tau_k, beta_k, h)``; returns ``r_k``."""
        r = self.residual(p, tau, beta, rho)
        self.advance(tau, beta, h, rho)
        return r


def _explain_bad(name, value, n):
    check_signal(name, value, n)


def _weighted(tau, beta, rho, wt, wb):
    """``wt tau - wb beta - wb rho`` (``rho`` None: no term): the inputs' share of a step's quadrature."""
    w = wt * np.asarray(tau, dtype=float) - wb * np.asarray(beta, dtype=float)
    return w if rho is None else w - wb * np.asarray(rho, dtype=float)


class GM(MomentumObserver):
    """Generalized momentum observer, eq. (14): ``r = K (p - p_hat)``.

    The error ``e = p - p_hat`` of a plant whose momentum integrates ``tau - beta + tau_ext``
    over a zero-order-held step obeys, per discretisation (``E = exp(-K h)``):

    * ``"euler"``:  ``e+ = (1 - K h) e + h tau_ext``, ``r = K e`` (stable for ``K h < 2``; the pole
      ``1 - K h`` is not ``E``, so the bandwidth is off by ``ln(1 - K h)/(-K h)``);
    * ``"exact"``:  ``r = ((1 - E)/h) e``, hence ``r+ = E r + (1 - E) tau_ext``: ``K/(s + K)`` sampled
      with a zero-order hold, exactly;
    * ``"tustin"``: ``p_hat_k = p_hat_{k-1} + (h/2)(w_{k-1} + u_{k-1} + w_k + u_k)`` with
      ``w = tau - beta - rho`` and ``u_k = K (p_k - p_hat_k)``, solved for ``u_k`` (linear):
      ``u_k = K (p_k - P_k)/(1 + K h/2)``, ``P_k`` the known part. On a trapezoidal momentum this
      is the bilinear transform of ``K/(s + K)``.
    """

    params_type: ClassVar[type] = GMParams

    def __init__(self, params: GMParams | None = None, n: int = 2):
        super().__init__(params or GMParams(), n)
        self._kind = self.params.discretization
        if self._kind == "tustin":  # the trapezoid on every input and on u (its quadrature is the rectangle)
            self._wt = self._wb = self._wu = 0.5
            self._plain = False
            self._needs = "'tustin'"

    def _correction(self, ptilde):
        K, h = self.params.K, self._h
        if self._kind == "euler" or h is None:
            u = K * ptilde
        elif self._kind == "exact":
            u = (-np.expm1(-K * h) / h) * ptilde
        else:
            u = (K / (1.0 + 0.5 * h * K)) * ptilde
        return u, u


class SOMO(MomentumObserver):
    """Super-twisting sliding-mode momentum observer, eq. (15).

    ``"implicit"`` (Brogliato, Polyakov & Efimov 2020): with ``h`` the step, the new error
    ``e+ = p_tilde - h u`` and ``sigma+ = sigma + h Q s`` satisfy ``u = T |e+|^(1/2) s + sigma+``
    with ``s`` in the set-valued ``Sgn(e+)`` (``[-1, 1]`` at 0). With ``w = p_tilde - h sigma``:
    if ``|w| <= h^2 Q`` then ``e+ = 0`` and ``s = w/(h^2 Q)`` (the sliding set is reached and held),
    else ``s = sgn w`` and ``x = |e+|^(1/2)`` is the positive root of ``x^2 + h T x = |w| - h^2 Q``.
    The residual is then ``sigma+`` (or ``u`` with ``residual="full"``): with a constant
    ``tau_ext`` and no noise ``sigma`` equals it exactly once the sliding set is reached.
    """

    params_type: ClassVar[type] = SOMOParams

    def __init__(self, params: SOMOParams | None = None, n: int = 2):
        super().__init__(params or SOMOParams(), n)
        self._implicit = self.params.discretization == "implicit"

    def _correction(self, ptilde):
        T, Q, h = self.params.T, self.params.Q, self._h
        if not self._implicit or h is None:
            s = np.sign(ptilde)
            self._sigma_next = None
            self._sgn = s
            u = T * np.sqrt(np.abs(ptilde)) * s + self.sigma
            r = self.sigma.copy() if self.params.residual == "sigma" else u
            return u, r
        w = ptilde - h * self.sigma
        room = h * h * Q
        excess = np.abs(w) - room
        inside = excess <= 0.0
        s = np.where(inside, w / room, np.sign(w))
        ex = np.maximum(excess, 0.0)
        x = 2.0 * ex / (h * T + np.sqrt((h * T) ** 2 + 4.0 * ex))  # root of x^2 + hT x = ex, no cancellation
        sigma_next = self.sigma + h * Q * s
        u = T * x * s + sigma_next
        self._sigma_next = sigma_next
        r = sigma_next.copy() if self.params.residual == "sigma" else u
        return u, r

    def _advance_extra(self, h):
        if self._sigma_next is not None:
            self.sigma = self._sigma_next
        else:
            self.sigma = self.sigma + h * self.params.Q * self._sgn  # eq. (15)


class NSOMO(MomentumObserver):
    """Novel sliding-mode momentum observer, eq. (18), with general ``k2`` (eq. 17).

    ``"implicit"``: the NRL evaluated at the new error, ``u = phi(e+) sgn e+`` with
    ``e+ = p_tilde - h u``; since ``phi`` (``-nrl`` on ``|e| >= 0``) is positive and increasing,
    ``|e+| + h phi(|e+|) = |p_tilde|`` has exactly one root in ``[0, |p_tilde|]`` and ``e+`` keeps the
    sign of ``p_tilde``: no overshoot, hence no period-2 orbit. Solved by
    :func:`nsomo_cosim.reaching_laws.nrl_implicit` (safeguarded Newton in ``ln |e+|``).

    ``"exact"``: ``|e+| = Phi_h(|p_tilde|)``, the flow of ``de/dt = -phi(e) sgn e`` over the step (the law's
    reaching time ``T`` drops by ``h``: ``T(|p_tilde|) - T(|e+|) = h``, or ``e+ = 0`` once ``T(|p_tilde|) <= h``),
    ``u = (p_tilde - e+)/h``: the mean correction over the step. Like the implicit update it never overshoots
    (no period-2 orbit), and like the continuous observer it answers a step in the continuous law's time,
    where backward Euler is slower (:func:`nsomo_cosim.reaching_laws.nrl_exact`; docs/discretization.md).
    """

    params_type: ClassVar[type] = NSOMOParams

    def __init__(self, params: NSOMOParams | None = None, n: int = 2):
        super().__init__(params or NSOMOParams(), n)
        P = self.params
        # constants of eq. (17), precomputed for the hot path: u = g(|x|) |x|^(1-beta) (1 + k2 |x|^(2 beta)) sgn x
        self._c = (P.k, P.mu, 1.0 - P.mu, -P.alpha, 1.0 - P.beta, 2.0 * P.beta, P.k2)
        self._implicit = P.discretization != "euler"
        self._warm = self._warm_h = None  # the implicit update's warm start (reaching_laws.nrl_implicit)

    def reset(self, p0):
        super().reset(p0)
        self._warm = self._warm_h = None
        return self

    def _correction(self, ptilde):
        if self._implicit and self._h is not None:
            P = self.params
            if P.discretization == "exact":
                _, phi, _ = nrl_exact(np.abs(ptilde), self._h, P.k, P.mu, P.alpha, P.beta, P.k2)
            else:
                if self._warm_h != self._h or self._warm.shape[1:] != np.shape(ptilde):
                    self._warm, self._warm_h = np.zeros((3,) + np.shape(ptilde)), self._h  # as model.c's ST_W*
                _, phi, _ = nrl_implicit(np.abs(ptilde), self._h, P.k, P.mu, P.alpha, P.beta, P.k2, warm=self._warm)
            u = phi * np.sign(ptilde)
            return u, u
        k, mu, omu, nal, e1, e2, k2 = self._c
        a = np.abs(ptilde)
        low = a**e1
        u = (k / (mu + omu * np.exp(nal * a))) * (low + k2 * (low * a**e2)) * np.sign(ptilde)
        return u, u


def _registry() -> dict:
    """The observer table's rows with their update classes: every row needs one subclass naming it."""
    updates = {}
    todo = list(MomentumObserver.__subclasses__())
    while todo:
        cls = todo.pop()
        todo += cls.__subclasses__()
        if "params_type" in vars(cls) and cls.__module__ == __name__:
            updates[cls.params_type] = cls
    missing = [row.name for row in OBSERVER_TABLE if row not in updates]
    if missing:
        raise RuntimeError(f"observer table rows without an update class: {missing}")
    return {row.name: (updates[row], row) for row in OBSERVER_TABLE}


_CLASSES = _registry()
#: the observers by name, in the paper's order, and their parameter dataclasses (the observer table's rows)
PARAMS = {k: pcls for k, (_, pcls) in _CLASSES.items()}
OBSERVERS = tuple(PARAMS)
#: the classes whose update the compiled code (the FMU's model.c) implements: the table's
_COMPILED = tuple(cls for cls, _ in _CLASSES.values())


def params_to_dict(params) -> dict:
    """A parameter dataclass as plain JSON/TOML values (arrays as lists), e.g. for a result's config."""
    return {f.name: (np.asarray(getattr(params, f.name)).tolist() if not isinstance(getattr(params, f.name), str)
                     else getattr(params, f.name)) for f in fields(params)}


def make_observer(kind: str, n: int, **params) -> MomentumObserver:
    """Build an observer by name (``"GM"``, ``"SOMO"``, ``"NSOMO"``, case-insensitive)."""
    key = str(kind).upper()
    if key not in _CLASSES:
        raise InputError(f"unknown observer {kind!r}; choose one of {sorted(_CLASSES)}")
    cls, pcls = _CLASSES[key]
    try:
        p = pcls(**params)
    except TypeError as exc:
        raise InputTypeError(f"bad parameters for {key}: {exc}") from exc
    return cls(p, n)


def observer_from_params(params, n: int) -> MomentumObserver:
    """Build the observer that a ``GMParams``/``SOMOParams``/``NSOMOParams`` describes."""
    for cls, pcls in _CLASSES.values():
        if isinstance(params, pcls):
            return cls(params, n)
    raise InputTypeError(f"not observer parameters: {params!r}")


def run_observer(observer: MomentumObserver, t, tau, p, beta, rho=None, max_step: float | None = None,
                 report: list | None = None, backend: str = "python") -> np.ndarray:
    """Run an observer over a whole recorded series.

    Parameters
    ----------
    observer : MomentumObserver
        Reset here with ``p[0]``.
    t : array_like, shape (N,)
        Strictly increasing sample times (s); the actual step ``t[k+1]-t[k]``
        is used, so irregular logs are handled.
    tau, p, beta : array_like, shape (N, ..., n)
    rho : array_like, shape (N, ..., n), optional
    max_step : float, optional
        Longest step (s) taken in one update. A gap longer than this (dropped samples) is crossed in
        ``ceil(gap / max_step)`` equal sub-steps, with ``tau``, ``beta`` and ``rho`` held (zero-order
        hold) and the momentum ``p`` interpolated linearly between the two samples, so an explicit
        update never takes one step the gains were not chosen for. Default: no sub-stepping.
    report : list, optional
        Gets one line appended describing the gaps that were sub-stepped, if any.
    backend : {"python", "c", "auto"}
        ``"c"``: the whole series (and every batch member) runs inside the FMU's compiled update
        (:mod:`nsomo_cosim.fmu.native`, built on first use and cached), equal to ``"python"`` to
        round-off; ``observer`` is then not advanced (its state stays as :meth:`~MomentumObserver.reset`
        left it), and an explicit step beyond the update's stability bound is refused as the FMU refuses
        it. Without a C compiler ``"c"`` raises ``FileNotFoundError``; ``"auto"`` then uses Python.
        A subclass of GM, SOMO or NSOMO is not the compiled update: ``"auto"`` runs it in Python and
        ``"c"`` refuses it.

    Returns
    -------
    r : ndarray, shape (N, ..., n)
        Residuals ``r_k`` (N·m), at the samples only.

    Examples
    --------
    GM (eq. 14, K = 50 1/s, explicit) on a momentum that a constant external torque of 2 N·m builds from t = 1 s,
    with an exact model (``tau = beta = 0``): after the step the residual is ``2 (1 - (1 - h K)^k)``.

    >>> import numpy as np
    >>> h = 1e-3
    >>> t = h * np.arange(2001)
    >>> p = (2.0 * np.where(t >= 1.0, t - 1.0, 0.0))[:, None]
    >>> r = run_observer(make_observer("GM", 1, K=50.0), t, np.zeros_like(p), p, np.zeros_like(p))
    >>> round(float(r[1100, 0]), 4), round(2 * (1 - (1 - h * 50.0) ** 100), 4)
    (1.9882, 1.9882)
    """
    t = np.asarray(t, dtype=float)
    n = observer.n
    tau = check_signal("tau", tau, n)
    p = check_signal("p", p, n)
    beta = check_signal("beta", beta, n)
    if t.ndim != 1 or t.shape[0] != p.shape[0] or tau.shape != p.shape or beta.shape != p.shape:
        raise InputError(
            f"shapes do not match: t {t.shape}, tau {tau.shape}, p {p.shape}, beta {beta.shape}"
        )
    dt = check_increasing(t)
    if rho is not None:
        rho = check_signal("rho", rho, n)
    if max_step is not None:
        check_positive("max_step", max_step)
    subs = np.ones(dt.shape, int) if max_step is None else np.ceil(dt / max_step - 1e-9).astype(int)
    if report is not None and np.any(subs > 1):
        gaps = np.nonzero(subs > 1)[0]
        report.append(f"sub-stepped {gaps.size} gap(s) longer than {1e3 * max_step:.1f} ms (largest "
                      f"{1e3 * dt[gaps].max():.1f} ms at t = {t[gaps[np.argmax(dt[gaps])]]:.3f} s) in steps of at most "
                      f"{1e3 * max_step:.1f} ms")
    check_backend(backend)
    observer.reset(p[0])
    if backend != "python" and type(observer) not in _COMPILED:  # the C update would not be this subclass's
        if backend == "c":
            raise InputError(f"backend='c' runs the package's own {', '.join(OBSERVERS)}; "
                             f"{type(observer).__name__} is a subclass (use backend='python' or 'auto')")
        backend = "python"
    if backend != "python":
        from .fmu import native

        if backend == "c" and not native.available():
            raise FileNotFoundError("run_observer(backend='c') needs a C compiler (set CC, or install gcc); "
                                    "backend='auto' falls back to Python")
        if native.available():
            return native.run_log(observer.params, dt, subs, tau, p, beta, rho)
    out = np.empty_like(p)
    N = t.shape[0]
    k = 0
    try:
        for k in range(N):
            r_k = None if rho is None else rho[k]
            out[k] = observer.residual(p[k], tau[k], beta[k], r_k)
            if k + 1 < N:
                m = subs[k]
                for i in range(1, m):  # only across gaps: hold the inputs, interpolate the momentum
                    observer.advance(tau[k], beta[k], dt[k] / m, r_k)
                    observer.residual(p[k] + (i / m) * (p[k + 1] - p[k]), tau[k], beta[k], r_k)
                observer.advance(tau[k], beta[k], dt[k] / m, r_k)
    except ValueError as exc:  # name the sample, as the compiled path does
        raise InputError(f"{exc} (at sample {k})") from None
    return out
