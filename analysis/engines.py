"""The simulated Panda on two physics engines: ``nsomo-cosim engines --out DIR``.

Every simulated-Panda result of the package rests on PyBullet's contact model; this command runs the same
scenarios on MuJoCo (:class:`~nsomo_cosim.plants.panda.mujoco_plant.MujocoPandaPlant`:
the same URDF, controller, sensors,
bottle, contact objects and observers) and sets the two side by side:

1. **free motion** (``panda-sine``: the circle with the spring-hung bottle, the scenario's sensor noise, the
   same seed): joint angles and the observers' residuals on both engines;
2. **contact scenarios** (``panda-impact``, ``panda-balloon``, ``panda-hand-squeeze``): per engine the peak
   contact force, the time in contact, the peak ground-truth torque per reported joint, each observer's delay
   (cross-correlation against the ground truth) and RMS error; on MuJoCo also the largest difference between the
   ground truth ``Σ J^T F`` and MuJoCo's own ``qfrc_constraint``;
3. **detection and isolation** (``nsomo-cosim detect`` on each engine: TVDTs identified on that engine's own
   collision-free runs, then false alarms on unseen free runs, and detection, delay and eq. (50) isolation of
   every contact).

Results: ``OUT/report.md``, ``report.html``, ``engines.json``, and ``OUT/detect-pybullet/``,
``OUT/detect-mujoco/`` (each a ``detect`` result folder).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from nsomo_cosim.observers import OBSERVERS
from nsomo_cosim.results import result_folder, versions, write_json

from ._options import add_out_options
from ._progress import Stages
from ._report import Report

__all__ = ["run_engines", "register", "CONTACT_SCENARIOS"]

CONTACT_SCENARIOS = ("panda-impact", "panda-balloon", "panda-hand-squeeze")
H = 1e-3


def free_motion(folder, t_final: float = 5.0) -> dict:
    """``panda-sine`` on both engines: the largest differences of the joint angles (rad) and of each observer's
    residual (N·m) over the run."""
    from . import panda_scenarios as S

    res = {}
    for eng in S.ENGINES:
        m, _ = S.build("panda-sine", folder, trajectory=S.CircleTrajectory(), bottle=True, engine=eng)
        res[eng] = m.run(t_final, record=["plant.q"] + [f"{k.lower()}.tau_ext" for k in OBSERVERS], progress=False)
    a, b = res["pybullet"], res["mujoco"]
    return {"t_final_s": t_final, "max_joint_angle_difference_rad": float(np.abs(a["plant.q"] - b["plant.q"]).max()),
            "max_residual_difference_nm": {k: float(np.abs(a[f"{k.lower()}.tau_ext"] - b[f"{k.lower()}.tau_ext"]).max())
                                           for k in OBSERVERS},
            "joint_range_rad": float(np.ptp(a["plant.q"], axis=0).max())}


def contact_scenario(name: str, folder, engine: str, t_final: float = 30.0) -> dict:
    """One contact scenario on one engine: what its contact did and what the observers saw."""
    from nsomo_cosim.robot_model import URDFModel

    from . import panda_scenarios as S

    model = URDFModel(S.panda_urdfs(folder)[1])
    objects, traj, bottle = S.contact_setup(name, model)
    m, _ = S.build(name, folder, objects=objects, trajectory=traj, bottle=bottle, engine=engine)
    rec = S.REC + ["plant.contact_link"] + (["plant.tau_ext_engine"] if engine == "mujoco" else [])
    res = m.run(t_final, record=rec, progress=False)
    joints = S.REPORT_JOINTS[name]
    metrics, window = S._contact_metrics(res, joints, H)
    f = res["plant.f_contact"]
    truth = res["plant.tau_ext"]
    out = {"peak_force_n": float(f.max()), "contact_s": float((f > 0).sum() * H),
           "first_contact_s": float(res.t[np.argmax(f > 0)]) if (f > 0).any() else None,
           "links_touched": sorted({int(x) for x in res["plant.contact_link"][f > 0]}),
           "peak_truth_nm": {f"joint{j}": float(np.abs(truth[:, j - 1]).max()) for j in joints},
           "observers": metrics, "window_s": list(window)}
    if engine == "mujoco":
        out["max_truth_minus_qfrc_constraint_nm"] = float(np.abs(truth - res["plant.tau_ext_engine"]).max())
    return out


def _detection_summary(results: dict) -> dict:
    """Per observer (TVDT): false-alarm events on the free runs, and per contact scenario detected / events, mean
    delay and the isolated / touched link of each contact."""
    out = {}
    for o, r in results.items():
        tv = r["tvdt"]
        out[o] = {"free_alarm_events": {n: v["alarm_events"] for n, v in tv["free"].items()},
                  "collision": {n: {"detected": d["detected"], "events": d["events"],
                                    "mean_delay_ms": d["mean_delay_ms"],
                                    "isolated_touched": [[e["isolated"], e["touched"]] for e in d["event_isolation"]]}
                                for n, d in tv["collision"].items()}}
    return out


def run_engines(out, overwrite: bool = False, t_final: float = 30.0, progress: bool = True) -> dict:
    """Run the comparison of the module docstring into ``out``; returns its figures."""
    from . import panda_scenarios as S
    from .detect import run_detect

    t0 = time.perf_counter()
    say = Stages(progress)
    with result_folder(out, overwrite=overwrite) as tmp:
        say("free motion (panda-sine) on both engines")
        free = free_motion(tmp)
        contact = {}
        for name in CONTACT_SCENARIOS:
            for eng in S.ENGINES:
                say(f"{name} on {eng}")
                contact.setdefault(name, {})[eng] = contact_scenario(name, tmp, eng, t_final)
        detection = {}
        for eng in S.ENGINES:
            say(f"detect on {eng} (identify, free runs, contacts)")
            results, _ = run_detect(tmp / f"detect-{eng}", t_final=t_final, engine=eng, stages=False)
            detection[eng] = _detection_summary(results)
        wall = time.perf_counter() - t0
        r = {"free_motion": free, "contact": contact, "detection": detection, "t_final_s": t_final, "wall_s": wall,
             "versions": versions()}
        write_json(tmp / "engines.json", r)
        _report(r).write(tmp)
    say(f"done in {wall:.0f} s")
    return r


def claims(r: dict) -> list[tuple[str, bool, bool]]:
    """``(claim, holds on PyBullet, holds on MuJoCo)`` for the package's simulated-Panda claims."""
    engines = ("pybullet", "mujoco")
    rows = []
    for name in CONTACT_SCENARIOS:
        for what, test in (
                ("every contact detected by every observer (TVDT)",
                 lambda d, n=name: all(d[o]["collision"][n]["detected"] == d[o]["collision"][n]["events"]
                                       for o in OBSERVERS)),
                ("every contact isolated to the touched link by every observer (eq. 50 over the contact)",
                 lambda d, n=name: all(i == t for o in OBSERVERS
                                       for i, t in d[o]["collision"][n]["isolated_touched"])),
                ("NSOMO detects before GM (mean delay)",
                 lambda d, n=name: d["NSOMO"]["collision"][n]["mean_delay_ms"] <
                 d["GM"]["collision"][n]["mean_delay_ms"])):
            rows.append((f"{name}: {what}", *(bool(test(r["detection"][e])) for e in engines)))
    for o in OBSERVERS:
        rows.append((f"{o}: no TVDT false alarm on the unseen runs inside the identified range",
                     *(all(v == 0 for n, v in r["detection"][e][o]["free_alarm_events"].items()
                           if not n.startswith("outside:")) for e in engines)))
    return rows


