"""What stands between a robot's measured joint torque and its rigid-body model: per-joint torque
scale and friction, identified by least squares from collision-free logs of several sessions.

Measured torque on a real arm (motor current times a nominal factor) is not the rigid-body torque:
the factor is off by a per-joint scale, and the drive adds friction that depends on the direction of
motion, on speed and on the load the joint carries. Per joint ``j``, with ``ID_j = (M q̈ + C q̇ + g)_j``
from the URDF (armature and payload included) and ``s = tanh(q̇_j / eps)`` (a smooth sign: at rest the
ideal sgn(q̇) chatters between ±Coulomb on encoder noise)::

    tau_meas_j ≈ a_j ID_j + c_j · phi_j(q, q̇)
    phi_j = [max(q̇_j, 0), min(q̇_j, 0), max(s, 0), min(s, 0), 1, |g_j(q)| s]

(asymmetric viscous and Coulomb friction, an offset, and friction proportional to the gravity load
the joint bears; the load term is kept only on joints whose gravity torque in the identification
data has an RMS of at least ``load_min_nm``, so a joint whose load never varied cannot extrapolate it).
The observers then take ``tau = tau_meas / a`` and the known internal disturbance (the paper's ρ,
eq. 4) ``rho = c · phi / a``; the residual of a perfect model is the external torque.

Session-dependent parts (``calibrate``): friction level and offset change from day to day (and with
the payload); the scale ``a`` and the friction's shape stay. :func:`calibrate_drive_model` re-fits,
per joint, ``tau_meas - a ID ≈ lambda_j (c_j · phi_j without the offset) + o_j`` on a short
collision-free run of the deployment session.

This is our addition to the paper, which assumes the friction model ρ known.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ._validation import check_positive
from .errors import InputError
from .thresholds import fit_independent

__all__ = ["FEATURES", "DriveModel", "drive_features", "identify_drive_model", "calibrate_drive_model",
           "refit_drive_model"]

FEATURES = ("dq+", "dq-", "tanh+", "tanh-", "offset", "|g| tanh")
OFFSET = FEATURES.index("offset")


def drive_features(dq, g, eps: float) -> np.ndarray:
    """``phi(q, q̇)`` of the module docstring, shape ``(N, n, 6)``; ``g`` is the gravity torque (N, n)."""
    dq = np.asarray(dq, float)
    s = np.tanh(dq / eps)
    return np.stack([np.maximum(dq, 0), np.minimum(dq, 0), np.maximum(s, 0), np.minimum(s, 0), np.ones_like(dq),
                     np.abs(np.asarray(g, float)) * s], axis=-1)


@dataclass(frozen=True)
class DriveModel:
    """Identified drive model for ``n`` joints.

    Attributes
    ----------
    scale : (n,) ``a_j`` (measured torque per rigid-body N·m), > 0.
    coef : (n, 6) ``c_j`` (measured-torque units per feature unit).
    eps : float, smooth-sign width (rad/s).
    level : (n,) friction level relative to identification (calibration), default 1.
    offset : (n,) offset added by calibration (measured N·m), default 0.
    fit : dict, per-joint fit quality and provenance.
    """

    scale: np.ndarray
    coef: np.ndarray
    eps: float = 0.02
    level: np.ndarray | None = None
    offset: np.ndarray | None = None
    fit: dict = field(default_factory=dict)

    def __post_init__(self):
        a = np.asarray(self.scale, float)
        c = np.asarray(self.coef, float)
        if a.ndim != 1 or c.shape != (a.size, len(FEATURES)) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(c))):
            raise InputError(f"drive model: scale must be finite (n,) and coef finite (n, {len(FEATURES)}); "
                             f"got {a.shape} and {c.shape}")
        if np.any(a <= 0):
            raise InputError(f"drive model: torque scale must be > 0 on every joint, got {a.tolist()} (a negative "
                             "scale means the torque sign is wrong: fix torque_sign in the extras)")
        check_positive("drive model eps", self.eps)
        n = a.size
        lv = np.ones(n) if self.level is None else np.broadcast_to(np.asarray(self.level, float), (n,)).copy()
        of = np.zeros(n) if self.offset is None else np.broadcast_to(np.asarray(self.offset, float), (n,)).copy()
        if not (np.all(np.isfinite(lv)) and np.all(np.isfinite(of))):
            raise InputError("drive model: level and offset must be finite")
        for k, v in (("scale", a), ("coef", c), ("level", lv), ("offset", of)):
            object.__setattr__(self, k, v)
        object.__setattr__(self, "eps", float(self.eps))

    @property
    def n(self) -> int:
        return self.scale.size

    def measured_friction(self, dq, g) -> np.ndarray:
        """``lambda (c · phi without offset) + c_offset + offset`` in measured-torque units, (N, n)."""
        phi = drive_features(dq, g, self.eps)
        shape = np.delete(self.coef, OFFSET, axis=1)
        f = np.einsum("...jk,jk->...j", np.delete(phi, OFFSET, axis=-1), shape)
        return self.level * f + self.coef[:, OFFSET] + self.offset

    def observer_inputs(self, tau_meas, dq, g):
        """``(tau, rho)`` for the observers (rigid-body N·m): ``tau_meas / a`` and the friction ``/ a``."""
        return np.asarray(tau_meas, float) / self.scale, self.measured_friction(dq, g) / self.scale

    def to_dict(self) -> dict:
        return {"model": "drive", "features": list(FEATURES), "scale": self.scale.tolist(), "coef": self.coef.tolist(),
                "eps": self.eps, "level": self.level.tolist(), "offset": self.offset.tolist(), "fit": self.fit}

    @classmethod
    def from_dict(cls, d: dict, n: int | None = None) -> DriveModel:
        if d.get("model") != "drive" or list(d.get("features", [])) != list(FEATURES):
            raise InputError(f"not a drive model (model {d.get('model')!r}, features {d.get('features')})")
        try:
            m = cls(np.array(d["scale"], float), np.array(d["coef"], float), float(d["eps"]),
                    np.array(d["level"], float), np.array(d["offset"], float), d.get("fit", {}))
        except KeyError as exc:
            raise InputError(f"drive model lacks {exc}") from None
        if n is not None and m.n != n:
            raise InputError(f"the drive model has {m.n} joints, the robot has {n}")
        return m


#: a fitted joint whose single friction term predicts more than this many times the largest torque the joint
#: carried in the data is a fit of cancelling terms, not a friction model: :func:`identify_drive_model` then keeps
#: only its rigid-body scale and offset
REFIT_TERM_FACTOR = 2.0


def _stack(parts):
    return [np.concatenate([np.asarray(p[i], float) for p in parts]) for i in range(len(parts[0]))]


def _scale_standard_error(A, e, col: int) -> float:
    """Standard error of coefficient ``col`` of a least-squares fit with residual ``e``, inflated by the square
    root of the residual's correlation length (lags until its autocorrelation falls below 1/e)."""
    cov = np.linalg.pinv(A.T @ A) * float(e @ e) / max(1, len(e) - A.shape[1])
    ec = e[:8192] - e[:8192].mean()
    spec = np.fft.rfft(ec, 2 * ec.size)
    ac = np.fft.irfft(spec * np.conj(spec))[: ec.size]
    below = np.nonzero(ac < ac[0] / np.e)[0] if ac[0] > 0 else np.array([1])
    lag = int(below[0]) if below.size else ec.size
    return float(np.sqrt(max(cov[col, col], 0.0) * max(lag, 1)))


