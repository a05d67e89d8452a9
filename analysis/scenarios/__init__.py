"""Scenarios: named, data-defined runs that write a result folder.

A scenario is a TOML file (beside this module) validated against its config
dataclass, plus the code that builds its blocks. ``run_scenario`` runs one by
name and writes ``metrics.json``, ``table.md``, ``signals.npz``, figures and
``config.json`` into a folder that appears only when complete.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsomo_cosim.errors import InputError
from nsomo_cosim.results import result_folder, versions, write_json

__all__ = ["SCENARIOS", "REGISTRY", "Scenario", "run_scenario", "scenario_names"]

@dataclass(frozen=True)
class Scenario:
    """A registered scenario: its one-line description, its runner (``run(name, out, *, config, overwrite,
    progress, backend, force, engine, **overrides) -> dict``) and whether it has the Panda (``--engine``)."""

    description: str
    run: Callable[..., dict]
    panda: bool = False


def scenario_names() -> list[str]:
    return sorted(SCENARIOS)


def _check_name(name):
    if name not in SCENARIOS:
        raise InputError(f"unknown scenario {name!r}; available: {', '.join(scenario_names())}")


#: the largest recorded signal set (bytes) a run starts without ``force=True`` (``--force``)
WORK_LIMIT_BYTES = 2 * 1024**3


def check_work(est: dict, force: bool) -> None:
    """Refuse a run whose recorded signals would exceed :data:`WORK_LIMIT_BYTES`, unless forced."""
    if est["bytes"] > WORK_LIMIT_BYTES and not force:
        raise InputError(f"this run would record {est['bytes'] / 1024**3:.1f} GiB ({est['steps']:,} steps x "
                         f"{est['seeds']} seed(s)), over the {WORK_LIMIT_BYTES / 1024**3:.0f} GiB limit; shorten "
                         "t_final, use fewer seeds, or pass --force")


def run_scenario(name: str, out, *, config=None, overwrite=False, progress=None, backend="python", force=False,
                 engine="pybullet", **overrides) -> dict:
    """Run scenario ``name`` and write its result folder ``out``.

    Parameters
    ----------
    config : path, optional
        A TOML file replacing the scenario's default file.
    overrides : dict
        Top-level config keys (``seed``, ``seeds``, ``t_final`` ...); ``None`` values are ignored.

    Returns
    -------
    dict with ``metrics``, ``table`` (Markdown), ``wall_s`` and ``out``.
    """
    _check_name(name)
    scenario = REGISTRY[name]
    if engine != "pybullet" and not scenario.panda:
        raise InputError(f"--engine chooses the Panda's physics engine; {name} has no Panda")
    return scenario.run(name, Path(out), config=config, overwrite=overwrite, progress=progress, backend=backend,
                        force=force, engine=engine, **overrides)


def _run_2dof(name, out, *, config, overwrite, progress, backend, force, engine, **overrides) -> dict:
    from . import two_dof

    cfg = two_dof.load_config(config, **overrides)
    check_work(cfg.work_estimate(), force)
    with result_folder(out, overwrite=overwrite) as tmp:
        r = two_dof.run(cfg, progress=progress, backend=backend)
        table = two_dof.table_markdown(r["metrics"], seeds=cfg.seeds, t_final=cfg.t_final)
        config_dict = {"scenario": name, "backend": backend, **cfg.to_dict(),
                       "seeds_used": r["seeds"], "versions": versions()}
        metrics = {**r["metrics"], "config": config_dict, "wall_s": r["wall_s"], "setup_s": r["setup_s"],
                   "paper_table2": two_dof.PAPER_TABLE2}
        write_json(tmp / "metrics.json", metrics)
        write_json(tmp / "config.json", config_dict)
        head = (f"# {name}: Table 2, ours beside the paper's\n\n"
                f"{cfg.seeds} noise seed(s) from {cfg.seed}"
                f"{' (mean ± std)' if cfg.seeds > 1 else ''}; h = {cfg.h} s; t_f = {cfg.t_final} s; "
                f"backend {backend}; wall {r['wall_s']:.2f} s.\n\n")
        (tmp / "table.md").write_text(head + table)
        res = r["result"]
        # the signals are deflated in a thread while the figures are drawn (zlib releases the GIL)
        with ThreadPoolExecutor(1) as pool:
            saved = pool.submit(res.save_npz, tmp / "signals.npz")
            _figures_2dof(res, cfg, tmp)
            saved.result()
    return {"metrics": r["metrics"], "table": table, "wall_s": r["wall_s"], "out": out}


def _run_panda(name, out, *, config, overwrite, progress, backend, force, engine, **overrides) -> dict:
    if backend not in ("python", "compiled") or overrides.get("seeds") not in (None, 1) or config is not None:
        raise InputError(f"{name} runs with the python or compiled backend, one seed and its built-in parameters")
    from ..panda_scenarios import run_panda as run

    tf = overrides.get("t_final")
    if tf is not None and not (isinstance(tf, int | float) and 0 < tf < float("inf")):
        raise InputError(f"t_final must be a positive number of seconds, got {tf!r}")
    check_work({"steps": int(1000 * (tf or 30.0)), "seeds": 1, "bytes": 8 * int(1000 * (tf or 30.0)) * 7 * 12},
               force)
    with result_folder(out, overwrite=overwrite) as tmp:
        metrics, table = run(name, tmp, t_final=overrides.get("t_final"), progress=progress, backend=backend,
                             engine=engine)
        metrics["config"] = {"scenario": name, "t_final": overrides.get("t_final"), "backend": backend,
                             "engine": engine,
                             "sensors": metrics.get("sensors"), "versions": versions()}
        write_json(tmp / "metrics.json", metrics)
        write_json(tmp / "config.json", metrics["config"])
        head = (f"# {name}\n\n{SCENARIOS[name]}\n\nwall {metrics['wall_s']:.1f} s for {metrics['sim_s']:g} s "
                f"simulated (engine {engine}, backend {backend})\n\n")
        (tmp / "table.md").write_text(head + table)
    return {"metrics": metrics, "table": table, "wall_s": metrics["wall_s"], "out": out}


#: the scenario registry: name -> :class:`Scenario` (a new scenario is a row here and its runner)
REGISTRY = {
    "paper-2dof": Scenario("Section 5: 2-DOF arm, GM/SOMO/NSOMO side by side, Table 2 and Figure 5", _run_2dof),
    "panda-identify": Scenario("Section 6.2: collision-free Panda runs (static, circle at 3 speeds) for threshold "
                               "identification", _run_panda, panda=True),
    "panda-impact": Scenario("Section 6.3.1 A: a soft cushion strikes the Panda's elbow twice during the circle "
                             "(Table 3)", _run_panda, panda=True),
    "panda-sine": Scenario("Section 6.3.1 B: a bottle on an elastic string hangs from the flange (Table 3)", _run_panda,
                           panda=True),
    "panda-balloon": Scenario("Section 6.3.2: a balloon slowly squeezes the end link at a fixed pose (Table 3)",
                              _run_panda, panda=True),
    "panda-hand-squeeze": Scenario("Section 6.3.2: a hand squeezes the end link at a fixed pose (Table 3)", _run_panda,
                                   panda=True),
    "panda-human": Scenario("Section 6.4: upper/lower arm, back, chest impacts; stop on detection; ISO/TS 15066 "
                            "forces", _run_panda, panda=True),
}
#: name -> one-line description
SCENARIOS = {k: v.description for k, v in REGISTRY.items()}


def _figures_2dof(res, cfg, folder):
    from ..plotting import plot_estimates

    truth = res["truth.tau_ext"]
    ests = {k: res[f"{k.lower()}.tau_ext"] for k in cfg.observers}
    if truth.ndim == 2 and next(iter(ests.values())).ndim == 3:
        ests = {k: v[:, 0] for k, v in ests.items()}
    plot_estimates(res.t, truth, ests, folder / "figure5.png",
                   title="paper-2dof: external torque estimates (cf. paper Figure 5)")
    # zoom on the first full jump of tau_ext2
    sel = (res.t > np.pi - 0.3) & (res.t < np.pi + 1.2)
    plot_estimates(res.t[sel], truth[sel], {k: v[sel] for k, v in ests.items()},
                   folder / "figure5_zoom_jump.png", joints=[1],
                   title="paper-2dof: joint 2 around the jump at t = π")
