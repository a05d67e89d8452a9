"""Reading the package's JSON and TOML files with one-line errors that name the file and what it should be."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

__all__ = ["load_json", "load_toml"]


def _read(path, what: str, binary: bool = False):
    path = Path(path)
    try:
        return path.read_bytes() if binary else path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {path} is not UTF-8 text: {exc}") from None


def load_json(path, what: str):
    """Parsed JSON of ``path`` (``what`` names it in errors: "robot extras file", "TVDT file" ...)."""
    try:
        return json.loads(_read(path, what))
    except json.JSONDecodeError as exc:
        raise ValueError(f"malformed {what} {path}: {exc}") from None


def load_toml(path, what: str) -> dict:
    """Parsed TOML of ``path``."""
    try:
        return tomllib.loads(_read(path, what))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"malformed {what} {path}: {exc}") from None