def identify_drive_model(sessions, eps: float = 0.02, load_min_nm: float = 5.0,
                         collinearity_tol: float = 1e-3, scale_bounds=(0.25, 4.0)) -> DriveModel:
    """Least squares over collision-free samples of any number of sessions.

    Parameters
    ----------
    sessions : list of ``(ID, g, dq, tau_meas)``, each ``(N_i, n)``: rigid-body torque from the URDF with
        that session's payload, gravity torque, joint velocity, measured torque (collision-free samples).
    eps : smooth-sign width (rad/s).
    load_min_nm : the load feature ``|g_j| s`` is used on joint j only where the RMS of ``g_j`` over the data
        is at least this (N·m).
    collinearity_tol : features within this RMS distance of the span of the others are left out
        (:func:`nsomo_cosim.thresholds.fit_independent`).
    scale_bounds : a fitted scale outside this range is not believed (a joint whose rigid-body torque is
        small next to its friction, such as a wrist joint, lets friction features absorb it): that joint is
        refitted with ``a = 1`` and the fit says so (``scale_fixed``).

    The fit reports each scale's standard error (``scale_standard_error``: the least-squares standard error
    times the square root of the residual's correlation length in samples, since the residual of a time series
    is not white). It is reported, not used to reject a scale: on the M0609, ``free_random`` alone pins joints
    5 and 6 only to ±0.25 and ±0.53, yet its estimates (1.82, 1.16) transfer to the other session better than
    the nominal 1 (leave-one-session-out false alarms 0.34 % against 2.0 % for GM when they are replaced by 1).
    """
    if not sessions:
        raise InputError("identify_drive_model needs at least one session")
    ID, g, dq, tau = _stack(sessions)
    if not (ID.shape == g.shape == dq.shape == tau.shape) or ID.ndim != 2:
        raise InputError(f"ID, g, dq, tau must all be (N, n); got {ID.shape}, {g.shape}, {dq.shape}, {tau.shape}")
    N, n = ID.shape
    if N < 20 * (len(FEATURES) + 1):
        raise InputError(f"too few collision-free samples to identify a drive model: {N}")
    for name, x in (("ID", ID), ("g", g), ("dq", dq), ("tau", tau)):
        if not np.all(np.isfinite(x)):
            raise InputError(f"{name} has NaN or inf at row {int(np.argwhere(~np.isfinite(x))[0, 0])}")
    phi = drive_features(dq, g, eps)
    scale, coef, fit = np.empty(n), np.zeros((n, len(FEATURES))), {}
    for j in range(n):
        use_load = float(np.sqrt(np.mean(g[:, j] ** 2))) >= load_min_nm
        A = np.column_stack([ID[:, j], phi[:, j, :] if use_load else phi[:, j, :-1]])
        x, kept, _, cond = fit_independent(A, tau[:, j], collinearity_tol)
        se = _scale_standard_error(A[:, kept], tau[:, j] - A @ x, list(kept).index(0)) if 0 in kept else np.inf
        fixed = not scale_bounds[0] <= x[0] <= scale_bounds[1]
        if fixed:  # the scale is not identifiable from this data: keep the nominal 1
            xf, kept_f, _, cond = fit_independent(A[:, 1:], tau[:, j] - ID[:, j], collinearity_tol)
            x, kept = np.concatenate([[1.0], xf]), np.concatenate([[0], kept_f + 1])
        # a friction term larger than the joint ever carried is a fit of cancelling coefficients (a joint the data
        # barely moves), not a friction model: keep only the rigid-body scale and the offset for that joint
        terms = np.abs(A[:, 1:] * x[1:]).max(axis=0) if A.shape[1] > 1 else np.zeros(0)
        implausible = bool(terms.size and terms.max() > REFIT_TERM_FACTOR * np.abs(tau[:, j]).max())
        if implausible:
            cols = [0, 1 + OFFSET]
            xs, kept_s, _, cond = fit_independent(A[:, cols], tau[:, j], collinearity_tol)
            if not scale_bounds[0] <= xs[0] <= scale_bounds[1]:
                xo = float(np.mean(tau[:, j] - ID[:, j]))
                xs, kept_s, fixed = np.array([1.0, xo]), np.array([0, 1]), True
            x = np.zeros(A.shape[1])
            x[cols] = xs
            kept = np.array([cols[c] for c in kept_s])
        scale[j] = x[0]
        coef[j, : A.shape[1] - 1] = x[1:]
        e = tau[:, j] - A @ x
        fit[f"joint{j + 1}"] = {"rms_nm": float(np.sqrt(np.mean(e * e))), "max_abs_nm": float(np.abs(e).max()),
                                "load_term": use_load, "condition_number": cond, "scale_fixed": bool(fixed),
                                "scale_standard_error": float(se), "friction_implausible": implausible,
                                "dropped": [(["ID"] + list(FEATURES))[c] for c in range(A.shape[1]) if c not in kept]}
    fit["samples"] = int(N)
    fit["sessions"] = len(sessions)
    return DriveModel(scale, coef, eps, fit=fit)


