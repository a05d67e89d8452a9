"""Result folders that are either complete or absent, and never replace what this package did not write.

A run claims its folder ``OUT`` at the start with an exclusive lock file ``.OUT.lock`` beside it
(``O_CREAT | O_EXCL``, holding the process id), so two runs can never write one ``OUT``. It writes
everything into a temporary sibling ``.OUT.partial-<pid>-*`` and renames it to ``OUT`` only when every
file is written; a marker file ``.nsomo-result`` inside says that this package wrote it. Then:

* an existing ``OUT`` is replaced only with ``overwrite=True``, and only if it carries the marker: a
  folder or file the package did not write is refused, never deleted or moved;
* a crash, Ctrl-C or SIGTERM removes the temporary folder and the lock; after SIGKILL, the next run
  into the same parent removes the partial folders and locks of processes that no longer exist, and
  says so;
* the folder gets the permissions a plain ``mkdir`` would (``0777`` less the umask), not ``mkdtemp``'s 0700.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["result_folder", "write_json", "versions", "MARKER", "Terminated"]

MARKER = ".nsomo-result"


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path, obj) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=2, default=_default, allow_nan=True)
        f.write("\n")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clean_stale(parent: Path, name: str) -> list[str]:
    """Remove partial folders and locks left by dead processes (SIGKILL); return what was removed."""
    removed = []
    for p in parent.glob(f".{name}.partial-*"):
        try:
            pid = int(p.name[len(f".{name}.partial-"):].split("-")[0])
        except ValueError:
            continue
        if not _alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p.name)
    lock = parent / f".{name}.lock"
    try:
        pid = int(lock.read_text().strip() or 0)
    except (OSError, ValueError):
        pid = None
    if pid is not None and lock.exists() and not _alive(pid):
        lock.unlink(missing_ok=True)
        removed.append(lock.name)
    return removed


def _check_target(out: Path, overwrite: bool) -> None:
    if out.is_symlink() or out.is_file():
        raise FileExistsError(f"{out} exists and is not a result folder; choose another --out")
    if out.exists():
        if not (out / MARKER).is_file():
            raise FileExistsError(f"{out} exists and was not written by nsomo-cosim (no {MARKER}); refusing to "
                                  "replace it, choose another --out")
        if not overwrite:
            raise FileExistsError(f"result folder {out} exists; pass --overwrite to replace it")


class Terminated(BaseException):
    """SIGTERM during a run (raised so that the clean-up runs)."""


@contextmanager
def _sigterm_raises():
    """Turn SIGTERM into an exception for the duration, so the clean-up below runs (main thread only)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(f"terminated by signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def result_folder(out, overwrite: bool = False):
    """Yield a temporary folder; on success rename it to ``out`` (module docstring).

    Raises
    ------
    FileExistsError
        If ``out`` exists and ``overwrite`` is false, if ``out`` is not a folder this package wrote, or if
        another live run holds it (all checked before the run).
    ValueError
        If ``out`` is the current folder or one of its parents.
    """
    out = Path(out)
    resolved = out.resolve()
    if resolved == Path.cwd().resolve() or resolved in Path.cwd().resolve().parents or not resolved.name:
        raise ValueError(f"--out {out} is the current folder or one of its parents; name a new folder")
    parent = resolved.parent
    name = resolved.name
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create the parent folder of --out {out}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK):
        raise PermissionError(f"cannot write into {parent} (for --out {out})")
    stale = _clean_stale(parent, name)
    if stale:
        print(f"note: removed what interrupted runs left beside {out}: {', '.join(stale)}", file=sys.stderr)
    _check_target(resolved, overwrite)
    lock = parent / f".{name}.lock"
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        raise FileExistsError(f"another run (pid {lock.read_text().strip() or '?'}) is writing {out}; wait for it "
                              f"or choose another --out") from None
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    tmp = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}.partial-{os.getpid()}-", dir=parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        (tmp / MARKER).write_text(json.dumps({"written_by": "nsomo-cosim", "pid": os.getpid()}) + "\n")
        with _sigterm_raises():
            yield tmp
            _check_target(resolved, overwrite)  # again: nothing may have appeared meanwhile
            if resolved.exists():
                old = parent / f".{name}.old-{os.getpid()}"
                os.replace(resolved, old)
                os.replace(tmp, resolved)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, resolved)
            tmp = None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        lock.unlink(missing_ok=True)


def versions() -> dict:
    """Versions of the packages a result depends on."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version(), "machine": platform.machine()}
    for pkg in ("nsomo-cosim", "numpy", "scipy", "fmpy", "control", "casadi", "pybullet", "pin"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out
