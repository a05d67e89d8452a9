"""Command-line options that several commands share."""

from __future__ import annotations


def add_out_options(p, what="result folder to create"):
    """Add ``--out DIR`` (required) and ``--overwrite`` to the parser ``p``.

    ``--overwrite`` replaces only a folder that nsomo-cosim wrote (see :mod:`nsomo_cosim.results`).
    """
    p.add_argument("--out", required=True, metavar="DIR", help=what)
    p.add_argument("--overwrite", action="store_true",
                   help="replace DIR if it exists (only a folder nsomo-cosim wrote)")
