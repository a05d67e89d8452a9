"""Progress lines for commands that run longer than a few seconds: ``[  12.3 s] what starts now`` on stderr."""

from __future__ import annotations

import sys
import time

__all__ = ["Stages"]


class Stages:
    """Call with a message as each stage of a long command starts; silent when ``enabled`` is false."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)