def calibrate_drive_model(model: DriveModel, ID, g, dq, tau_meas, joints=None) -> DriveModel:
    """Re-fit the session-dependent friction level and offset per joint on a collision-free run
    (module docstring); the scale and the friction's shape are kept. ``joints`` (a boolean mask, default
    all) limits the re-fit to those joints; the others keep the model's level and offset."""
    ID, g, dq, tau = (np.asarray(x, float) for x in (ID, g, dq, tau_meas))
    if not (ID.shape == g.shape == dq.shape == tau.shape) or ID.ndim != 2 or ID.shape[1] != model.n:
        raise InputError(f"calibration signals must be (N, {model.n}); got {ID.shape}, {g.shape}, {dq.shape}, "
                         f"{tau.shape}")
    if ID.shape[0] < 50:
        raise InputError(f"a calibration run needs at least 50 samples, got {ID.shape[0]}")
    base = replace(model, level=np.ones(model.n), offset=np.zeros(model.n))
    f = base.measured_friction(dq, g) - model.coef[:, OFFSET]  # shape part, level 1
    y = tau - model.scale * ID - model.coef[:, OFFSET]
    level, offset = np.array(model.level, float), np.array(model.offset, float)
    refit = np.ones(model.n, bool) if joints is None else np.asarray(joints, bool)
    for j in np.flatnonzero(refit):
        A = np.column_stack([f[:, j], np.ones(len(y))])
        x, kept, _, _ = fit_independent(A, y[:, j], 1e-3)
        level[j] = x[0] if 0 in kept and x[0] > 0 else 1.0
        offset[j] = x[1] if 0 in kept else float(np.mean(y[:, j] - f[:, j]))
    fit = {**model.fit, "calibration": {"samples": int(ID.shape[0]), "level": level.tolist(),
                                        "offset_nm": offset.tolist(), "refitted": refit.tolist()}}
    return replace(model, level=level, offset=offset, fit=fit)




