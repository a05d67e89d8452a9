"""The real Panda log of Gaz et al. (2019): observers, TVDT and detection on recorded data.

``nsomo-cosim panda-log --out DIR``:

1. converts the packaged log (``nsomo_cosim/data/panda_gaz2019``, or ``--data DIR``) to the
   package's log format (``DIR/panda_log.csv``);
2. runs GM, SOMO and NSOMO with the identified model (URDF from ``parameters.json``, Pinocchio)
   and the identified sigmoid friction as ρ;
3. identifies a TVDT per observer on the first 60 % of the log and counts alarms on the
   remaining 40 % (held out; the whole log is collision-free);
4. adds synthetic external-torque pulses of known shape to the held-out part and measures
   detection delay and misses against the real sensor noise and model error.

A synthetic external torque ``E`` is injected by *subtracting* it from the measured joint torque:
for the recorded motion, the actuators would have needed ``tau_J - E`` had ``E`` acted on the
arm, so the observers then estimate ``+E``.
"""

from __future__ import annotations

import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from nsomo_cosim.detector_eval import synthetic_pulses
from nsomo_cosim.friction import Sigmoid
from nsomo_cosim.logs import LogData, RobotExtras, write_log
from nsomo_cosim.metrics import rms
from nsomo_cosim.observers import OBSERVERS
from nsomo_cosim.offline import run_offline
from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.robot_model import URDFModel
from nsomo_cosim.scoring import detection_scores, detection_scores_with_grace
from nsomo_cosim.signals import accelerations

from ._report import Report


def _evaluate(log, model, extras, fraction, safety, onsets, E, label, width):
    """Identify per observer on the first ``fraction`` (``safety`` a factor or "cv"), count held-out alarms,
    then detect the pulses with the same thresholds."""
    from nsomo_cosim.thresholds import cross_validated_safety, identify_tvdt

    n_id = int(round(fraction * len(log.t)))
    base = run_offline(log, model, extras)
    a = accelerations(log.t, log.dq)  # the zero-phase estimate run_offline would use for a TVDT
    tv, used = {}, {}
    for k, r in base["estimates"].items():
        sf = cross_validated_safety(r[:n_id], log.q[:n_id], log.dq[:n_id], a[:n_id], folds=3) \
            if safety == "cv" else float(safety)
        used[k] = sf
        tv[k] = identify_tvdt(r[:n_id], log.q[:n_id], log.dq[:n_id], a[:n_id], safety=sf, robot="panda_gaz2019",
                              observer=k)
    clean = run_offline(log, model, extras, tvdt=tv)
    pulsed = LogData(log.t, log.q, log.dq, log.tau - E, None, label)
    res = run_offline(pulsed, model, extras, tvdt=tv)
    test = slice(n_id, None)
    summary = {}
    for k in base["estimates"]:
        flags = res["flags"][k]
        held = clean["flags"][k][test]
        from nsomo_cosim.detection import events, isolate

        dm = detection_scores(log.t[test], flags[test], label[test])
        dm["lenient_grace_0.5s"] = detection_scores_with_grace(log.t[test], flags[test], label[test], 0.5)
        iso = []
        for on in onsets:
            w = (log.t >= on) & (log.t < on + width)
            iso.append(int(isolate(flags[w].any(0))))
        summary[k] = {
            "safety": used[k],
            "rms_residual_train_nm": rms(base["estimates"][k][:n_id], 0).tolist(),
            "rms_residual_test_nm": rms(base["estimates"][k][n_id:], 0).tolist(),
            "heldout_alarm_events": len(events(log.t[test], held)),
            "heldout_alarm_samples": int(held.any(axis=1).sum()),
            "tvdt_gamma": tv[k].gamma, "tvdt_v_upper": tv[k].v_upper.tolist(), "tvdt_v_lower": tv[k].v_lower.tolist(),
            "pulses": dm, "isolated_links": iso,
        }
    return summary, base, res, tv, n_id


def run_panda_log(out, data_dir=None, overwrite=False, fraction=0.6, amplitude=5.0, width=0.3,
                  n_pulses=12, safeties=("cv", 1.2)):
    t_start = time.perf_counter()
    data_dir = Path(data_dir) if data_dir is not None else gaz_dir()
    params = data_dir / "parameters.json"
    params = params if params.is_file() else gaz_dir() / "parameters.json"
    with result_folder(out, overwrite=overwrite) as tmp:
        log = load_gaz_log(data_dir)
        write_log(tmp / "panda_log.csv", log.t, log.q, log.dq, log.tau)
        P = load_parameters(params)
        urdf = write_urdf(tmp / "panda_gaz2019.urdf", P, collision="none")
        model = URDFModel(urdf)
        extras = RobotExtras(robot="panda_gaz2019", friction=Sigmoid(P.phi1, P.phi2, P.phi3))
        n_id = int(round(fraction * len(log.t)))
        t_split = float(log.t[n_id])
        # synthetic pulses on the held-out part (joints 2 and 4, alternating)
        E, label, onsets = synthetic_pulses(log.t, np.full(log.n, amplitude), n_pulses, 1.0, rise_s=width / 3,
                                            hold_s=width / 3, joints=[1, 3], start_s=t_split + 0.2,
                                            end_s=float(log.t[-1]) - 0.1, shape="hann")
        summaries = {}
        for i, sf in enumerate(safeties):
            summary, base, res, tv, _ = _evaluate(log, model, extras, fraction, sf, onsets, E, label, width)
            key = "cross_validated" if sf == "cv" else f"safety_{sf}"
            summaries[key] = summary
            if i == 0:
                for k, T in tv.items():
                    T.save(tmp / f"tvdt_{k}.json")
                base["tvdt"] = tv
                _figures(tmp, log, base, res, n_id, E, label)
        wall = time.perf_counter() - t_start
        meta = {"fraction": fraction, "t_split_s": t_split, "pulse_amplitude_nm": amplitude, "pulse_width_s": width,
                "pulse_onsets_s": onsets.tolist(), "pulse_joints": [2, 4], "safeties": list(safeties), "wall_s": wall,
                "samples": int(log.t.size), "versions": versions()}
        write_json(tmp / "metrics.json", {"results": summaries, "config": meta})
        _report(tmp, summaries, meta)
    return summaries, meta


