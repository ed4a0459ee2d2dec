"""Deterministic train/validation assignment of games.

Spec strings (``--validation``):

* ``hash:F`` -- a game is validation when a hash of its game id falls in the
  lowest fraction F (default ``hash:0.05``); stable across runs and machines.
* ``date:YYYY.MM.DD`` -- games dated on or after the cut-off are validation;
  undated games are train.
* ``glob:PATTERN`` -- games from input files whose base name matches the
  fnmatch PATTERN (e.g. ``valid-*``) are validation.
* ``none`` -- everything is train.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import posixpath

from beam_jobs import game_filter


@dataclasses.dataclass(frozen=True)
class SplitRule:
    kind: str  # hash | date | glob | none
    value: str = ""

    @classmethod
    def parse(cls, spec: str) -> SplitRule:
        kind, _, value = spec.partition(":")
        if kind == "none":
            return cls("none")
        if kind == "hash":
            fraction = float(value or 0.05)
            if not 0.0 <= fraction <= 1.0:
                raise ValueError(f"hash fraction must be in [0, 1], got {spec!r}")
            return cls("hash", str(fraction))
        if kind == "date":
            if game_filter.date_key(value) is None:
                raise ValueError(f"bad date in validation spec {spec!r}")
            return cls("date", value)
        if kind == "glob" and value:
            return cls("glob", value)
        raise ValueError(f"bad validation spec {spec!r}; use hash:F, date:YYYY.MM.DD, glob:P, none")

    def split_of(self, game_id: str, date: str, source: str) -> str:
        """``train`` or ``validation``."""
        if self.kind == "hash":
            digest = hashlib.sha256(f"split:{game_id}".encode()).digest()
            u = int.from_bytes(digest[:8], "big") / 2.0**64
            return "validation" if u < float(self.value) else "train"
        if self.kind == "date":
            key = game_filter.date_key(date)
            return "validation" if key and key >= game_filter.date_key(self.value) else "train"
        if self.kind == "glob":
            base = posixpath.basename(source.replace("\\", "/"))
            return "validation" if fnmatch.fnmatch(base, self.value) else "train"
        return "train"
