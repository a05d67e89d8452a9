"""Result folders that are either complete or absent, and never replace what this package did not write.

A run claims its folder ``OUT`` at the start with an exclusive lock file ``.OUT.lock`` beside it
(``O_CREAT | O_EXCL``, holding the process id), so two runs can never write one ``OUT``. It writes
everything into a temporary sibling ``.OUT.partial-<pid>-*`` and renames it to ``OUT`` only when every
file is written; a marker file ``.nsomo-result`` inside says that this package wrote it. Then:

* an existing ``OUT`` is replaced only with ``overwrite=True``, and only if it carries the marker: a
  folder or file the package did not write is refused, never deleted or moved;
* ``overwrite=True`` also refuses a folder that holds files the package did not write (the marker lists what
  it wrote), naming them, so nothing a user put there is deleted;
* ``OUT`` may not be a symbolic link (a dangling one would have its target's folders created);
* a crash, Ctrl-C or SIGTERM removes the temporary folder and the lock; after SIGKILL, the next run
  into the same parent removes the partial and superseded (``.OUT.old-<pid>``) folders and the locks of
  processes that no longer exist, and says so. A lock file that holds no process id (a kill between its
  creation and the write of the id) is stale once it is :data:`LOCK_GRACE_S` old;
* the folder gets the permissions a plain ``mkdir`` would (``0777`` less the umask), not ``mkdtemp``'s 0700.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import InputError, InputTypeError

__all__ = ["result_folder", "write_json", "versions", "MARKER", "Terminated", "LOCK_GRACE_S"]

MARKER = ".nsomo-result"
#: seconds after which a lock file without a process id is taken as left by a killed run
LOCK_GRACE_S = 60.0


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise InputTypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON (numpy arrays and scalars, paths as their values; NaN kept as ``NaN``)."""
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


def _pid_of(path: Path, prefix: str) -> int | None:
    try:
        return int(path.name[len(prefix):].split("-")[0])
    except ValueError:
        return None


def _clean_stale(parent: Path, name: str) -> list[str]:
    """Remove partial and superseded folders and locks left by dead processes (SIGKILL); return what was
    removed. ``name`` is matched literally (``r[1]`` is no glob pattern)."""
    import time

    removed = []
    for kind in ("partial", "old"):
        prefix = f".{name}.{kind}-"
        for p in parent.glob(glob.escape(prefix) + "*"):
            pid = _pid_of(p, prefix)
            if pid is not None and pid > 0 and not _alive(pid):
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p.name)
    lock = parent / f".{name}.lock"
    try:
        text = lock.read_text().strip()
        age = time.time() - lock.stat().st_mtime
    except OSError:
        return removed
    try:
        pid = int(text)
    except ValueError:
        pid = None
    if pid is None or pid <= 0:
        stale = age > LOCK_GRACE_S  # no id: a run being born writes it at once; an old one was killed first
    else:
        stale = not _alive(pid)
    if stale:
        lock.unlink(missing_ok=True)
        removed.append(lock.name)
    return removed


def _written(folder: Path) -> list[str] | None:
    """The files the package wrote into a result folder, from its marker (None for a marker without the list)."""
    try:
        files = json.loads((folder / MARKER).read_text()).get("files")
    except (OSError, ValueError, AttributeError):
        return None
    return files if isinstance(files, list) else None


def _check_target(out: Path, overwrite: bool) -> None:
    if out.is_symlink() or out.is_file():
        raise FileExistsError(f"{out} exists and is not a result folder; choose another --out")
    if out.exists():
        if not (out / MARKER).is_file():
            raise FileExistsError(f"{out} exists and was not written by nsomo-cosim (no {MARKER}); refusing to "
                                  "replace it, choose another --out")
        if not overwrite:
            raise FileExistsError(f"result folder {out} exists; pass --overwrite to replace it")
        written = _written(out)
        if written is not None:
            foreign = sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                             if (p.is_file() or p.is_symlink()) and p.relative_to(out).as_posix() not in written
                             and p.name != MARKER)
            if foreign:
                shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
                raise FileExistsError(f"result folder {out} holds {len(foreign)} file(s) nsomo-cosim did not write "
                                      f"({shown}); --overwrite would delete them: move them out or choose another "
                                      "--out")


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
    if out.is_symlink():
        raise FileExistsError(f"--out {out} is a symbolic link (to {os.readlink(out)}); name a folder, not a link")
    resolved = out.resolve()
    if resolved == Path.cwd().resolve() or resolved in Path.cwd().resolve().parents or not resolved.name:
        raise InputError(f"--out {out} is the current folder or one of its parents; name a new folder")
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
        try:
            holder = lock.read_text().strip() or "not yet written"
        except OSError:
            holder = "unreadable"
        raise FileExistsError(f"another run (pid {holder}) is writing {out}; wait for it or choose another --out "
                              f"(a lock without a pid is taken as stale after {LOCK_GRACE_S:g} s)") from None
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
            files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file() and p.name != MARKER)
            (tmp / MARKER).write_text(json.dumps({"written_by": "nsomo-cosim", "pid": os.getpid(),
                                                  "files": files}) + "\n")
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
