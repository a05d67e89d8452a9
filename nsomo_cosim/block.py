"""The block contract: the FMI 2.0 co-simulation slave, in Python.

A block has named inputs and outputs, parameters given at construction, and
three calls that a :class:`~nsomo_cosim.master.Master` makes:

``setup(t0)``
    Enter the initialisation mode and leave it: reset internal state.
``evaluate(t)``
    Compute the outputs at the communication point ``t`` from the state and,
    for a block with ``feedthrough = True``, from the inputs just set
    (fmi2SetReal then fmi2GetReal at the same instant).
``do_step(t, h)``
    Advance the state from ``t`` to ``t + h`` using the inputs set at ``t``
    (fmi2DoStep). Inputs are held constant over the step (zero-order hold).

Inputs are read from ``self.u[name]``, outputs are written to ``self.y[name]``.
Signals are NumPy arrays; joint signals have shape ``(..., n)``.
A Python block and an FMU block (:mod:`nsomo_cosim.fmu.block`) are
interchangeable: the master only uses this contract.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .errors import InputError

__all__ = ["Block", "run_batch_parts", "run_batch_spans"]

#: the threads :func:`run_batch_parts` splits a batch over (the cores, at most 4)
BATCH_PARTS = max(1, min(4, os.cpu_count() or 1))


class Block:
    """Base class of every co-simulation block.

    Subclasses set :attr:`inputs`, :attr:`outputs` (tuples of names),
    :attr:`feedthrough`, and may give defaults for optional inputs in
    :attr:`input_defaults`.
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    #: True when an output at ``t`` depends on an input at the same ``t``.
    feedthrough: bool = False
    #: Inputs that may be left unconnected, with their values.
    input_defaults: dict = {}
    #: True when :meth:`run_trajectory` touches nothing but this block and its arguments, so that the master may
    #: run it in a thread beside other such blocks (the package's sensor, model terms, friction, observer and
    #: detector blocks); False (the default) keeps a block on the calling thread.
    parallel_trajectory: bool = False

    def __init__(self, name: str):
        if not isinstance(name, str) or not name or "." in name:
            raise InputError(f"block name must be a non-empty string without '.', got {name!r}")
        self.name = name
        self.u: dict[str, np.ndarray] = {}
        self.y: dict[str, np.ndarray] = {}

    # -- the contract ------------------------------------------------------------
    def setup(self, t0: float) -> None:
        """Reset state for a run starting at ``t0`` (s)."""

    def evaluate(self, t: float) -> None:
        """Write ``self.y`` for the communication point ``t``."""
        raise NotImplementedError(f"block {self.name!r} ({type(self).__name__}) does not define evaluate(t)")

    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` (s) with the inputs set at ``t``."""

    def terminate(self) -> None:
        """Release resources (files, FMU instances, physics servers)."""

    def run_trajectory(self, t: np.ndarray, u: dict) -> dict | None:
        """The outputs over a whole run from the inputs' whole trajectories, or ``None`` (the default).

        A block that overrides this may be run once, after the loop, instead of being stepped: the
        :class:`~nsomo_cosim.master.Master` does so for a block none of whose outputs reaches a stepped block
        (an observer, its model terms, a sensor that feeds only them). ``setup`` has been called before. A block
        whose :attr:`parallel_trajectory` is true may be run in a thread beside the other such blocks of its level
        (those that read none of each other's outputs).

        Parameters
        ----------
        t : ndarray, shape (N + 1,)
            The communication points (s).
        u : dict[str, ndarray]
            Every input, shape ``(N + 1, ...)``: row ``k`` is the value set at ``t_k``.

        Returns
        -------
        dict[str, ndarray]
            Every output, shape ``(N + 1, ...)``: row ``k`` is what ``evaluate(t_k)`` gives when the block is
            stepped through the same inputs (to round-off where a compiled path is used).
        """
        return None

    # -- helpers -----------------------------------------------------------------
    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


def run_batch_parts(fn, u: dict, parts: int | None = None) -> dict:
    """``fn(u)`` for inputs of shape ``(N + 1, B, ...)`` whose batch members are independent, computed on parts of
    the batch (axis 1) in threads and joined: the same values, bitwise, in about ``1/parts`` of the time where
    ``fn`` releases the GIL (a compiled call, numpy's elementwise loops). Inputs without that batch axis (held
    values broadcast over time) are passed whole to every part; with no batch axis, or ``B < 2``, ``fn(u)``.
    ``fn`` returns a dict of arrays with the batch on axis 1."""
    parts = BATCH_PARTS if parts is None else parts
    sizes = {np.shape(v)[1] for v in u.values() if np.ndim(v) >= 3}
    if len(sizes) != 1 or parts < 2 or (B := sizes.pop()) < 2:
        return fn(u)
    outs = run_batch_spans(lambda a, b: fn({k: (v[:, a:b] if np.ndim(v) >= 3 else v) for k, v in u.items()}), B,
                           parts)
    return {k: np.concatenate([o[k] for o in outs], axis=1) for k in outs[0]}


def run_batch_spans(fn, B: int, parts: int | None = None) -> list:
    """``[fn(a, b), ...]`` over consecutive spans ``[a, b)`` of a batch of ``B`` members, at most ``parts`` of them
    (default :data:`BATCH_PARTS`), side by side in threads (one span: called directly), in span order."""
    parts = max(1, min(BATCH_PARTS if parts is None else parts, B))
    edges = np.linspace(0, B, parts + 1).astype(int)
    spans = list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
    if len(spans) == 1:
        return [fn(*spans[0])]
    with ThreadPoolExecutor(len(spans)) as pool:
        return list(pool.map(lambda ab: fn(*ab), spans))
