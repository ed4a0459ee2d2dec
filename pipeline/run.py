"""One entry point for both tracks: a declared list of steps each (``pipeline.steps``).

    python -m pipeline.run chess [--stages a,b] [--dry_run] [--force] [chess options]
    python -m pipeline.run maze --workdir W [--stages a,b] [--dry_run] [--force] [maze options]

``chess``: ``pipeline.chess_steps`` (``--out``, ``--pgn``, ``--config``,
``--train_steps``, ``--games``, ...; ``python -m pipeline.main_job`` is the same);
``maze``: ``pipeline.maze_steps`` (``--config``, ``--workdir``, ``--set``;
``python -m pipeline.maze_track`` is the same). ``python -m pipeline.run TRACK
--help`` lists a track's options.
"""

from __future__ import annotations

import sys

TRACKS = ("chess", "maze")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in TRACKS:
        if argv and argv[0] in ("-h", "--help"):
            print(__doc__)
            return 0
        got = repr(argv[0]) if argv else "nothing"
        print(
            f"error: the first argument names the track, one of {TRACKS}; got {got}",
            file=sys.stderr,
        )
        return 2
    track, rest = argv[0], argv[1:]
    prog = f"python -m pipeline.run {track}"
    if track == "chess":
        from pipeline import chess_steps

        return chess_steps.main(rest, prog=prog)
    from pipeline import maze_steps

    return maze_steps.main(rest, prog=prog)


if __name__ == "__main__":
    sys.exit(main())
