"""The theory for a user's own observers: ``nsomo-cosim verify --model DIR`` or ``--config OBS.toml --rate HZ``.

Per observer and joint, at the user's sample time ``h`` and discretisation, each claim is decided twice, by the
formula and by running the package's own observer update (:func:`nsomo_cosim.observers.run_observer`, the code
that will run) on momentum series whose answer is known (an exact robot model: ``tau = beta = 0``):

* **stability** of the update: explicit GM needs ``h K < 2`` (eq. 14 by Euler: the error's pole ``1 - h K``);
  explicit NSOMO ``h k (1 + k2) / mu < 2`` (the guard the FMU applies: the NRL's slope at an error of
  1 N·m·s); SOMO's explicit update, and every implicit or exact update, have no step bound (said so). Simulated:
  a momentum jump of 1 N·m·s, which a stable update forgets and an unstable one amplifies;
* **reaching a torque step** of ``step_nm`` (default 2 x the joint's threshold, or 10 N·m): samples until the
  residual is within 5 % of the step (GM: the closed form ``ceil(log 0.05 / log|1 - h K|)``), and, for NSOMO,
  Theorem 2's corrected reaching bound (``theorems.corrected_reaching_bound``, a continuous-time bound
  on the time the error takes to reach the sliding surface);
* **the disturbance bound** of Theorem 3 for that step (NSOMO): the corrected bound on the ultimate error, the
  exact one (the root of ``phi(x) = Delta``), whether the paper's own bound holds for these gains, and the
  simulated steady error;
* **the chatter band** of the update at this rate in free motion after a disturbance (the residual's largest
  excursion over the last quarter of a run whose external torque went back to 0; explicit NSOMO: the period-2
  orbit of ``nsomo_cosim.analysis.discrete_maps.discrete_nsomo``);
* **the smallest constant external torque detected at every steady sample**: the threshold plus the chatter
  band, and how many samples after its onset the first flag comes.

``verdicts.json`` has the fields of the paper-grid ``verify`` (claim, params, claimed, computed, holds,
counterexample, corrected_bound, method, tolerance) plus ``observer`` and ``joint``; ``report.md`` is one table.
"""

from __future__ import annotations

import math
import time
from dataclasses import fields, replace

import numpy as np

from nsomo_cosim import detector_model as DM
from nsomo_cosim.errors import InputError
from nsomo_cosim.observers import observer_from_params, run_observer
from nsomo_cosim.results import result_folder, versions, write_json

from . import discrete_maps as dm
from . import theorems as th
from ._report import Report

__all__ = ["check_observers", "verify_model", "stability_bound", "one_line"]

#: the step a reaching time is measured to (fraction of the step left)
SETTLE = 0.05
#: the largest torque step ``--step`` takes (N·m)
MAX_STEP_NM = 1e6


def stability_bound(name: str, params) -> np.ndarray | None:
    """Per joint, the quantity the explicit update needs below 2 divided by ``h`` (so that ``h x < 2``):
    GM ``K``, NSOMO ``k (1 + k2) / mu``; ``None`` where the update has no step bound."""
    if params.discretization != "euler" or name == "SOMO":
        return None
    if name == "GM":
        return np.atleast_1d(np.asarray(params.K, float))
    k, k2, mu = (np.asarray(getattr(params, f), float) for f in ("k", "k2", "mu"))
    return np.atleast_1d(k * (1 + k2) / mu)


def _joint(params, j, n):
    """Joint ``j``'s parameters (of ``n``) as a one-joint parameter set."""
    return replace(params, **{f.name: float(np.broadcast_to(np.asarray(getattr(params, f.name), float), (n,))[j])
                              for f in fields(params) if not isinstance(getattr(params, f.name), str)})


def _run(name, params, n, h, p):
    """The observer's residual on the momentum series ``p`` (N, n) at step ``h``, exact model, each joint run on
    its own (the updates are per joint, and one joint that diverges stops a run of all of them)."""
    t = h * np.arange(p.shape[0])
    out = np.empty(p.shape)
    for j in range(n):
        pj = p[:, j:j + 1]
        z = np.zeros_like(pj)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                out[:, j] = np.asarray(run_observer(observer_from_params(_joint(params, j, n), 1), t, z, pj, z),
                                       float).ravel()
        except InputError as exc:  # the update diverged: run_observer refuses non-finite states
            if "diverged" not in str(exc):
                raise
            out[:, j] = np.inf
    return out


def _nrl(params, j, n) -> th.NRLParams:
    """Joint ``j``'s NRL gains (of ``n``) as the theorems' scalar parameters."""
    q = _joint(params, j, n)
    return th.NRLParams(**{k: float(getattr(q, k)) for k in ("k", "mu", "alpha", "beta", "k2")})


