"""Detection that transfers to new days and new trajectories, measured on any robot's collision-free logs.

``nsomo-cosim robot-study --data DIR --out OUT`` runs the recorded-log protocol on a folder of logs (a URDF,
extras files and collision-free CSV logs or bags) described by a manifest: its URDF, and per log its file, the
day it was recorded and its extras (``DIR/study.toml``, ``--manifest FILE``, or one of the manifests this package
ships in ``analysis/studies/`` whose files are all in ``DIR``; without ``--data``, the packaged M0609 folder).
Everything goes through the package's own ``offline identify`` / ``calibrate`` path
(:mod:`nsomo_cosim.detector_model`), scored with the standard metrics of :mod:`nsomo_cosim.scoring`:

1. **leave one day out**: identify on every log of the other days; on each log of the left-out day, the
   false-alarm samples (the logs are collision-free) and the detection of synthetic trapezoidal pulses (30 ms
   rise, 0.3 s hold, 2 x the largest observer threshold per joint) added to its torque;
2. **calibrate on another trajectory of the same day**: with the same identification, calibrate on one log of
   the left-out day and score another log of that day (a different trajectory), beside the uncalibrated
   score of that log, for each of :data:`CALIBRATIONS` (the package's guarded ``refit``, the same unguarded, the
   ``friction`` method, the old narrowing rule, and ``refit`` bounded by its run's region), with the pulses of
   the uncalibrated model so that delays compare; and calibrated on a log of another day (:data:`OTHER_DAY`, a
   misuse, to show what it costs);
3. **leave one log out**: identify on every other log (the same day's other trajectories included) and score the
   left-out one;
4. **deployment**: identify on every log, as ``offline identify`` on all of a robot's free logs, then calibrate on
   one log and score each other one (:data:`DEPLOYMENT`), beside the identified model's score of it. The scored log
   is one the identification saw, so its uncalibrated score is in-sample; the calibration's is not. It is the only
   calibration check of a robot with one log per day (the M0609).

A calibration is "not worse" in a check (:func:`not_worse`) when none of its observers has more false-alarm samples
than the uncalibrated detector on the same log or the 0.5 % budget, and each finds every slow pulse the
uncalibrated one finds, no later. Results: ``OUT/report.md``, ``report.html``, ``study.json``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim._files import load_toml
from nsomo_cosim._validation import check_safety
from nsomo_cosim.errors import InputError
from nsomo_cosim.resources import data_path
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.scoring import FALSE_ALARM_BUDGET

from ._options import add_out_options
from ._progress import Stages
from ._report import Report

__all__ = ["StudyLog", "load_manifest", "find_manifest", "run_study", "register", "MANIFESTS"]

#: the manifests this package ships (file names only: the data of a robot without a stated licence stays out)
MANIFESTS = Path(__file__).parent / "studies"
#: the calibrations compared on another trajectory of the same day: the package's default (``refit``), the
#: friction-only method with thresholds never narrowed (the default before), and the one before that (thresholds
#: down to half the identified ones, every joint calibrated whatever the run covers), and the default bounded by
#: its run's configurations (``calibrate(..., region=True)``, ``offline calibrate --region``)
CALIBRATIONS = {"calibrated": {}, "refit_unguarded": {"guard": False}, "friction_floor_1": {"method": "friction"},
                "narrowing_floor_0.5": {"method": "friction", "min_fraction": 0.5, "min_coverage": 0.0,
                                        "guard": False},
                "refit_region": {"region": True}}
#: the report's column heads of the calibrations
HEADERS = {"uncalibrated": "uncal.", "calibrated": "refit, guarded (default)", "refit_unguarded": "refit unguarded",
           "friction_floor_1": "friction, floor 1", "narrowing_floor_0.5": "old: floor 0.5",
           "refit_region": "refit, region"}
#: the calibrations also judged when the calibration run is from another day than the scored log (a misuse: the
#: calibration is for the deployment day)
OTHER_DAY = ("calibrated", "refit_unguarded", "friction_floor_1", "refit_region")
#: the calibrations judged in the deployment protocol (identified on every log, calibrated on one, scored on another)
DEPLOYMENT = OTHER_DAY
#: the second pulse family: as large as the largest uncalibrated threshold, rising over 150 ms (real collisions
#: rise slowly; the first family, 2 x over 30 ms, is found by every detector in a few samples)
SLOW_PULSE = {"pulse_factor": 1.0, "rise_s": 0.15}
#: the safety factor of every identification by default (the smallest with every same-day UR10e check under 0.5 %)
STUDY_SAFETY = 1.5
#: the false-alarm budget (:data:`nsomo_cosim.scoring.FALSE_ALARM_BUDGET`): under it a calibration's extra false
#: alarms are allowed if it detects no fewer slow pulses, no later
FA_BUDGET = FALSE_ALARM_BUDGET


@dataclass(frozen=True)
class StudyLog:
    path: Path
    day: str
    extras: Path | None
    #: a time slice of the file (s from its first sample), for a robot with one long run (the Panda log)
    start_s: float | None = None
    end_s: float | None = None

    @property
    def name(self) -> str:
        if self.start_s is None and self.end_s is None:
            return self.path.name
        return f"{self.path.name}[{self.start_s or 0:g}-{'' if self.end_s is None else f'{self.end_s:g}'}s]"

    def load(self, urdf):
        s = DM.load_session(urdf, self.path, self.extras)
        if self.start_s is None and self.end_s is None:
            return s
        x = s.t - s.t[0]
        keep = (x >= (self.start_s or 0.0)) & (x < (np.inf if self.end_s is None else self.end_s))
        if keep.sum() < 200:
            raise InputError(f"the slice {self.name} holds {int(keep.sum())} samples; a study log needs 200 or more")
        return replace(s.select(keep), name=self.name)


def _existing(folder: Path, name: str) -> Path | None:
    """``folder/name``, or the same without ``.gz`` (a user's uncompressed copy)."""
    for cand in (name, name[:-3] if name.endswith(".gz") else None):
        if cand and (folder / cand).is_file():
            return folder / cand
    return None


def load_manifest(path, folder) -> tuple[str, Path, list[StudyLog]]:
    """``(robot, urdf, logs)`` of a study manifest (TOML: ``robot``, ``urdf``, ``[[log]]`` tables with ``file``,
    ``day``, optional ``extras`` and optional ``start_s`` / ``end_s`` (a time slice of the file, s from its first
    sample), all names relative to ``folder``); a missing file is named."""
    d = load_toml(path, "study manifest")
    folder = Path(folder)
    unknown = set(d) - {"robot", "urdf", "log"}
    if unknown:
        raise InputError(f"study manifest {path}: unknown key(s) {sorted(unknown)}; it takes robot, urdf, [[log]]")
    if not isinstance(d.get("urdf"), str) or not isinstance(d.get("log"), list) or not d["log"]:
        raise InputError(f"study manifest {path} needs urdf = \"FILE\" and at least one [[log]] table")
    urdf = _existing(folder, d["urdf"])
    if urdf is None:
        raise InputError(f"study manifest {path}: the URDF {d['urdf']} is not in {folder}")
    logs = []
    for i, e in enumerate(d["log"]):
        if not isinstance(e, dict) or not isinstance(e.get("file"), str) or not isinstance(e.get("day"), str) or \
                set(e) - {"file", "day", "extras", "start_s", "end_s"}:
            raise InputError(f"study manifest {path}, [[log]] {i + 1}: give file = \"...\", day = \"...\" and "
                             f"optionally extras = \"...\", start_s, end_s, got {e!r:.80}")
        cut = [e.get(k) for k in ("start_s", "end_s")]
        if any(c is not None and (isinstance(c, bool) or not isinstance(c, int | float) or not np.isfinite(c)
                                  or c < 0) for c in cut) or (None not in cut and cut[1] <= cut[0]):
            raise InputError(f"study manifest {path}, [[log]] {i + 1}: start_s and end_s must be numbers >= 0 with "
                             f"start_s < end_s, got {cut}")
        f = _existing(folder, e["file"])
        if f is None:
            raise InputError(f"study manifest {path}: the log {e['file']} is not in {folder}")
        ex = None
        if "extras" in e:
            ex = _existing(folder, e["extras"])
            if ex is None:
                raise InputError(f"study manifest {path}: the extras file {e['extras']} is not in {folder}")
        logs.append(StudyLog(f, e["day"], ex, *(None if c is None else float(c) for c in cut)))
    if len({lg.name for lg in logs}) < len(logs):
        raise InputError(f"study manifest {path}: a log (or slice) is listed twice")
    if len(logs) < 2:
        raise InputError(f"study manifest {path}: a study needs at least two logs")
    return str(d.get("robot", "")), urdf, logs


def find_manifest(folder, manifest=None) -> Path:
    """The manifest for ``folder``: ``manifest`` if given, else ``folder/study.toml``, else the one shipped
    manifest whose URDF and logs are all in ``folder``."""
    folder = Path(folder)
    if manifest is not None:
        return Path(manifest)
    if (folder / "study.toml").is_file():
        return folder / "study.toml"
    for m in sorted(MANIFESTS.glob("*.toml")):
        try:
            load_manifest(m, folder)
        except InputError:
            continue
        return m
    raise InputError(f"{folder} has no study.toml and matches none of the shipped manifests "
                     f"({', '.join(p.stem for p in sorted(MANIFESTS.glob('*.toml')))}); write one (file, day, extras "
                     "per log: analysis/studies/ur10e.toml shows the form) and pass --manifest")


def _summary(scores: dict, slow: dict | None = None) -> dict:
    out = {k: {"false_alarm_fraction": v["false_alarm_fraction"], "pulses": f"{v['pulses_detected']}/{v['pulses']}",
               "median_delay_ms": v["median_delay_ms"], "max_delay_ms": v["max_delay_ms"],
               "threshold_mean_nm": float(np.mean(v["thresholds_nm"]))} for k, v in scores.items()}
    for k, v in (slow or {}).items():
        out[k].update({"slow_pulses": f"{v['pulses_detected']}/{v['pulses']}", "slow_detected": v["pulses_detected"],
                       "slow_median_delay_ms": v["median_delay_ms"], "slow_delay_ms": v["pulse_delay_ms"]})
    return out


def _score(m, s, amp) -> dict:
    """Both pulse families on one log."""
    free = DM.detect(m, s)  # the free log's own detection, shared by both families
    return _summary(DE.score_free_log(m, s, amp, free=free), DE.score_free_log(m, s, amp, free=free, **SLOW_PULSE))


def not_worse(cal: dict, unc: dict) -> bool:
    """A calibration is not worse than the uncalibrated detector on a log when, for every observer, its
    false-alarm samples are no more than uncalibrated or under :data:`FA_BUDGET`, and every slow pulse the
    uncalibrated detector finds it finds too, no later (pulse by pulse, 1 ms of slack for the sample grid's
    rounding; a median over the pulses each finds would call a calibration that finds one more, late pulse
    "later")."""
    def ok(c, u):
        fa = c["false_alarm_fraction"] <= max(u["false_alarm_fraction"], FA_BUDGET)
        cd, ud = np.asarray(c["slow_delay_ms"], float), np.asarray(u["slow_delay_ms"], float)
        found = np.isfinite(ud)
        return fa and bool(np.all(np.isfinite(cd[found]) & (cd[found] <= ud[found] + 1.0)))
    return all(ok(cal[k], unc[k]) for k in unc)


#: the robots whose logs the package carries: ``--robot NAME`` without ``--data``
PACKAGED = ("doosan_m0609", "panda_gaz2019")


def _packaged_folder(robot: str, scratch: Path) -> tuple[Path, Path]:
    """``(folder, manifest)`` of a packaged robot; the Panda's log and URDF are written to ``scratch`` from the
    packaged files (its log is in the format of Gaz et al., its model a parameter table)."""
    if robot not in PACKAGED:
        raise InputError(f"--robot must be one of {list(PACKAGED)} (or pass --data DIR), got {robot!r}")
    if robot == "doosan_m0609":
        return data_path("doosan_m0609"), MANIFESTS / "m0609.toml"
    from nsomo_cosim.logs import write_log
    from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf

    log = load_gaz_log()
    write_log(scratch / "panda_log.csv", log.t, log.q, log.dq, log.tau)
    write_urdf(scratch / "panda_gaz2019.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="none")
    return scratch, MANIFESTS / "panda_gaz2019.toml"


def run_study(out, data=None, manifest=None, overwrite: bool = False, progress: bool = True, config=None,
              pulse_nm=None, robot: str | None = None, rule: str = "fixed", safety: float = STUDY_SAFETY,
              peak_quantile: float = 1.0, nsomo_discretization: str | None = None) -> dict:
    """Run the protocol of the module docstring and write ``out``; returns the study's figures. Without ``data``,
    the packaged logs of ``robot`` (:data:`PACKAGED`, default the M0609). ``pulse_nm``
    (per joint, N·m) fixes the pulses' reference amplitude, so that runs of different observers compare (default:
    the largest threshold among the model's observers, which depends on them). ``rule`` and ``safety``: the
    threshold rule and safety factor of every identification (``identify``'s, :data:`DM.RULES`, or ``"auto"``:
    :func:`nsomo_cosim.detector_eval.select_rule` on the identification logs, grouped by day).
    ``nsomo_discretization="auto"``: every identification first chooses NSOMO's update from its own logs, grouped
    the same way (:func:`nsomo_cosim.detector_eval.select_discretization`)."""
    if nsomo_discretization not in (None, "auto"):
        raise InputError(f"--nsomo-discretization takes auto, got {nsomo_discretization!r}")
    if rule != "auto":
        DM.check_rule(rule, "--rule: ")
    check_safety("--safety", safety)
    peak_quantile = DM.check_peak_quantile(peak_quantile, rule)
    if data is not None and robot is not None:
        raise InputError("give --data DIR (your robot's folder) or --robot NAME (a packaged one), not both")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="nsomo-study-") as scratch:
        if data is None:
            folder, default = _packaged_folder(robot or "doosan_m0609", Path(scratch))
            mpath = Path(manifest) if manifest is not None else default
            source = f"--robot {robot or 'doosan_m0609'}"
        else:
            folder = Path(data)
            mpath = find_manifest(folder, manifest)
            source = f"--data {folder}"
        return _run(out, folder, mpath, overwrite, progress, config, pulse_nm, source, rule, safety, peak_quantile,
                    nsomo_discretization)


def _run(out, folder, mpath, overwrite, progress, config, pulse_nm, source, rule, safety, peak_quantile,
         nsomo_discretization=None) -> dict:
    t_start = time.perf_counter()
    robot, urdf, logs = load_manifest(mpath, folder)

    say = Stages(progress)

    if pulse_nm is not None:
        pulse_nm = np.asarray(pulse_nm, float)
        if pulse_nm.ndim != 1 or not np.all(np.isfinite(pulse_nm)) or np.any(pulse_nm <= 0):
            raise InputError(f"--pulse-nm takes one positive amplitude per joint (N·m), got {pulse_nm.tolist()}")
    chosen = DM.load_observer_config(config) if config is not None else None  # refused before any work
    with result_folder(out, overwrite=overwrite) as tmp:  # claimed before the work
        say(f"{robot or urdf.stem}: loading {len(logs)} logs")
        S = {lg.name: lg.load(urdf) for lg in logs}
        fs = 1.0 / float(np.median(np.concatenate([np.diff(s.t) for s in S.values()])))
        n = next(iter(S.values())).log.n
        if pulse_nm is not None and pulse_nm.size != n:
            raise InputError(f"--pulse-nm has {pulse_nm.size} amplitudes for a robot of {n} joints")
        observers = chosen if chosen is not None else DM.default_observers(fs)
        days = sorted({lg.day for lg in logs})
        by_day = {d: [lg.name for lg in logs if lg.day == d] for d in days}

        def amplitude(m):  # the pulses' reference: fixed by --pulse-nm, else the model's largest threshold
            return DE.pulse_amplitude(m) if pulse_nm is None else pulse_nm

        selections = []
        day_of = {lg.name: lg.day for lg in logs}

        def identify(names):
            # the choices are made on the identification logs alone, their days (or, within one day, logs) left out
            groups = [day_of[n] for n in names] if len({day_of[n] for n in names}) > 1 else list(names)
            obs, chosen = observers, {"identified_on": list(names)}
            if nsomo_discretization == "auto" and "NSOMO" in observers:
                obs, rep = DE.select_discretization(urdf, [S[n] for n in names], groups, observers,
                                                    "fixed" if rule == "auto" else rule, safety, robot,
                                                    peak_quantile=peak_quantile)
                chosen["nsomo_discretization"] = rep["choice"]
            if rule != "auto":
                m = DM.identify(urdf, [S[n] for n in names], obs, rule, safety, robot, peak_quantile=peak_quantile)
            else:
                m, rep = DE.select_rule(urdf, [S[n] for n in names], groups, obs, safety, robot,
                                        peak_quantile=peak_quantile)
                chosen["rules"] = {k: v["rule"] for k, v in rep.items()}
            if len(chosen) > 1:
                selections.append(chosen)
            return m

        def compare(m, calibrated, amp, unc, cal, test, labels, **where):
            """One calibration check: calibrate ``m`` on ``cal`` with each of ``labels``, score ``test``.
            ``calibrated`` holds ``m``'s calibrations already made, by ``(cal, label)``: a calibration run serves
            every log it is scored on."""
            row = {**where, "calibrated_on": cal, "log": test, "uncalibrated": unc}
            for label in labels:
                if (cal, label) not in calibrated:
                    calibrated[cal, label] = DM.calibrate(m, S[cal], **CALIBRATIONS[label])
                m2, rep = calibrated[cal, label]
                row[label] = _score(m2, S[test], amp)
                if label == "calibrated":
                    row["coverage"] = rep["coverage"]
                    row["calibrated_joints"] = rep["calibrated_joints"]
            for label in labels:
                row[f"{label}_no_more_false_alarms"] = all(
                    row[label][k]["false_alarm_fraction"] <= unc[k]["false_alarm_fraction"] for k in observers)
                row[f"{label}_not_worse"] = not_worse(row[label], unc)
            return row

        lodo, same_day, other_day = [], [], []
        for d in days if len(days) > 1 else []:
            train = [lg.name for lg in logs if lg.day != d]
            say(f"leave out {d}: identify on {len(train)} log(s) of the other days")
            m = identify(train)
            amp = amplitude(m)
            plain, calibrated = {}, {}
            for name in by_day[d]:
                plain[name] = _score(m, S[name], amp)
                lodo.append({"left_out_day": d, "log": name, "observers": plain[name],
                             "thresholds_nm": {k: T.half_width().tolist() for k, T in m.thresholds.items()}})
            for cal, test in itertools.permutations(by_day[d], 2):
                say(f"  calibrate on {cal}, score {test}")
                same_day.append(compare(m, calibrated, amp, plain[test], cal, test, CALIBRATIONS, day=d))
            say(f"  calibrate on each of the {len(train)} log(s) of the other days, score {d}")
            for cal in train if len(train) > 1 else []:  # calibrating on the one identification log changes nothing
                for test in by_day[d]:
                    other_day.append(compare(m, calibrated, amp, plain[test], cal, test, OTHER_DAY, day=d))
        if len(days) == 1:  # one day: identify on the logs other than the pair (the same set serves both orders)
            models = {}
            for cal, test in itertools.permutations([lg.name for lg in logs], 2):
                rest = tuple(lg.name for lg in logs if lg.name not in (cal, test))
                if not rest:
                    continue
                say(f"identify on {len(rest)} other log(s), calibrate on {cal}, score {test}")
                if rest not in models:
                    m = identify(list(rest))
                    models[rest] = (m, amplitude(m), {})
                m, amp, calibrated = models[rest]
                same_day.append(compare(m, calibrated, amp, _score(m, S[test], amp), cal, test, CALIBRATIONS,
                                        day=days[0]))
        lolo = []
        for lg in logs:
            say(f"leave out the log {lg.name}")
            m = identify([x.name for x in logs if x.name != lg.name])
            lolo.append({"log": lg.name, "day": lg.day,
                         "observers": _score(m, S[lg.name], amplitude(m))})
        deployment = []
        if len(logs) > 1:
            names = [lg.name for lg in logs]
            say(f"deployment: identify on all {len(names)} logs, calibrate on each, score the others")
            m = identify(names)
            amp = amplitude(m)
            plain, calibrated = {n: _score(m, S[n], amp) for n in names}, {}
            for cal, test in itertools.permutations(names, 2):
                deployment.append(compare(m, calibrated, amp, plain[test], cal, test, DEPLOYMENT, day=day_of[test],
                                          calibration_day=day_of[cal]))
        wall = time.perf_counter() - t_start
        result = {"robot": robot, "manifest": str(mpath), "data": str(folder), "source": source,
                  "sample_rate_hz": fs,
                  "pulse_reference_nm": None if pulse_nm is None else pulse_nm.tolist(), "slow_pulse": SLOW_PULSE,
                  "false_alarm_budget": FA_BUDGET, "rule": rule, "safety": safety, "peak_quantile": peak_quantile,
                  "nsomo_discretization": nsomo_discretization,
                  "rule_selections": selections,
                  "config": None if config is None else str(config),
                  "observers": {k: DM.params_to_dict(v) for k, v in observers.items()},
                  "leave_one_day_out": lodo, "calibration_same_day": same_day,
                  "calibration_other_day": other_day, "leave_one_log_out": lolo, "deployment": deployment,
                  "wall_s": wall, "versions": versions()}
        write_json(tmp / "study.json", result)
        _report(result, days).write(tmp)
    say(f"done in {wall:.0f} s")
    return result


def _cells(v: dict) -> list:
    med = "–" if not np.isfinite(v["median_delay_ms"]) else f"{v['median_delay_ms']:.0f}"
    mx = "–" if not np.isfinite(v["max_delay_ms"]) else f"{v['max_delay_ms']:.0f}"
    return [f"{100 * v['false_alarm_fraction']:.2f} %", v["pulses"], f"{med} / {mx}"]


def _pooled(values: list[dict]) -> list:
    def count(key):
        a = [tuple(int(x) for x in v[key].split("/")) for v in values]
        return f"{sum(x for x, _ in a)}/{sum(y for _, y in a)}"

    def med(key):
        d = [v[key] for v in values if np.isfinite(v[key])]
        return f"{np.median(d):.0f}" if d else "–"
    return [f"{100 * max(v['false_alarm_fraction'] for v in values):.2f} %", count("pulses"),
            med("median_delay_ms"), count("slow_pulses"), med("slow_median_delay_ms")]


def summary_rows(r: dict) -> list:
    """The report's summary: per check (and calibration) and observer, :func:`_pooled` over its logs."""
    checks = [("leave one day out", [x["observers"] for x in r["leave_one_day_out"]])]
    for label in ("uncalibrated", *CALIBRATIONS):
        checks.append((f"same day, {label}", [x[label] for x in r["calibration_same_day"]]))
    for label in OTHER_DAY:
        checks.append((f"other day, {label}", [x[label] for x in r["calibration_other_day"]]))
    checks.append(("leave one log out", [x["observers"] for x in r["leave_one_log_out"]]))
    for label in ("uncalibrated", *DEPLOYMENT):
        checks.append((f"deployment, {label}", [x[label] for x in r.get("deployment", [])]))
    return [[name, k, *_pooled([v[k] for v in vals])] for name, vals in checks if vals for k in r["observers"]]


def _slow_cells(v: dict) -> list:
    d = v["slow_median_delay_ms"]
    return [f"{100 * v['false_alarm_fraction']:.2f} %", v["slow_pulses"], "–" if not np.isfinite(d) else f"{d:.0f}",
            f"{v['threshold_mean_nm']:.2f}"]


def _slow_heads(labels) -> list:
    """The column heads of :func:`_slow_cells`, uncalibrated and then each calibration of ``labels``."""
    return [f"{HEADERS.get(h, h)} {c}" for h in ("uncalibrated", *labels) for c in ("FA", "slow", "delay ms", "thr")]


def _verdicts(rows: list, labels) -> str:
    """Per calibration of ``labels``: in how many of a check's ``rows`` it had no more false alarms, and was not
    worse."""
    n = len(rows)
    return "; ".join(f"{label}: no more false alarms in {sum(x[f'{label}_no_more_false_alarms'] for x in rows)} of "
                     f"{n}, not worse in {sum(x[f'{label}_not_worse'] for x in rows)} of {n}" for label in labels) + "."


def _report(r: dict, days) -> Report:
    R = Report(f"Robot study: {r['robot'] or 'robot'}")
    observers = ", ".join(f"{k} ({v['discretization']})" for k, v in r["observers"].items())
    pulses = ("2 x the largest observer threshold per joint" if r["pulse_reference_nm"] is None else
              f"2 x {r['pulse_reference_nm']} N·m")
    extra = (f" --config {r['config']}" if r["config"] else "") + (
        f" --pulse-nm {','.join(f'{x:g}' for x in r['pulse_reference_nm'])}" if r["pulse_reference_nm"] else "") + (
        f" --rule {r['rule']}" if r["rule"] != "fixed" else "") + (
        f" --safety {r['safety']:g}" if r["safety"] != STUDY_SAFETY else "") + (
        f" --peak-quantile {r['peak_quantile']:g}" if r["peak_quantile"] != 1.0 else "") + (
        " --nsomo-discretization auto" if r.get("nsomo_discretization") == "auto" else "")
    R.p(f"Regenerate with `nsomo-cosim robot-study {r['source']}{extra} --out DIR` (manifest "
        f"{Path(r['manifest']).name};"
        f" {len(days)} day(s); sample rate {r['sample_rate_hz']:.0f} Hz; observers {observers}; {r['rule']} rule, "
        f"safety {r['safety']:g}; pulses {pulses}; standard metrics). Wall {r['wall_s']:.0f} s.")
    obs = list(r["observers"])
    R.h("Summary")
    R.p("Per check and observer: the worst false-alarm samples over its logs, the pulses detected (fast: 2 x, 30 ms "
        "rise; slow: 1 x, 150 ms rise) and the median of the logs' median delays.")
    R.table(["check", "observer", "worst false-alarm samples", "fast pulses", "fast delay (ms)", "slow pulses",
             "slow delay (ms)"], summary_rows(r))
    if r["leave_one_day_out"]:
        R.h("Leave one day out")
        R.table(["left-out day", "log", "observer", "false-alarm samples", "pulses", "delay median / max (ms)"],
                [[x["left_out_day"], x["log"], k, *_cells(x["observers"][k])] for x in r["leave_one_day_out"]
                 for k in obs])
    if r["calibration_same_day"]:
        R.h("Calibrated on another trajectory of the same day")
        R.p(("Identified on the other days" if len(days) > 1 else "Identified on the logs other than the pair") +
            "; calibrated on one log of the day, scored on another. Columns per "
            "calibration: false-alarm samples, slow pulses detected (1 x the largest uncalibrated threshold, 150 ms "
            "rise) and their median delay, mean threshold (N·m). 'no more false alarms': no observer has more "
            "false-alarm samples than uncalibrated; 'not worse': none has more than uncalibrated or the "
            f"{100 * r['false_alarm_budget']:.1f} % budget, and none detects fewer slow pulses or later.")
        rows = []
        for x in r["calibration_same_day"]:
            for k in obs:
                rows.append([x["day"], x["calibrated_on"], x["log"], k,
                             *[c for label in ("uncalibrated", *CALIBRATIONS) for c in _slow_cells(x[label][k])]])
        R.table(["day", "calibrated on", "scored on", "observer", *_slow_heads(CALIBRATIONS)], rows)
        R.p(_verdicts(r["calibration_same_day"], CALIBRATIONS))
    if r["calibration_other_day"]:
        R.h("Calibrated on another day (a misuse: calibration is for the deployment day)")
        R.p("Identified on the other days; calibrated on one of their logs, scored on each log of the left-out day.")
        rows = []
        for label in OTHER_DAY:
            xs = r["calibration_other_day"]
            w = max(xs, key=lambda x: max(x[label][k]["false_alarm_fraction"] for k in obs))
            wk = max(obs, key=lambda k: w[label][k]["false_alarm_fraction"])
            rows.append([label, f"{sum(x[f'{label}_not_worse'] for x in xs)} of {len(xs)}",
                         f"{sum(x[f'{label}_no_more_false_alarms'] for x in xs)} of {len(xs)}",
                         f"{100 * w[label][wk]['false_alarm_fraction']:.2f} % ({wk}, {w['calibrated_on']} -> "
                         f"{w['log']}; uncalibrated {100 * w['uncalibrated'][wk]['false_alarm_fraction']:.2f} %)"])
        R.table(["calibration", "not worse", "no more false alarms", "worst false-alarm samples"], rows)
    R.h("Leave one log out")
    R.table(["log", "day", "observer", "false-alarm samples", "pulses", "delay median / max (ms)"],
            [[x["log"], x["day"], k, *_cells(x["observers"][k])] for x in r["leave_one_log_out"] for k in obs])
    if r.get("deployment"):
        R.h("Deployment: identified on every log, calibrated on one, scored on another")
        R.p("As `offline identify` on all the free logs, then `offline calibrate` on one: the scored log is one the "
            "identification saw (its uncalibrated score is in-sample), the calibration did not. Columns as above.")
        R.table(["calibrated on (day)", "scored on (day)", "observer", *_slow_heads(DEPLOYMENT)],
                [[f"{x['calibrated_on']} ({x['calibration_day']})", f"{x['log']} ({x['day']})", k,
                  *[c for label in ("uncalibrated", *DEPLOYMENT) for c in _slow_cells(x[label][k])]]
                 for x in r["deployment"] for k in obs])
        R.p(_verdicts(r["deployment"], DEPLOYMENT))
    return R


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"--pulse-nm takes comma-separated numbers, got {text!r}") from None


