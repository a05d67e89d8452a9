"""Reading the package's JSON and TOML files with one-line errors that name the file and what it should be;
writing output files atomically."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from .errors import InputError

__all__ = ["check_input_file", "read_text", "load_json", "load_toml", "check_output_file", "install_atomically",
           "MAX_INPUT_BYTES"]

#: the largest configuration or description file (JSON, TOML, URDF, Modelica) read whole
MAX_INPUT_BYTES = 64 << 20


def check_input_file(path, what: str, max_bytes: int | None = None) -> Path:
    """``path`` as an input file: it exists and is a regular file (a FIFO, a device such as ``/dev/zero`` or a
    socket would block or never end), no larger than ``max_bytes`` when given; else one line naming it."""
    import stat

    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what} {path} is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or
                stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise InputError(f"{what} {path} is {kind}, not a regular file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{what} {path} is {st.st_size:,} bytes, over the {max_bytes:,}-byte limit for such a file")
    return path


def _read(path, what: str, binary: bool = False):
    path = check_input_file(path, what, MAX_INPUT_BYTES)
    try:
        return path.read_bytes() if binary else path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise InputError(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path} is not UTF-8 text: {exc}") from None


def read_text(path, what: str) -> str:
    """The UTF-8 text of the regular file ``path`` (at most :data:`MAX_INPUT_BYTES`), errors naming ``what``."""
    return _read(path, what)


def load_json(path, what: str):
    """Parsed JSON of ``path`` (``what`` names it in errors: "robot extras file", "TVDT file" ...)."""
    try:
        return json.loads(_read(path, what))
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed {what} {path}: {exc}") from None


def load_toml(path, what: str) -> dict:
    """Parsed TOML of ``path``."""
    try:
        return tomllib.loads(_read(path, what))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed {what} {path}: {exc}") from None


def check_output_file(out, suffix: str, overwrite: bool) -> Path:
    """An output file path that ends in ``suffix``, is no folder, and exists only if ``overwrite``; its folder
    is created."""
    out = Path(out)
    if out.suffix != suffix:
        raise InputError(f"the output file must end in {suffix}, got {out}")
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; give a file name ending in {suffix}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def install_atomically(dest, write) -> Path:
    """``write(tmp)`` a file under a unique temporary name beside ``dest``, then rename it onto ``dest``: a
    concurrent reader or writer sees the whole file or none. ``write`` may also be a path to move in."""
    import os
    import shutil
    import tempfile

    dest = Path(dest)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".partial", dir=dest.parent)
    os.close(fd)
    try:
        if callable(write):
            write(tmp_name)
        else:
            shutil.move(str(write), tmp_name)
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, dest)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return dest

