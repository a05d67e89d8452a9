"""``nsomo-cosim detect --out DIR``: threshold identification and detection evaluation on the simulated Panda.

1. Identify a TVDT per observer on the ``panda-identify`` runs (static pose, circle at 0.5x, 1x, 1.5x);
   margins cross-validated on those runs alone (3 folds).
2. Evaluate, per observer and per threshold type (TVDT; fixed per-joint threshold = the largest |r| seen in
   identification times the same factor, as vendors ship fixed thresholds), on runs never used for
   identification: seven collision-free trajectories for false alarms (five inside the identified range:
   circle at 0.6x, 0.75x, 1.1x, 1.25x speed and at 0.6x amplitude; two outside it: 2x speed and a hold at
   another pose), and the impact, balloon and hand-squeeze scenarios for misses, delays (contact onset ->
   first flag, ms) and isolation: eq. (50) over each contact and at its first flag, against the highest
   link the plant reports touched (from PyBullet's contact points, independent of the detector).
3. A ROC-style plot: fixed threshold swept vs TVDT margins swept (false-alarm fraction vs detection rate).

Accelerations for the regressor: zero-phase Butterworth (offline) on the measured velocities, as the paper.
"""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

from nsomo_cosim.analysis import panda_scenarios as S
from nsomo_cosim.detection import events, fixed_indicator, indicator, isolate
from nsomo_cosim.observers import OBSERVERS
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.scoring import detection_scores, detection_scores_with_grace, runs
from nsomo_cosim.signals import accelerations
from nsomo_cosim.thresholds import cross_validated_safety, identify_tvdt

from ._progress import Stages
from ._report import Report

REC = S.REC + ["sensor.q_meas", "sensor.dq_meas", "plant.contact_link"]


def _run(folder, t_final, progress, **kw):
    m, _ = S.build("detect", folder, **kw)  # backend= among kw
    return m.run(t_final, record=REC, progress=progress)


def _signals(res):
    q, dq = res["sensor.q_meas"], res["sensor.dq_meas"]
    return q, dq, accelerations(res.t, dq)


def _collision_runs(folder):
    """(name, objects, trajectory) of the collision scenarios, exactly as panda_scenarios builds them."""
    from nsomo_cosim.robot_model import URDFModel

    model = URDFModel(S.panda_urdfs(folder)[1])
    out = []
    for name in ("panda-impact", "panda-balloon", "panda-hand-squeeze"):
        objects, traj, _ = S.contact_setup(name, model)
        out.append((name, objects, traj))
    return out


