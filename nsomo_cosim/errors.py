"""The package's own exception types: problems a user causes and can mend (a bad value, a file of the wrong
structure, a missing tool, a run that diverges), as distinct from bugs.

Each type is also the built-in exception it refines (``InputError`` is a ``ValueError``, ...), so code that
catches the built-in keeps working. The command line turns these, and ``OSError`` (the file system's: a file
not found, a folder not writable), into one line and exit code 2; any other exception is a bug and keeps its
traceback. Raise them where bad input enters, with a sentence that names the argument or file and the value,
as python-control's ``ControlArgument`` is raised.
"""

from __future__ import annotations

__all__ = ["NsomoError", "InputError", "InputTypeError", "InputKeyError", "ToolError", "DivergedError"]


class NsomoError(Exception):
    """Base of the package's user-facing errors."""


class InputError(NsomoError, ValueError):
    """A value, file or folder the user gave is out of range, of the wrong structure, or inconsistent."""


class InputTypeError(NsomoError, TypeError):
    """An argument of the wrong type (a block that is not a Block, a boolean where a number belongs)."""


class InputKeyError(NsomoError, KeyError):
    """A name the user gave (a block, a port, a variable) that does not exist."""

    def __str__(self) -> str:  # the message, not KeyError's repr of it
        return str(self.args[0]) if self.args else ""


class ToolError(NsomoError, RuntimeError):
    """A tool the package drives failed or is missing: a C compiler, libcosim, an FMU that refused a call."""


class DivergedError(NsomoError, FloatingPointError):
    """A simulation or computation left the finite numbers (a step too long, gains too high)."""
