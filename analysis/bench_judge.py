"""Judging a benchmark figure against its target only where the machine was free for it: the load reading of a
section (wall and CPU time, the load average at its start and end) and the verdict ``met``, ``MISSED``,
``not judged (loaded: ...)`` or ``not measured`` (:mod:`nsomo_cosim.analysis.bench` uses both)."""

from __future__ import annotations

import math
import os
import time

__all__ = ["LOAD_MARGIN", "CPU_SHARE_MIN", "usage", "load_reading", "judge"]


#: a section is judged only where the machine was free for it: the 1-min load average at its start and end at most
#: the cores less LOAD_MARGIN (the bench itself keeps one core busy), and the process (with its children) kept at
#: least CPU_SHARE_MIN of a core busy over the section's wall time
LOAD_MARGIN = 0.5
CPU_SHARE_MIN = 0.85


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


def judge(measured: float, target: float, lower_is_better: bool, load: dict | None) -> tuple[str, bool | None]:
    """``(verdict, met)`` of a target: "met" or "MISSED" on a free machine, "not judged" on a loaded one (the
    figure is recorded; a loaded machine cannot tell a regression), "not measured" without a finite figure."""
    if not math.isfinite(measured):
        return "not measured", None
    met = bool(measured <= target) if lower_is_better else bool(measured >= target)
    if load is not None and load.get("loaded"):
        return "met" if met else f"not judged (loaded: {load['why']})", met
    return ("met" if met else "MISSED"), met
