"""Time-varying dynamic threshold (TVDT, Section 4, eqs. 43-46): regressor, least-squares identification,
envelope, margins; the files it is saved in. Detection and isolation on it: :mod:`nsomo_cosim.detection`.

Reading of the paper (stated in the README). Without collision the residual is the
internal disturbance, ``r_i = rho_i`` (eq. 47). The TVDT models it per joint as
``delta_i = W(q_i, dq_i, ddq_i) Theta_i`` with the regressor of eq. (44),

    W = [|ddq|, dq², |q|, exp(-gamma dq²), sgn|dq|]

identified by least squares on collision-free data (eq. 45; we solve it with
``numpy.linalg.lstsq``, not the normal equations), and the envelope of eq. (46),
``delta_L = W Theta - v_lower``, ``delta_U = W Theta + v_upper``, with margins chosen so
that the envelope contains every collision-free residual of the identification data
(times a safety factor). The indicator of eq. (49) flags joint i when ``r_i`` leaves
``[delta_L, delta_U]`` (the paper's ``|r_i| > |delta_i|`` for a symmetric envelope), and
eq. (50) isolates the collided link as the highest flagged joint (a contact on link i
loads joints 1..i).

The paper's eq. (45) writes ``(W^T W) W^T delta`` (the inverse is missing) and fits the
*measured joint torque* in its Figure 9; fitting the observer residual is what eq. (47)
needs, and is what a threshold on the residual can use.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._files import load_json
from ._validation import check_nonnegative, check_positive, check_safety
from .errors import InputError
from .metrics import rms

__all__ = ["regressor", "fit_independent", "TVDT", "identify_tvdt", "identify_tvdts", "needed_safety",
           "cross_validated_safety", "N_THETA", "FEATURES"]

N_THETA = 5
FEATURES = ("|ddq|", "dq^2", "|q|", "exp(-gamma dq^2)", "sgn|dq|")


def regressor(q, dq, ddq, gamma):
    """``W(q, dq, ddq)`` of eq. (44), shape ``(..., n, 5)``."""
    q, dq, ddq = (np.asarray(x, float) for x in (q, dq, ddq))
    dq2 = dq * dq
    return np.stack([np.abs(ddq), dq2, np.abs(q), np.exp(-gamma * dq2), (dq != 0).astype(float)], axis=-1)


@dataclass(frozen=True)
class TVDT:
    """An identified TVDT for n joints.

    Attributes
    ----------
    theta : (n, 5) coefficients ``b_0 .. b_4`` of eq. (43)-(44) (N·m per feature unit).
    v_upper, v_lower : (n,) margins of eq. (46) (N·m), >= 0.
    gamma : float, ``> 0`` (s²/rad²).
    robot : str, a name to refuse a threshold file made for another robot.
    fit : dict, fit quality per joint (RMS of the fit, R², coverage).
    w_min, w_max : (n, 5) range of each regressor feature in the identification data; the
        envelope clips the features to it, so it never extrapolates the fit (default: no clipping).

    Clipping is our addition to eq. (44)-(46). Without it, a feature that the identification data
    hardly excites (the position of a joint that stayed still, the acceleration of a hard impact,
    15 rad/s² against 1 rad/s² seen) moves the envelope by its coefficient times a value never
    seen, and flags joints that no force reaches: on the simulated Panda this was the main source of
    wrong isolations (distal joints flagged during impacts on link 4).
    """

    theta: np.ndarray
    v_upper: np.ndarray
    v_lower: np.ndarray
    gamma: float
    robot: str = ""
    observer: str = ""
    fit: dict = field(default_factory=dict)
    w_min: np.ndarray | None = None
    w_max: np.ndarray | None = None

    def __post_init__(self):
        th = np.asarray(self.theta, float)
        if th.ndim != 2 or th.shape[1] != N_THETA or not np.all(np.isfinite(th)):
            raise InputError(f"tvdt.theta must be a finite (n, 5) array, got shape {th.shape}")
        n = th.shape[0]
        vu, vl = (np.asarray(v, float) for v in (self.v_upper, self.v_lower))
        for nm, v in (("v_upper", vu), ("v_lower", vl)):
            if v.ndim > 1 or v.size not in (1, n):
                raise InputError(f"tvdt.{nm} must hold one value or one per joint ({n}), got shape {v.shape}")
        vu, vl = (np.broadcast_to(v, (n,)).copy() for v in (vu, vl))
        check_nonnegative("tvdt.v_upper", vu)
        check_nonnegative("tvdt.v_lower", vl)
        check_positive("tvdt.gamma", self.gamma)
        object.__setattr__(self, "theta", th)
        object.__setattr__(self, "v_upper", vu)
        object.__setattr__(self, "v_lower", vl)
        object.__setattr__(self, "gamma", float(self.gamma))
        lo = np.full((n, N_THETA), -np.inf) if self.w_min is None else np.array(self.w_min, float)
        hi = np.full((n, N_THETA), np.inf) if self.w_max is None else np.array(self.w_max, float)
        for nm, x in (("w_min", lo), ("w_max", hi)):
            if x.shape != (n, N_THETA) or np.any(np.isnan(x)):
                raise InputError(f"tvdt.{nm} must be an (n, 5) = ({n}, 5) array without NaN, got shape {x.shape}")
        if np.any(lo > hi):
            i, j = np.argwhere(lo > hi)[0]
            raise InputError(f"tvdt.w_min > tvdt.w_max for joint {i + 1}, feature {FEATURES[j]}")
        object.__setattr__(self, "w_min", lo)
        object.__setattr__(self, "w_max", hi)

    @property
    def n(self) -> int:
        return self.theta.shape[0]

    def center(self, q, dq, ddq):
        """``W Theta`` per joint, shape ``(..., n)``."""
        W = regressor(q, dq, ddq, self.gamma)
        if W.shape[-2] != self.n:
            raise InputError(f"the TVDT is for {self.n} joints, the signals have {W.shape[-2]}")
        return np.einsum("...ij,ij->...i", np.clip(W, self.w_min, self.w_max), self.theta)

    def envelope(self, q, dq, ddq):
        """``(delta_L, delta_U)`` of eq. (46), each ``(..., n)``."""
        c = self.center(q, dq, ddq)
        return c - self.v_lower, c + self.v_upper

    def with_margins(self, scale):
        """The same TVDT with both margins scaled (for ROC sweeps)."""
        return TVDT(self.theta, self.v_upper * scale, self.v_lower * scale, self.gamma, self.robot,
                    self.observer, self.fit, self.w_min, self.w_max)

    # -- file -------------------------------------------------------------------------------------
    def to_json(self) -> dict:
        def rng(x):  # JSON has no infinity: null = unbounded
            return [[float(v) if np.isfinite(v) else None for v in row] for row in x]

        return {"format": "nsomo-cosim TVDT v2", "robot": self.robot, "observer": self.observer, "n": self.n,
                "gamma": self.gamma, "features": list(FEATURES), "theta": self.theta.tolist(),
                "v_upper": self.v_upper.tolist(), "v_lower": self.v_lower.tolist(),
                "w_min": rng(self.w_min), "w_max": rng(self.w_max), "fit": self.fit}

    def save(self, path):
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def load(cls, path, robot: str | None = None, n: int | None = None) -> TVDT:
        """Load a TVDT file; refuse one made for another robot or joint count."""
        d = load_json(path, "TVDT file")
        if not isinstance(d, dict):
            raise InputError(f"{path} is not a nsomo-cosim TVDT file (a JSON object)")
        if d.get("format") not in ("nsomo-cosim TVDT v1", "nsomo-cosim TVDT v2"):
            raise InputError(f"{path} is not a nsomo-cosim TVDT file (format {d.get('format')!r})")
        missing = {"theta", "v_upper", "v_lower", "gamma"} - set(d)
        if missing:
            raise InputError(f"TVDT file {path} lacks {sorted(missing)}")
        if robot is not None and d.get("robot") and d["robot"] != robot:
            raise InputError(f"TVDT file {path} is for robot {d['robot']!r}, not {robot!r}")
        def rng(key, fill):  # v1 files have no feature range: no clipping
            if key not in d:
                return None
            try:
                return np.array([[fill if v is None else float(v) for v in row] for row in d[key]], float)
            except (TypeError, ValueError) as exc:
                raise InputError(f"TVDT file {path}: malformed {key}: {exc}") from None

        try:
            t = cls(np.array(d["theta"], float), np.array(d["v_upper"], float), np.array(d["v_lower"], float),
                    d["gamma"], d.get("robot", ""), d.get("observer", ""), d.get("fit", {}),
                    rng("w_min", -np.inf), rng("w_max", np.inf))
        except (TypeError, ValueError) as exc:
            raise InputError(f"TVDT file {path}: {exc}") from None
        if n is not None and t.n != n:
            raise InputError(f"TVDT file {path} has {t.n} joints, the robot has {n}")
        return t


def fit_independent(A, y, tol):
    """Least squares ``y ≈ A x`` on an independent subset of the columns of ``A`` (see :func:`identify_tvdt`):
    columns scaled to unit RMS, ordered by QR with column pivoting, those within ``tol`` (RMS) of the span of
    the ones before them left out (zero coefficient). ``y`` is ``(N,)`` or ``(N, m)``: ``m`` right-hand sides
    share the choice of columns (it depends on ``A`` alone) and one factorisation; ``x`` is then ``(k, m)``.

    Returns ``(x, kept column indices, exact rank, condition number of the kept scaled columns)``.
    """
    from scipy.linalg import qr

    scale = rms(A, axis=0)
    live = np.nonzero(scale > 0)[0]  # an all-zero feature (e.g. |ddq| at rest) carries nothing
    x = np.zeros((A.shape[1],) + np.shape(y)[1:])
    if live.size == 0:
        return x, live, 0, 1.0
    As = A[:, live] / scale[live]  # unit-RMS columns
    _, R, piv = qr(As, mode="economic", pivoting=True)
    d = np.abs(np.diag(R)) / np.sqrt(As.shape[0])  # RMS distance of each column from the span of those before it
    rank = int(np.sum(d > d[0] * max(As.shape) * np.finfo(float).eps))
    k = max(1, int(np.sum(d > tol)))
    cols = piv[:k]
    sol, *_ = np.linalg.lstsq(As[:, cols], y, rcond=None)
    x[live[cols]] = sol / scale[live[cols]].reshape((-1,) + (1,) * (x.ndim - 1))
    # As[:, piv[:k]] = Q R[:, :k] with Q orthonormal: its singular values are those of the k x k block of R
    return x, np.sort(live[cols]), rank, float(np.linalg.cond(R[:k, :k]))


def identify_tvdt(r, q, dq, ddq, gammas=(0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0), safety: float = 1.2,
                  robot: str = "", observer: str = "", strict: bool = False, collinearity_tol: float = 1e-3) -> TVDT:
    """Identify a TVDT from collision-free samples (eq. 45-46).

    Parameters
    ----------
    r, q, dq, ddq : (N, n) residual (N·m) and motion (rad, rad/s, rad/s²); rows from any number of runs.
    gammas : candidates for gamma (one per robot, as in eq. 43); the one with the smallest total
        envelope width ``Σ (v_upper + v_lower)`` is kept ("gamma chosen by the fit").
    safety : factor >= 1 on the margins, so that the envelope contains every identification
        residual with room to spare.
    collinearity_tol : a feature is left out when, scaled to unit RMS, it lies within this RMS
        distance (1e-3) of the span of the features kept before it.

    Least squares, per joint (``numpy.linalg.lstsq`` on the kept features). The features are scaled
    to unit RMS and ordered by QR with column pivoting (the most independent first); features that
    the data cannot tell from the others (``collinearity_tol``) are left out, with a zero
    coefficient, and reported in ``fit["jointI"]["dropped"]``. Why: a joint the
    data barely moves has ``exp(-gamma dq²) ≈ 1 - gamma dq²``, nearly collinear with ``sgn|dq|`` and
    ``dq²``; an unrestricted fit then uses cancelling coefficients of 10⁴-10⁵ N·m that fit the noise
    and swing the envelope by a newton-metre as soon as that joint moves (measured on the simulated
    Panda's joint 5 during an impact, before this selection existed).

    Raises
    ------
    ValueError
        Too few samples or NaN; with ``strict=True`` also an exactly rank-deficient regressor
        (collinear non-zero features: the data does not excite the threshold model).
    """
    return identify_tvdts({observer: r}, q, dq, ddq, gammas, safety, robot, strict, collinearity_tol)[observer]


def identify_tvdts(residuals: dict, q, dq, ddq, gammas=(0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0),
                   safety: float = 1.2, robot: str = "", strict: bool = False,
                   collinearity_tol: float = 1e-3) -> dict:
    """:func:`identify_tvdt` for several observers' residuals on the same motion at once: ``residuals`` maps an
    observer's name to its ``(N, n)`` residual, and the result maps it to its TVDT. The regressor of each gamma
    and each joint's choice of features and factorisation (they depend on the motion alone) are made once and
    shared; every observer keeps its own gamma. Equal to one :func:`identify_tvdt` per observer to round-off.
    """
    if not isinstance(residuals, dict) or not residuals:
        raise InputError("residuals must be a non-empty mapping observer name -> (N, n) residual")
    names = list(residuals)
    rs = [np.asarray(residuals[k], float) for k in names]
    q, dq, ddq = (np.asarray(x, float) for x in (q, dq, ddq))
    for k, r in zip(names, rs, strict=True):
        if r.ndim != 2 or not (r.shape == q.shape == dq.shape == ddq.shape):
            raise InputError(f"r{f' ({k})' if k else ''}, q, dq, ddq must all be (N, n); got {r.shape}, "
                             f"{q.shape}, {dq.shape}, {ddq.shape}")
    N, n = q.shape
    if N < 10 * N_THETA:
        raise InputError(f"too few collision-free samples to identify a TVDT: {N} < {10 * N_THETA}")
    for name, x in [(f"r ({k})" if k and len(names) > 1 else "r", r) for k, r in zip(names, rs, strict=True)] + [
            ("q", q), ("dq", dq), ("ddq", ddq)]:
        if not np.all(np.isfinite(x)):
            row = int(np.argwhere(~np.isfinite(x))[0, 0])
            raise InputError(f"{name} has NaN or inf at row {row}")
    check_safety("safety factor", safety)
    check_nonnegative("collinearity_tol", collinearity_tol)
    # one joint's data as contiguous rows, (n, m, N) and (n, 5, N): every reduction below runs along memory
    Rt = np.stack([r.T for r in rs], axis=1)  # (n, m, N), one copy
    dev = Rt - Rt.mean(axis=2, keepdims=True)
    ss = np.einsum("imk,imk->im", dev, dev)  # each residual's spread about its mean, for R^2
    del dev
    m = len(names)
    best = [None] * m
    for g in gammas:
        check_positive("tvdt.gamma", g)
        Wt = np.ascontiguousarray(regressor(q, dq, ddq, g).transpose(1, 2, 0))  # (n, 5, N)
        theta = np.empty((m, n, N_THETA))
        vu = np.empty((m, n))
        vl = np.empty((m, n))
        fits = [{} for _ in range(m)]
        for i in range(n):  # n small least-squares problems (one per joint), each with m right-hand sides
            At, Rti = Wt[i], Rt[i]
            sol, cols, rank, cond = fit_independent(At.T, Rti.T, collinearity_tol)
            varies = At.max(axis=1) > At.min(axis=1)
            nonzero = int(np.count_nonzero(varies) + np.any(~varies & (At[:, 0] != 0)))  # constant ones count once
            if strict and rank < nonzero:
                raise InputError(f"joint {i + 1}: the TVDT regressor is rank deficient ({rank} < {nonzero}); "
                                 "the data does not excite the threshold model")
            Et = Rti - sol.T @ At  # (m, N) fit errors
            emax, emin = Et.max(axis=1), Et.min(axis=1)
            sse = np.einsum("mk,mk->m", Et, Et)
            e_rms = np.sqrt(sse / N)
            theta[:, i] = sol.T
            vu[:, i] = np.maximum(0.0, emax) * safety
            vl[:, i] = np.maximum(0.0, -emin) * safety
            dropped = [FEATURES[c] for c in range(N_THETA) if c not in set(cols.tolist())]
            for o in range(m):
                fits[o][f"joint{i + 1}"] = {"rms_fit_nm": float(e_rms[o]),
                                            "r2": float(1 - sse[o] / ss[i, o]) if ss[i, o] > 0 else float("nan"),
                                            "max_above_nm": float(emax[o]), "max_below_nm": float(-emin[o]),
                                            "dropped": dropped, "condition_number": cond}
        for o in range(m):
            width = float(np.sum(vu[o] + vl[o]))
            if best[o] is None or width < best[o][0]:
                best[o] = (width, g, theta[o], vu[o], vl[o], fits[o])
    ranges = {}  # the feature ranges of each chosen gamma (only exp(-gamma dq^2) depends on it)
    for b in best:
        if b[1] not in ranges:
            Wb = regressor(q, dq, ddq, b[1])
            ranges[b[1]] = (Wb.min(axis=0), Wb.max(axis=0))
    out = {}
    for o, name in enumerate(names):
        _, g, theta, vu, vl, fit = best[o]
        w_min, w_max = ranges[g]
        fit["gamma_candidates"] = list(map(float, gammas))
        fit["samples"] = int(N)
        fit["safety"] = float(safety)
        fit["collinearity_tol"] = float(collinearity_tol)
        out[name] = TVDT(theta, vu, vl, g, robot, name, fit, w_min, w_max)
    return out


def needed_safety(T: TVDT, r, q, dq, ddq) -> float:
    """The smallest margin factor for which ``T``'s envelope contains every residual of ``r``
    (relative to its own margins; 1 = the margins as identified)."""
    c = T.center(q, dq, ddq)
    e = np.asarray(r, float) - c
    up = np.max(e, axis=0) / np.maximum(T.v_upper, 1e-12)
    lo = np.max(-e, axis=0) / np.maximum(T.v_lower, 1e-12)
    return float(max(1.0, np.max(np.maximum(up, lo))))


def cross_validated_safety(r, q, dq, ddq, folds: int = 2, extra: float = 1.05, **kw) -> float:
    """Choose the margin safety factor from the identification data alone: split it into
    ``folds`` consecutive parts, identify on all but one (safety 1) and measure on the left-out
    part the factor needed to contain it; return the largest, times ``extra``."""
    r, q, dq, ddq = (np.asarray(x, float) for x in (r, q, dq, ddq))
    N = r.shape[0]
    edges = np.linspace(0, N, folds + 1).astype(int)
    worst = 1.0
    for f in range(folds):
        test = np.zeros(N, bool)
        test[edges[f]:edges[f + 1]] = True
        T = identify_tvdt(r[~test], q[~test], dq[~test], ddq[~test], safety=1.0, **kw)
        worst = max(worst, needed_safety(T, r[test], q[test], dq[test], ddq[test]))
    return worst * extra
