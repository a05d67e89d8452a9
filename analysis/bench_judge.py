"""Judging a benchmark figure against its target only where the machine was free for it: the load reading of a
section (wall and CPU time, the load average at its start and end) and the verdict ``met``, ``MISSED``,
``not judged (loaded: ...)`` or ``not measured`` (:mod:`nsomo_cosim.analysis.bench` uses both)."""

from __future__ import annotations

import math
import os
import time

__all__ = ["LOAD_MARGIN", "CPU_SHARE_MIN", "FLOOR_REFERENCE_NS", "SLOW_FACTOR", "usage", "load_reading",
           "speed_reading", "judge"]


#: a section is judged only where the machine was free for it: the 1-min load average at its start and end at most
#: the cores less LOAD_MARGIN (the bench itself keeps one core busy), and the process (with its children) kept at
#: least CPU_SHARE_MIN of a core busy over the section's wall time
LOAD_MARGIN = 0.5
CPU_SHARE_MIN = 0.85


#: the machine's speed is read from the same run's arithmetic floor (the explicit NSOMO's NRL and momentum update on
#: plain arrays, n = 7, ``fmus/bench/observer_bench.c``): its median on this project's 2-core VM in a normal phase,
#: 111-123 ns (docs/performance.md); a run whose floor took more than SLOW_FACTOR x this ran in a slow phase of the
#: machine (21 December 2026: 220 ns at 99 % CPU share and load average 0.5-1.1: the load reading cannot see it)
FLOOR_REFERENCE_NS = 123.0
SLOW_FACTOR = 1.3


def speed_reading(floor_ns: float, reference_ns: float = FLOOR_REFERENCE_NS) -> dict:
    """The machine's speed in a run, from the arithmetic floor it measured (ns): ``factor`` = floor / reference,
    ``slow`` where it exceeds :data:`SLOW_FACTOR`, with the reason; ``factor`` NaN and not slow without a floor."""
    factor = floor_ns / reference_ns if math.isfinite(floor_ns) and floor_ns > 0 else float("nan")
    slow = bool(factor > SLOW_FACTOR)
    why = (f"slow machine: the run's arithmetic floor took {floor_ns:.0f} ns, {factor:.2f} x its {reference_ns:g} ns "
           "on this project's VM" if slow else "")
    return {"floor_ns": floor_ns, "reference_ns": reference_ns, "factor": factor, "slow": slow, "why": why}


def usage() -> tuple[float, float]:
    """(wall s, CPU s of this process and its waited-for children)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter(), me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def load_reading(wall0, cpu0, load0, cpus: int | None = None) -> dict:
    """What the machine gave a section that started at ``(wall0, cpu0)`` with 1-min load average ``load0``: its
    wall and CPU time, the load at its start and end, and whether it was loaded (the rule of :data:`LOAD_MARGIN`
    and :data:`CPU_SHARE_MIN`), with the reason."""
    wall1, cpu1 = usage()
    load1 = os.getloadavg()[0]
    cpus = cpus or os.cpu_count() or 1
    wall, cpu = wall1 - wall0, cpu1 - cpu0
    share = cpu / wall if wall > 0 else float("nan")
    reasons = []
    if max(load0, load1) > cpus - LOAD_MARGIN:
        reasons.append(f"load average {load0:.2f} at the start, {load1:.2f} at the end on {cpus} cores")
    if share < CPU_SHARE_MIN:
        reasons.append(f"the process ran {100 * share:.0f} % of the wall time (another job had the core)")
    return {"wall_s": wall, "cpu_s": cpu, "cpu_share": share, "load_1min_start": load0, "load_1min_end": load1,
            "loaded": bool(reasons), "why": "; ".join(reasons)}


def judge(measured: float, target: float, lower_is_better: bool, load: dict | None,
          speed: dict | None = None) -> tuple[str, bool | None]:
    """``(verdict, met)`` of a target: "met" or "MISSED" on a free machine, "not judged" on a loaded one (the
    figure is recorded; a loaded machine cannot tell a regression) or, for a figure of absolute time, on a slow one
    (``speed``: :func:`speed_reading`; a ratio to a floor measured in the same run is judged whatever the speed),
    "not measured" without a finite figure."""
    if not math.isfinite(measured):
        return "not measured", None
    met = bool(measured <= target) if lower_is_better else bool(measured >= target)
    if load is not None and load.get("loaded"):
        return "met" if met else f"not judged (loaded: {load['why']})", met
    if speed is not None and speed.get("slow"):
        return "met" if met else f"not judged ({speed['why']})", met
    return ("met" if met else "MISSED"), met