def _verdict(claim, obs, j, params, claimed, computed, holds, method, tolerance, **extra):
    v = {"claim": claim, "observer": obs, "joint": j + 1, "params": params, "claimed": claimed, "computed": computed,
         "holds": bool(holds), "counterexample": extra.pop("counterexample", None),
         "corrected_bound": extra.pop("corrected_bound", None), "method": method, "tolerance": tolerance}
    v.update(extra)
    return v


def check_observers(observers: dict, h: float, n: int, thresholds: dict | None = None,
                    step_nm: np.ndarray | None = None, seconds: float = 6.0) -> list[dict]:
    """The verdicts of the module docstring for ``observers`` (name -> parameters) at step ``h`` (s), ``n``
    joints, with the thresholds ``thresholds[name]`` (n,) N·m where known."""
    if not (isinstance(h, float | int) and math.isfinite(h) and 0 < h <= 1.0):
        raise InputError(f"the sample time must be in (0, 1] s, got {h!r}")
    N = int(round(seconds / h))
    if N < 20:
        raise InputError(f"{seconds} s at {h} s per sample is too short to judge")
    k = np.arange(N)
    out = []
    for name, par in observers.items():
        thr = None if not thresholds or name not in thresholds else np.broadcast_to(
            np.asarray(thresholds[name], float), (n,))
        step = (2 * thr if thr is not None else np.full(n, 10.0)) if step_nm is None else np.broadcast_to(
            np.asarray(step_nm, float), (n,))
        common = {"discretization": par.discretization, "quadrature": par.quadrature, "h": h}
        gains = {f.name: np.broadcast_to(np.asarray(getattr(par, f.name), float), (n,)).tolist()
                 for f in fields(par) if not isinstance(getattr(par, f.name), str)}
        # 1. stability: a momentum jump of 1 N·m·s at the second sample
        jump = np.where(k[:, None] >= 1, 1.0, 0.0) * np.ones(n)
        r_jump = _run(name, par, n, h, jump)
        tail = slice(3 * N // 4, None)
        bound = stability_bound(name, par)
        bound = None if bound is None else np.broadcast_to(bound, (n,))
        stable = np.ones(n, bool)
        for j in range(n):
            pj = {**common, **{g: v[j] for g, v in gains.items()}}
            grew = not np.all(np.isfinite(r_jump[:, j])) or np.nanmax(np.abs(r_jump[tail, j])) > 1e3 * max(
                1.0, float(np.abs(r_jump[1:20, j]).max()))
            if bound is None:
                stable[j] = not grew
                out.append(_verdict("stability", name, j, pj, "no step bound", bool(not grew), not grew,
                                    f"{par.discretization} update: unconditionally stable by construction; "
                                    "simulated: a 1 N·m·s momentum jump, residual bounded over the run",
                                    "finite and not growing 1000-fold", margin=None))
                continue
            hx = float(h * bound[j])
            stable[j] = hx < 2 and not grew
            out.append(_verdict("stability", name, j, pj, "h·gain < 2", hx, hx < 2 and not grew,
                                f"explicit {name}: h·gain = {hx:.4g} ({'K' if name == 'GM' else 'k (1 + k2) / mu'}); "
                                "simulated: a 1 N·m·s momentum jump through the package's update",
                                "analytic bound and simulation agree", margin=2 - hx,
                                largest_stable_h=2 / float(bound[j]), simulation_diverged=bool(grew),
                                counterexample=None if hx < 2 else {"h": h, "h_gain": hx}))
        # 2.-4. a torque step, then back to 0
        on = N // 2
        ramp = np.where(k < on, k, on) * h  # the time the step acted: p = step x that
        r_step = _run(name, par, n, h, ramp[:, None] * step)
        for j in np.flatnonzero(stable):  # an unstable update has no step answer, band or sensitivity to judge
            pj = {**common, **{g: v[j] for g, v in gains.items()}, "step_nm": float(step[j])}
            r = r_step[:on, j]
            ok = np.isfinite(r).all()
            within = np.flatnonzero(np.abs(r - step[j]) > SETTLE * step[j]) if ok else np.array([on])
            n_reach = int(within[-1] + 1) if within.size else 0
            if name == "GM" and par.discretization == "euler":
                pole = abs(1 - h * gains["K"][j])
                closed = math.ceil(math.log(SETTLE) / math.log(pole)) if 0 < pole < 1 else None
                claimed = closed
                holds = closed is not None and abs(n_reach - closed) <= 1
                method = "closed form ceil(log 0.05 / log|1 - h K|) against the simulated step response"
            else:
                claimed = None
                holds = ok and n_reach < on // 2  # settled, and stays so for the second half of the step
                method = "simulated step response of the package's update (settled over the step's second half)"
            extra = {}
            if name == "NSOMO":
                nrl = _nrl(par, j, n)
                extra["corrected_reaching_bound_s"] = th.corrected_reaching_bound(nrl)
                extra["paper_reaching_bound_s"] = th.claimed_reaching_bound(nrl)
            out.append(_verdict("step_reaching", name, j, pj, claimed, n_reach, holds, method,
                                "closed form within one sample" if claimed is not None else
                                "within 5 % from half-way through the step on",
                                samples=n_reach, seconds=n_reach * h, **extra))
            if name == "NSOMO":
                nrl = _nrl(par, j, n)
                delta = float(step[j])
                exact = th.ultimate_bound_exact(delta, nrl)
                corrected = th.corrected_ultimate_bound(delta, nrl)
                paper = th.claimed_ultimate_bound(delta, nrl)
                band = float(np.abs(r[on // 2:] - step[j]).max()) if ok else float("inf")
                out.append(_verdict("disturbance_bound", name, j, pj, paper, exact, exact <= corrected * (1 + 1e-12),
                                    "Theorem 3 for tau_ext = Delta: the exact ultimate |p~| (root of phi(x) = Delta), "
                                    "the corrected bound, the paper's eq. (29)",
                                    "exact <= corrected bound", corrected_bound=corrected,
                                    paper_bound_holds=bool(exact <= paper * (1 + 1e-12)),
                                    simulated_residual_band_nm=band))
        # chatter band after the torque went back to 0, and the smallest detectable constant torque
        for j in np.flatnonzero(stable):
            pj = {**common, **{g: v[j] for g, v in gains.items()}}
            rr = r_step[on:, j]
            band = float(np.abs(rr[len(rr) // 2:]).max()) if np.isfinite(rr).all() else float("inf")
            analytic = None
            if name == "NSOMO" and par.discretization == "euler":
                analytic = dm.discrete_nsomo(h, _nrl(par, j, n), tau_ext=0.0, x0=np.array([1.0]), n_iter=4000)[
                    "analytic_period2_r"]
            out.append(_verdict("chatter_band", name, j, pj, analytic, band,
                                analytic is None or band <= analytic * (1 + 1e-6) + 1e-9,
                                "the residual's largest |r| over the last quarter of free motion after the step; "
                                "explicit NSOMO: against the period-2 orbit 2 x_c / h",
                                "simulated band within the analytic orbit", samples_per_period=2 if analytic else None))
            if thr is None:
                continue
            c = float(thr[j] + band) * (1 + 1e-6) + 1e-9
            r_c = _run(name, par, n, h, (k * h)[:, None] * np.where(np.arange(n) == j, c, 0.0))[:, j]
            above = np.flatnonzero(np.abs(r_c) > thr[j])
            first = int(above[0]) if above.size else None
            steady_ok = bool(np.all(np.abs(r_c[N // 2:]) > thr[j]))
            out.append(_verdict("smallest_detectable_torque", name, j, {**pj, "threshold_nm": float(thr[j])},
                                float(thr[j] + band), c, steady_ok and first is not None,
                                "threshold + chatter band; simulated: a constant torque of that size flags at every "
                                "steady sample", "every sample of the second half over the threshold",
                                samples_to_first_flag=first,
                                seconds_to_first_flag=None if first is None else first * h))
    return out


def verify_model(out, model=None, config=None, rate_hz=None, step_nm=None, overwrite: bool = False) -> dict:
    """Write ``out`` (``verdicts.json``, ``report.md``, ``report.html``) for a detector model folder or an
    observer config at ``rate_hz``; returns the verdicts and the wall time."""
    t0 = time.perf_counter()
    if step_nm is not None and not (isinstance(step_nm, int | float) and math.isfinite(step_nm)
                                    and 0 < step_nm <= MAX_STEP_NM):
        raise InputError(f"--step must be a torque in (0, {MAX_STEP_NM:g}] N·m, got {step_nm!r}")
    if (model is None) == (config is None):
        raise InputError("give a detector model (--model DIR) or an observer config (--config OBS.toml --rate HZ)")
    if model is not None:
        m = DM.DetectorModel.load(model)
        fs = m.sample_rate_hz if rate_hz is None else rate_hz
        if fs is None:
            raise InputError(f"{model}/model.json records no sample rate; pass --rate HZ")
        observers, n = m.observers, m.drive.n
        thresholds = {k: T.half_width() for k, T in m.thresholds.items()}
        source = f"detector model {model}"
    else:
        if rate_hz is None:
            raise InputError("--config needs --rate HZ (the sample rate the observers will run at)")
        observers = DM.load_observer_config(config)
        thresholds, fs = None, rate_hz
        sizes = {np.size(getattr(p, f.name)) for p in observers.values() for f in fields(p)
                 if not isinstance(getattr(p, f.name), str)}
        n = max(sizes)
        if not sizes <= {1, n}:
            raise InputError(f"{config}: per-joint gains must have one entry or n; got lists of {sorted(sizes)}")
        source = f"observer config {config}"
    if not (isinstance(fs, int | float) and math.isfinite(fs) and 1.0 <= fs <= 1e6):
        raise InputError(f"the sample rate must be in [1, 1e6] Hz, got {fs!r}")
    observers = {k: replace(v) for k, v in observers.items()}
    with result_folder(out, overwrite=overwrite) as tmp:
        verdicts = check_observers(observers, 1.0 / fs, n, thresholds, step_nm)
        wall = time.perf_counter() - t0
        write_json(tmp / "verdicts.json", {"source": source, "sample_rate_hz": fs, "verdicts": verdicts,
                                           "wall_s": wall, "versions": versions()})
        _report(verdicts, source, fs, wall).write(tmp)
    return {"verdicts": verdicts, "wall_s": wall, "sample_rate_hz": fs}


def _fmt(x, nd=3):
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | float):
        return f"{x:.{nd}g}" if math.isfinite(x) else str(x)
    return str(x)


def _report(verdicts, source, fs, wall) -> Report:
    R = Report("The theory for these observers")
    R.p(f"{source}, at {fs:g} Hz (h = {1 / fs:.4g} s). Regenerate with `nsomo-cosim verify --model DIR` or "
        f"`--config OBS.toml --rate HZ`. Every claim is decided by its formula and by the package's own update run "
        f"on a momentum whose answer is known. Wall {wall:.1f} s.")
    rows = {}
    for v in verdicts:
        key = (v["observer"], v["joint"])
        rows.setdefault(key, {})[v["claim"]] = v
    table = []
    for (obs, j), c in rows.items():
        st = c["stability"]
        word = "stable" if st["holds"] else "**unstable**"
        stab = ("stable (no bound)" if st["margin"] is None else
                f"{word}, h·gain {st['computed']:.3g} (margin {st['margin']:.3g})")
        reach = c.get("step_reaching")
        if reach is None:
            table.append([obs, j, stab, "not judged (unstable)", "–", "–"])
            continue
        chat = c["chatter_band"]
        small = c.get("smallest_detectable_torque")
        answer = (f"{reach['samples']} ({1e3 * reach['seconds']:.0f} ms) to 5 % of {reach['params']['step_nm']:.3g} N·m"
                  if reach["holds"] else f"not within 5 % of {reach['params']['step_nm']:.3g} N·m (chatter)")
        table.append([obs, j, stab, answer, _fmt(chat["computed"]),
                      "–" if small is None else f"{small['claimed']:.3g} N·m, first flag after "
                      f"{_fmt(small['samples_to_first_flag'])} samples"])
    R.table(["observer", "joint", "stability of the update", "torque step", "chatter band (N·m)",
             "smallest constant torque detected"], table)
    bad = [v for v in verdicts if not v["holds"]]
    R.p(f"{len(verdicts)} verdicts, {len(bad)} not holding" + (": " + "; ".join(
        f"{v['observer']} joint {v['joint']} {v['claim']}" for v in bad[:12]) if bad else "."))
    return R


def one_line(verdicts: list[dict]) -> str:
    """The outcome in one line: unstable updates named, else the largest step reaching time."""
    unstable = sorted({f"{v['observer']} j{v['joint']}" for v in verdicts if v["claim"] == "stability"
                       and not v["holds"]})
    if unstable:
        return f"theory check: the explicit update is UNSTABLE at this rate for {', '.join(unstable)}"
    reach = [v for v in verdicts if v["claim"] == "step_reaching"]
    unsettled = sorted({f"{v['observer']} j{v['joint']}" for v in reach if not v["holds"]})
    settled = [v for v in reach if v["holds"]]
    worst = max(settled, key=lambda v: v["samples"]) if settled else None
    line = "theory check: every update stable at this rate"
    if worst:
        line += f"; slowest step answer {worst['observer']} j{worst['joint']}, {worst['samples']} samples"
    if unsettled:
        line += f"; not within 5 % of the step (chatter): {', '.join(unsettled)}"
    return line