def register(sub):
    p = sub.add_parser("robot-study", help="any robot's free logs: leave-one-day-out, same-day calibration on "
                       "another trajectory, leave-one-log-out (false alarms, synthetic pulses)",
                       description="Detection across days and trajectories on a folder of collision-free logs "
                       "described by a manifest (DIR/study.toml, --manifest, or a shipped one: "
                       "analysis/studies/). Without --data: the packaged Doosan M0609 logs.")
    p.add_argument("--data", metavar="DIR", help="the robot's folder (URDF, extras, logs)")
    p.add_argument("--robot", choices=PACKAGED, help="a robot whose logs the package carries, instead of --data "
                   "(default without --data: doosan_m0609)")
    p.add_argument("--manifest", metavar="FILE.toml", help="the study manifest (default: DIR/study.toml or a "
                   "shipped one that matches DIR)")
    p.add_argument("--config", metavar="OBS.toml", help="observers to study: tables [GM], [SOMO], [NSOMO] with their "
                   "gains and discretization (default: identify's gains for the logs' rate)")
    p.add_argument("--pulse-nm", metavar="A1,A2,...", help="the synthetic pulses' reference amplitude per joint "
                   "(N·m; the pulses are 2 x it), so that studies of different observers compare (default: the "
                   "largest identified threshold among the observers)")
    p.add_argument("--rule", choices=(*DM.RULES, "auto"), default="fixed", help="the threshold rule of every "
                   "identification: fixed (safety x max |r|, the default), tvdt (the paper's eqs. 43-46) or auto (per "
                   "observer, the one the identification logs support when each of their days is left out in turn: "
                   "detector_eval.select_rule)")
    p.add_argument("--safety", type=float, default=STUDY_SAFETY, help=f"the safety factor of every identification "
                   f"(default {STUDY_SAFETY})")
    p.add_argument("--peak-quantile", type=float, default=1.0, metavar="Q", help="the fixed rule's peak in every "
                   "identification: this quantile of |r| instead of the largest (default 1)")
    p.add_argument("--nsomo-discretization", choices=("auto",), default=None, help="auto: every identification "
                   "chooses NSOMO's update from its own logs (detector_eval.select_discretization)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    add_out_options(p)

    def _cmd(args):
        r = run_study(args.out, data=args.data, manifest=args.manifest, overwrite=args.overwrite, robot=args.robot,
                      progress=not args.no_progress, config=args.config, rule=args.rule, safety=args.safety,
                      peak_quantile=args.peak_quantile, nsomo_discretization=args.nsomo_discretization,
                      pulse_nm=None if args.pulse_nm is None else _floats(args.pulse_nm))
        cal = r["calibration_same_day"]
        if cal:
            for label in CALIBRATIONS:
                print(f"calibration {label}: not worse than uncalibrated in "
                      f"{sum(x[label + '_not_worse'] for x in cal)} of {len(cal)} same-day checks, no more false "
                      f"alarms in {sum(x[label + '_no_more_false_alarms'] for x in cal)}")
        dep = r["deployment"]
        if dep:
            print("deployment (identified on every log, calibrated on one, scored on another): "
                  + "; ".join(f"{label} not worse in {sum(x[label + '_not_worse'] for x in dep)} of {len(dep)}"
                              for label in DEPLOYMENT))
        worst = max((v["false_alarm_fraction"], k, x["log"]) for x in r["leave_one_log_out"]
                    for k, v in x["observers"].items())
        print(f"leave one log out: worst false-alarm samples {100 * worst[0]:.2f} % ({worst[1]} on {worst[2]})")
        print(f"wrote {args.out}/report.md, report.html, study.json in {r['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)
