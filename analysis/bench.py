"""``nsomo-cosim bench --out FILE.json [--quick]``: what the hot paths cost, measured here.

Every figure is the median of repeated runs with its spread (min, max) and the repeat count; the
machine and versions are recorded. A plot of the scaling (observer cost vs joints and vs batch)
is written beside the JSON. Targets (``TARGETS``) are stated with each figure and the margin measured.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from nsomo_cosim.errors import InputError, ToolError
from nsomo_cosim.observers import OBSERVERS, make_observer
from nsomo_cosim.resources import fmu_sources
from nsomo_cosim.results import versions

from .bench_floor import pinocchio_floor
from .bench_judge import judge, load_reading, speed_reading, usage

#: where each target's figure lies in the results: its section of :func:`run_bench` (whose load reading judges it),
#: then the keys down to the number
TARGET_FIGURES = {
    "nsomo_step_us_n7": ("observer_step_us", "NSOMO_n7", "median"),
    "nsomo_per_instance_us_batch1000": ("observer_step_us", "NSOMO_n7_batch1000_per_instance", "median"),
    "python_nsomo_implicit_ratio_to_euler": ("observer_step_us", "NSOMO_implicit_ratio_to_euler"),
    "python_nsomo_exact_ratio_to_euler": ("observer_step_us", "NSOMO_exact_ratio_to_euler"),
    "c_step_ns_n7": ("c_step_ns", "NSOMO_n7", "median"),
    "c_nsomo_ratio_to_floor": ("c_step_ns", "NSOMO_n7_ratio_to_floor"),
    "c_nsomo_implicit_step_ns_n7": ("c_step_ns", "NSOMO_implicit_typical_n7", "median"),
    "c_nsomo_implicit_wide_step_ns_n7": ("c_step_ns", "NSOMO_implicit_wide_n7", "median"),
    "c_nsomo_implicit_ratio_to_euler": ("c_step_ns", "NSOMO_implicit_ratio_to_euler"),
    "c_nsomo_exact_ratio_to_euler": ("c_step_ns", "NSOMO_exact_ratio_to_euler"),
    "log_c_nsomo_ns_per_sample_n7": ("log_c_ns_per_sample", "NSOMO_n7", "median"),
    "log_c_gm_ns_per_sample_n2": ("log_c_ns_per_sample", "GM_n2", "median"),
    "fmu_step_us_n7": ("fmu_step_us", "NSOMO_n7_exchange", "median"),
    "rtf_paper2dof_python": ("rtf", "paper2dof_python", "median"),
    "rtf_paper2dof_compiled": ("master_vs_engine", "compiled_engine_rtf"),
    "rtf_panda": ("rtf", "panda_sine_3_observers", "median"),
    "memory_offline_1h_gb": ("memory_offline", "peak_rss_gb"),
    "model_terms_us_per_sample": ("model_terms", "compiled_us_per_sample", "median"),
    "model_terms_ratio_to_pinocchio_cpp": ("model_terms", "ratio_compiled_to_pinocchio_cpp"),
    # panda-sine on its fastest path, the compiled loop (the Python blocks' figures stay in "rtf":
    # panda_over_pybullet_step, panda_over_pybullet_step_in_run)
    "panda_step_ratio_to_pybullet": ("rtf", "panda_sine_compiled", "ratio_to_pybullet_step"),
    "panda_step_ratio_to_pybullet_in_run": ("rtf", "panda_sine_compiled", "ratio_in_run", "median"),
    "panda_contact_ratio_to_pybullet_in_run": ("rtf", "panda_contact_scenarios", "worst_ratio_in_run"),
    "panda_contact_compiled_ratio_to_bullet_in_run": ("rtf", "panda_contact_scenarios_compiled", "worst_ratio_in_run"),
    "panda_human_compiled_ratio_to_bullet_in_run": ("rtf", "panda_human_compiled", "worst_ratio_in_run"),
    "offline_panda_log_wall_s": ("offline_panda_log", "wall_s", "median"),
    "paper2dof_20_seeds_simulation_speedup": ("paper2dof_command", "simulation_speedup_ratio"),
    "paper2dof_20_seeds_command_speedup": ("paper2dof_command", "command_speedup_ratio"),
}


def _figure(result: dict, path: tuple) -> float:
    """The number at ``path`` in the results, nan where a key is missing (a failed or skipped section)."""
    x = result
    for key in path:
        if not isinstance(x, dict) or key not in x:
            return float("nan")
        x = x[key]
    return float(x)


TARGETS = {"nsomo_step_us_n7": 10.0, "nsomo_per_instance_us_batch1000": 0.1, "c_step_ns_n7": 200.0,
           "python_nsomo_implicit_ratio_to_euler": 4.0, "python_nsomo_exact_ratio_to_euler": 10.0,
           "c_nsomo_ratio_to_floor": 1.3,
           "c_nsomo_implicit_step_ns_n7": 2000.0, "c_nsomo_implicit_wide_step_ns_n7": 2000.0,
           "c_nsomo_implicit_ratio_to_euler": 4.0, "c_nsomo_exact_ratio_to_euler": 10.0,
           "log_c_nsomo_ns_per_sample_n7": 300.0, "log_c_gm_ns_per_sample_n2": 60.0,
           "fmu_step_us_n7": 15.0, "rtf_paper2dof_python": 20.0, "rtf_paper2dof_compiled": 100.0,
           "rtf_panda": 3.0, "memory_offline_1h_gb": 2.0,
           "model_terms_us_per_sample": 5.0, "model_terms_ratio_to_pinocchio_cpp": 2.0,
           "panda_step_ratio_to_pybullet": 3.0, "panda_step_ratio_to_pybullet_in_run": 3.0,
           "panda_contact_ratio_to_pybullet_in_run": 3.0, "panda_contact_compiled_ratio_to_bullet_in_run": 3.0,
           "panda_human_compiled_ratio_to_bullet_in_run": 3.0, "offline_panda_log_wall_s": 3.0,
           "paper2dof_20_seeds_simulation_speedup": 10.0, "paper2dof_20_seeds_command_speedup": 3.0}


#: the targets a figure meets from above (real-time factors ``rtf_*``, speed-ups ``*_speedup``); every other figure (a
#: time, a memory, a ratio to a floor or to another path) meets its target from below
HIGHER_IS_BETTER = frozenset(k for k in TARGETS if k.startswith("rtf_") or k.endswith("_speedup"))


#: the targets that are ratios to a floor or another path measured in the same run, or a memory: judged whatever the
#: machine's speed (every other target is an absolute time or rate, which a slow phase of the machine moves)
SPEED_INDEPENDENT = frozenset(k for k in TARGETS if "ratio" in k or k.endswith("_speedup") or k.startswith("memory_"))


#: the verdict of a missed target in a ``--quick`` run, whose runs are shorter than the targets are set for
QUICK_NOT_JUDGED = "not judged (--quick: shorter runs than the targets are set for; run bench without --quick)"


def judge_targets(measured: dict, loads: dict, speed: dict | None = None, quick: bool = False) -> dict:
    """Every target's verdict from its measured figure, its section's load reading and, for an absolute time or
    rate, the run's speed reading (:func:`bench_judge.judge`, :func:`bench_judge.speed_reading`; from below unless
    it is in :data:`HIGHER_IS_BETTER`). ``quick``: a missed target is :data:`QUICK_NOT_JUDGED` (a smoke test's
    short runs carry their fixed costs: the 20-seed command over 4 s, the Python step over 500 steps)."""
    out = {}
    for k, v in measured.items():
        verdict, met = judge(v, TARGETS[k], k not in HIGHER_IS_BETTER, loads.get(TARGET_FIGURES[k][0]),
                             None if k in SPEED_INDEPENDENT else speed)
        if quick and met is False:
            verdict = QUICK_NOT_JUDGED
        out[k] = {"target": TARGETS[k], "measured": v, "met": met, "verdict": verdict,
                  "section": TARGET_FIGURES[k][0], "ratio_measured_to_target": v / TARGETS[k]}
    return out


def _stats(samples, unit):
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples), "repeats": len(samples),
            "unit": unit}


def _time_observer(kind, n, batch=None, steps=2000, repeats=5, discretization="euler"):
    shape = (n,) if batch is None else (batch, n)
    o = make_observer(kind, n, discretization=discretization)
    o.reset(np.zeros(shape))
    rng = np.random.default_rng(0)
    p, tau, beta = rng.random(shape), rng.random(shape), rng.random(shape)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            o.residual(p, tau, beta)
            o.advance(tau, beta, 1e-3)
        out.append((time.perf_counter() - t0) / steps * 1e6)
    return out


def bench_observers(quick):
    res = {}
    steps = 500 if quick else 3000
    for kind in OBSERVERS:
        for n in (2, 7):
            res[f"{kind}_n{n}"] = _stats(_time_observer(kind, n, steps=steps), "us/step")
        for b in (1, 10, 100, 1000, 10000):
            s = _time_observer(kind, 7, batch=b, steps=max(20, steps // max(1, b // 100)), repeats=3)
            res[f"{kind}_n7_batch{b}_per_instance"] = _stats([x / b for x in s], "us/step/instance")
    for kind, disc in (("GM", "exact"), ("GM", "tustin"), ("SOMO", "implicit"), ("NSOMO", "implicit"),
                       ("NSOMO", "exact")):
        res[f"{kind}_{disc}_n7"] = _stats(_time_observer(kind, 7, steps=steps, discretization=disc), "us/step")
    for disc in ("implicit", "exact"):
        res[f"NSOMO_{disc}_n7_batch1000_per_instance"] = _stats(
            [x / 1000 for x in _time_observer("NSOMO", 7, batch=1000, steps=20, repeats=3, discretization=disc)],
            "us/step/instance")
        # against the explicit update, median against median: one instance (as a stepped block) and 1000 (the
        # arithmetic, without numpy's per-call cost)
        res[f"NSOMO_{disc}_ratio_to_euler"] = res[f"NSOMO_{disc}_n7"]["median"] / res["NSOMO_n7"]["median"]
        res[f"NSOMO_{disc}_batch1000_ratio_to_euler"] = (res[f"NSOMO_{disc}_n7_batch1000_per_instance"]["median"]
                                                         / res["NSOMO_n7_batch1000_per_instance"]["median"])
    return res


def bench_scaling(quick):
    ns = (2, 7, 20, 50, 100, 200, 500)
    out = {"n": list(ns), "NSOMO_us": [], "batch": [1, 10, 100, 1000, 10000], "NSOMO_batch_us_per_instance": []}
    for n in ns:
        out["NSOMO_us"].append(statistics.median(_time_observer("NSOMO", n, steps=300 if quick else 1500, repeats=3)))
    for b in out["batch"]:
        s = _time_observer("NSOMO", 7, batch=b, steps=50 if quick else 200, repeats=3)
        out["NSOMO_batch_us_per_instance"].append(statistics.median(s) / b)
    return out


def bench_c(quick):
    from nsomo_cosim.cbuild import compiler
    from nsomo_cosim.fmu.spec import c_header, observer_spec

    src = fmu_sources()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "variables.h").write_text(c_header(observer_spec(7)))
        exe = d / "bench"
        cmd = [compiler(), "-O2", "-std=c99", f"-I{d}", f"-I{src / 'include'}", f"-I{src / 'common'}",
               f"-I{src / 'observer'}", "-D_POSIX_C_SOURCE=199309L", str(src / "bench" / "observer_bench.c"),
               str(src / "observer" / "model.c"), "-o", str(exe), "-lm"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise ToolError(f"compiling the C benchmark failed: {p.stderr.strip()}")
        out = subprocess.run([str(exe), "200000" if quick else "2000000"], capture_output=True, text=True, check=True)
    res, floor = {}, []
    for line in out.stdout.split("\n"):
        if line.strip():
            obs, disc, inp, *ns, worst, iters, most, last = line.split()
            if disc == "floor":  # measured before and after the explicit NSOMO, both kept
                floor += [float(x) for x in ns]
                floor_last = float(last)
                continue
            key = f"{obs}_n7" if disc == "euler" else f"{obs}_{disc}_{inp}_n7"
            res[key] = {**_stats([float(x) for x in ns], "ns/step"), "note": "5 repeats, -O2",
                        "worst_block_ns": float(worst), "input": inp, "last_output": float(last)}
            if obs == "NSOMO" and disc in ("implicit", "exact"):
                res[key].update(iterations_mean=float(iters), iterations_max=int(float(most)))
    # the explicit NSOMO against its arithmetic floor (observer_bench.c's run_floor), min against min
    res["NSOMO_floor_n7"] = {**_stats(floor, "ns/step"), "note": "the NRL and the momentum update alone, 2 x 5 "
                             "repeats around the explicit NSOMO's, -O2", "last_output": floor_last}
    res["NSOMO_n7_ratio_to_floor"] = res["NSOMO_n7"]["min"] / res["NSOMO_floor_n7"]["min"]
    # the implicit and exact updates against the explicit one, min against min, on the worse of the two inputs
    for disc in ("implicit", "exact"):
        res[f"NSOMO_{disc}_ratio_to_euler"] = max(res[f"NSOMO_{disc}_{inp}_n7"]["min"] for inp in ("typical", "wide")) \
            / res["NSOMO_n7"]["min"]
    return res


def bench_log_c(quick):
    """Whole-log runs through ``run_observer(..., backend="c")`` (end to end: validation, the call, the copy),
    per sample, on a smooth synthetic log; beside it the C update alone (``c_step_ns``) is the floor."""
    from nsomo_cosim.observers import PAPER_TABLE1, observer_from_params, run_observer

    rng = np.random.default_rng(0)
    N = 100_000 if quick else 1_000_000
    res = {}
    for kind, n in (("GM", 2), ("SOMO", 7), ("NSOMO", 7)):
        t = 1e-3 * np.arange(N)
        tau = 0.5 + 0.01 * rng.normal(0, 1, (N, n))
        beta = 0.2 + 0.01 * rng.normal(0, 1, (N, n))
        p = np.cumsum(np.r_[np.zeros((1, n)), 1e-3 * (tau - beta + 0.5 * np.sin(3 * t)[:, None])[:-1]], 0)
        obs = observer_from_params(PAPER_TABLE1[kind], n)
        run_observer(obs, t[:10], tau[:10], p[:10], beta[:10], backend="c")  # build and load outside the timing
        out = []
        for _ in range(5):
            t0 = time.perf_counter()
            run_observer(obs, t, tau, p, beta, backend="c")
            out.append((time.perf_counter() - t0) / N * 1e9)
        res[f"{kind}_n{n}"] = {**_stats(out, "ns/sample"), "samples": N}
    return res


def bench_terms(quick):
    """Model terms ``p, beta`` of the 7-DOF Panda for a log: compiled in one call (``terms(backend="c")``) against
    Pinocchio called per sample from Python, both measured here (the compile is outside the timing)."""
    from nsomo_cosim.plants.panda.gaz_log import gaz_dir
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
    from nsomo_cosim.robot_model import URDFModel

    rng = np.random.default_rng(0)
    N = 20_000 if quick else 100_000
    with tempfile.TemporaryDirectory() as d:
        model = URDFModel(write_urdf(Path(d) / "panda.urdf", load_parameters(gaz_dir() / "parameters.json"),
                                     collision="none"), armature=[0.1] * 7)
        q, dq = rng.uniform(-1, 1, (N, 7)), rng.normal(0, 1, (N, 7))
        model.terms(q[:10], dq[:10], backend="c")
        comp, pin = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            model.terms(q, dq, backend="c")
            comp.append((time.perf_counter() - t0) / N * 1e6)
            t0 = time.perf_counter()
            model.terms(q[:2000], dq[:2000])
            pin.append((time.perf_counter() - t0) / 2000 * 1e6)
        res = {"compiled_us_per_sample": {**_stats(comp, "us/sample"), "samples": N},
               "pinocchio_python_us_per_sample": _stats(pin, "us/sample"),
               "ratio_compiled_to_pinocchio_python": statistics.median(comp) / statistics.median(pin)}
        if quick:
            res["pinocchio_cpp_floor"] = {"skipped": "built in full mode only (about a minute to compile)"}
            return res
        try:
            floor = pinocchio_floor(model, q, dq, repeats=3)
        except (FileNotFoundError, RuntimeError) as exc:
            res["pinocchio_cpp_floor"] = {"skipped": str(exc)}
            return res
        res["pinocchio_cpp_floor"] = {**_stats(floor["us_per_sample"], "us/sample"), "samples": N,
                                      "first_sample_max_abs_diff": floor["first_sample_max_abs_diff"]}
        res["ratio_compiled_to_pinocchio_cpp"] = statistics.median(comp) / res["pinocchio_cpp_floor"]["median"]
    return res


def bench_fmu(quick):
    from nsomo_cosim.fmu.block import FMUBlock
    from nsomo_cosim.fmu.cache import cached_fmu

    b = FMUBlock("obs", cached_fmu("observer", 7), parameters={"observer": 3})
    b.setup(0.0)
    rng = np.random.default_rng(0)
    for k in b.inputs:
        b.u[k] = rng.random(7)
    steps = 500 if quick else 3000
    out = []
    for _ in range(5):
        t0 = time.perf_counter()
        for k in range(steps):
            b.evaluate(k * 1e-3)  # set all inputs, get all outputs
            b.do_step(k * 1e-3, 1e-3)  # set inputs again, doStep, get outputs
        out.append((time.perf_counter() - t0) / steps * 1e6)
        b.terminate()
        b.setup(0.0)
    # the floor: one raw ctypes fmi2DoStep on the same instance (no inputs set, no outputs read)
    do_step, component = b.c_function("fmi2DoStep")
    raw = []
    for r in range(5):
        t0 = time.perf_counter()
        for k in range(steps):
            do_step(component, (r * steps + k) * 1e-3, 1e-3, 1)
        raw.append((time.perf_counter() - t0) / steps * 1e6)
    b.terminate()
    ex = _stats(out, "us/step")
    floor = _stats(raw, "us/call")
    return {"NSOMO_n7_exchange": ex, "raw_ctypes_doStep": floor,
            "exchange_over_raw_call": ex["median"] / floor["median"],
            "note": "through FMUBlock (fmpy): evaluate (setReal x6 ports, getReal/Boolean/Integer) + doStep; the floor "
                    "is one fmi2DoStep called through ctypes on the same instance"}


def bench_paper2dof_command(quick):
    """``nsomo-cosim run paper-2dof --seeds 20`` end to end, each backend in a fresh process as a user runs it
    (start-up, metrics, figures, files), the two alternated: the command's wall time and the simulation's
    (``wall_s`` of its ``metrics.json``), and the compiled engine's speed-ups over the Python blocks, median against
    median. Quick: 4 s simulated, one run each."""
    import sys

    seeds, t_final, repeats = 20, 4.0 if quick else 20.0, 1 if quick else 3
    walls = {"python": [], "compiled": []}
    sims = {"python": [], "compiled": []}
    with tempfile.TemporaryDirectory() as d:
        for i in range(repeats + 1):  # the first round builds and caches the FMU and libraries: not kept
            for backend in ("python", "compiled"):
                out = Path(d) / backend
                t0 = time.perf_counter()
                p = subprocess.run([sys.executable, "-m", "nsomo_cosim.analysis.cli", "run", "paper-2dof", "--seeds",
                                    str(seeds), "--t-final", str(t_final), "--backend", backend, "--out", str(out),
                                    "--overwrite"], capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if p.returncode != 0:  # the command's own one-line error, as the user would read it
                    last = (p.stderr.strip().splitlines() or ["(no message)"])[-1]
                    raise ToolError(f"run paper-2dof --backend {backend} exited {p.returncode}: {last}")
                if i:
                    walls[backend].append(wall)
                    sims[backend].append(json.loads((out / "metrics.json").read_text())["wall_s"])
    res = {"seeds": seeds, "t_final_s": t_final}
    for backend in walls:
        res[f"{backend}_command_s"] = _stats(walls[backend], "s, the command end to end")
        res[f"{backend}_simulation_s"] = _stats(sims[backend], "s, wall_s of metrics.json")
    res["simulation_speedup_ratio"] = statistics.median(sims["python"]) / statistics.median(sims["compiled"])
    res["command_speedup_ratio"] = statistics.median(walls["python"]) / statistics.median(walls["compiled"])
    return res


def bench_rtf(quick):
    from .scenarios import two_dof

    res = {}
    t_final = 4.0 if quick else 20.0
    two_dof.simulate(two_dof.load_config(t_final=2.0), progress=False, backend="compiled")  # builds: not timed
    for backend in ("python", "fmu", "compiled"):
        walls = []
        for _ in range(1 if quick else 3):
            cfg = two_dof.load_config(t_final=t_final)
            t0 = time.perf_counter()
            two_dof.simulate(cfg, progress=False, backend=backend)
            walls.append(time.perf_counter() - t0)
        res[f"paper2dof_{backend}"] = _stats([t_final / w for w in walls], "simulated s per wall s")
    res["paper2dof_compiled_over_python"] = res["paper2dof_compiled"]["median"] / res["paper2dof_python"]["median"]
    walls = []  # the same loop with every block stepped (no open-loop tail run after the loop): the difference
    for _ in range(1 if quick else 3):
        cfg = two_dof.load_config(t_final=t_final)
        m = two_dof.build_master(cfg)
        t0 = time.perf_counter()
        m.run(cfg.t_final, record=["plant.q", "gm.tau_ext", "somo.tau_ext", "nsomo.tau_ext"], progress=False,
              defer=False)
        walls.append(time.perf_counter() - t0)
    res["paper2dof_python_every_block_stepped"] = _stats([t_final / w for w in walls], "simulated s per wall s")
    # 100 seeds in one batch
    cfg = two_dof.load_config(t_final=2.0 if quick else 20.0, seeds=10 if quick else 100)
    t0 = time.perf_counter()
    two_dof.run(cfg, progress=False)
    res["paper2dof_batch_seeds"] = {"seeds": cfg.seeds, "t_final_s": cfg.t_final,
                                    "wall_s": time.perf_counter() - t0}
    from .panda_scenarios import build

    with tempfile.TemporaryDirectory() as d:
        m, _ = build("bench", d, bottle=True)
        tf = 3.0 if quick else 10.0
        walls, own = [], []
        for i in range(1 if quick else 3):  # three runs of 10 s: one 30-s run is at the mercy of the machine's moods
            if i:
                m, _ = build("bench", d, bottle=True)
            t0 = time.perf_counter()
            m.run(tf, record=["nsomo.tau_ext", "plant.tau_ext"], progress=False)
            walls.append(time.perf_counter() - t0)
            own.append(m.blocks["plant"].physics_s / m.blocks["plant"].steps * 1e6)  # its stepSimulation, this run
        res["panda_sine_3_observers"] = _stats([tf / w for w in walls], "simulated s per wall s")
        wall, own = statistics.median(walls), statistics.median(own)
        # the floors, on the same world (arm from its start posture, the bottle): PyBullet's step alone, and the
        # least a torque-driven loop calls per step (torques in, step, joint states and contacts out)
        plant = m.blocks["plant"]
        k = 500 if quick else 3000
        floors = {}
        for name in ("pybullet_step_us", "pybullet_torque_loop_us"):
            plant.setup(0.0)
            pb, cid, body, joints = plant.pb, plant.cid, plant.body, plant.joints
            zero = [0.0] * len(joints)
            t0 = time.perf_counter()
            for _ in range(k):
                if name == "pybullet_step_us":
                    pb.stepSimulation(physicsClientId=cid)
                else:
                    pb.setJointMotorControlArray(body, joints, pb.TORQUE_CONTROL, forces=zero, physicsClientId=cid)
                    pb.stepSimulation(physicsClientId=cid)
                    pb.getJointStates(body, joints, physicsClientId=cid)
                    pb.getContactPoints(bodyA=body, physicsClientId=cid)
            floors[name] = (time.perf_counter() - t0) / k * 1e6
            plant.terminate()
        step_us = wall / (tf / m.h) * 1e6
        res.update(panda_us_per_step=step_us, **floors, panda_over_pybullet_step=step_us / floors["pybullet_step_us"],
                   panda_over_pybullet_torque_loop=step_us / floors["pybullet_torque_loop_us"],
                   pybullet_step_in_run_us=own, panda_over_pybullet_step_in_run=step_us / own)
        res["panda_sine_compiled"] = bench_panda_compiled(quick, d, floors["pybullet_step_us"])
        res["panda_contact_scenarios"] = bench_panda_contact(quick, d)
        res["panda_contact_scenarios_compiled"] = bench_panda_contact(quick, d, backend="compiled")
        res["panda_human"] = bench_panda_human(quick, d)
        res["panda_human_compiled"] = bench_panda_human(quick, d, backend="compiled")
    return res


def bench_panda_human(quick, folder, backend="python"):
    """panda-human as ``nsomo-cosim run`` builds it: each body part's 6-s run (``quick``: the upper arm's, 3 s), the
    robot stopping on NSOMO's detection (with the Python blocks the whole detection chain is stepped, as its stop
    feeds the controller; the compiled loop runs it inside), against the run's own Bullet step."""
    from nsomo_cosim.robot_model import URDFModel

    from .panda_scenarios import BODY, REC, CircleTrajectory, build, human_setup, panda_urdfs

    tf = 3.0 if quick else 6.0
    traj = CircleTrajectory(1.5)
    model = URDFModel(panda_urdfs(folder)[1])
    out = {}
    # warm-up outside the timed part: the first run of a fresh cache compiles the loop, the model terms and the
    # observer's update (seconds), which is no cost of stepping
    obj, det = human_setup(list(BODY)[0], model, traj)
    build("panda-human", folder, objects=[obj], trajectory=traj, detector=det, backend=backend)[0].run(
        0.05, record=REC + ["det.stop"], progress=False)
    for part in list(BODY)[:1] if quick else BODY:
        obj, det = human_setup(part, model, traj)
        m, _ = build("panda-human", folder, objects=[obj], trajectory=traj, detector=det, backend=backend)
        t0 = time.perf_counter()
        r = m.run(tf, record=REC + ["det.stop"], progress=False)
        wall = time.perf_counter() - t0
        plant = m.blocks["plant"]
        per, own = wall / plant.steps * 1e6, plant.physics_s / plant.steps * 1e6
        out[part] = {"us_per_step": per, "pybullet_step_in_run_us": own, "ratio_in_run": per / own,
                     "stopped": bool(r["det.stop"][-1] > 0), "plant_block": type(plant).__name__}
    out["worst_ratio_in_run"] = max(v["ratio_in_run"] for v in out.values())
    out["t_final_s"] = tf
    return out


