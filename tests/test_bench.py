"""The benchmark's parts run and report numbers with units (timings are not asserted: they are measured)."""

import json

import pytest

from nsomo_cosim.analysis import bench
from nsomo_cosim.analysis.bench_floor import pinocchio_floor
from nsomo_cosim.analysis.plotting import plot_bench_scaling
from nsomo_cosim.reaching_laws import NRL_IMPLICIT_MAX_ITER


@pytest.mark.slow
def test_observer_and_c_benchmarks_report(tmp_path):
    o = bench.bench_observers(quick=True)
    assert o["NSOMO_n7"]["unit"] == "us/step" and o["NSOMO_n7"]["median"] > 0
    assert {"NSOMO_n7_batch1000_per_instance", "GM_n2", "SOMO_n7"} <= set(o)
    for disc in ("implicit", "exact"):  # the Python updates against the explicit one, as the C ones below
        assert o[f"NSOMO_{disc}_ratio_to_euler"] == o[f"NSOMO_{disc}_n7"]["median"] / o["NSOMO_n7"]["median"] > 0
        assert o[f"NSOMO_{disc}_batch1000_ratio_to_euler"] == (o[f"NSOMO_{disc}_n7_batch1000_per_instance"]["median"]
                                                               / o["NSOMO_n7_batch1000_per_instance"]["median"])
    c = bench.bench_c(quick=True)
    assert "error" not in c, c
    assert c["NSOMO_n7"]["unit"] == "ns/step" and c["NSOMO_n7"]["median"] > 0
    for k in ("GM_exact_typical_n7", "GM_tustin_typical_n7", "SOMO_implicit_typical_n7", "NSOMO_implicit_wide_n7"):
        assert c[k]["median"] > 0, k
    # the floor is the same arithmetic as the FMU's explicit update: the same last output, to the printed digits
    assert c["NSOMO_floor_n7"]["last_output"] == c["NSOMO_n7"]["last_output"] != 0.0
    assert c["NSOMO_n7_ratio_to_floor"] == c["NSOMO_n7"]["min"] / c["NSOMO_floor_n7"]["min"] > 0
    for disc in ("implicit", "exact"):
        wide = c[f"NSOMO_{disc}_wide_n7"]
        # the root finder's iterations, counted by the C code itself, stay far below the cap on every regime
        assert 0.5 <= wide["iterations_mean"] <= wide["iterations_max"] < NRL_IMPLICIT_MAX_ITER
        # the first guesses hold: the implicit update's table (or warm start) leaves about one Halley step per joint,
        # the exact update's Hermite inverse two Newton steps (iterations counted by the C code: no timing)
        for inp in ("typical", "wide"):
            assert c[f"NSOMO_{disc}_{inp}_n7"]["iterations_mean"] <= (1.25 if disc == "implicit" else 2.2), (disc, inp)
        worst = max(c[f"NSOMO_{disc}_{inp}_n7"]["min"] for inp in ("typical", "wide"))
        assert c[f"NSOMO_{disc}_ratio_to_euler"] == worst / c["NSOMO_n7"]["min"] > 0


def test_log_c_benchmark_reports_per_sample_costs():
    r = bench.bench_log_c(quick=True)
    assert {"GM_n2", "SOMO_n7", "NSOMO_n7"} <= set(r)
    assert all(v["unit"] == "ns/sample" and v["median"] > 0 and v["samples"] == 100_000 for v in r.values())


def test_model_terms_benchmark_reports_both_paths():
    r = bench.bench_terms(quick=True)
    assert r["compiled_us_per_sample"]["median"] > 0 and r["pinocchio_python_us_per_sample"]["median"] > 0
    assert r["compiled_us_per_sample"]["samples"] == 20_000


def test_engine_benchmark_reports_the_three_engines():
    r = bench.bench_engines(quick=True)
    assert r["compiled_engine_us_per_step"]["unit"] == "us/step" and r["compiled_engine_rtf"] > 0
    assert {"project_master_over_compiled", "libcosim_over_compiled"} <= set(r)