def run_detect(out, overwrite=False, t_final=30.0, progress=False, backend="python", stages: bool = True,
               engine: str = "pybullet"):
    t0 = time.perf_counter()
    say = Stages(stages)
    with result_folder(out, overwrite=overwrite) as tmp:
        # 1. identification runs
        ident = {"static": S.HoldTrajectory(), "circle_x0.5": S.CircleTrajectory(0.5),
                 "circle_x1": S.CircleTrajectory(1.0), "circle_x1.5": S.CircleTrajectory(1.5)}
        data = {k: [] for k in ("r", "q", "dq", "ddq")}
        rs = {o: [] for o in OBSERVERS}
        for name, traj in ident.items():
            say(f"identification run {name}")
            res = _run(tmp, t_final / 3, progress, trajectory=traj, backend=backend, engine=engine)
            q, dq, ddq = _signals(res)
            for o in OBSERVERS:
                rs[o].append(res[f"{o.lower()}.tau_ext"])
            data["q"].append(q)
            data["dq"].append(dq)
            data["ddq"].append(ddq)
        Q, DQ, DDQ = (np.concatenate(data[k]) for k in ("q", "dq", "ddq"))
        tvdt, fixed, safety = {}, {}, {}
        for o in OBSERVERS:
            R = np.concatenate(rs[o])
            safety[o] = cross_validated_safety(R, Q, DQ, DDQ, folds=3)
            tvdt[o] = identify_tvdt(R, Q, DQ, DDQ, safety=safety[o], robot="panda_sim", observer=o)
            tvdt[o].save(tmp / f"tvdt_{o}.json")
            fixed[o] = np.abs(R).max(axis=0) * safety[o]
        # 2a. collision-free test trajectories
        # five runs inside the identified range of speeds and poses, two outside it
        free_runs = {"circle_x0.75": S.CircleTrajectory(0.75), "circle_x1.25": S.CircleTrajectory(1.25),
                     "circle_x0.6": S.CircleTrajectory(0.6), "circle_x1.1": S.CircleTrajectory(1.1),
                     "circle_amplitude_x0.6": S.CircleTrajectory(1.0, scale=0.6),
                     "outside:circle_x2": S.CircleTrajectory(2.0),
                     "outside:hold_other_pose": S.HoldAt([0.3, 0.2, -0.2, 0.3, 0.1, -0.2, 0.4])}
        results = {o: {"tvdt": {"free": {}, "collision": {}}, "fixed": {"free": {}, "collision": {}}}
                   for o in OBSERVERS}
        roc_data = {o: {"free": [], "coll": []} for o in OBSERVERS}
        for name, traj in free_runs.items():
            say(f"collision-free test run {name}")
            res = _run(tmp, t_final / 3, progress, trajectory=traj, backend=backend, engine=engine)
            q, dq, ddq = _signals(res)
            for o in OBSERVERS:
                r = res[f"{o.lower()}.tau_ext"]
                for kind, flags in (("tvdt", indicator(r, *tvdt[o].envelope(q, dq, ddq))),
                                    ("fixed", fixed_indicator(r, fixed[o]))):
                    results[o][kind]["free"][name] = {"alarm_events": len(events(res.t, flags)),
                                                      "alarm_fraction": float(flags.any(axis=1).mean())}
                roc_data[o]["free"].append((r, q, dq, ddq))
        # 2b. collision scenarios
        for name, objs, traj in _collision_runs(tmp):
            say(f"collision run {name}")
            res = _run(tmp, t_final, progress, trajectory=traj, objects=objs, backend=backend, engine=engine)
            q, dq, ddq = _signals(res)
            label = res["plant.f_contact"] > 1.0  # N
            link_true = res["plant.contact_link"]
            for o in OBSERVERS:
                r = res[f"{o.lower()}.tau_ext"]
                for kind, flags in (("tvdt", indicator(r, *tvdt[o].envelope(q, dq, ddq))),
                                    ("fixed", fixed_indicator(r, fixed[o]))):
                    dm = detection_scores(res.t, flags, label)
                    dm["lenient_grace_0.5s"] = detection_scores_with_grace(res.t, flags, label, 0.5)
                    lk = isolate(flags)
                    sel = label & (lk > 0)
                    dm["isolation_accuracy"] = float(np.mean(lk[sel] == link_true[sel])) if sel.any() else None
                    dm["event_isolation"] = _event_isolation(res.t, flags, label, link_true)
                    dm["isolated_links"] = sorted({int(x) for x in lk[sel]})
                    dm["touched_links"] = sorted({int(x) for x in link_true[label]})
                    results[o][kind]["collision"][name] = dm
                roc_data[o]["coll"].append((r, q, dq, ddq, label))
        # 3. ROC-style sweep
        _roc(tmp, roc_data, tvdt, fixed)
        wall = time.perf_counter() - t0
        write_json(tmp / "metrics.json", {"results": results, "safety": safety,
                                          "fixed_thresholds_nm": {o: fixed[o].tolist() for o in OBSERVERS},
                                          "wall_s": wall, "backend": backend, "engine": engine,
                                          "versions": versions()})
        _report(tmp, results, safety, fixed, wall)
    return results, wall


def _event_isolation(t, flags, label, link_true):
    """Per labelled contact: eq. (50) over the whole contact (the paper: "the 1 ~ i th joint is affected
    by collision torque during the contact time interval"), eq. (50) at the first flagged sample of the
    contact (what a reaction at detection knows), and the highest link touched."""
    out = []
    f = np.asarray(flags, bool)
    for i, j in runs(np.asarray(label, bool)):
        fc = f[i:j]
        anyf = fc.any(axis=1)
        first = int(isolate(fc[np.argmax(anyf)])) if anyf.any() else 0
        out.append({"onset_s": float(t[i]), "end_s": float(t[j - 1]), "isolated": int(isolate(fc.any(axis=0))),
                    "isolated_at_detection": first, "touched": int(link_true[i:j].max())})
    return out