def bench_panda_compiled(quick, folder, pybullet_step_us):
    """panda-sine as ``run panda-sine --backend compiled`` builds it (the plant, controller and bottle as one compiled
    loop, :class:`~nsomo_cosim.plants.panda.loop.PandaLoop`; sensors, model terms and three observers after
    it), 3 runs of 10 s
    (``quick``: 1 of 3 s): the wall per step of ``Master.run`` (set-up, the world's loading and the tail included)
    against the same run's own Bullet step (timed inside the C loop, without pybullet's Python wrapper: a lower floor
    than the Python plant's) and against PyBullet's ``stepSimulation`` from Python on the same world."""
    from .panda_scenarios import build

    tf = 3.0 if quick else 10.0
    per, own, ratio = [], [], []
    for _ in range(1 if quick else 3):
        m, _ = build("bench", folder, bottle=True, backend="compiled")
        t0 = time.perf_counter()
        m.run(tf, record=["nsomo.tau_ext", "plant.tau_ext"], progress=False)
        wall = time.perf_counter() - t0
        loop = m.blocks["plant"]
        per.append(wall / loop.steps * 1e6)
        own.append(loop.physics_s / loop.steps * 1e6)
        ratio.append(per[-1] / own[-1])
    step = statistics.median(per)
    return {"us_per_step": _stats(per, "us/step"), "bullet_step_in_run_us": _stats(own, "us/step"),
            "ratio_in_run": _stats(ratio, "x its own Bullet step"), "rtf": _stats([1e3 / x for x in per],
                                                                                   "simulated s per wall s"),
            "ratio_to_pybullet_step": step / pybullet_step_us, "t_final_s": tf}