def implausible_terms(model: DriveModel, dq, g, tau_meas, factor: float = REFIT_TERM_FACTOR) -> np.ndarray:
    """Per joint, whether some friction term ``c_k φ_k`` of ``model`` exceeds ``factor × max |tau_meas|`` over the
    samples given: near-collinear features fitted with large cancelling coefficients (a joint that barely moves in
    a short run: 6.6e4 N·m per unit on the M0609's joint 6 in 20 s of ``free_joint``, which made NSOMO diverge on
    the other session), which predict nonsense on any other motion. :func:`identify_drive_model` never keeps one."""
    phi = drive_features(np.asarray(dq, float), np.asarray(g, float), model.eps)
    term = np.abs(phi * model.coef[None, :, :]).max(axis=(0, 2))
    return term > factor * np.abs(np.asarray(tau_meas, float)).max(axis=0)


def refit_drive_model(model: DriveModel, run: DriveModel, joints) -> DriveModel:
    """``model`` with the joints of the boolean mask ``joints`` taken from ``run``, a drive model identified anew
    on one collision-free run (:func:`identify_drive_model`): scale, friction shape and offset all from the run,
    level 1, offset 0; the other joints keep the model's. The run's fit of those joints is recorded under
    ``fit["refit"]``."""
    joints = np.asarray(joints, bool)
    if joints.shape != (model.n,) or run.n != model.n:
        raise InputError(f"refit joints must be a mask of {model.n} and the run's model of {model.n} joints, got "
                         f"{joints.shape} and {run.n}")
    pick = joints[:, None]
    fit = {**model.fit, "refit": {"joints": joints.tolist(),
                                  **{k: v for k, v in run.fit.items() if k.startswith("joint")
                                     and joints[int(k[5:]) - 1]}}}
    return DriveModel(np.where(joints, run.scale, model.scale), np.where(pick, run.coef, model.coef), model.eps,
                      np.where(joints, 1.0, model.level), np.where(joints, 0.0, model.offset), fit)