def _roc(folder, roc_data, tvdt, fixed):
    scales = np.geomspace(0.3, 3.0, 15)
    fig, ax = plt.subplots(figsize=(7, 5))
    for o, c in zip(OBSERVERS, ("tab:blue", "tab:orange", "tab:green"), strict=True):
        for kind, ls in (("tvdt", "-"), ("fixed", "--")):
            pts = []
            for s in scales:
                fa = np.mean([(indicator(r, *tvdt[o].with_margins(s).envelope(q, dq, a)) if kind == "tvdt"
                               else fixed_indicator(r, fixed[o] * s)).any(axis=1).mean()
                              for r, q, dq, a in roc_data[o]["free"]])
                det = []
                for r, q, dq, a, lab in roc_data[o]["coll"]:
                    f = (indicator(r, *tvdt[o].with_margins(s).envelope(q, dq, a)) if kind == "tvdt"
                         else fixed_indicator(r, fixed[o] * s)).any(axis=1)
                    det.append(f[lab].mean() if lab.any() else np.nan)
                pts.append((fa, np.nanmean(det)))
            pts = np.array(pts)
            ax.plot(pts[:, 0] + 1e-6, pts[:, 1], ls, color=c, marker=".", label=f"{o} {kind}")
    ax.set_xscale("log")
    ax.set_xlabel("false-alarm fraction of collision-free samples")
    ax.set_ylabel("fraction of contact samples flagged")
    ax.set_title("Threshold sweep: TVDT margins (solid) vs fixed thresholds (dashed)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "roc.png", dpi=110)
    plt.close(fig)


def _report(folder, results, safety, fixed, wall):
    R = Report("Collision detection on the simulated Panda: TVDT vs fixed thresholds")
    R.p(f"Identified on panda-identify runs (static, circle 0.5x/1x/1.5x); margins cross-validated on those runs "
        f"(factors: {', '.join(f'{o} {s:.2f}' for o, s in safety.items())}). Evaluated on runs never used for "
        f"identification. Wall {wall:.0f} s.")
    for kind in ("tvdt", "fixed"):
        R.h(f"{kind.upper()}: collision-free runs (false alarms)")
        names = list(next(iter(results.values()))[kind]["free"])
        R.table(["observer"] + names, [[o] + [f"{results[o][kind]['free'][n]['alarm_events']} "
                                              f"({100 * results[o][kind]['free'][n]['alarm_fraction']:.2f} %)"
                                              for n in names] for o in OBSERVERS])
        R.h(f"{kind.upper()}: collision runs")
        rows = []
        for o in OBSERVERS:
            for n, dm in results[o][kind]["collision"].items():
                ev = ", ".join(f"{e['isolated']}/{e['touched']}" for e in dm["event_isolation"])
                ev0 = ", ".join(f"{e['isolated_at_detection']}/{e['touched']}" for e in dm["event_isolation"])
                rows.append([o, n, f"{dm['detected']}/{dm['events']}", f"{dm['mean_delay_ms']:.1f}",
                             f"{dm['false_alarm_samples']} ({100 * dm['false_alarm_fraction']:.2f} %)",
                             dm["isolated_links"], dm["touched_links"],
                             "—" if dm["isolation_accuracy"] is None else f"{100 * dm['isolation_accuracy']:.0f} %",
                             ev, ev0])
        R.table(["observer", "scenario", "contacts detected", "mean delay (ms)",
                 "false-alarm samples (% of label-0)", "isolated links",
                 "touched links", "isolation accuracy (flagged contact samples)",
                 "per contact: eq. (50) over the contact / touched link",
                 "per contact: eq. (50) at the first flag / touched link"], rows)
    R.figure(folder / "roc.png", "ROC-style sweep")
    R.write(folder)
    (folder / "table.md").write_text(R.markdown())  # DIR/table.md: the same tables