def _figures(folder, log, base, res, n_id, E, label):
    t = log.t
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    lo, up = base["tvdt"]["NSOMO"].envelope(log.q, log.dq, accelerations(log.t, log.dq))  # the first safety's
    for j, ax in enumerate(axes):
        for k, c in (("NSOMO", "tab:green"), ("SOMO", "tab:orange"), ("GM", "tab:blue")):  # GM drawn last, on top
            ax.plot(t, base["estimates"][k][:, j], color=c, lw=0.6, label=k)
        ax.fill_between(t, lo[:, j], up[:, j], color="tab:green", alpha=0.12, label="NSOMO TVDT envelope")
        ax.axvline(t[n_id], color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"r_{j + 1} (N·m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4, loc="upper right")
    axes[0].set_title("Real Panda log (collision-free): residuals; TVDT identified left of the dashed line")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(folder / "panda_residuals.png", dpi=100)
    plt.close(fig)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    sel = t >= t[n_id]
    for ax, j in zip(axes, (1, 3), strict=True):
        ax.plot(t[sel], E[sel, j], "k", lw=1.2, label="injected τ_ext")
        for k, c in (("GM", "tab:blue"), ("SOMO", "tab:orange"), ("NSOMO", "tab:green")):
            ax.plot(t[sel], res["estimates"][k][sel, j], color=c, lw=0.6, label=k)
            f = res["flags"][k][sel, j]
            ax.plot(t[sel][f], np.full(f.sum(), -7.0 - 0.6 * OBSERVERS.index(k)), "|", color=c, ms=4)
        ax.set_ylabel(f"joint {j + 1} (N·m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[0].set_title("Synthetic pulses on the held-out part: estimates and TVDT flags (ticks)")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(folder / "panda_pulses.png", dpi=100)
    plt.close(fig)


def _report(folder, summaries, meta):
    R = Report("Observers and TVDT on the real Panda log (Gaz et al. 2019)")
    R.p(f"{meta['samples']} samples, irregular steps (0.7-8.8 ms). Model: URDF from parameters.json (Pinocchio), "
        f"sigmoid friction as ρ. TVDT identified on t < {meta['t_split_s']:.2f} s (first {meta['fraction']:.0%}); "
        f"tested on the rest. Pulses: {len(meta['pulse_onsets_s'])} Hann pulses of ±{meta['pulse_amplitude_nm']} N·m, "
        f"{meta['pulse_width_s']} s, alternately on joints 2 and 4, in the held-out part. 'cross_validated': the "
        "margin factor is chosen on the identification data alone (3 consecutive folds: identify on two, measure the "
        "factor the third needs; the largest × 1.05).")
    for key, summary in summaries.items():
        R.h(key.replace("_", " "))
        rows = []
        for k, s in summary.items():
            p = s["pulses"]
            d = p["delay_ms"]
            rows.append([k, f"{s['safety']:.2f}", s["heldout_alarm_events"], s["heldout_alarm_samples"],
                         f"{p['detected']}/{p['events']}", f"{p['mean_delay_ms']:.1f}",
                         f"{min(d):.1f}" if d else "—", f"{max(d):.1f}" if d else "—",
                         f"{p['false_alarm_samples']} ({100 * p['false_alarm_fraction']:.2f} %)",
                         " ".join(map(str, s["isolated_links"])),
                         ", ".join(f"{x:.2f}" for x in s["rms_residual_test_nm"])])
        R.table(["observer", "safety", "held-out alarm events", "alarm samples", "pulses detected", "mean delay (ms)",
                 "min (ms)", "max (ms)", "false-alarm samples with pulses (% of label-0)",
                 "isolated link per pulse (2,4,2,4...)",
                 "held-out RMS residual per joint (N·m)"], rows)
    R.figure(folder / "panda_residuals.png", "Residuals on the real log, with NSOMO's TVDT envelope")
    R.figure(folder / "panda_pulses.png", "Synthetic pulses and detections")
    R.write(folder)