def _report(r: dict) -> Report:
    R = Report("The simulated Panda on PyBullet and on MuJoCo")
    R.p(f"Regenerate with `nsomo-cosim engines --out DIR` (contact runs of {r['t_final_s']:g} s, 1 kHz, the same "
        f"URDF, controller, sensors, objects and observers on both engines; wall {r['wall_s']:.0f} s).")
    f = r["free_motion"]
    R.h("Free motion (panda-sine, the bottle on the flange, the scenario's sensor noise)")
    R.p(f"Over {f['t_final_s']:g} s (joints moving up to {f['joint_range_rad']:.2f} rad): joint angles differ by at "
        f"most {f['max_joint_angle_difference_rad']:.1e} rad; residuals by at most " + ", ".join(
            f"{k} {v:.1e}" for k, v in f["max_residual_difference_nm"].items()) + " N·m. MuJoCo's Euler step is "
        "Bullet's semi-implicit one.")
    R.h("Contact scenarios")
    rows = []
    for name, per in r["contact"].items():
        for eng, c in per.items():
            for o in OBSERVERS:
                d = c["observers"][o]
                rows.append([name, eng, o, f"{c['peak_force_n']:.1f}", f"{c['contact_s']:.3f}",
                             ", ".join(str(x) for x in c["links_touched"]),
                             ", ".join(f"{k[5:]}: {v:.2f}" for k, v in c["peak_truth_nm"].items()),
                             ", ".join(f"{k[5:]}: {1e3 * v:.0f}" for k, v in d["delay_s"].items()),
                             ", ".join(f"{k[5:]}: {v:.2f}" for k, v in d["rms_nm"].items())])
    R.table(["scenario", "engine", "observer", "peak force (N)", "in contact (s)", "links", "peak truth (N·m)",
             "delay (ms, xcorr)", "RMS error (N·m)"], rows)
    gaps = {n: per["mujoco"].get("max_truth_minus_qfrc_constraint_nm") for n, per in r["contact"].items()}
    R.p("MuJoCo's two readings of the ground truth (Σ Jᵀ F at its contact points; its qfrc_constraint) differ by at "
        "most " + ", ".join(f"{n} {v:.1e}" for n, v in gaps.items()) + " N·m.")
    R.h("Detection and isolation (TVDT, identified on each engine's own free runs)")
    rows = []
    for eng, d in r["detection"].items():
        for o in OBSERVERS:
            for n, c in d[o]["collision"].items():
                rows.append([eng, o, n, f"{c['detected']}/{c['events']}", f"{c['mean_delay_ms']:.1f}",
                             ", ".join(f"{i}/{t}" for i, t in c["isolated_touched"])])
    R.table(["engine", "observer", "scenario", "detected", "mean delay (ms)", "isolated / touched"], rows)
    R.h("Which claims hold on both engines")
    R.table(["claim", "PyBullet", "MuJoCo"], [[c, "yes" if a else "no", "yes" if b else "no"] for c, a, b in claims(r)])
    return R


def register(sub):
    p = sub.add_parser("engines", help="the simulated Panda on PyBullet and MuJoCo side by side: free motion, "
                       "contacts, ground truth, detection and isolation",
                       description="Run the Panda scenarios and the detection study on both physics engines.")
    add_out_options(p)
    p.add_argument("--t-final", type=float, default=30.0, metavar="S", help="length of the contact runs (s)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")

    def _cmd(args):
        from nsomo_cosim.errors import InputError

        if not 10.0 <= args.t_final <= 600.0:  # the first contact is at 4 s (balloon), 9 s (impact); refuses nan
            raise InputError(f"--t-final must be between 10 and 600 s, got {args.t_final}")
        r = run_engines(args.out, overwrite=args.overwrite, t_final=args.t_final, progress=not args.no_progress)
        for claim, a, b in claims(r):
            print(f"{'both' if a and b else ('pybullet only' if a else ('mujoco only' if b else 'neither')):13s} "
                  f"{claim}")
        print(f"wrote {Path(args.out)}/report.md, report.html, engines.json, detect-*/ in {r['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)
