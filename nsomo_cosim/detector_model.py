"""A saved detector for recorded logs of one robot: identify it on collision-free logs of several
sessions, calibrate it on a short free run of the deployment session, detect with it.

``MODEL_DIR`` (written by ``nsomo-cosim offline identify``, read by ``offline detect`` and
``offline calibrate``) holds everything detection needs::

    model.json      robot (name, URDF sha256 and joint names, armature), observers and their
                    parameters, the drive model (torque scale, friction), per observer the thresholds
                    and the rule that chose them, provenance (each log's sha256, extras, package version)
    robot.urdf      a copy of the URDF
    tvdt_<OBS>.json when the rule is "tvdt"

Threshold rules (per observer, per joint): ``"fixed"``: ``safety × max |r|`` over every
identification log; ``"tvdt"``: the paper's TVDT (eq. 43-46) identified on the stacked residuals with
that safety factor. The residuals are those of the observers fed with the drive model's torque and
friction (:mod:`nsomo_cosim.drive_model`).

Gains for a log's sample rate (:func:`default_observers`): GM ``K = min(50, fs / 4)`` 1/s (explicit
Euler is stable for ``K h < 2``; ``K h = 0.25`` follows a step to 90 % in 8 samples); SOMO ``T = 10``,
``Q = 200`` N·m/s (σ must follow robot-scale torques of tens of N·m within 0.1-0.2 s, where the
paper's 2-DOF ``Q = 20`` needs a second); NSOMO the paper's Table 1, with the implicit update below 500 Hz
(:data:`NSOMO_IMPLICIT_BELOW_HZ`). A TOML file with tables
``[GM]``, ``[SOMO]``, ``[NSOMO]`` replaces them (only the observers it names are run).
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from ._files import load_json, load_toml
from ._validation import check_safety
from .detection import indicator
from .drive_model import DriveModel, calibrate_drive_model, identify_drive_model, refit_drive_model
from .errors import InputError
from .observers import PARAMS, GMParams, NSOMOParams, SOMOParams, params_to_dict
from .offline import observer_residuals
from .thresholds import TVDT, identify_tvdt

__all__ = ["Session", "load_session", "default_observers", "load_observer_config", "DetectorModel", "identify",
           "calibrate", "detect", "check_rule", "RULES", "identify_rules", "CALIBRATION_SAFETY", "CALIBRATION_METHODS",
           "GUARD", "guard_gate", "check_guard", "check_peak_quantile", "fit_thresholds", "calibrated_from"]

FORMAT = "nsomo-cosim detector model v1"


def _sha256(path) -> str:
    """Of a file, or of a folder (a ROS 2 bag): of its files' names and contents in sorted order."""
    p = Path(path)
    if not p.is_dir():
        return hashlib.sha256(p.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


@dataclass
class Session:
    """One log, prepared: the log, the robot model with that log's extras, the model terms, and the zero-phase
    filtered accelerations (``ddq``, for the TVDT regressor), each computed once."""

    name: str
    log: object
    extras: object
    t: np.ndarray
    ID: np.ndarray
    g: np.ndarray
    p: np.ndarray
    beta: np.ndarray
    ddq: np.ndarray
    sha256: str
    extras_path: str | None

    @property
    def free(self) -> np.ndarray:
        """Collision-free samples (all, unless the log has a label column)."""
        return np.ones(self.t.size, bool) if self.log.label is None else ~self.log.label

    def select(self, sel) -> Session:
        """The session restricted to the samples ``sel`` (a boolean mask or a slice), e.g. a calibration run."""
        lg = self.log
        log = replace(lg, t=lg.t[sel], q=lg.q[sel], dq=lg.dq[sel], tau=lg.tau[sel],
                      ddq=None if lg.ddq is None else lg.ddq[sel], label=None if lg.label is None else lg.label[sel],
                      notes=list(lg.notes))
        return replace(self, log=log, t=self.t[sel], ID=self.ID[sel], g=self.g[sel], p=self.p[sel],
                       beta=self.beta[sel], ddq=self.ddq[sel])


def load_session(urdf, log_path, extras_path=None, sort: bool = False, plausible: bool = True,
                 topic: str = "/joint_states", label_topic: str | None = None, labels_csv=None) -> Session:
    """Read a log (CSV, or a ROS bag's ``topic``) and compute what every later step needs (accelerations:
    zero-phase, offline); with ``plausible`` the log must pass :func:`nsomo_cosim.logs.check_plausible`."""
    from .logs import load_robot_log
    from .signals import accelerations

    model, extras, log = load_robot_log(urdf, log_path, extras_path, sort=sort, plausible=plausible, topic=topic,
                                        label_topic=label_topic, labels_csv=labels_csv)
    log.tau = extras.corrected_torque(log.tau)
    ddq = accelerations(log.t, log.dq)
    ID = model.inverse_dynamics(log.q, log.dq, log.ddq if log.ddq is not None else ddq)
    g = model.gravity(log.q)
    p, beta = model.terms(log.q, log.dq, backend="auto")
    return Session(Path(log_path).name, log, extras, log.t, ID, g, p, beta, ddq, _sha256(log_path),
                   None if extras_path is None else str(extras_path))


#: below this sample rate (Hz) NSOMO's default update is the implicit one (the NRL at the new error), not the explicit
NSOMO_IMPLICIT_BELOW_HZ = 500.0


def default_observers(fs_hz: float) -> dict:
    """Observer parameters for a log sampled at ``fs_hz`` (module docstring). NSOMO keeps Table 1's gains; below
    :data:`NSOMO_IMPLICIT_BELOW_HZ` it takes the implicit update. Measured on the 100 Hz motor-current logs with the
    same pulses for every update (``nsomo-cosim robot-study --config --pulse-nm``), leave one day out: the UR10e's
    132 pulses found 102 (explicit), 125 (implicit), 123 (exact; GM 125), all at 0.14-0.15 % false-alarm samples;
    the M0609's 24 found 24 (explicit, 0.10 %), 23 (implicit, 0.30 %), 24 (exact, 0.22 %). The exact update costs
    about ten times the implicit one (the UR10e study: 406 s against 44 s), so it is not the default; a
    ``[NSOMO] discretization = "exact"`` table in ``--config`` chooses it."""
    if not fs_hz > 0:
        raise InputError(f"sample rate must be > 0, got {fs_hz}")
    nsomo = NSOMOParams(discretization="implicit") if fs_hz < NSOMO_IMPLICIT_BELOW_HZ else NSOMOParams()
    return {"GM": GMParams(K=min(50.0, fs_hz / 4)), "SOMO": SOMOParams(T=10.0, Q=200.0), "NSOMO": nsomo}


def load_observer_config(path) -> dict:
    """Observers from a TOML file of tables ``[GM]``, ``[SOMO]``, ``[NSOMO]`` (keys: the parameter names)."""
    return observers_from_dict(load_toml(path, "observer config"), where=str(path))


def observers_from_dict(d: dict, where: str = "observers") -> dict:
    unknown = set(d) - set(PARAMS)
    if unknown or not d:
        raise InputError(f"{where}: tables must be among {list(PARAMS)}, got {sorted(d) or 'none'}")
    out = {}
    for name, kw in d.items():
        cls = PARAMS[name]
        allowed = {f.name for f in fields(cls)}
        if not isinstance(kw, dict) or set(kw) - allowed:
            got = sorted(kw) if isinstance(kw, dict) else kw
            raise InputError(f"{where}: [{name}] takes keys {sorted(allowed)}, got {got}")
        for k, v in kw.items():
            vals = v if isinstance(v, list) else [v]
            numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in vals)
            if k not in ("residual", "discretization", "quadrature") and not numeric:
                raise InputError(f"{where}: [{name}] {k} must be a number or a list of numbers, got {v!r}")
        out[name] = cls(**kw)
    return out


