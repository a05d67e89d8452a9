"""The co-simulation master: owns the clock, the connections and the recorder.

Blocks know nothing about each other. The master connects an output
``"src.port"`` to an input ``"dst.port"`` by name, steps every block at a fixed
communication step ``h`` and records chosen signals.

One communication point ``t_k = t0 + k h`` runs in three phases:

1. **evaluate** the blocks in dependency order (a block with direct
   feedthrough comes after the blocks that feed it); each block's inputs are
   set from the outputs already computed at ``t_k``;
2. **record** the chosen signals at ``t_k``;
3. **step**: set the inputs of the blocks without feedthrough from the outputs at
   ``t_k`` (the others have them from phase 1, where their sources were evaluated
   before them), and only then call ``do_step(t_k, h)`` on every block (a block's
   ``do_step`` may update its outputs to ``t_{k+1}``; no block sees those before the
   next communication point).

The clock counts integer nanoseconds, like libcosim's: ``t_k = (t0 + k h)`` computed
exactly in ns and converted once, and each ``do_step`` gets ``t_{k+1} - t_k``.

This is the usual fixed-step Gauss–Seidel order of an FMI master for a loop
whose algebraic part is acyclic; an algebraic loop (a cycle of feedthrough
blocks) is refused with the blocks named.

**The open-loop tail runs after the loop.** A block whose outputs reach no
stepped block (observers, their model terms, a sensor that feeds only them)
cannot change what the loop computes, so when it can evaluate a whole trajectory
(:meth:`~nsomo_cosim.block.Block.run_trajectory`) the master records its inputs
during the loop and runs it once afterwards, in dependency order (see
:meth:`Master.deferred`). The recorded signals are the stepped ones: bitwise for
the blocks run in Python, to round-off where the tail uses compiled code (the
observers' C update). ``run(..., defer=False)`` steps every block.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from graphlib import CycleError, TopologicalSorter

import numpy as np

from .block import Block
from .errors import InputError, InputKeyError, InputTypeError

#: the most deferred blocks of one level that :meth:`Master.run` runs side by side (threads)
TAIL_THREADS = max(1, min(4, os.cpu_count() or 1))

__all__ = ["Master", "Result"]


@dataclass
class Result:
    """Recorded signals of a run.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Communication points (s).
    signals : dict[str, ndarray]
        ``"block.port"`` -> array of shape ``(N + 1, ...)``.
    """

    t: np.ndarray
    signals: dict = field(default_factory=dict)
    h: float = 0.0

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.signals[key]
        except KeyError:
            raise InputKeyError(
                f"signal {key!r} was not recorded; recorded: {sorted(self.signals)}"
            ) from None

    def save_npz(self, path) -> None:
        """The recorded signals as an ``.npz`` (``np.load`` reads it), deflated at zlib level 1: a 20-seed
        paper-2dof run's 13 MB took 1.2 s at ``np.savez_compressed``'s level 6, as long as the rest of the run."""
        import zipfile

        arrays = {"t": self.t, "h": np.asarray(self.h), **self.signals}
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
            for name, arr in arrays.items():
                with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)


class Master:
    """Fixed-step co-simulation master.

    Parameters
    ----------
    h : float
        Communication step (s), ``> 0``.

    Examples
    --------
    A recorded momentum that grows by 1 N·m·s per second with no joint torque is a constant external torque of
    1 N·m; a GM observer stepped on it by the master (ports joined by name, ``log.p -> gm.p``) estimates it:

    >>> import numpy as np
    >>> from nsomo_cosim.blocks import ObserverBlock, Playback
    >>> from nsomo_cosim.observers import make_observer
    >>> t = np.arange(0.0, 2.0005, 1e-3)
    >>> zero = np.zeros((t.size, 1))
    >>> m = Master(h=1e-3)
    >>> _ = m.add(Playback("log", t, {"tau": zero, "beta": zero, "p": t[:, None]}),
    ...           ObserverBlock("gm", make_observer("GM", 1, K=25.0))).interconnect()
    >>> res = m.run(2.0, record=["gm.tau_ext"])
    >>> res["gm.tau_ext"].shape, round(float(res["gm.tau_ext"][-1, 0]), 6)
    ((2001, 1), 1.0)
    """

    def __init__(self, h: float):
        if not (isinstance(h, int | float) and math.isfinite(h) and h > 0):
            raise InputError(f"communication step h must be a finite number > 0, got {h!r}")
        self.h = float(h)
        self._h_ns = int(round(self.h * 1e9))
        if self._h_ns < 1 or abs(self._h_ns * 1e-9 - self.h) > 1e-12 * self.h:
            raise InputError(f"communication step h = {h!r} s must be a whole number of nanoseconds")
        self.blocks: dict[str, Block] = {}
        self._conn: dict[tuple[str, str], tuple[str, str]] = {}  # (dst, port) -> (src, port)

    # -- building ----------------------------------------------------------------
    def add(self, *blocks: Block) -> Master:
        for b in blocks:
            if not isinstance(b, Block):
                raise InputTypeError(f"{b!r} is not a Block")
            if b.name in self.blocks:
                raise InputError(f"a block named {b.name!r} is already in the master")
            if type(b).evaluate is Block.evaluate:
                raise InputTypeError(f"block {b.name!r} ({type(b).__name__}) does not define evaluate(t), which writes "
                                "its outputs at each communication point")
            self.blocks[b.name] = b
        return self

    def _split(self, signal: str, kind: str) -> tuple[str, str]:
        if not isinstance(signal, str) or signal.count(".") < 1:
            raise InputError(f"signal names are 'block.port', got {signal!r}")
        bname, port = signal.split(".", 1)
        if bname not in self.blocks:
            raise InputKeyError(f"no block named {bname!r} (in {signal!r}); blocks: {sorted(self.blocks)}")
        ports = self.blocks[bname].inputs if kind == "input" else self.blocks[bname].outputs
        if port not in ports:
            raise InputKeyError(f"block {bname!r} has no {kind} {port!r}; its {kind}s: {list(ports)}")
        return bname, port

    def _is_port(self, signal, kind: str) -> bool:
        try:
            self._split(signal, kind)
        except (KeyError, ValueError):
            return False
        return True

    def connect(self, src: str, dst: str) -> Master:
        """Connect output ``src`` (``"block.port"``) to input ``dst``."""
        if self._is_port(src, "input") and self._is_port(dst, "output") and not self._is_port(src, "output"):
            raise InputKeyError(f"{src!r} is an input and {dst!r} an output: pairs are (output, input), source first "
                           f"(python-control's connections are the other way round); write ({dst!r}, {src!r})")
        s = self._split(src, "output")
        d = self._split(dst, "input")
        if d in self._conn:
            raise InputError(f"input {dst!r} is already connected to {'.'.join(self._conn[d])!r}")
        self._conn[d] = s
        return self

    def interconnect(self, connections=(), auto: bool = True, keep_default=()) -> Master:
        """Wire the blocks in one call, in the manner of python-control's ``interconnect``: explicit pairs, then
        same-named signals joined by themselves.

        Parameters
        ----------
        connections : iterable of ``("block.output", "block.input")``
            Made first, with :meth:`connect`. The order is **source first** (output, then input), as in
            :meth:`connect`, FMI masters and SSP connections; python-control's ``connections`` list the other way
            round (``[input, output]``). A pair given the other way round is refused, naming the port that is not
            an output.
        auto : bool
            Then join every input that is still unconnected to the output **of the same name** of the one
            other block that has it (``plant.q -> ctrl.q``, ``model.p -> gm.p``). An input that two blocks
            could feed is an error naming them (connect it explicitly); an input no block's output is named
            after keeps its default.
        keep_default : iterable of ``"block.input"``
            Inputs that keep their default even where a same-named output exists.
        """
        for src, dst in connections:
            self.connect(src, dst)
        if auto:
            producers: dict[str, list[str]] = {}
            for bname, b in self.blocks.items():
                for port in b.outputs:
                    producers.setdefault(port, []).append(bname)
            keep = {self._split(k, "input") for k in keep_default}
            for bname, b in self.blocks.items():
                for port in b.inputs:
                    if (bname, port) in self._conn or (bname, port) in keep:
                        continue
                    src = [s for s in producers.get(port, []) if s != bname]
                    if len(src) > 1:
                        raise InputError(f"input {bname}.{port} could come from "
                                         f"{', '.join(f'{s}.{port}' for s in src)}; connect it explicitly")
                    if src:
                        self._conn[(bname, port)] = (src[0], port)
        return self

    @property
    def connections(self) -> list[tuple[str, str]]:
        return [(".".join(s), ".".join(d)) for d, s in self._conn.items()]

    # -- ordering ----------------------------------------------------------------
    def order(self) -> list[str]:
        """Evaluation order: topological over feedthrough dependencies."""
        deps = {name: set() for name in self.blocks}
        for (dname, _), (sname, _) in self._conn.items():
            if self.blocks[dname].feedthrough and sname != dname:
                deps[dname].add(sname)
            elif self.blocks[dname].feedthrough and sname == dname:
                raise InputError(f"algebraic loop: block {dname!r} feeds its own feedthrough input")
        order, done, visiting = [], set(), []

        def visit(n):
            if n in done:
                return
            if n in visiting:
                cyc = visiting[visiting.index(n):] + [n]
                raise InputError("algebraic loop through feedthrough blocks: " + " -> ".join(cyc))
            visiting.append(n)
            for m in sorted(deps[n]):
                visit(m)
            visiting.pop()
            done.add(n)
            order.append(n)

        for n in self.blocks:  # insertion order is kept where free
            visit(n)
        return order

    def deferred(self) -> list[str]:
        """The blocks run after the loop from recorded inputs, in the order they run.

        The largest set of blocks that each override :meth:`~nsomo_cosim.block.Block.run_trajectory` and
        whose outputs feed only blocks of the set (or nothing but the recorder); a cycle inside the set (a
        feedback loop, even through blocks without feedthrough) is stepped instead.
        """
        consumers = {name: set() for name in self.blocks}
        for (dname, _), (sname, _) in self._conn.items():
            consumers[sname].add(dname)
        tail = {name for name, b in self.blocks.items()
                if type(b).run_trajectory is not Block.run_trajectory}
        while True:
            changed = True
            while changed:  # drop a block that feeds a stepped one, until none does
                drop = {n for n in tail if consumers[n] - tail}
                tail -= drop
                changed = bool(drop)
            graph = {n: [s for (d, _), (s, _) in self._conn.items() if d == n and s in tail]
                     for n in self.blocks if n in tail}  # insertion order, so the order is reproducible
            try:
                return list(TopologicalSorter(graph).static_order())
            except CycleError as exc:  # a loop among tail blocks: step it, and re-check what it feeds
                tail -= set(exc.args[1])

    def _check_inputs(self):
        for b in self.blocks.values():
            for port in b.inputs:
                if (b.name, port) not in self._conn and port not in b.input_defaults:
                    raise InputError(f"input {b.name}.{port} is not connected and has no default")

    # -- running -----------------------------------------------------------------
    def run(self, t_final: float, record=(), t0: float = 0.0, progress: bool | None = None,
            defer: bool = True) -> Result:
        """Run from ``t0`` to ``t_final`` and return the recorded signals.

        Parameters
        ----------
        t_final : float
            End time (s); the number of steps is ``round((t_final - t0) / h)``.
        record : iterable of str
            Output signals ``"block.port"`` to record at every point.
        progress : bool, optional
            Show a progress bar (default: when the run has more than 5000 steps).
        defer : bool
            Run the open-loop tail (:meth:`deferred`) after the loop from its recorded inputs (default), or
            step every block (``False``). The tail's inputs and outputs are held for the whole run, as recorded
            signals are (memory in proportion to the steps); ``False`` holds only what ``record`` names.
        """
        if not (math.isfinite(t_final) and t_final > t0):
            raise InputError(f"t_final must be finite and > t0 = {t0}, got {t_final!r}")
        n_steps = int(round((t_final - t0) / self.h))
        if n_steps < 1:
            raise InputError(f"horizon {t_final - t0} s is shorter than one step h = {self.h} s")
        record = list(record)
        rec_keys = [self._split(r, "output") for r in record]
        self._check_inputs()
        tail = self.deferred() if defer else []
        tail_set = set(tail)
        order = [self.blocks[n] for n in self.order() if n not in tail_set]
        blocks = [b for n, b in self.blocks.items() if n not in tail_set]
        # per block: list of (input port, source block, source port)
        wiring = {b.name: [] for b in self.blocks.values()}
        for (dname, dport), (sname, sport) in self._conn.items():
            wiring[dname].append((dport, self.blocks[sname], sport))
        for b in self.blocks.values():
            for port, val in b.input_defaults.items():
                b.u.setdefault(port, np.asarray(val, dtype=float))
        for b in self.blocks.values():
            b.setup(t0)
        # the loop records what it shows and what the tail reads from it
        loop_keys = {".".join(k): k for k in rec_keys if k[0] not in tail_set}
        for (dname, _), src in self._conn.items():
            if dname in tail_set and src[0] not in tail_set:
                loop_keys.setdefault(".".join(src), src)
        # a feedthrough block got its inputs at t_k in phase 1 (its sources are evaluated before it), so phase 3
        # sets only the others'; a block that does not override do_step is not called
        later = [(b.u, wiring[b.name]) for b in blocks if not b.feedthrough and wiring[b.name]]
        steps = [b.do_step for b in blocks if type(b).do_step is not Block.do_step]
        # integer-nanosecond clock (as libcosim keeps it): t_k = (t0_ns + k h_ns) / 1e9 exactly, and each
        # step is t_{k+1} - t_k, so no drift accumulates and another engine's time stamps are reproduced
        t0_ns = int(round(t0 * 1e9))
        t = (t0_ns + self._h_ns * np.arange(n_steps + 1, dtype=np.int64)) / 1e9
        buffers: dict[str, np.ndarray] = {}
        show = (progress if progress is not None else n_steps > 5000) and bool(order)  # no loop: no bar
        bar = None
        if show:
            from tqdm import tqdm

            bar = tqdm(total=n_steps, unit="step", desc="co-simulation", mininterval=0.5)
        try:
            for k in range(n_steps + 1 if order else 0):  # nothing stepped (all run after the loop): no loop
                tk = float(t[k])
                for b in order:  # phase 1: evaluate
                    if b.feedthrough:
                        u = b.u
                        for port, src, sport in wiring[b.name]:
                            u[port] = src.y[sport]
                    b.evaluate(tk)
                for key, (bn, port) in loop_keys.items():  # phase 2
                    val = self.blocks[bn].y[port]
                    buf = buffers.get(key)
                    if buf is None:
                        val = np.asarray(val)
                        buf = buffers[key] = np.empty((n_steps + 1,) + val.shape, dtype=val.dtype)
                    buf[k] = val
                if k == n_steps:
                    break
                for u, wires in later:  # phase 3: the inputs of blocks without feedthrough, then step all
                    for port, src, sport in wires:
                        u[port] = src.y[sport]
                hk = float(t[k + 1]) - tk
                for step in steps:
                    step(tk, hk)
                if bar is not None and k % 200 == 0:
                    bar.update(min(200, n_steps - bar.n))
            self._run_tail(tail, t, buffers)
        finally:
            if bar is not None:
                bar.update(n_steps - bar.n)
                bar.close()
            for b in self.blocks.values():
                b.terminate()
        return Result(t=t, signals={key: buffers[key] for key in dict.fromkeys(record)}, h=self.h)

    def _run_tail(self, tail: list[str], t: np.ndarray, signals: dict) -> None:
        """Run the deferred blocks on the recorded trajectories; their outputs join ``signals``.

        The blocks go in levels: a level's blocks read only signals recorded or made by earlier levels, so where
        every block of a level allows it (:attr:`~nsomo_cosim.block.Block.parallel_trajectory`) they run side by
        side in threads (a whole-run C call such as an observer's compiled update releases the GIL), at most
        :data:`TAIL_THREADS` at once; their outputs are checked and joined in the tail's order, so the signals,
        and the first error raised, are those of running them one by one."""
        from concurrent.futures import ThreadPoolExecutor

        n_points = t.shape[0]
        level, levels = {}, []
        for name in tail:  # the tail is in dependency order: a block's level is one past its sources'
            srcs = [self._conn.get((name, port)) for port in self.blocks[name].inputs]
            lv = 1 + max((level[src[0]] for src in srcs if src is not None and src[0] in level), default=-1)
            level[name] = lv
            if lv == len(levels):
                levels.append([])
            levels[lv].append(name)

        def inputs(name):
            b = self.blocks[name]
            u = {}
            for port in b.inputs:
                src = self._conn.get((name, port))
                if src is not None:
                    u[port] = signals[".".join(src)]
                else:
                    val = np.asarray(b.u[port], dtype=float)
                    u[port] = np.broadcast_to(val, (n_points,) + val.shape)
            return u

        def run(name):
            try:
                return self.blocks[name].run_trajectory(t, inputs(name))
            except (ValueError, ArithmeticError) as exc:  # name the block, as a stepped one's error would show
                raise type(exc)(f"block {name!r} (run after the loop): {exc}") from exc

        with ThreadPoolExecutor(max_workers=TAIL_THREADS) as pool:
            for names in levels:
                if len(names) == 1 or not all(self.blocks[name].parallel_trajectory for name in names):
                    outs = [run(name) for name in names]
                else:
                    futures = [pool.submit(run, name) for name in names]
                    outs = [f.result() for f in futures]  # the first failing block in the tail's order raises
                for name, y in zip(names, outs, strict=True):
                    b = self.blocks[name]
                    for port in b.outputs:
                        val = None if y is None else y.get(port)
                        if val is None or np.shape(val)[:1] != (n_points,):
                            raise InputError(f"block {name!r}: run_trajectory must give output {port!r} with "
                                             f"{n_points} rows, got {None if val is None else np.shape(val)}")
                        signals[f"{name}.{port}"] = val
