"""Standard error of the C and C++ libraries the package drives, kept off the terminal: urdfdom writes its findings
to file descriptor 2, CasADi's Python bindings to ``sys.stderr``."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile

__all__ = ["captured_stderr"]


@contextlib.contextmanager
def captured_stderr():
    """Capture both for the duration; yields a function that returns the captured lines (after the block)."""
    sys.stderr.flush()
    saved = os.dup(2)
    lines: list[str] = []
    with tempfile.TemporaryFile(mode="w+b") as tmp, contextlib.redirect_stderr(io.StringIO()) as py:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines.extend(tmp.read().decode("utf-8", "replace").splitlines() + py.getvalue().splitlines())
