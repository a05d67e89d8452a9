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
   score of that log; both the package's calibration (thresholds never below the identified ones,
   ``detector_model.CALIBRATION_FLOOR``; joints the run covers less than ``MIN_COVERAGE`` of kept as identified)
   and the one it replaced (thresholds down to half the identified ones, every joint calibrated), with the
   pulses of the uncalibrated model so that delays compare;
3. **leave one log out**: identify on every other log (the same day's other trajectories included) and score the
   left-out one.

A calibration is "never worse" in a check when none of its observers has more false-alarm samples than the
uncalibrated detector on the same log. Results: ``OUT/report.md``, ``report.html``, ``study.json``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsomo_cosim import detector_model as DM
from nsomo_cosim._files import load_toml
from nsomo_cosim.errors import InputError
from nsomo_cosim.resources import data_path
from nsomo_cosim.results import result_folder, versions, write_json

from ._options import add_out_options
from ._progress import Stages
from ._report import Report

__all__ = ["StudyLog", "load_manifest", "find_manifest", "run_study", "register", "MANIFESTS"]

#: the manifests this package ships (file names only: the data of a robot without a stated licence stays out)
MANIFESTS = Path(__file__).parent / "studies"
#: the calibration the package used before (thresholds down to half the identified ones, every joint
#: calibrated whatever the run covers), reported beside the current one
OLD_CALIBRATION = {"min_fraction": 0.5, "min_coverage": 0.0}


@dataclass(frozen=True)
class StudyLog:
    path: Path
    day: str
    extras: Path | None

    @property
    def name(self) -> str:
        return self.path.name


def _existing(folder: Path, name: str) -> Path | None:
    """``folder/name``, or the same without ``.gz`` (a user's uncompressed copy)."""
    for cand in (name, name[:-3] if name.endswith(".gz") else None):
        if cand and (folder / cand).is_file():
            return folder / cand
    return None


def load_manifest(path, folder) -> tuple[str, Path, list[StudyLog]]:
    """``(robot, urdf, logs)`` of a study manifest (TOML: ``robot``, ``urdf``, ``[[log]]`` tables with ``file``,
    ``day`` and optional ``extras``, all names relative to ``folder``); a missing file is named."""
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
                set(e) - {"file", "day", "extras"}:
            raise InputError(f"study manifest {path}, [[log]] {i + 1}: give file = \"...\", day = \"...\" and "
                             f"optionally extras = \"...\", got {e!r:.80}")
        f = _existing(folder, e["file"])
        if f is None:
            raise InputError(f"study manifest {path}: the log {e['file']} is not in {folder}")
        ex = None
        if "extras" in e:
            ex = _existing(folder, e["extras"])
            if ex is None:
                raise InputError(f"study manifest {path}: the extras file {e['extras']} is not in {folder}")
        logs.append(StudyLog(f, e["day"], ex))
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


def _summary(scores: dict) -> dict:
    return {k: {"false_alarm_fraction": v["false_alarm_fraction"], "pulses": f"{v['pulses_detected']}/{v['pulses']}",
                "median_delay_ms": v["median_delay_ms"], "max_delay_ms": v["max_delay_ms"]} for k, v in scores.items()}


def run_study(out, data=None, manifest=None, overwrite: bool = False, progress: bool = True, config=None,
              pulse_nm=None) -> dict:
    """Run the protocol of the module docstring and write ``out``; returns the study's figures. ``pulse_nm``
    (per joint, N·m) fixes the pulses' reference amplitude, so that runs of different observers compare (default:
    the largest threshold among the model's observers, which depends on them)."""
    t_start = time.perf_counter()
    folder = Path(data) if data is not None else data_path("doosan_m0609")
    mpath = find_manifest(folder, manifest if manifest is not None or data is not None
                          else MANIFESTS / "m0609.toml")
    robot, urdf, logs = load_manifest(mpath, folder)

    say = Stages(progress)

    if pulse_nm is not None:
        pulse_nm = np.asarray(pulse_nm, float)
        if pulse_nm.ndim != 1 or not np.all(np.isfinite(pulse_nm)) or np.any(pulse_nm <= 0):
            raise InputError(f"--pulse-nm takes one positive amplitude per joint (N·m), got {pulse_nm.tolist()}")
    chosen = DM.load_observer_config(config) if config is not None else None  # refused before any work
    with result_folder(out, overwrite=overwrite) as tmp:  # claimed before the work
        say(f"{robot or urdf.stem}: loading {len(logs)} logs")
        S = {lg.name: DM.load_session(urdf, lg.path, lg.extras) for lg in logs}
        fs = 1.0 / float(np.median(np.concatenate([np.diff(s.t) for s in S.values()])))
        n = next(iter(S.values())).log.n
        if pulse_nm is not None and pulse_nm.size != n:
            raise InputError(f"--pulse-nm has {pulse_nm.size} amplitudes for a robot of {n} joints")
        observers = chosen if chosen is not None else DM.default_observers(fs)
        days = sorted({lg.day for lg in logs})
        by_day = {d: [lg.name for lg in logs if lg.day == d] for d in days}

        def amplitude(m):  # the pulses' reference: fixed by --pulse-nm, else the model's largest threshold
            return DM.pulse_amplitude(m) if pulse_nm is None else pulse_nm

        def identify(names):
            return DM.identify(urdf, [S[n] for n in names], observers, "fixed", 1.5, robot)

        lodo, same_day = [], []
        for d in days if len(days) > 1 else []:
            train = [lg.name for lg in logs if lg.day != d]
            say(f"leave out {d}: identify on {len(train)} log(s) of the other days")
            m = identify(train)
            amp = amplitude(m)
            plain = {}
            for name in by_day[d]:
                plain[name] = DM.score_free_log(m, S[name], amp)
                lodo.append({"left_out_day": d, "log": name, "observers": _summary(plain[name]),
                             "thresholds_nm": {k: T.half_width().tolist() for k, T in m.thresholds.items()}})
            for cal, test in itertools.permutations(by_day[d], 2):
                say(f"  calibrate on {cal}, score {test}")
                row = {"day": d, "calibrated_on": cal, "log": test, "uncalibrated": _summary(plain[test])}
                for label, kw in (("calibrated", {}), ("narrowing_floor_0.5", OLD_CALIBRATION)):
                    m2, rep = DM.calibrate(m, S[cal], **kw)
                    row[label] = _summary(DM.score_free_log(m2, S[test], amp))
                    if label == "calibrated":
                        row["coverage"] = rep["coverage"]
                for label in ("calibrated", "narrowing_floor_0.5"):
                    row[f"{label}_never_worse"] = all(
                        row[label][k]["false_alarm_fraction"] <= row["uncalibrated"][k]["false_alarm_fraction"]
                        for k in observers)
                same_day.append(row)
        lolo = []
        for lg in logs:
            say(f"leave out the log {lg.name}")
            m = identify([x.name for x in logs if x.name != lg.name])
            lolo.append({"log": lg.name, "day": lg.day,
                         "observers": _summary(DM.score_free_log(m, S[lg.name], amplitude(m)))})
        wall = time.perf_counter() - t_start
        result = {"robot": robot, "manifest": str(mpath), "data": str(folder), "sample_rate_hz": fs,
                  "pulse_reference_nm": None if pulse_nm is None else pulse_nm.tolist(),
                  "config": None if config is None else str(config),
                  "observers": {k: DM.params_to_dict(v) for k, v in observers.items()},
                  "leave_one_day_out": lodo, "calibration_same_day": same_day, "leave_one_log_out": lolo,
                  "wall_s": wall, "versions": versions()}
        write_json(tmp / "study.json", result)
        _report(result, days).write(tmp)
    say(f"done in {wall:.0f} s")
    return result


def _cells(v: dict) -> list:
    med = "–" if not np.isfinite(v["median_delay_ms"]) else f"{v['median_delay_ms']:.0f}"
    mx = "–" if not np.isfinite(v["max_delay_ms"]) else f"{v['max_delay_ms']:.0f}"
    return [f"{100 * v['false_alarm_fraction']:.2f} %", v["pulses"], f"{med} / {mx}"]


def _report(r: dict, days) -> Report:
    R = Report(f"Robot study: {r['robot'] or 'robot'}")
    observers = ", ".join(f"{k} ({v['discretization']})" for k, v in r["observers"].items())
    pulses = ("2 x the largest observer threshold per joint" if r["pulse_reference_nm"] is None else
              f"2 x {r['pulse_reference_nm']} N·m")
    extra = (f" --config {r['config']}" if r["config"] else "") + (
        f" --pulse-nm {','.join(f'{x:g}' for x in r['pulse_reference_nm'])}" if r["pulse_reference_nm"] else "")
    R.p(f"Regenerate with `nsomo-cosim robot-study --data {r['data']}{extra} --out DIR` (manifest "
        f"{Path(r['manifest']).name};"
        f" {len(days)} day(s); sample rate {r['sample_rate_hz']:.0f} Hz; observers {observers}; fixed rule, "
        f"safety 1.5; pulses {pulses}; standard metrics). Wall {r['wall_s']:.0f} s.")
    obs = list(r["observers"])
    if r["leave_one_day_out"]:
        R.h("Leave one day out")
        R.table(["left-out day", "log", "observer", "false-alarm samples", "pulses", "delay median / max (ms)"],
                [[x["left_out_day"], x["log"], k, *_cells(x["observers"][k])] for x in r["leave_one_day_out"]
                 for k in obs])
    if r["calibration_same_day"]:
        R.h("Calibrated on another trajectory of the same day")
        R.p("Identified on the other days; calibrated on one log of the day, scored on another. 'never worse': no "
            "observer has more false-alarm samples than uncalibrated.")
        rows = []
        for x in r["calibration_same_day"]:
            for k in obs:
                rows.append([x["day"], x["calibrated_on"], x["log"], k, *_cells(x["uncalibrated"][k]),
                             *_cells(x["calibrated"][k]), *_cells(x["narrowing_floor_0.5"][k])])
        R.table(["day", "calibrated on", "scored on", "observer", "uncal. FA", "pulses", "delay (ms)", "cal. FA",
                 "pulses", "delay (ms)", "old cal. FA", "pulses", "delay (ms)"], rows)
        n = len(r["calibration_same_day"])
        ok = sum(x["calibrated_never_worse"] for x in r["calibration_same_day"])
        ok_old = sum(x["narrowing_floor_0.5_never_worse"] for x in r["calibration_same_day"])
        R.p(f"Never worse than uncalibrated: the package's calibration in {ok} of {n} checks; the one it replaced "
            f"(floor 0.5, every joint) in {ok_old} of {n}.")
    R.h("Leave one log out")
    R.table(["log", "day", "observer", "false-alarm samples", "pulses", "delay median / max (ms)"],
            [[x["log"], x["day"], k, *_cells(x["observers"][k])] for x in r["leave_one_log_out"] for k in obs])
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
    p.add_argument("--manifest", metavar="FILE.toml", help="the study manifest (default: DIR/study.toml or a "
                   "shipped one that matches DIR)")
    p.add_argument("--config", metavar="OBS.toml", help="observers to study: tables [GM], [SOMO], [NSOMO] with their "
                   "gains and discretization (default: identify's gains for the logs' rate)")
    p.add_argument("--pulse-nm", metavar="A1,A2,...", help="the synthetic pulses' reference amplitude per joint "
                   "(N·m; the pulses are 2 x it), so that studies of different observers compare (default: the "
                   "largest identified threshold among the observers)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    add_out_options(p)

    def _cmd(args):
        r = run_study(args.out, data=args.data, manifest=args.manifest, overwrite=args.overwrite,
                      progress=not args.no_progress, config=args.config,
                      pulse_nm=None if args.pulse_nm is None else _floats(args.pulse_nm))
        cal = r["calibration_same_day"]
        if cal:
            ok = sum(x["calibrated_never_worse"] for x in cal)
            print(f"calibration never worse than uncalibrated in {ok} of {len(cal)} same-day checks")
        worst = max((v["false_alarm_fraction"], k, x["log"]) for x in r["leave_one_log_out"]
                    for k, v in x["observers"].items())
        print(f"leave one log out: worst false-alarm samples {100 * worst[0]:.2f} % ({worst[1]} on {worst[2]})")
        print(f"wrote {args.out}/report.md, report.html, study.json in {r['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)