def bench_panda_contact(quick, folder, backend="python"):
    """The contact scenarios as ``nsomo-cosim run`` builds them (objects, trajectory, sensors, 3 observers, ground
    truth) over their whole 30 s (``quick``: 2 s), 3 runs each: the wall per step of ``Master.run`` (set-up and
    the tail included) against the same run's own Bullet step (the plant block times it: ``stepSimulation`` from
    Python for the Python blocks, the step inside the C loop for ``backend="compiled"``). Bullet's step costs more
    with objects in the world (contact pairs), so this ratio is lower than panda-sine's."""
    from nsomo_cosim.robot_model import URDFModel

    from .panda_scenarios import REC, build, contact_setup, panda_urdfs

    tf = 2.0 if quick else 30.0
    model = URDFModel(panda_urdfs(folder)[1])
    out = {}
    for name in ("panda-impact", "panda-balloon", "panda-hand-squeeze"):
        per, own, ratio = [], [], []
        for _ in range(1 if quick else 3):
            objects, traj, bottle = contact_setup(name, model)
            m, _ = build(name, folder, objects=objects, trajectory=traj, bottle=bottle, backend=backend)
            t0 = time.perf_counter()
            m.run(tf, record=REC, progress=False)
            wall = time.perf_counter() - t0
            plant = m.blocks["plant"]
            per.append(wall / plant.steps * 1e6)
            own.append(plant.physics_s / plant.steps * 1e6)
            ratio.append(per[-1] / own[-1])
        out[name] = {"us_per_step": _stats(per, "us/step"), "pybullet_step_in_run_us": _stats(own, "us/step"),
                     "ratio_in_run": _stats(ratio, "x its own Bullet step"), "t_final_s": tf,
                     "plant_block": type(plant).__name__}
    out["worst_ratio_in_run"] = max(v["ratio_in_run"]["median"] for v in out.values())
    return out


