"""Print trajectories of a chess TFRecord dataset as JSON lines.

Usage::

  python -m pipeline.inspect --records 'data/chess/single/train/*.tfrecord.gz' [--limit N]

One JSON object per trajectory and line with keys ``game_id``, ``view``,
``color`` ("white" / "black" / null), ``fens`` (FEN of each observation),
``actions`` (UCI of each action), ``rewards``, ``value_targets``,
``num_legal`` (legal moves per step), ``final_fen`` and ``meta``.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from collections.abc import Iterator

from beam_jobs import schema


def iter_records(pattern: str) -> Iterator[bytes]:
    """Serialized records of all shards matching ``pattern``, in sorted file order."""
    import tensorflow as tf

    paths = sorted(tf.io.gfile.glob(pattern)) if "://" in pattern else sorted(glob.glob(pattern))
    if not paths:
        raise FileNotFoundError(f"--records {pattern!r} matches no files")
    for path in paths:
        dataset = tf.data.TFRecordDataset(path, compression_type=schema.COMPRESSION)
        yield from dataset.as_numpy_iterator()


def trajectory_to_json(traj: schema.Trajectory) -> dict:
    """JSON-ready dict of one trajectory (FENs and UCI decoded via envs.chess)."""
    import chess

    from envs.chess import actions, observation

    fens, ucis = [], []
    for step in range(traj.num_steps):
        obs = traj.observations[step].astype("int32")
        fen = observation.decode_observation(obs)
        fens.append(fen)
        ucis.append(actions.decode_move(chess.Board(fen), int(traj.actions[step])).uci())
    return {
        "game_id": traj.game_id,
        "view": traj.view,
        "color": schema.COLOR_NAMES[traj.color],
        "fens": fens,
        "actions": ucis,
        "rewards": [float(r) for r in traj.rewards],
        "value_targets": [float(v) for v in traj.value_targets],
        "num_legal": [int(c) for c in traj.legal_counts],
        "final_fen": observation.decode_observation(traj.final_observation.astype("int32")),
        "meta": traj.meta.to_dict(),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--records", required=True, help="glob of TFRecord shards")
    parser.add_argument("--limit", type=int, default=None, help="stop after N trajectories")
    args = parser.parse_args(argv)
    for i, record in enumerate(iter_records(args.records)):
        if args.limit is not None and i >= args.limit:
            break
        sys.stdout.write(json.dumps(trajectory_to_json(schema.deserialize(record))) + "\n")


if __name__ == "__main__":
    main()
