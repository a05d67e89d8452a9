"""What every log reader returns (:class:`LogData`) and labels given as intervals: the base both the CSV reader
(:mod:`nsomo_cosim.logs`) and the bag reader (:mod:`nsomo_cosim.bags`) build on, so neither imports the other
for it."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

from ._files import MAX_INPUT_BYTES, check_input_file
from .errors import InputError

__all__ = ["LogData", "labels_from_intervals"]


@dataclass
class LogData:
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    ddq: np.ndarray | None = None
    label: np.ndarray | None = None
    notes: list = field(default_factory=list)
    stamps_ns: np.ndarray | None = None  # the recorder's own time stamps (int ns), for logs read from bags

    @property
    def n(self):
        return self.q.shape[1]


def labels_from_intervals(path, t):
    """Labels on the time axis ``t`` from a CSV of intervals ``start_s,end_s`` (inclusive; a header row of two names
    allowed; no interval at all: a collision-free log)."""
    label = np.zeros(t.size, bool)
    check_input_file(path, "label intervals file", MAX_INPUT_BYTES)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except (csv.Error, UnicodeDecodeError) as exc:
        raise InputError(f"label intervals file {path} is not a UTF-8 CSV of start_s,end_s ({exc})") from None
    for i, r in enumerate(rows):
        try:
            a, b = float(r[0]), float(r[1])
        except (ValueError, IndexError):
            if i == 0 and len(r) == 2:
                continue  # a header row: two names
            raise InputError(f"label intervals {path}, row {i + 1}: expected start_s,end_s, got {r}") from None
        if not a <= b:
            raise InputError(f"label intervals {path}, row {i + 1}: start {a} after end {b}")
        inside = (t >= a) & (t <= b)
        if not inside.any():  # an event no sample can show would vanish from the scores without a word
            raise InputError(f"label intervals {path}, row {i + 1}: [{a}, {b}] s holds no sample of the log "
                             f"(t from {t[0]} to {t[-1]} s; the intervals are on the log's own time axis)")
        label |= inside
    return label