def test_pinocchio_floor_computes_the_same_terms(tmp_path):
    """The C++ floor of the model-terms benchmark evaluates p and beta as the package does (a second
    implementation, Pinocchio's C++ API against the Python path), so its time is a floor of the same work."""
    import numpy as np

    from nsomo_cosim.plants.panda.gaz_log import gaz_dir
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
    from nsomo_cosim.robot_model import URDFModel

    m = URDFModel(write_urdf(tmp_path / "p.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="none"),
                  armature=[0.1] * 7)
    rng = np.random.default_rng(1)
    r = pinocchio_floor(m, rng.uniform(-1, 1, (500, 7)), rng.normal(0, 1, (500, 7)))
    assert r["first_sample_max_abs_diff"] < 1e-10 and len(r["us_per_sample"]) == 1 and r["us_per_sample"][0] > 0


@pytest.mark.slow
def test_memory_benchmark_measures_a_child_run():
    r = bench.bench_memory(quick=True)
    assert r["samples"] == 60_000 and 0.05 < r["peak_rss_gb"] < 2.0 and r["wall_s"] > 0


def test_scaling_plot(tmp_path):
    s = bench.bench_scaling(quick=True)
    assert len(s["NSOMO_us"]) == len(s["n"]) == 7
    plot_bench_scaling(s, tmp_path / "scaling.png")
    assert (tmp_path / "scaling.png").stat().st_size > 1000
    json.dumps(s)


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_panda_contact_benchmark_reports_its_own_floor(tmp_path, backend):
    r = bench.bench_panda_contact(quick=True, folder=tmp_path, backend=backend)
    for name in ("panda-impact", "panda-balloon", "panda-hand-squeeze"):
        v = r[name]
        assert v["plant_block"] == {"python": "PandaPlant", "compiled": "PandaLoop"}[backend]
        assert v["us_per_step"]["median"] > v["pybullet_step_in_run_us"]["median"] > 0
        assert v["ratio_in_run"]["median"] == v["us_per_step"]["median"] / v["pybullet_step_in_run_us"]["median"]
    assert r["worst_ratio_in_run"] == max(r[k]["ratio_in_run"]["median"] for k in r if k != "worst_ratio_in_run")


def test_panda_compiled_benchmark_reports_its_own_floor(tmp_path):
    r = bench.bench_panda_compiled(quick=True, folder=tmp_path, pybullet_step_us=10.0)
    assert r["us_per_step"]["median"] > r["bullet_step_in_run_us"]["median"] > 0  # the loop costs more than its step
    assert r["ratio_in_run"]["median"] == r["us_per_step"]["median"] / r["bullet_step_in_run_us"]["median"]
    assert r["ratio_to_pybullet_step"] == r["us_per_step"]["median"] / 10.0
    assert r["rtf"]["median"] == 1e3 / r["us_per_step"]["median"]


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_panda_human_benchmark_reports_its_own_floor(tmp_path, backend):
    r = bench.bench_panda_human(quick=True, folder=tmp_path, backend=backend)
    v = r["upper_arm"]
    assert v["plant_block"] == {"python": "PandaPlant", "compiled": "PandaLoop"}[backend]
    assert v["stopped"]  # the robot ran into the arm and stopped within the quick 3 s
    assert v["us_per_step"] > v["pybullet_step_in_run_us"] > 0
    assert v["ratio_in_run"] == v["us_per_step"] / v["pybullet_step_in_run_us"] == r["worst_ratio_in_run"]


def test_targets_are_judged_only_on_a_free_machine():
    from nsomo_cosim.analysis.bench_judge import judge

    free, loaded = {"loaded": False}, {"loaded": True, "why": "load average 3.1"}
    assert judge(5.0, 3.0, True, free) == ("MISSED", False)
    assert judge(5.0, 3.0, True, loaded) == ("not judged (loaded: load average 3.1)", False)
    assert judge(2.0, 3.0, True, loaded) == ("met", True)  # met even so: load only slows a figure down
    assert judge(2.0, 3.0, False, free) == ("MISSED", False)  # higher is better
    assert judge(float("nan"), 3.0, True, free) == ("not measured", None)


def test_a_competing_process_on_the_same_core_reads_as_loaded():
    """The section's CPU share is measured, not assumed: a busy child pinned to the same core as this process
    takes about half of it, and the reading says so; alone, the same loop reads as free (the best of three
    readings, so that a moment of another process on that core does not decide)."""
    import os
    import subprocess
    import sys
    import time

    from nsomo_cosim.analysis.bench_judge import load_reading
    from nsomo_cosim.analysis.bench_judge import usage as _usage

    def spin(seconds):
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass

    mask = os.sched_getaffinity(0)
    core = min(mask)
    try:
        os.sched_setaffinity(0, {core})
        alone = None
        for _ in range(3):  # the best of three: another test run on this machine may take the core for a moment
            wall0, cpu0 = _usage()
            spin(0.6)
            reading = load_reading(wall0, cpu0, 0.0, cpus=64)  # load average set aside: only the CPU share decides
            if alone is None or reading["cpu_share"] > alone["cpu_share"]:
                alone = reading
        hog = subprocess.Popen([sys.executable, "-c", f"import os, time\nos.sched_setaffinity(0, {{{core}}})\n"
                                "end = time.time() + 5\nwhile time.time() < end: pass"])
        time.sleep(0.3)
        wall0, cpu0 = _usage()
        spin(1.0)
        shared = load_reading(wall0, cpu0, 0.0, cpus=64)
        hog.kill()
        hog.wait()
    finally:
        os.sched_setaffinity(0, mask)
    assert not alone["loaded"] and alone["cpu_share"] > 0.9
    assert shared["loaded"] and shared["cpu_share"] < 0.7 and "another job had the core" in shared["why"]


def test_only_real_time_factors_meet_their_targets_from_above():
    """A new target is judged from below unless it is a real-time factor or a speed-up: a ratio to the explicit
    update, a time or a memory that grew past its target is missed, not met (the direction once came from a
    hand-kept list)."""
    assert set(bench.TARGETS) == set(bench.TARGET_FIGURES)
    assert bench.HIGHER_IS_BETTER == {k for k in bench.TARGETS if k.startswith("rtf_") or k.endswith("_speedup")}
    assert {"paper2dof_20_seeds_simulation_speedup", "rtf_panda"} <= bench.HIGHER_IS_BETTER
    assert "paper2dof_20_seeds_command_speedup" in bench.SPEED_INDEPENDENT  # both backends timed in the same run
    free = {"loaded": False, "why": ""}
    got = bench.judge_targets({"c_nsomo_implicit_ratio_to_euler": 5.3, "c_nsomo_exact_ratio_to_euler": 4.6,
                               "rtf_paper2dof_compiled": 150.0, "c_step_ns_n7": 250.0}, {"c_step_ns": free,
                                                                                          "master_vs_engine": free})
    assert [got[k]["met"] for k in ("c_nsomo_implicit_ratio_to_euler", "c_nsomo_exact_ratio_to_euler",
                                    "rtf_paper2dof_compiled", "c_step_ns_n7")] == [False, True, True, False]


def test_a_slow_phase_is_read_from_the_runs_own_floor_and_spares_only_absolute_times():
    """The speed reading is the run's arithmetic floor against its reference (closed cases at the 1.3 x bound);
    on a slow machine a missed absolute time or rate is "not judged (slow machine: ...)", while a ratio to a floor
    of the same run and a memory are still judged, and a met target stays met."""
    from nsomo_cosim.analysis.bench_judge import FLOOR_REFERENCE_NS, speed_reading

    assert not speed_reading(1.3 * FLOOR_REFERENCE_NS)["slow"] and speed_reading(1.31 * FLOOR_REFERENCE_NS)["slow"]
    assert not speed_reading(float("nan"))["slow"] and not speed_reading(60.0)["slow"]
    slow, free = speed_reading(220.0), {"loaded": False, "why": ""}
    assert "220 ns, 1.79 x" in slow["why"]
    assert bench.SPEED_INDEPENDENT == {k for k in bench.TARGETS
                                       if "ratio" in k or k.endswith("_speedup") or k.startswith("memory_")}
    figures = {"c_step_ns_n7": 258.0, "rtf_paper2dof_python": 15.0, "c_nsomo_exact_ratio_to_euler": 11.0,
               "memory_offline_1h_gb": 2.5, "log_c_gm_ns_per_sample_n2": 40.0}
    loads = {bench.TARGET_FIGURES[k][0]: free for k in figures}
    got = bench.judge_targets(figures, loads, slow)
    assert got["c_step_ns_n7"]["verdict"].startswith("not judged (slow machine") and not got["c_step_ns_n7"]["met"]
    assert got["rtf_paper2dof_python"]["verdict"].startswith("not judged (slow machine")
    assert got["c_nsomo_exact_ratio_to_euler"]["verdict"] == "MISSED"
    assert got["memory_offline_1h_gb"]["verdict"] == "MISSED"
    assert got["log_c_gm_ns_per_sample_n2"]["verdict"] == "met"
    quick = bench.judge_targets(figures, loads, speed_reading(110.0), quick=True)
    assert [quick[k]["verdict"] for k in ("c_step_ns_n7", "log_c_gm_ns_per_sample_n2")] == [bench.QUICK_NOT_JUDGED,
                                                                                           "met"]
    assert quick["c_step_ns_n7"]["met"] is False  # the figure's own comparison is kept
    normal = bench.judge_targets(figures, loads, speed_reading(110.0))
    assert normal["c_step_ns_n7"]["verdict"] == "MISSED" and normal["rtf_paper2dof_python"]["verdict"] == "MISSED"


@pytest.mark.slow
def test_paper2dof_command_section_times_both_backends_as_a_user_runs_them():
    """The 20-seed command, each backend in its own process: every simulation fits in its command's wall time,
    and the speed-ups are the medians' quotients (not timed against a target here: bench judges them)."""
    r = bench.bench_paper2dof_command(quick=True)
    assert r["seeds"] == 20 and r["t_final_s"] == 4.0
    for b in ("python", "compiled"):
        cmd, sim = r[f"{b}_command_s"], r[f"{b}_simulation_s"]
        assert cmd["repeats"] == sim["repeats"] == 1 and 0 < sim["max"] < cmd["min"]
    assert r["simulation_speedup_ratio"] == pytest.approx(
        r["python_simulation_s"]["median"] / r["compiled_simulation_s"]["median"], rel=1e-12, abs=0)
    assert r["command_speedup_ratio"] == pytest.approx(
        r["python_command_s"]["median"] / r["compiled_command_s"]["median"], rel=1e-12, abs=0)


def test_paper2dof_command_section_names_a_failing_command(monkeypatch):
    """A command that fails is a section error naming the backend and the command's last line, not a traceback
    from subprocess (here the interpreter itself is replaced by one that fails at once)."""
    import sys

    monkeypatch.setattr(sys, "executable", "/bin/false")
    with pytest.raises(bench.ToolError, match=r"^run paper-2dof --backend python exited 1: \(no message\)$"):
        bench.bench_paper2dof_command(quick=True)
