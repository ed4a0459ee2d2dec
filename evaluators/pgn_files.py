"""Opens PGN files, plain or compressed, as text (``beam_jobs.pgn_io`` decompresses)."""

from __future__ import annotations

import io
import os

from beam_jobs import pgn_io


def open_pgn(path: str):
    """Text handle (UTF-8) of ``path``: ``.pgn``, ``.pgn.xz``, ``.gz``, ``.bz2`` or ``.zst``.

    Raises FileNotFoundError naming ``path`` when it does not exist.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"PGN file not found: {path}")
    return io.TextIOWrapper(pgn_io.open_decompressed(path), encoding="utf-8")