#: default margin of :func:`calibrate` over the calibration run's own residuals, where a joint's run needs a wider
#: threshold than identified (chosen when calibration could narrow thresholds: the smallest factor with under
#: 0.5 % false-alarm samples on the other half of the M0609's free_random; with CALIBRATION_FLOOR = 1 it only
#: decides how far a threshold widens)
CALIBRATION_SAFETY = 1.3

#: shortest calibration run ``offline calibrate`` takes without ``--accept-short`` (s). Chosen when calibration
#: could narrow thresholds (runs of 5 or 10 s then narrowed them too far: 2.2-5.4 % false-alarm samples on the
#: rest of the M0609 run); kept, since a shorter run covers less of the working range and calibrates fewer joints
MIN_CALIBRATION_S = 20.0

def residuals(session: Session, drive: DriveModel, observers: dict) -> dict:
    """Residual (N, n) per observer on a session, with the drive model's torque and friction
    (:func:`nsomo_cosim.offline.observer_residuals`: gaps sub-stepped, and the session's notes say so)."""
    tau, rho = drive.observer_inputs(session.log.tau, session.log.dq, session.g)
    notes: list = []
    out = observer_residuals(observers, session.t, tau, session.p, session.beta, rho, notes)
    for line in notes[:1]:
        if line not in session.log.notes:
            session.log.notes.append(line)
    return out


#: the threshold rules: ``|r| >`` a fixed value per joint, or a TVDT envelope (eq. 43-46)
RULES = ("fixed", "tvdt")


def check_rule(rule, where: str = "") -> None:
    """Refuse a threshold rule that is not one of :data:`RULES` (``where`` prefixes the message)."""
    if rule not in RULES:
        raise InputError(f"{where}threshold rule must be 'fixed' or 'tvdt', got {rule!r}")


