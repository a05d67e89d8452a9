"""Command-line options that several commands share."""

from __future__ import annotations


def add_out_options(p, what="result folder to create"):
    """Add ``--out DIR`` (required) and ``--overwrite`` to the parser ``p``.

    ``--overwrite`` replaces only a folder that nsomo-cosim wrote (see :mod:`nsomo_cosim.results`).
    """
    p.add_argument("--out", required=True, metavar="DIR", help=what)
    p.add_argument("--overwrite", action="store_true",
                   help="replace DIR if it exists (only a folder nsomo-cosim wrote)")


def add_report_command(sub, name: str, help: str, description: str, quick: str | None = None):
    """A command that writes a report folder (``--out DIR``, ``--overwrite``), with ``--quick`` if ``quick``
    gives its help; returns the parser for the command's own options."""
    p = sub.add_parser(name, help=help, description=description)
    add_out_options(p, "report folder to create")
    if quick:
        p.add_argument("--quick", action="store_true", help=quick)
    return p

