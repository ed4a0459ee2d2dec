"""Damaging an Orbax step folder the ways a disk or a copy does (for restore tests)."""

from __future__ import annotations

import glob
import os

HOWS = ("truncate", "garble", "empty_metadata")


def damage_step(step_dir: str, how: str) -> None:
    """``truncate``: every array data file cut to half its bytes; ``garble``: 64 bytes
    in the middle of each flipped; ``empty_metadata``: the tree metadata emptied."""
    data = [
        f
        for f in glob.glob(os.path.join(step_dir, "default", "**"), recursive=True)
        if os.path.isfile(f) and os.sep + "d" + os.sep in f and "ocdbt.process" not in f
    ]
    if how == "empty_metadata":
        open(os.path.join(step_dir, "default", "_METADATA"), "w").close()
        return
    assert data, f"no array data files under {step_dir}"
    for path in data:
        raw = bytearray(open(path, "rb").read())
        if how == "truncate":
            raw = raw[: len(raw) // 2]
        elif how == "garble":
            mid = len(raw) // 2
            for i in range(max(0, mid - 32), min(len(raw), mid + 32)):
                raw[i] ^= 0xFF
        else:
            raise ValueError(f"how {how!r} not in {HOWS}")
        with open(path, "wb") as f:
            f.write(bytes(raw))