@dataclass
class Threshold:
    """Per-joint detection threshold of one observer: fixed ``|r| > value`` or a TVDT envelope."""

    rule: str
    safety: float
    fixed: np.ndarray | None = None
    tvdt: TVDT | None = None

    def __post_init__(self):
        check_rule(self.rule)
        check_safety("threshold safety factor", self.safety)
        if self.rule == "fixed":
            fx = np.asarray(self.fixed, float) if self.fixed is not None else np.empty(0)
            if fx.ndim != 1 or fx.size == 0 or not np.all(np.isfinite(fx) & (fx > 0)):
                raise InputError(f"fixed thresholds must be finite values > 0 (N·m), one per joint, got {self.fixed!r}")
        elif self.tvdt is None:
            raise InputError("a 'tvdt' threshold needs its TVDT")

    def band(self, session: Session) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of the residual per sample and joint, ``(N, n)`` each (N·m)."""
        shape = session.log.q.shape
        if self.rule == "fixed":
            return -np.broadcast_to(self.fixed, shape), np.broadcast_to(self.fixed, shape)
        return self.tvdt.envelope(session.log.q, session.log.dq, session.ddq)

    def scaled(self, factor) -> Threshold:
        f = np.asarray(factor, float)
        if self.rule == "fixed":
            return Threshold("fixed", self.safety, self.fixed * f)
        return Threshold("tvdt", self.safety, None, TVDT(self.tvdt.theta, self.tvdt.v_upper * f, self.tvdt.v_lower * f,
                                                         self.tvdt.gamma, self.tvdt.robot, self.tvdt.observer,
                                                         self.tvdt.fit, self.tvdt.w_min, self.tvdt.w_max))

    def half_width(self) -> np.ndarray:
        return self.fixed if self.rule == "fixed" else 0.5 * (self.tvdt.v_upper + self.tvdt.v_lower)


def check_peak_quantile(q, rule: str = "fixed") -> float:
    """Refuse a peak quantile outside (0.9, 1], or under 1 with a ``rule`` other than ``fixed`` (whose peak it
    is) or ``auto`` (whose fixed candidate takes it); returns it as a float."""
    if isinstance(q, bool) or not isinstance(q, int | float) or not (0.9 < q <= 1.0):
        raise InputError(f"the peak quantile must be a number in (0.9, 1] (1: the largest residual), got {q!r}")
    if q < 1.0 and rule not in ("fixed", "auto"):
        raise InputError(f"--peak-quantile sets the fixed rule's peak; it does not go with --rule {rule}")
    return float(q)


def fit_thresholds(res_list, sessions, rule: str, safety: float, observer: str, robot: str,
                   peak_quantile: float = 1.0) -> Threshold:
    """Thresholds of one observer from its residuals on the collision-free samples of several sessions.

    ``fixed``: ``safety`` × the residual's peak per joint, the largest ``|r|`` over every session, or with
    ``peak_quantile < 1`` that quantile of ``|r|`` over their samples pooled (``numpy.quantile``, linear), which a
    few samples of a hard stop or a transient cannot set (the UR10e's joint 2: 157 N·m by the max)."""
    check_rule(rule)
    check_safety("safety factor", safety)
    q = check_peak_quantile(peak_quantile)
    if rule == "fixed":
        if q == 1.0:
            peak = np.max([np.abs(r[s.free]).max(axis=0) for r, s in zip(res_list, sessions, strict=True)], axis=0)
        else:
            pooled = np.concatenate([np.abs(r[s.free]) for r, s in zip(res_list, sessions, strict=True)])
            peak = np.quantile(pooled, q, axis=0)
        return Threshold("fixed", safety, safety * peak)
    st = [np.concatenate(x) for x in zip(*[(r[s.free], s.log.q[s.free], s.log.dq[s.free], s.ddq[s.free])
                                           for r, s in zip(res_list, sessions, strict=True)], strict=True)]
    return Threshold("tvdt", safety, None, identify_tvdt(*st, safety=safety, robot=robot, observer=observer))


@dataclass
class DetectorModel:
    robot: str
    urdf_sha256: str
    joint_names: list
    drive: DriveModel
    observers: dict
    thresholds: dict
    provenance: dict
    #: a calibration bounded by its run (``calibrate(..., region=True)``): the box of configurations the run
    #: visited (``q_min``, ``q_max``, lists of n, rad) and the model that detects outside it (the one calibrated)
    region: dict | None = None
    fallback: DetectorModel | None = None
    #: a guarded calibration (``calibrate(..., guard=True)``, the default): the model it was calibrated from
    #: (``fallback``) always flags, and the calibration adds its own flags only while its recent unconfirmed ones
    #: stay under a budget (:func:`guard_gate`); the gate's parameters ``level_s``, ``tau_s``, ``confirm_s``
    guard: dict | None = None

    def save(self, folder, urdf) -> None:
        folder = Path(folder)
        shutil.copyfile(urdf, folder / "robot.urdf")
        th = {}
        for k, T in self.thresholds.items():
            th[k] = {"rule": T.rule, "safety": T.safety}
            if T.rule == "fixed":
                th[k]["fixed_nm"] = T.fixed.tolist()
            else:
                T.tvdt.save(folder / f"tvdt_{k}.json")
                th[k]["tvdt_file"] = f"tvdt_{k}.json"
        d = {"format": FORMAT, "robot": self.robot, "urdf_sha256": self.urdf_sha256, "joint_names": self.joint_names,
             "drive": self.drive.to_dict(), "observers": {k: params_to_dict(v) for k, v in self.observers.items()},
             "thresholds": th, "provenance": self.provenance}
        if self.fallback is not None:  # the model it was calibrated from, in a subfolder
            (folder / FALLBACK_DIR).mkdir()
            self.fallback.save(folder / FALLBACK_DIR, urdf)
            d["fallback"] = FALLBACK_DIR
        if self.region is not None:
            d["region"] = {"q_min": list(self.region["q_min"]), "q_max": list(self.region["q_max"])}
        if self.guard is not None:
            d["guard"] = dict(self.guard)
        from .results import write_json

        write_json(folder / "model.json", d)

    @classmethod
    def load(cls, folder) -> DetectorModel:
        folder = Path(folder)
        f = folder / "model.json"
        if not f.is_file():
            raise FileNotFoundError(f"no detector model at {folder} (missing model.json; write one with "
                                    "'nsomo-cosim offline identify')")
        d = load_json(f, "detector model")
        if not isinstance(d, dict):
            raise InputError(f"{f} is not a {FORMAT!r} file: it holds a JSON {type(d).__name__}, not an object")
        if d.get("format") != FORMAT:
            raise InputError(f"{f} is not a {FORMAT!r} file (format {d.get('format')!r})")
        try:
            names = d["joint_names"]
            if not (isinstance(names, list) and names and all(isinstance(x, str) for x in names)):
                raise InputError(f"joint_names must be a list of names, got {names!r}")
            n = len(names)
            obs = observers_from_dict({k: dict(v) for k, v in d["observers"].items()}, str(f))
            th = {}
            for k, v in d["thresholds"].items():
                if k not in obs:
                    raise InputError(f"thresholds for {k!r}, an observer the model does not have ({list(obs)})")
                check_rule(v["rule"], f"{k}: ")
                if v["rule"] == "fixed":
                    th[k] = Threshold("fixed", v["safety"], np.array(v["fixed_nm"], float))
                    if th[k].fixed.shape != (n,):
                        raise InputError(f"{k}: {th[k].fixed.size} fixed thresholds for {n} joints")
                else:
                    th[k] = Threshold(v["rule"], v["safety"], None, TVDT.load(folder / v["tvdt_file"], n=n))
            region = fallback = guard = None
            if "region" in d:
                reg = d["region"]
                region = {key: np.asarray(reg[key], float) for key in ("q_min", "q_max")}
                if any(v.shape != (n,) or not np.all(np.isfinite(v)) for v in region.values()) or np.any(
                        region["q_min"] > region["q_max"]):
                    raise InputError(f"region: q_min and q_max must be {n} finite angles each, q_min <= q_max")
                region = {key: v.tolist() for key, v in region.items()}
            if "guard" in d:
                guard = d["guard"]
                if not isinstance(guard, dict) or set(guard) != set(GUARD):
                    raise InputError(f"guard: give {sorted(GUARD)}, got {guard!r:.80}")
                check_guard(guard)
            sub = d.get("fallback", (d.get("region") or {}).get("fallback"))  # before: under "region"
            if (region is not None or guard is not None) != (sub is not None):
                raise InputError("a region or guard needs the model it was calibrated from (\"fallback\"), and "
                                 "only they do")
            if sub is not None:
                if sub not in (FALLBACK_DIR, LEGACY_FALLBACK_DIR):
                    raise InputError(f"the model it was calibrated from is in {FALLBACK_DIR!r}, got {sub!r}")
                fallback = cls.load(folder / sub)
                if fallback.joint_names != names:
                    raise InputError(f"the fallback model in {sub!r} is for other joints")
            return cls(d["robot"], d["urdf_sha256"], names, DriveModel.from_dict(d["drive"], n), obs, th,
                       d["provenance"], region, fallback, guard)
        except KeyError as exc:
            raise InputError(f"detector model {f}: missing key {exc}") from None
        except (TypeError, AttributeError) as exc:
            raise InputError(f"detector model {f}: malformed ({exc})") from None
        except ValueError as exc:
            if str(f) in str(exc):
                raise
            raise InputError(f"detector model {f}: {exc}") from None

    @property
    def sample_rate_hz(self) -> float | None:
        """The sample rate (Hz) of the logs the model was identified on, as ``offline identify`` records it in the
        provenance (None where it was not recorded)."""
        return (self.provenance.get("rule") or {}).get("sample_rate_hz")

    def check_robot(self, urdf, own_copy: bool = False) -> None:
        """Refuse a URDF with other joints than the model's; with ``own_copy`` (the model folder's ``robot.urdf``),
        also one that is not the file the model was identified with (its sha256 is in ``model.json``)."""
        from .robot_model import URDFModel

        if own_copy and _sha256(urdf) != self.urdf_sha256:
            raise InputError(f"{urdf} is not the URDF this detector model was identified with (its sha256 differs "
                             "from model.json's urdf_sha256): it was edited; identify again with the new URDF")
        m = URDFModel(urdf)
        if m.joint_names != self.joint_names:
            raise InputError(f"the detector model is for joints {self.joint_names} ({len(self.joint_names)}), the URDF "
                             f"{urdf} has {m.joint_names} ({m.n})")


def identify(urdf, sessions: list, observers: dict, rule: str = "fixed", safety: float = 1.2, robot: str = "",
             eps: float = 0.02, load_min_nm: float = 5.0, peak_quantile: float = 1.0) -> DetectorModel:
    """Drive model and thresholds from the collision-free samples of every session (``peak_quantile``: the fixed
    rule's peak, :func:`fit_thresholds`)."""
    return identify_rules(urdf, sessions, observers, (rule,), safety, robot, eps, load_min_nm, peak_quantile)[rule]


def identify_rules(urdf, sessions: list, observers: dict, rules: tuple, safety: float = 1.2, robot: str = "",
                   eps: float = 0.02, load_min_nm: float = 5.0, peak_quantile: float = 1.0) -> dict:
    """:func:`identify` for several threshold rules at once: ``rule -> DetectorModel``, the drive model and the
    residuals (which do not depend on the rule) computed once for all of them."""
    from . import __version__
    from .robot_model import URDFModel

    peak_quantile = check_peak_quantile(peak_quantile)
    drive = identify_drive_model([(s.ID[s.free], s.g[s.free], s.log.dq[s.free], s.log.tau[s.free]) for s in sessions],
                                 eps=eps, load_min_nm=load_min_nm)
    res = [residuals(s, drive, observers) for s in sessions]
    names = URDFModel(urdf).joint_names
    prov = {"package_version": __version__, "logs": [{"name": s.name, "sha256": s.sha256, "extras": s.extras_path,
                                                      "samples": int(s.t.size), "free_samples": int(s.free.sum())}
                                                     for s in sessions],
            "identified_range": operating_range(sessions)}
    if peak_quantile < 1.0:
        prov["peak_quantile"] = peak_quantile
    out = {}
    for rule in rules:
        th = {k: fit_thresholds([r[k] for r in res], sessions, rule, safety, k, robot, peak_quantile)
              for k in observers}
        out[rule] = DetectorModel(robot, _sha256(urdf), names, drive, observers, th, dict(prov))
    return out


def operating_range(sessions: list) -> dict:
    """Per joint, the range the sessions' collision-free samples visit: ``q_min``, ``q_max`` (rad), ``dq_min``,
    ``dq_max`` (signed, rad/s) and ``dq_abs_max`` (rad/s), lists of n."""
    q = np.concatenate([s.log.q[s.free] for s in sessions])
    dq = np.concatenate([s.log.dq[s.free] for s in sessions])
    return {"q_min": q.min(0).tolist(), "q_max": q.max(0).tolist(), "dq_min": dq.min(0).tolist(),
            "dq_max": dq.max(0).tolist(), "dq_abs_max": np.abs(dq).max(0).tolist()}


def coverage(identified: dict, session: Session) -> dict:
    """How much of the identified operating range (:func:`operating_range`) a session's collision-free samples
    cover, per joint: ``q`` the fraction of ``[q_min, q_max]`` inside the session's own position range, ``dq`` its
    largest speed over the identified one in the direction it covers least (capped at 1: a run that turns a joint
    one way only says nothing of its friction the other way; a model saved before the signed range was recorded
    is judged on the speed alone)."""
    run = operating_range([session])
    lo, hi = np.asarray(identified["q_min"]), np.asarray(identified["q_max"])
    span = np.maximum(hi - lo, 1e-12)
    inside = np.clip(np.minimum(hi, run["q_max"]) - np.maximum(lo, run["q_min"]), 0.0, None)
    if "dq_max" in identified and "dq_min" in identified:
        up = np.asarray(run["dq_max"]) / np.maximum(identified["dq_max"], 1e-12)
        down = np.asarray(run["dq_min"]) / np.minimum(identified["dq_min"], -1e-12)
        dq = np.clip(np.minimum(up, down), 0.0, 1.0)
    else:
        dq = np.minimum(np.asarray(run["dq_abs_max"]) / np.maximum(identified["dq_abs_max"], 1e-12), 1.0)
    return {"q": (inside / span).tolist(), "dq": dq.tolist()}


#: ``calibrate(..., region=True)``: a configuration is inside the calibration run's box when every joint lies within
#: its range widened by this fraction of the span, and at least :data:`REGION_MARGIN_RAD`
REGION_MARGIN = 0.1
REGION_MARGIN_RAD = 0.05
#: where a calibrated model keeps the model it was calibrated from (a guarded or region-bounded calibration)
FALLBACK_DIR = "uncalibrated"
#: the same, as the first region-bounded models named it
LEGACY_FALLBACK_DIR = "outside_region"
#: the gate of a guarded calibration (:func:`guard_gate`): its unconfirmed flags may sum to ``level_s`` seconds per
#: joint, forgotten with time constant ``tau_s``; a flag is confirmed when the model it was calibrated from flags
#: within ``confirm_s`` after it. Chosen on the UR10e's free logs (``nsomo-cosim robot-study``): calibrated on
#: another day than the one scored, the unguarded refit flags up to 22.7 % of a log, this gate 0.37 %
#: (0.05 / 60 / 0.2 s: 0.69 %; 0.1 / 30 / 0.5 s: 1.23 %); on another trajectory of the same day it keeps most of
#: the refit's gain (slow pulses: GM 389, NSOMO 372 of 408 against 393, 378 unguarded and 385, 365 uncalibrated)
GUARD = {"level_s": 0.03, "tau_s": 60.0, "confirm_s": 0.1}


def check_guard(guard: dict) -> None:
    """Refuse a guard whose parameters (:data:`GUARD`'s keys, seconds) are not finite numbers > 0."""
    for key, v in guard.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not (np.isfinite(v) and v > 0):
            raise InputError(f"guard {key} must be a finite number > 0 (s), got {v!r}")


def guard_gate(t, cal, unc, level_s: float, tau_s: float, confirm_s: float) -> np.ndarray:
    """Per sample and joint, whether a guarded calibration's own flags count (:data:`GUARD`).

    ``cal`` (N, n): the calibrated detector's flags; ``unc`` (N, n): those of the model it was calibrated from. A
    calibrated flag is *unconfirmed* where the uncalibrated detector flags no joint from that sample to
    ``confirm_s`` after it: a collision the uncalibrated detector also sees confirms the calibration's earlier
    flags, a drive model that does not hold today does not. The unconfirmed flags of each joint are summed
    (seconds), forgotten with time constant ``tau_s``, and the gate is open while that sum, as known at the
    sample (``confirm_s`` later than the flags it counts), is below ``level_s``. Causal with no look-ahead: each
    sample's gate uses flags up to ``confirm_s`` before it. By construction the calibration adds at most about
    ``level_s + confirm_s`` seconds of unconfirmed flags per joint at once, and ``level_s / tau_s`` of the time
    after that."""
    from scipy.signal import lfilter

    t = np.asarray(t, float)
    N = t.size
    if N < 2:  # no step to count over
        return np.ones(np.shape(cal), bool)
    h = float(np.median(np.diff(t)))
    D = max(1, int(round(confirm_s / h)))
    seen = np.concatenate([[0], np.cumsum(np.any(unc, axis=1))])  # uncalibrated flags on any joint, summed
    i = np.arange(N)
    confirmed = (seen[np.minimum(i + D + 1, N)] - seen[i]) > 0
    e = (cal & ~confirmed[:, None]).astype(float) * h
    total = lfilter([1.0], [1.0, -np.exp(-h / tau_s)], e, axis=0)
    known = np.concatenate([np.zeros((min(D, N), cal.shape[1])), total[:N - D]])  # the sum D samples ago
    return known < level_s


def in_region(region: dict, q) -> np.ndarray:
    """Per sample, whether every joint of ``q`` (N, n) lies in the region's box, widened by the margins."""
    lo, hi = np.asarray(region["q_min"], float), np.asarray(region["q_max"], float)
    pad = np.maximum(REGION_MARGIN * (hi - lo), REGION_MARGIN_RAD)
    return np.all((q >= lo - pad) & (q <= hi + pad), axis=1)


#: calibrated thresholds never drop below this fraction of the identified ones (:func:`calibrate`, method
#: ``"friction"``)
CALIBRATION_FLOOR = 1.0
#: a joint is calibrated only where the run covers at least this fraction of its identified position range and
#: speed (:func:`coverage`); elsewhere it keeps its identified friction, offset and threshold
MIN_COVERAGE = 0.5
#: the calibration methods of :func:`calibrate`
CALIBRATION_METHODS = ("refit", "friction")
#: the default method
CALIBRATION_METHOD = "refit"
#: margin of the ``"refit"`` method's thresholds over the calibration run's own peak residual: the smallest with
#: under 0.5 % false-alarm samples in every same-day check of the UR10e (calibrate on one log, score another of
#: the same day; 34 pairs, three observers; ``nsomo-cosim robot-study``): worst 1.19 % at 1.2, 0.91 % at 1.3,
#: 0.60 % at 1.4, 0.39 % at 1.5
REFIT_SAFETY = 1.5
#: the ``"refit"`` method widens a joint's threshold beyond the identified one only where the identified threshold
#: would flag more than this fraction of the calibration run's samples (with the refitted drive model): a wider
#: threshold costs detection on the day's other motions (UR10e, calibrated on its joint-2-only run: joint 2's
#: threshold 2.3 x wider, 2 of 12 slow pulses lost on each other run of that day, where the identified one flagged
#: 0.13 % of the run)
WIDEN_FRACTION = 0.001


def _merge_thresholds(old: Threshold, new: Threshold, joints) -> Threshold:
    """Per joint, ``new`` where ``joints`` is true, else ``old`` (same rule; TVDTs of the same gamma)."""
    j = np.asarray(joints, bool)
    if old.rule == "fixed":
        return Threshold("fixed", new.safety, np.where(j, new.fixed, old.fixed))
    a, b = old.tvdt, new.tvdt
    rows = j[:, None]
    lo = None if a.w_min is None or b.w_min is None else np.where(rows, b.w_min, a.w_min)
    hi = None if a.w_max is None or b.w_max is None else np.where(rows, b.w_max, a.w_max)
    fit = {**a.fit, "calibration_refit": {f"joint{i + 1}": b.fit.get(f"joint{i + 1}") for i in np.flatnonzero(j)}}
    return Threshold("tvdt", new.safety, None, TVDT(np.where(rows, b.theta, a.theta), np.where(j, b.v_upper, a.v_upper),
                                                    np.where(j, b.v_lower, a.v_lower), a.gamma, a.robot, a.observer,
                                                    fit, lo, hi))


def calibrated_from(model: DetectorModel) -> tuple[DetectorModel, str | None]:
    """The model a calibration of ``model`` starts from, and the run of the calibration it replaces: ``model`` and
    None for a model not calibrated; for one calibrated already, the model it was calibrated from (its
    ``fallback``) and its calibration run. A calibrated model that kept no fallback (unguarded, no region) is
    refused."""
    replaces = None
    while "calibration" in model.provenance:
        if model.fallback is None:
            raise InputError(f"this detector model is calibrated already (on "
                             f"{model.provenance['calibration'].get('log')}) without the guard or a region, so it "
                             "keeps no model to calibrate anew; calibrate the identified model instead")
        replaces = replaces or model.provenance["calibration"].get("log")
        model = model.fallback
    return model, replaces


def calibrate(model: DetectorModel, session: Session, min_fraction: float | None = None,
              safety: float | None = None, min_coverage: float = MIN_COVERAGE,
              method: str = CALIBRATION_METHOD, region: bool = False,
              guard: bool = True) -> tuple[DetectorModel, dict]:
    """Re-estimate the session-dependent parts on a collision-free run of the deployment session.

    Only the joints the run covers (at least ``min_coverage`` of the identified position range and of the
    identified speed, :func:`coverage`) are calibrated; the others keep their identified drive model and
    thresholds, since a run that holds a joint still says nothing of its friction in motion.

    ``method="refit"`` (default): per covered joint, the drive model is identified anew on the run (scale,
    friction and offset: what changes between sessions) and the thresholds are fitted on the run's residuals with
    the identified rule and ``safety`` (default :data:`REFIT_SAFETY`, 1.5; a TVDT keeps its gamma), never below
    ``min_fraction`` (default 0) of the identified ones, and wider than identified only where the identified
    threshold flags more than :data:`WIDEN_FRACTION` of the run's samples. On the UR10e, calibrated on one
    trajectory and scored on another of the same day, this narrows GM's and NSOMO's thresholds to 0.22-0.34 of the
    cross-day ones with at most 0.39 % false-alarm samples (``nsomo-cosim robot-study``).

    ``method="friction"``: the drive model's friction level and offset are re-fitted (scale and shape kept),
    then each threshold's scale: the run's need, ``safety × max |r| / half-width`` (``safety`` default: each
    identified threshold's factor), never below ``min_fraction`` (default :data:`CALIBRATION_FLOOR`, 1) of the
    identified thresholds. With the floor of 1 it never narrows a threshold, so it cannot add false alarms where
    the identified detector had none; narrowing on its evidence (the old floor of 0.5) made false alarms worse on
    another trajectory of the same day (M0609's held-back log: GM 0.40 -> 3.32 %).

    ``region=True`` bounds the calibration by its run: it detects only inside the box of configurations the run
    visited (:func:`in_region`), and ``model`` itself detects outside, its own drive model and thresholds on its
    own observers' residuals (:func:`detect` runs both). On the UR10e and the Panda log it is "never worse" in
    every same-day check and cuts the false alarms of a calibration on another day 3-8 ×, at the price of most of
    a same-day calibration's gain where the day's trajectories differ (docs/detection.md).

    ``guard=True`` (default): ``model`` keeps flagging beside the calibration, whose own flags count only while
    :func:`guard_gate` is open (:data:`GUARD`): every collision ``model`` finds is found, no later. On the UR10e
    it is not worse than uncalibrated in every same-day and other-day check (worst 0.24 / 0.37 % false-alarm
    samples; unguarded 0.39 / 22.7 %), at up to half the same-day gain where synthetic pulses are dense.

    A model calibrated already is calibrated anew from the model it was calibrated from (its ``fallback``): a new
    calibration replaces the old one (``report["replaces"]`` names the old run), so calibrating every morning does
    not stack the days' calibrations. A calibrated model that kept no fallback (unguarded, no region) is refused.

    The report gives the method, the coverage and which joints were calibrated."""
    model, replaces = calibrated_from(model)
    if method not in CALIBRATION_METHODS:
        raise InputError(f"calibration method must be one of {list(CALIBRATION_METHODS)}, got {method!r}")
    if safety is not None:
        check_safety("calibration safety factor", safety)
    if min_fraction is None:
        min_fraction = CALIBRATION_FLOOR if method == "friction" else 0.0
    if not (np.isfinite(min_fraction) and min_fraction >= 0):
        raise InputError(f"min_fraction must be a finite number >= 0, got {min_fraction}")
    free = session.free
    identified = model.provenance.get("identified_range")
    cover = coverage(identified, session) if identified else None
    covered = (np.ones(model.drive.n, bool) if cover is None else
               (np.asarray(cover["q"]) >= min_coverage) & (np.asarray(cover["dq"]) >= min_coverage))
    sig = (session.ID[free], session.g[free], session.log.dq[free], session.log.tau[free])
    th, report = {}, {"method": method}
    if method == "refit":
        run = identify_drive_model([sig], eps=model.drive.eps) if covered.any() else None  # once, for both merges
        drive = refit_drive_model(model.drive, run, covered) if covered.any() else model.drive
        res = residuals(session, drive, model.observers)
        sf = REFIT_SAFETY if safety is None else float(safety)
        fitted, takes = {}, {}
        for k, T in model.thresholds.items():
            if T.rule == "fixed":
                new = fit_thresholds([res[k]], [session], "fixed", sf, k, model.robot)
            else:
                new = Threshold("tvdt", sf, None, identify_tvdt(
                    res[k][free], session.log.q[free], session.log.dq[free], session.ddq[free],
                    gammas=(T.tvdt.gamma,), safety=sf, robot=T.tvdt.robot, observer=k))
            old_w = T.half_width()
            new = new.scaled(np.maximum(min_fraction * old_w / np.maximum(new.half_width(), 1e-12), 1.0))
            lo, hi = T.band(session)
            over = ((res[k] < lo) | (res[k] > hi))[free].mean(axis=0)  # the identified thresholds on today's residuals
            takes[k] = covered & ((new.half_width() <= old_w) | (over > WIDEN_FRACTION))
            fitted[k] = new
            report[k] = {"safety": sf, "identified_flags_fraction": over.tolist(),
                         "refitted_thresholds": takes[k].tolist()}
        # a joint keeps its identified drive model unless some observer's threshold is refitted on it: a refit that
        # changes no threshold would change the residual the identified thresholds were set for
        adopt = np.any(list(takes.values()), axis=0)
        drive = refit_drive_model(model.drive, run, adopt) if adopt.any() else model.drive
        for k, T in model.thresholds.items():
            th[k] = _merge_thresholds(T, fitted[k], takes[k])
            report[k]["threshold_scale"] = (th[k].half_width() / T.half_width()).tolist()
        covered = adopt
    else:
        drive = calibrate_drive_model(model.drive, *sig, joints=covered)
        res = residuals(session, drive, model.observers)
        for k, T in model.thresholds.items():
            r = res[k][free]
            sf = T.safety if safety is None else float(safety)
            if T.rule == "fixed":
                need = sf * np.abs(r).max(axis=0) / T.fixed
            else:
                c = T.tvdt.center(session.log.q[free], session.log.dq[free], session.ddq[free])
                e = r - c
                need = sf * np.maximum(e.max(0) / np.maximum(T.tvdt.v_upper, 1e-12),
                                       -e.min(0) / np.maximum(T.tvdt.v_lower, 1e-12))
            factor = np.where(covered, np.maximum(need, min_fraction), 1.0)  # a joint the run does not cover
            th[k] = replace(T.scaled(factor), safety=sf)
            report[k] = {"threshold_scale": factor.tolist(), "safety": sf}
    report["coverage"] = cover
    report["replaces"] = replaces
    report["calibrated_joints"] = covered.tolist()
    report["region"] = bool(region)
    report["guard"] = dict(GUARD) if guard else None
    prov = {**model.provenance, "calibration": {"log": session.name, "sha256": session.sha256,
                                                "samples": int(session.t.size),
                                                "duration_s": float(session.t[-1] - session.t[0]),
                                                "min_fraction": min_fraction, **report}}
    box = None
    if region:
        run_range = operating_range([session])
        box = {"q_min": run_range["q_min"], "q_max": run_range["q_max"]}
    return DetectorModel(model.robot, model.urdf_sha256, model.joint_names, drive, model.observers, th, prov,
                         box, model if region or guard else None, report["guard"]), report


def detect(model: DetectorModel, session: Session) -> dict:
    """Residuals, threshold bands ``(lower, upper)`` and flags, each (N, n), per observer on a session."""
    if session.log.n != model.drive.n:
        raise InputError(f"the log has {session.log.n} joints, the detector model {model.drive.n}")
    res = residuals(session, model.drive, model.observers)
    bands = {k: model.thresholds[k].band(session) for k in res}
    flags = {k: indicator(res[k], *bands[k]) for k in res}
    if model.fallback is None:
        return {"residuals": res, "bands": bands, "flags": flags}
    out = detect(model.fallback, session)
    if model.guard is not None:  # the uncalibrated flags, and the calibrated ones while the gate is open
        flags = {k: out["flags"][k] | (f & guard_gate(session.t, f, out["flags"][k], **model.guard))
                 for k, f in flags.items()}
    if model.region is not None:  # outside the calibration run's region, the fallback model's residual and band
        inside = in_region(model.region, session.log.q)[:, None]
        res = {k: np.where(inside, r, out["residuals"][k]) for k, r in res.items()}
        bands = {k: (np.where(inside, lo, out["bands"][k][0]), np.where(inside, hi, out["bands"][k][1]))
                 for k, (lo, hi) in bands.items()}
        flags = {k: np.where(inside, f, out["flags"][k]) for k, f in flags.items()}
    return {"residuals": res, "bands": bands, "flags": flags}


