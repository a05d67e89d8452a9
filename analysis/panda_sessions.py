"""Simulated Panda sessions that differ as real ones do: detection across sessions with known ground truth.

``nsomo-cosim panda-sessions --out DIR``: three collision-free sessions of the simulated Panda (the circle
trajectory, 1 kHz, the calibrated sensor noise, the observer's URDF 5 % lighter than the plant) that differ in
joint friction (× 1.0, 1.3, 0.8 on the sigmoid and viscous terms) and payload (0, 1.0, 0.5 kg at the flange
link), written as logs in the package's CSV format with their robot extras (the payload, as a user would
know it), then run through the same path as a user's logs (:mod:`nsomo_cosim.detector_model`):

* leave one session out: identify on the other two, then false-alarm samples on the left-out one and the
  detection of synthetic trapezoidal pulses (2 × the largest observer threshold per joint, 30 ms rise);
* identify on all three, calibrate on the first half of a fourth session (friction × 1.15, 0.25 kg) and
  score on its second half.

Results: ``DIR/report.md``, ``study.json``, the logs and extras. The simulated Panda gives what the real
logs cannot: the friction and payload changes are known exactly.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim.errors import InputError
from nsomo_cosim.logs import write_log
from nsomo_cosim.results import result_folder, versions, write_json

from ._options import add_out_options
from ._report import Report

SESSIONS = {"s1_nominal": (1.0, 0.0), "s2_rough_1kg": (1.3, 1.0), "s3_smooth_0.5kg": (0.8, 0.5)}
DEPLOYMENT = ("s4_deploy", (1.15, 0.25))


def simulate_session(folder: Path, name: str, friction_scale: float, payload_kg: float, t_final: float,
                     speed: float = 1.0):
    """Run one collision-free session; write ``name.csv`` (sensor signals) and ``name.json`` (extras)."""
    from . import panda_scenarios as S

    d = folder / name
    d.mkdir(parents=True, exist_ok=True)
    m, _ = S.build(name, d, trajectory=S.CircleTrajectory(speed), friction_scale=friction_scale,
                   payload_kg=payload_kg)
    res = m.run(t_final, record=["sensor.q_meas", "sensor.dq_meas", "sensor.tau_meas"], progress=False)
    log = write_log(folder / f"{name}.csv", res.t, res["sensor.q_meas"], res["sensor.dq_meas"],
                    res["sensor.tau_meas"], label=np.zeros(res.t.size))
    P = S.load_parameters(S.gaz_dir() / "parameters.json")
    extras = {"robot": "panda_sim"}
    if payload_kg > 0:
        extras["payload"] = {"mass": payload_kg, "com": P.com[6].tolist()}
    (folder / f"{name}.json").write_text(json.dumps(extras))
    return log, folder / f"{name}.json", d / "panda_nominal.urdf"


def run_sessions(out, overwrite=False, t_final: float = 20.0, safety: float = 1.5):
    t0 = time.perf_counter()
    with result_folder(out, overwrite=overwrite) as tmp:
        files = {n: simulate_session(tmp, n, fs, pl, t_final) for n, (fs, pl) in SESSIONS.items()}
        dep_name, (dfs, dpl) = DEPLOYMENT
        files[dep_name] = simulate_session(tmp, dep_name, dfs, dpl, t_final)
        urdf = files["s1_nominal"][2]
        sess = {n: DM.load_session(urdf, lg, ex) for n, (lg, ex, _) in files.items()}
        obs = DM.default_observers(1000.0)
        train = [sess[n] for n in SESSIONS]
        loso = DE.leave_one_out(urdf, train, obs, "fixed", safety, "panda_sim")
        model = DM.identify(urdf, train, obs, "fixed", safety, "panda_sim")
        dep = sess[dep_name]
        half = dep.t < dep.t[0] + 0.5 * (dep.t[-1] - dep.t[0])
        m2, _ = DM.calibrate(model, dep.select(half))
        rest = dep.select(~half)
        amp = DE.pulse_amplitude(model)
        deployment = {"calibrated": DE.score_free_log(m2, rest, amp),
                      "uncalibrated": DE.score_free_log(model, rest, amp), "friction_level": m2.drive.level.tolist()}
        wall = time.perf_counter() - t0
        study = {"sessions": {n: {"friction_scale": fs, "payload_kg": pl} for n, (fs, pl) in SESSIONS.items()},
                 "deployment_session": {"name": dep_name, "friction_scale": dfs, "payload_kg": dpl},
                 "leave_one_session_out": loso, "deployment": deployment,
                 "torque_scale": model.drive.scale.tolist(), "t_final_s": t_final, "safety": safety, "wall_s": wall,
                 "versions": versions()}
        write_json(tmp / "study.json", study)
        R = Report("Simulated Panda: detection across sessions of known friction and payload")
        R.p(f"Regenerate with `nsomo-cosim panda-sessions --out DIR`. Sessions of {t_final:g} s at 1 kHz, default "
            f"gains for 1 kHz (GM K = 50), rule fixed, safety {safety:g}; false alarms by the standard metrics.")
        R.table(["session", "friction scale", "payload (kg)"],
                [[n, fs, pl] for n, (fs, pl) in SESSIONS.items()] + [[dep_name, dfs, dpl]])
        R.h("Leave one session out")
        R.table(["left out", "observer", "false-alarm samples", "pulses", "delay median / max (ms)",
                 "thresholds (N·m)"],
                [[r["left_out"], k, f"{v['false_alarm_samples']} ({100 * v['false_alarm_fraction']:.2f} %)",
                  f"{v['pulses_detected']}/{v['pulses']}", f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}",
                  np.round(v["thresholds_nm"], 2).tolist()] for r in loso for k, v in r["observers"].items()])
        R.h(f"Deployment: identified on the three sessions, calibrated on the first half of {dep_name}")
        R.table(["observer", "calibrated", "uncalibrated"],
                [[k, DE.describe_score(v), DE.describe_score(deployment["uncalibrated"][k])]
                 for k, v in deployment["calibrated"].items()])
        R.write(tmp)
    return study


def register(sub):
    p = sub.add_parser("panda-sessions", help="simulated Panda sessions of known friction and payload: detection "
                       "across sessions (leave one out, calibration)",
                       description="Detection across simulated Panda sessions that differ in friction and payload.")
    add_out_options(p)
    p.add_argument("--t-final", type=float, default=20.0, metavar="S", help="length of each session (s)")

    def _cmd(args):
        if not 2.0 <= args.t_final <= 600.0:
            raise InputError(f"--t-final must be between 2 and 600 s, got {args.t_final}")
        st = run_sessions(args.out, overwrite=args.overwrite, t_final=args.t_final)
        for r in st["leave_one_session_out"]:
            for k, v in r["observers"].items():
                print(f"left out {r['left_out']}: {k:6s} {DE.describe_score(v)}")
        for k, v in st["deployment"]["calibrated"].items():
            print(f"deployment, calibrated: {k:6s} {DE.describe_score(v)}")
        print(f"wrote {args.out}/report.md, report.html, study.json, the logs, in {st['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)


__all__ = ["run_sessions", "simulate_session", "register", "SESSIONS"]
