"""Small validators shared by parameter dataclasses and functions.

Each raises :class:`ValueError` with a message that names the offending parameter or signal.
Booleans and strings are not numbers here (``K = true`` in a TOML file, or ``h = "0.001"``, is refused,
not read as 1 or parsed).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError


def as_float_array(name, value):
    """Convert to a float array, refusing non-numeric input (booleans and strings included) with the name."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise InputError(f"{name} must be numeric, got an array of {value.dtype}")
    elif isinstance(value, bool | str | bytes) or (isinstance(value, list | tuple) and any(
            isinstance(v, bool | str | bytes) for v in np.ravel(np.array(value, dtype=object)))):
        raise InputError(f"{name} must be a number or a list of numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {value!r}") from exc
    return arr


def check_safety(name, value) -> float:
    """A safety (margin) factor: a finite real number >= 1 (a boolean is none)."""
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)
    if not (ok and math.isfinite(value) and value >= 1):
        raise InputError(f"{name} must be a finite number >= 1, got {value!r}")
    return float(value)


def check_finite(name, value):
    arr = as_float_array(name, value)
    if not np.all(np.isfinite(arr)):
        if arr.ndim == 0:
            raise InputError(f"{name} must be a finite number, got {value!r}")
        bad = np.argwhere(~np.isfinite(arr))
        raise InputError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad[0])})")
    return arr


def check_positive(name, value):
    """Return ``value`` as float array (or float) after checking ``> 0`` and finite."""
    arr = check_finite(name, value)
    if np.any(arr <= 0):
        raise InputError(f"{name} must be > 0, got {value!r}")
    return float(arr) if arr.ndim == 0 else arr


def check_nonnegative(name, value):
    arr = check_finite(name, value)
    if np.any(arr < 0):
        raise InputError(f"{name} must be >= 0, got {value!r}")
    return float(arr) if arr.ndim == 0 else arr


def check_open_unit(name, value):
    """Check ``0 < value < 1``."""
    arr = check_finite(name, value)
    if np.any((arr <= 0) | (arr >= 1)):
        raise InputError(f"{name} must lie in the open interval (0, 1), got {value!r}")
    return float(arr) if arr.ndim == 0 else arr


def check_joint_vector(name, value, n=None):
    """Check a per-joint parameter: a scalar or a 1-D array of length ``n``."""
    arr = check_finite(name, value)
    if arr.ndim > 1:
        raise InputError(f"{name} must be a scalar or a 1-D per-joint vector, got shape {arr.shape}")
    if n is not None and arr.ndim == 1 and arr.shape[0] != n:
        raise InputError(f"{name} has {arr.shape[0]} entries but the robot has {n} joints")
    return arr


def check_signal(name, value, n):
    """Check a joint signal of shape ``(..., n)`` with finite entries."""
    # a float64 array (the usual case, on every step of a block) skips the conversion
    arr = value if type(value) is np.ndarray and value.dtype.char == "d" else as_float_array(name, value)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise InputError(f"signal {name} must have shape (..., {n}), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))
        raise InputError(f"signal {name} contains NaN or inf (first at index {tuple(int(i) for i in bad[0])})")
    return arr


def check_increasing(t) -> np.ndarray:
    """The steps ``diff(t)`` of sample times ``t`` (a float array), refused unless every one is > 0 (a NaN
    included), naming the first sample out of order."""
    dt = np.diff(t)
    if np.any(~(dt > 0)):
        k = int(np.argmax(~(dt > 0)))
        raise InputError(f"time stamps must be strictly increasing (t[{k + 1}] <= t[{k}])")
    return dt


#: where a computation may run: ``"python"``, the compiled code (``"c"``), or the compiled code where it applies
BACKENDS = ("python", "c", "auto")


def check_backend(backend, where: str = "") -> str:
    """Check a ``backend`` choice (:data:`BACKENDS`); ``where`` prefixes the message (e.g. a block's name)."""
    if backend not in BACKENDS:
        raise InputError(f"{where + ': ' if where else ''}backend must be 'python', 'c' or 'auto', got {backend!r}")
    return backend
