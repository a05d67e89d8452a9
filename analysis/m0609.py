"""The Doosan M0609 study: detection that transfers between sessions of a real robot it was never tuned on.

``nsomo-cosim m0609-study --out DIR`` (about 30 s) on the two packaged collision-free logs
(``free_joint``, 2019-03-28, 5 kg payload; ``free_random``, 2019-04-02, none), with everything identified
by the package's own ``offline identify`` path (:mod:`nsomo_cosim.detector_model`):

1. **leave-one-session-out** for each threshold rule and safety factor: identify on one session, then
   on the other the false-alarm samples (standard metrics; the log is collision-free) and the
   detection of synthetic trapezoidal pulses (30 ms rise, 0.3 s hold, amplitude 2 × the largest
   observer threshold per joint) added to its torque;
2. **calibration length**: identify on both logs, calibrate on the first ``T`` s of ``free_random``,
   then false alarms and pulses on the rest of it (the deployment protocol, same day);
3. **margin after calibration** (same day): identify on both logs, calibrate on one half of
   ``free_random`` with a safety factor, score the other half, both ways round: false alarms, and pulses
   of 2 × the controller residual's own thresholds (collisions the robot's residual sees clearly);
4. the robot controller's own residual on the same logs with a vendor-style rule (1.1 × max over both
   free logs), for reference, and what it is made of: its correlation, per joint, with the link-side
   torque sensor's reading minus the controller's model torque (``*_aux.csv``).

Results: ``DIR/report.md``, ``report.html``, ``study.json``.
"""

from __future__ import annotations

import time

import numpy as np

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim.resources import data_path, open_text
from nsomo_cosim.results import result_folder, versions, write_json

from ._options import add_out_options
from ._report import Report

LOGS = ("free_joint", "free_random")


def sessions():
    d = data_path("doosan_m0609")
    urdf = d / "m0609.urdf"
    return urdf, [DM.load_session(urdf, d / f"{n}.csv.gz", d / f"extras_{n}.json") for n in LOGS]


def controller_data():
    """Per log, read once: the controller's own residual ``res`` (N, 6) N·m, its auxiliary signals ``aux``
    (``qd, dqd, tau_sensor, tau_ctrl``) and the logged motor-current torque ``tau`` (N, 6) N·m."""
    d = data_path("doosan_m0609")
    out = {}
    for n in LOGS:
        tables = {}
        for key, name in (("res", f"{n}_ctrl_residual"), ("aux", f"{n}_aux"), ("log", n)):
            with open_text(d / f"{name}.csv.gz") as f:
                tables[key] = np.loadtxt(f, delimiter=",", skiprows=1)
        out[n] = {"res": tables["res"][:, 1:7], "aux": tables["aux"], "tau": tables["log"][:, 13:19]}
    return out


def controller_residual(data=None):
    """The controller's own residual: thresholds 1.1 × max |res| over both free logs; its false alarms."""
    res = {n: v["res"] for n, v in (data or controller_data()).items()}
    thr = 1.1 * np.max([np.abs(r).max(0) for r in res.values()], axis=0)
    return {"thresholds_nm": thr.tolist(),
            "false_alarm_fraction": {n: float((np.abs(r) > thr).any(1).mean()) for n, r in res.items()}}


def controller_sources(data=None):
    """Per log and joint: the correlation of the controller's residual with ``tau_sensor - tau_ctrl`` (the
    link-side torque sensor minus the controller's model torque) and with ``tau - tau_ctrl`` (motor-current
    torque minus the model torque)."""
    out = {}
    for n, v in (data or controller_data()).items():
        res, sensor, model = v["res"], v["aux"][:, 13:19], v["aux"][:, 19:25]
        out[n] = {k: [float(np.corrcoef(a[:, j], res[:, j])[0, 1]) for j in range(6)]
                  for k, a in (("sensor_minus_model", sensor - model), ("current_minus_model", v["tau"] - model))}
    return out