def bench_memory(quick):
    """Peak resident memory of ``nsomo-cosim offline run`` (three observers, figure and results) on a synthetic
    7-DOF log at 1 kHz of one hour (``quick``: one minute), in a child process (its ``ru_maxrss``)."""
    import sys

    from nsomo_cosim.logs import write_log
    from nsomo_cosim.plants.panda.gaz_log import gaz_dir
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf

    seconds = 60.0 if quick else 3600.0
    with tempfile.TemporaryDirectory(prefix="nsomo-bench-mem-") as d:
        d = Path(d)
        urdf = write_urdf(d / "panda.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="none")
        t = np.arange(int(seconds * 1000)) / 1000.0
        w = 2 * np.pi * np.array([0.1, 0.13, 0.17, 0.07, 0.21, 0.11, 0.19])  # rad/s: slow sines within the limits
        q, dq = 0.5 * np.sin(np.outer(t, w)), 0.5 * w * np.cos(np.outer(t, w))
        tau = 5 * np.sin(np.outer(t, 1.3 * w)) + 0.1 * np.random.default_rng(0).standard_normal(q.shape)
        write_log(d / "log.csv", t, q, dq, tau)
        del q, dq, tau
        t0 = time.perf_counter()
        with open(d / "stderr.txt", "w") as err:
            p = subprocess.Popen([sys.executable, "-m", "nsomo_cosim.analysis.cli", "offline", "run", "--urdf",
                                  str(urdf), "--log", str(d / "log.csv"), "--out", str(d / "out")],
                                 stdout=subprocess.DEVNULL, stderr=err)
            _, status, usage = os.wait4(p.pid, 0)  # this child's own peak resident set (ru_maxrss, KiB on Linux)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise ToolError(f"offline run failed: {(d / 'stderr.txt').read_text().strip().splitlines()[-1:]}")
        peak_kb = usage.ru_maxrss
    return {"log_s": seconds, "samples": int(t.size), "joints": 7, "peak_rss_gb": peak_kb * 1024 / 1e9,
            "wall_s": wall, "command": "nsomo-cosim offline run --urdf panda.urdf --log log.csv --out DIR"}


def bench_offline_panda_log(quick):
    """``nsomo-cosim offline run --identify`` on the packaged real Panda log (20 544 samples, 7 joints, three
    observers, TVDT identification, figure), as a user runs it: a fresh process each time, wall time from
    start to exit (imports included)."""
    import sys

    from nsomo_cosim.logs import write_log
    from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf

    log = load_gaz_log()
    walls = []
    with tempfile.TemporaryDirectory(prefix="nsomo-bench-offline-") as d:
        d = Path(d)
        write_log(d / "log.csv", log.t, log.q, log.dq, log.tau)
        urdf = write_urdf(d / "panda.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="none")
        for i in range(1 if quick else 5):  # python -m ...analysis.cli runs what nsomo-cosim runs
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "nsomo_cosim.analysis.cli", "offline", "run", "--urdf", str(urdf),
                                "--log", str(d / "log.csv"), "--out", str(d / f"out{i}"), "--identify"],
                               capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if p.returncode != 0:
                raise ToolError(f"offline run failed: {p.stderr.strip().splitlines()[-1:]}")
    return {"wall_s": _stats(walls, "s"), "samples": int(log.t.size), "joints": 7,
            "command": "nsomo-cosim offline run --urdf panda.urdf --log log.csv --out DIR --identify"}


def bench_engines(quick):
    """The FMU closed loop (plant FMU with its controller and disturbance, three observer FMUs, no noise) in
    libcosim, in this project's master and in the compiled engine, same run: µs per step and real-time factor."""
    try:
        import libcosimpy  # noqa: F401 - optional (the [test] extra)
    except ImportError:
        libcosimpy = None
    from nsomo_cosim.analysis import osp

    tf = 1.0 if quick else 5.0
    steps = tf / osp.H
    runs = {"compiled_engine": osp.run_compiled, "project_master": osp.run_master}
    if libcosimpy is not None:
        runs["libcosim"] = osp.run_libcosim
    res = {"system": "plant2dof FMU (controller, Section 5 disturbance) + 3 observer FMUs (n = 2), 1 kHz",
           "note": "libcosim timing includes Python calls per step to read 6 outputs (last-value observer)"}
    with tempfile.TemporaryDirectory() as d:
        osp.write_system(d)
        osp.run_compiled(d, 0.01)  # build and load the engine outside the timing
        for name, run in runs.items():
            walls = []
            for _ in range(3 if name == "compiled_engine" else 1):
                t0 = time.perf_counter()
                run(d, tf)
                walls.append(time.perf_counter() - t0)
            res[f"{name}_us_per_step"] = _stats([1e6 * w / steps for w in walls], "us/step")
    c = res["compiled_engine_us_per_step"]["median"]
    res["compiled_engine_rtf"] = 1e6 * osp.H / c
    for name in runs:
        if name != "compiled_engine":
            res[f"{name}_over_compiled"] = res[f"{name}_us_per_step"]["median"] / c
    return res


def run_bench(out, quick=False):
    out = Path(out)
    t0 = time.perf_counter()
    result = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "cpus": os.cpu_count(), "python": platform.python_version()},
              "versions": versions(), "quick": quick}
    sections = {"observer_step_us": bench_observers, "c_step_ns": bench_c, "log_c_ns_per_sample": bench_log_c,
                "model_terms": bench_terms,
                "fmu_step_us": bench_fmu, "rtf": bench_rtf, "paper2dof_command": bench_paper2dof_command,
                "master_vs_engine": bench_engines, "scaling": bench_scaling, "memory_offline": bench_memory,
                "offline_panda_log": bench_offline_panda_log}
    errors, loads = {}, {}
    result["load_average_start"] = os.getloadavg()
    for key, fn in sections.items():
        wall0, cpu0 = usage()
        load0 = os.getloadavg()[0]
        try:  # one failing section is recorded and reported; the others still run and the JSON is written
            result[key] = fn(quick)
        except Exception as exc:  # noqa: BLE001 - recorded in the JSON, and the command exits non-zero
            result[key] = {"error": f"{type(exc).__name__}: {exc}"}
            errors[key] = result[key]["error"]
        loads[key] = load_reading(wall0, cpu0, load0)
    result["errors"] = errors
    result["load"] = loads
    result["load_average_end"] = os.getloadavg()
    for k in ("SOMO_n7", "NSOMO_n7"):  # a whole-log run against its floor measured in this run: the C update alone
        log, c = result.get("log_c_ns_per_sample", {}).get(k), result.get("c_step_ns", {}).get(k)
        if isinstance(log, dict) and isinstance(c, dict) and "median" in log and "median" in c:
            log["ratio_to_c_update_alone"] = log["median"] / c["median"]

    measured = {k: _figure(result, path) for k, path in TARGET_FIGURES.items()}
    if quick:  # the quick memory section is a short run, no figure of the 1-h target
        measured["memory_offline_1h_gb"] = float("nan")
    floor = result.get("c_step_ns", {}).get("NSOMO_floor_n7")
    result["speed"] = speed_reading(floor["median"] if isinstance(floor, dict) else float("nan"))
    result["targets"] = judge_targets(measured, loads, result["speed"], quick=quick)
    for k, t in result["targets"].items():  # a target with no figure says why
        if t["met"] is None:
            skipped = [f"{name}: {v['skipped']}" for name, v in result.get(TARGET_FIGURES[k][0], {}).items()
                       if isinstance(v, dict) and "skipped" in v]
            t["not_measured"] = ("--quick skips the 1-h offline run" if quick and k == "memory_offline_1h_gb" else
                                 f"section {TARGET_FIGURES[k][0]} failed: {errors[TARGET_FIGURES[k][0]]}"
                                 if TARGET_FIGURES[k][0] in errors else
                                 "; ".join(skipped) or "its section gave no figure")
    result["wall_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, out)
    if "error" not in result["scaling"]:
        from .plotting import plot_bench_scaling  # matplotlib only when the bench runs

        plot_bench_scaling(result["scaling"], out.with_suffix(".png"))
    return result


def add_parser(sub):
    p = sub.add_parser("bench", help="measure observer, C, FMU and co-simulation costs: FILE.json (+ scaling plot)",
                       description="Benchmarks (median of repeats, spread, machine and versions recorded).")
    p.add_argument("--out", required=True, metavar="FILE.json")
    p.add_argument("--quick", action="store_true", help="short runs (seconds), for a smoke test")

    def _cmd(args):
        from nsomo_cosim._files import check_output_file

        out = check_output_file(args.out, ".json", overwrite=True)  # before the (minutes of) work
        if out.with_suffix(".png").is_dir():
            raise InputError(f"{out.with_suffix('.png')} is a folder; the scaling plot is written there")
        r = run_bench(out, quick=args.quick)
        sp = r["speed"]
        state = "slow: absolute times not judged where missed" if sp["slow"] else "normal"
        print(f"machine speed: arithmetic floor {sp['floor_ns']:.0f} ns, {sp['factor']:.2f} x its reference "
              f"{sp['reference_ns']:g} ns ({state})")
        for k, t in r["targets"].items():
            if t["met"] is None:
                print(f"{k:34s} not measured ({t['not_measured']}) target {t['target']:g}")
                continue
            print(f"{k:34s} measured {t['measured']:.4g} target {t['target']:g} {t['verdict']}")
        for k, e in r["errors"].items():
            print(f"section {k} failed: {e}")
        print(f"wrote {args.out} and {Path(args.out).with_suffix('.png')} in {r['wall_s']:.0f} s")
        return 1 if r["errors"] else 0

    p.set_defaults(func=_cmd)
