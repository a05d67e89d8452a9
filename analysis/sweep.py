"""Parameter sweeps and tuning: ``nsomo-cosim sweep CONFIG.toml --out DIR [--scheduler ADDRESS]``.

A sweep runs the ``paper-2dof`` scenario for every point of a grid (or random samples) of one
observer's parameters, and records per point the IAE (both joints, N·m·s) and the chattering
(N·m), at the scenario's noise. Points run on all local cores (a process pool) or, with
``--scheduler``, on a Dask distributed cluster.

Resumable: each finished point is appended to ``DIR/results.jsonl`` at once; a rerun with the same
config skips the points already there, and a folder made by a different config is refused
(``DIR/sweep.json`` holds the config and its hash). ``DIR/pareto.png`` plots IAE against chattering
with the Pareto front, ``DIR/summary.json`` the best point and the Table 1 reference.

Config (TOML; unknown keys refused)::

    observer = "NSOMO"          # GM | SOMO | NSOMO
    mode = "grid"               # or "random" (then: samples = N, seed = S, and each range is [lo, hi])
    t_final = 20.0              # s
    seed = 0                    # the scenario's noise seed, and the random-sampling seed
    [space]                     # parameter -> list of values (grid) or [lo, hi] (random, log-uniform)
    k = [5.0, 15.0, 40.0]
    mu = [0.3, 0.6]
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from nsomo_cosim._files import load_toml
from nsomo_cosim.errors import InputError
from nsomo_cosim.observers import PARAMS

__all__ = ["SweepConfig", "load_sweep", "points", "run_sweep", "evaluate_point", "pareto_front"]

#: longest simulated horizon of one sweep point (s); each point records about 100 kB per simulated second
MAX_T_FINAL = 3600.0
#: the most points one sweep runs (about 28 h at 1 s a point on two workers); split a larger one
MAX_POINTS = 100_000


@dataclass(frozen=True)
class SweepConfig:
    observer: str
    space: dict
    mode: str = "grid"
    samples: int = 20
    seed: int = 0
    t_final: float = 20.0

    def __post_init__(self):
        if self.observer not in PARAMS:
            raise InputError(f"sweep observer must be one of {list(PARAMS)}, got {self.observer!r}")
        if self.mode not in ("grid", "random"):
            raise InputError(f"sweep mode must be 'grid' or 'random', got {self.mode!r}")
        pcls = PARAMS[self.observer]
        # the numeric parameters (discretization and quadrature are names, not a space to search)
        defaults = pcls()
        allowed = {f.name for f in fields(pcls) if not isinstance(getattr(defaults, f.name), str)} - {"residual"}
        if not isinstance(self.space, dict):
            raise InputError(f"the sweep's [space] must be a table of parameter = [values], got {self.space!r:.40}")
        if not self.space:
            raise InputError("the sweep [space] is empty")
        if not (isinstance(self.samples, int) and not isinstance(self.samples, bool) and self.samples > 0):
            raise InputError(f"samples must be a positive integer, got {self.samples!r}")
        # the size before any work: the product of the lists' lengths, or the samples
        n = math.prod(len(v) if isinstance(v, list) else 1 for v in self.space.values()) if self.mode == "grid" \
            else self.samples
        if n > MAX_POINTS:
            raise InputError(f"the {'grid' if self.mode == 'grid' else 'random sweep'} has {n:,} points, over the "
                             f"limit of {MAX_POINTS:,} for one sweep (about 1 s each); split it or narrow [space]")
        for k, v in self.space.items():
            if k not in allowed:
                raise InputError(f"unknown {self.observer} parameter {k!r} in [space]; allowed: {sorted(allowed)}")
            if not isinstance(v, list) or len(v) == 0:
                raise InputError(f"[space] {k} must be a non-empty list, got {v!r}")
            if not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v):
                raise InputError(f"[space] {k} must hold finite numbers, got {v!r}")
            if self.mode == "grid" and len(set(v)) != len(v):
                raise InputError(f"[space] {k} lists a value twice ({v!r}); each grid value once")
            if self.mode == "random" and (len(v) != 2 or not v[0] < v[1]):
                raise InputError(f"random mode: [space] {k} must be [lo, hi] with lo < hi, got {v!r}")
            for x in v:  # every grid value, or both ends of a random interval, inside the parameter's own domain
                try:
                    pcls(**{k: x})
                except ValueError as exc:
                    raise InputError(f"[space] {k} = {x!r} is outside the parameter's domain: {exc}") from None
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise InputError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (isinstance(self.t_final, int | float) and not isinstance(self.t_final, bool)
                and 1.5 < self.t_final <= MAX_T_FINAL):
            raise InputError(f"t_final must be a number of seconds in (1.5, {MAX_T_FINAL:g}], got {self.t_final!r}")

    def to_dict(self):
        return {"observer": self.observer, "space": self.space, "mode": self.mode, "samples": self.samples,
                "seed": self.seed, "t_final": self.t_final}

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def load_sweep(path) -> SweepConfig:
    d = load_toml(path, "sweep config")
    allowed = {f.name for f in fields(SweepConfig)}
    unknown = set(d) - allowed
    if unknown:
        raise InputError(f"unknown key(s) {sorted(unknown)} in {path}; allowed: {sorted(allowed)}")
    if "space" not in d or "observer" not in d:
        raise InputError(f"{path} needs 'observer' and a [space] table")
    return SweepConfig(**d)


def points(cfg: SweepConfig) -> list[dict]:
    keys = sorted(cfg.space)
    if cfg.mode == "grid":
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(cfg.space[k] for k in keys))]
    rng = np.random.default_rng(cfg.seed)
    out = []
    for _ in range(cfg.samples):
        p = {}
        for k in keys:
            lo, hi = cfg.space[k]
            p[k] = float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) if lo > 0 else float(rng.uniform(lo, hi))
        out.append(p)
    return out


def _key(p: dict) -> str:
    return json.dumps({k: round(float(v), 12) for k, v in sorted(p.items())})


def evaluate_point(observer: str, params: dict, t_final: float, seed: int) -> dict:
    """Run paper-2dof with one observer at ``params`` (invalid parameters give an ``error`` entry)."""
    from .scenarios import two_dof

    try:
        prm = PARAMS[observer](**params)
    except (ValueError, TypeError) as exc:
        return {"params": params, "error": str(exc)}
    cfg = two_dof.load_config(t_final=t_final, seed=seed)
    from dataclasses import replace

    cfg = replace(cfg, observers={observer: prm})
    t0 = time.perf_counter()
    try:
        r = two_dof.run(cfg, progress=False)
    except (FloatingPointError, ValueError) as exc:
        return {"params": params, "error": str(exc)}
    m = r["metrics"][observer]
    return {"params": params, "iae": m["iae"], "iae_sum": float(sum(m["iae"])), "j2_chatter_rms": m["j2_chatter_rms"],
            "j2_settle_s": m["j2_settle_s"], "wall_s": time.perf_counter() - t0}


def pareto_front(results) -> list[int]:
    """Indices of the points not dominated in (iae_sum, j2_chatter_rms), both minimised."""
    ok = [(i, r["iae_sum"], r["j2_chatter_rms"]) for i, r in enumerate(results) if "error" not in r]
    front = []
    for i, a, b in ok:
        if not any((a2 <= a and b2 <= b) and (a2 < a or b2 < b) for _, a2, b2 in ok):
            front.append(i)
    return front


def _connect(address, timeout=10.0):
    """A Dask client, or ConnectionError within about ``1.5 timeout + 1`` s: the whole handshake is bounded,
    so a port that accepts connections but is no scheduler (a silent listener, an HTTP server such as a Dask
    dashboard, which the client would read as a frame length of exabytes) fails with a message."""
    import threading

    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ImportError("--scheduler needs dask.distributed: pip install dask distributed") from exc
    if not isinstance(address, str) or ":" not in address:
        raise InputError(f"--scheduler must be an address such as tcp://host:8786, got {address!r}")
    box = {}

    def work():
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as exc:  # noqa: BLE001 - reported below as a ConnectionError, whatever it was
            box["error"] = exc

    th = threading.Thread(target=work, daemon=True, name="dask-connect")
    th.start()
    deadline = 1.5 * timeout + 1.0
    th.join(deadline)
    if th.is_alive():
        raise ConnectionError(f"{address} accepted a connection but gave no Dask scheduler handshake within "
                              f"{deadline:g} s; is it a Dask scheduler (port 8786 by default)?")
    if "error" in box:
        exc = box["error"]
        raise ConnectionError(f"no Dask scheduler at {address}: {type(exc).__name__}: {exc}"[:400]) from None
    return box["client"]


def _die_with_parent():
    """Pool-worker initializer: on Linux the worker gets SIGKILL when its parent dies, even by SIGKILL."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def run_sweep(cfg: SweepConfig, out, scheduler=None, workers=None, max_points=None, progress=True) -> dict:
    """Run (or resume) a sweep into ``out``; returns the summary. ``max_points`` stops after that many new
    points (what an interruption does), keeping what finished."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path, res_path = out / "sweep.json", out / "results.jsonl"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("digest") != cfg.digest:
            raise InputError(f"{out} holds results of a different sweep config (digest {meta.get('digest')} != "
                             f"{cfg.digest}); use another folder")
    else:
        meta_path.write_text(json.dumps({"config": cfg.to_dict(), "digest": cfg.digest}, indent=2) + "\n")
    done = {}
    if res_path.exists():
        for line in res_path.read_text().splitlines():
            if line.strip():
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by an interruption: that point runs again
                done[_key(r["params"])] = r
    todo = [p for p in points(cfg) if _key(p) not in done]
    if max_points is not None:
        todo = todo[:max_points]
    bar = tqdm(total=len(todo), desc="sweep", unit="point", disable=not progress)
    if res_path.exists() and res_path.stat().st_size and not res_path.read_bytes().endswith(b"\n"):
        with open(res_path, "a") as f:  # a line cut by an interruption: end it, it is skipped on reading
            f.write("\n")
    with open(res_path, "a") as f:
        def record(r):
            f.write(json.dumps(r) + "\n")
            f.flush()
            done[_key(r["params"])] = r
            bar.update(1)

        if scheduler:
            client = _connect(scheduler)
            try:
                futs = [client.submit(evaluate_point, cfg.observer, p, cfg.t_final, cfg.seed, pure=False) for p in todo]
                from dask.distributed import as_completed as das_completed

                for fut in das_completed(futs):
                    record(fut.result())
            finally:
                client.close()
        elif todo:
            n = workers or max(1, os.cpu_count() or 1)
            if n == 1:
                for p in todo:
                    record(evaluate_point(cfg.observer, p, cfg.t_final, cfg.seed))
            else:
                with ProcessPoolExecutor(max_workers=n, initializer=_die_with_parent) as ex:
                    futs = [ex.submit(evaluate_point, cfg.observer, p, cfg.t_final, cfg.seed) for p in todo]
                    for fut in as_completed(futs):
                        record(fut.result())
    bar.close()
    results = list(done.values())
    summary = _summarise(cfg, results, out)
    return summary


def _summarise(cfg, results, out):
    ok = [r for r in results if "error" not in r]
    best = min(ok, key=lambda r: r["iae_sum"]) if ok else None
    front = pareto_front(results)
    summary = {"points": len(points(cfg)), "finished": len(results), "failed": len(results) - len(ok),
               "best": best, "pareto": [results[i] for i in front], "complete": len(results) >= len(points(cfg))}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if ok:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        ax.scatter([r["iae_sum"] for r in ok], [r["j2_chatter_rms"] for r in ok], s=12, alpha=0.6, label="points")
        fr = sorted((results[i] for i in front), key=lambda r: r["iae_sum"])
        ax.plot([r["iae_sum"] for r in fr], [r["j2_chatter_rms"] for r in fr], "r.-", label="Pareto front")
        ax.set_xlabel("IAE J1 + J2 (N·m·s)")
        ax.set_ylabel("J2 chattering RMS (N·m)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{cfg.observer} sweep on paper-2dof ({len(ok)} points)")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "pareto.png", dpi=110)
        plt.close(fig)
    return summary


def add_parser(sub):
    p = sub.add_parser("sweep", help="grid or random search over observer parameters on paper-2dof (resumable; "
                       "local cores or a Dask cluster)", description=__doc__.split("\n\n")[1] if __doc__ else "")
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (resumed if it holds this sweep)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address, e.g. tcp://host:8786")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    p.add_argument("--no-progress", action="store_true")

    def _cmd(args):
        cfg = load_sweep(args.config)
        s = run_sweep(cfg, args.out, scheduler=args.scheduler, workers=args.workers, progress=not args.no_progress)
        b = s["best"]
        print(f"{s['finished']}/{s['points']} points ({s['failed']} failed); best IAE sum "
              f"{b['iae_sum']:.4f} N·m·s at {b['params']}" if b else "no successful point")
        return 0

    p.set_defaults(func=_cmd)