def calibration_margin(model, session, safeties=(1.1, 1.2, 1.3, 1.5), ctrl_thresholds=None):
    """Calibrate on one half of ``session`` with each safety factor, score the other half, both ways round."""
    n = session.t.size
    halves = {"first half -> second": (slice(0, n // 2), slice(n // 2, n)),
              "second half -> first": (slice(n // 2, n), slice(0, n // 2))}
    out = []
    for sf in safeties:
        for name, (cal, test) in halves.items():
            m2, _ = DM.calibrate(model, session.select(cal), safety=sf)
            rest = session.select(test)
            rec = {"safety": sf, "split": name, "own": DE.score_free_log(m2, rest, DE.pulse_amplitude(m2))}
            if ctrl_thresholds is not None:
                rec["controller_sized"] = DE.score_free_log(m2, rest, np.asarray(ctrl_thresholds))
            out.append(rec)
    return out


def run_study(out, overwrite=False, safeties=(1.2, 1.5, 2.0), rules=("fixed", "tvdt"), cal_seconds=(5, 10, 20)):
    t0 = time.perf_counter()
    urdf, S = sessions()
    obs = DM.default_observers(100.0)
    loso = []
    for rule in rules:
        for sf in safeties:
            for rec in DE.leave_one_out(urdf, S, obs, rule=rule, safety=sf):
                loso.append({"rule": rule, "safety": sf, **rec})
    model = DM.identify(urdf, S, obs, "fixed", 1.5, "doosan_m0609")
    fr = S[1]
    cal = []
    for T in cal_seconds:
        head = fr.t < fr.t[0] + T
        m2, _ = DM.calibrate(model, fr.select(head))
        rest = fr.select(~head)
        amp = DE.pulse_amplitude(model)
        cal.append({"calibration_s": T, "evaluated_s": float(rest.t[-1] - rest.t[0]),
                    "calibrated": DE.score_free_log(m2, rest, amp), "uncalibrated": DE.score_free_log(model, rest, amp),
                    "friction_level": m2.drive.level.tolist(), "offset_nm": m2.drive.offset.tolist()})
    data = controller_data()
    ctrl = controller_residual(data)
    ctrl["sources"] = controller_sources(data)
    margin = calibration_margin(model, fr, ctrl_thresholds=ctrl["thresholds_nm"])
    loso_ctrl = [{"left_out": S[i].name, "observers": DE.score_free_log(
        DM.identify(urdf, [S[1 - i]], obs, "fixed", 1.5, "doosan_m0609"), S[i], np.asarray(ctrl["thresholds_nm"]))}
        for i in range(2)]
    wall = time.perf_counter() - t0
    with result_folder(out, overwrite=overwrite) as tmp:
        write_json(tmp / "study.json", {"leave_one_session_out": loso, "calibration": cal, "controller": ctrl,
                                        "calibration_margin": margin, "leave_one_session_out_controller_sized":
                                        loso_ctrl,
                                        "torque_scale": model.drive.scale.tolist(),
                                        "thresholds_both_logs_nm": {k: T.half_width().tolist()
                                                                    for k, T in model.thresholds.items()},
                                        "wall_s": wall,
                                        "versions": versions()})
        R = Report("Doosan M0609: detection across sessions")
        R.p("Regenerate with `nsomo-cosim m0609-study --out DIR`. Two real collision-free logs (100 Hz, 6 joints), "
            "default gains for 100 Hz (GM K = 25, SOMO T = 10, Q = 200, NSOMO Table 1), drive model with torque scale "
            "and asymmetric, load-dependent friction. False alarms: standard metrics (fraction of all label-0 "
            "samples). Pulses: trapezoids, 30 ms rise, 0.3 s hold, amplitude 2 × the largest observer threshold "
            "of the joint.")
        R.p(f"Identified torque scale a (measured / rigid-body): {np.round(model.drive.scale, 3).tolist()}.")
        R.h("Leave one session out")
        R.table(["rule", "safety", "left out", "observer", "false-alarm samples", "pulses", "delay median / max (ms)",
                 "thresholds (N·m)"],
                [[r["rule"], r["safety"], r["left_out"], k, f"{v['false_alarm_samples']} "
                  f"({100 * v['false_alarm_fraction']:.2f} %)", f"{v['pulses_detected']}/{v['pulses']}",
                  f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}", np.round(v["thresholds_nm"], 1).tolist()]
                 for r in loso for k, v in r["observers"].items()])
        R.h("Calibration on the first T s of free_random (identified on both logs, fixed, safety 1.5)")
        R.p("Identified on both logs: " + "; ".join(
            f"{k} {np.round(T.half_width(), 1).tolist()} N·m" for k, T in model.thresholds.items()) + ".")
        R.table(["T (s)", "observer", "calibrated: false alarms", "pulses", "delay median / max (ms)",
                 "thresholds (N·m)", "uncalibrated: false alarms", "delay median (ms)"],
                [[c["calibration_s"], k, f"{100 * v['false_alarm_fraction']:.2f} %",
                  f"{v['pulses_detected']}/{v['pulses']}", f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}",
                  np.round(v["thresholds_nm"], 1).tolist(),
                  f"{100 * c['uncalibrated'][k]['false_alarm_fraction']:.2f} %",
                  f"{c['uncalibrated'][k]['median_delay_ms']:.0f}"] for c in cal for k, v in c["calibrated"].items()])
        R.h("Margin after calibration (same day)")
        R.p("Identified on both logs (fixed, safety 1.5), calibrated on one half of free_random (about 20 s) with "
            "the safety factor shown, scored on the other half. Own pulses: 2 × the calibrated observer's largest "
            "threshold; controller-sized pulses: 2 × the controller residual's thresholds (below), the same "
            "trapezoids. The package's calibration (method refit) refits only the joints the half covers in "
            "position and in both directions of speed, so most joints keep their identified thresholds here; "
            "halves of one run cannot show how a calibration transfers to another trajectory of the day "
            "(`nsomo-cosim robot-study` measures that).")
        R.table(["safety", "split", "observer", "false-alarm samples", "own pulses", "delay median / max (ms)",
                 "controller-sized pulses", "delay median / max (ms)"],
                [[r["safety"], r["split"], k, f"{100 * v['false_alarm_fraction']:.2f} %",
                  f"{v['pulses_detected']}/{v['pulses']}", f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}",
                  f"{c['pulses_detected']}/{c['pulses']}", f"{c['median_delay_ms']:.0f} / {c['max_delay_ms']:.0f}"]
                 for r in margin for (k, v), c in zip(r["own"].items(), r["controller_sized"].values(), strict=True)])
        R.h("Leave one session out, controller-sized pulses")
        R.p("Identified on the other session (fixed, safety 1.5); pulses of 2 × the controller residual's "
            "thresholds on the left-out session.")
        R.table(["left out", "observer", "pulses", "delay median / max (ms)"],
                [[r["left_out"], k, f"{v['pulses_detected']}/{v['pulses']}",
                  f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}"]
                 for r in loso_ctrl for k, v in r["observers"].items()])
        R.h("The controller's own residual (reference)")
        R.p(f"Thresholds 1.1 × max over both free logs: {np.round(ctrl['thresholds_nm'], 2).tolist()} N·m; false-alarm "
            f"samples on the free logs: " + ", ".join(f"{k} {100 * v:.2f} %" for k, v in
                                                       ctrl["false_alarm_fraction"].items()) + " (in-sample).")
        R.p("What it follows: per joint, the correlation of the controller's residual with the link-side torque "
            "sensor minus the controller's model torque, and with the logs' motor-current torque minus the same "
            "model torque.")
        R.table(["log", "signal", *[f"joint {j + 1}" for j in range(6)]],
                [[n, sig, *[f"{c:+.2f}" for c in v[sig]]] for n, v in ctrl["sources"].items()
                 for sig in ("sensor_minus_model", "current_minus_model")])
        R.write(tmp)
    return {"loso": loso, "calibration": cal, "controller": ctrl, "margin": margin, "loso_controller_sized": loso_ctrl,
            "wall_s": wall}


def register(sub):
    p = sub.add_parser("m0609-study", help="Doosan M0609: leave-one-session-out detection and calibration length",
                       description="Detection across sessions on the packaged M0609 logs.")
    add_out_options(p)

    def _cmd(args):
        r = run_study(args.out, overwrite=args.overwrite)
        for c in r["calibration"]:
            for k, v in c["calibrated"].items():
                print(f"calibrated on {c['calibration_s']:>2} s: {k:6s} {DE.describe_score(v)}")
        print(f"wrote {args.out}/report.md, report.html, study.json in {r['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)


__all__ = ["run_study", "sessions", "controller_data", "controller_residual", "controller_sources",
           "calibration_margin", "register"]
