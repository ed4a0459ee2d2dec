"""Beam job: PGN files -> sharded TFRecord trajectories + stats.json + rating histogram.

Usage::

  python -m beam_jobs.pgn_to_tfrecord --input 'games/*.pgn.zst' [--input ...] \\
      --output_dir DIR --view single|two [--legal_actions store|omit] \\
      [--terminal_reward checkmate|result] [--fen_starts] \\
      [--min_elo N] [--min_date D] [--max_date D] \\
      [--validation hash:0.05|date:YYYY.MM.DD|glob:PATTERN|none] \\
      [--games_per_chunk 500] [--records_per_shard 20000] [--overwrite] [Beam pipeline options]

Unknown flags are Beam pipeline options and pass through unchanged, e.g.
``--runner=DirectRunner --direct_num_workers=2 --direct_running_mode=multi_processing``
locally or ``--runner=FlinkRunner --flink_master=host:8081`` on a cluster (see
``beam_jobs/README.md``). Output layout::

  DIR/train/trajectories-SSSSS-of-NNNNN.tfrecord.gz
  DIR/validation/trajectories-SSSSS-of-NNNNN.tfrecord.gz
  DIR/stats.json, DIR/elo_histogram.png
"""

from __future__ import annotations

import argparse
import logging
import sys

import apache_beam as beam
from apache_beam.io.filesystems import FileSystems
from apache_beam.options.pipeline_options import PipelineOptions

from beam_jobs import (
    game_filter,
    game_processing,
    game_replay,
    job_stats,
    pgn_io,
    schema,
    shard_writer,
    splits,
)


def match_paths(pattern: str) -> list[str]:
    """Sorted paths matching ``pattern``; raises if there are none."""
    metadata = FileSystems.match([pattern])[0].metadata_list
    paths = sorted(m.path for m in metadata)
    if not paths:
        raise FileNotFoundError(f"--input {pattern!r} matches no files")
    return paths


class ReplayChunk(beam.DoFn):
    """PgnChunk -> (split, record) main output and per-game summaries."""

    SUMMARY = "summary"

    def __init__(self, settings: game_processing.JobSettings):
        self._settings = settings

    def process(self, chunk: pgn_io.PgnChunk):
        seen = 0
        for offset, data in pgn_io.read_chunk_games(chunk):
            seen += 1
            records, summary = game_processing.process_game(
                chunk.path, offset, data, self._settings
            )
            yield from records
            yield beam.pvalue.TaggedOutput(self.SUMMARY, summary)
        if seen != chunk.num_games:
            logging.warning(
                "%s [%d, %d): indexed %d games, re-read %d",
                chunk.path,
                chunk.start,
                chunk.end,
                chunk.num_games,
                seen,
            )


def build_pipeline(
    pipeline: beam.Pipeline,
    inputs: list[str],
    output_dir: str,
    settings: game_processing.JobSettings,
    games_per_chunk: int = 500,
    records_per_shard: int = 20_000,
    job_info: dict | None = None,
) -> None:
    """Adds the whole job to ``pipeline`` (shards, stats.json, histogram)."""
    paths = sorted({p for pattern in inputs for p in match_paths(pattern)})
    chunks = (
        pipeline
        | "Paths" >> beam.Create(paths)
        | "SpreadFiles" >> beam.Reshuffle()
        | "IndexGames" >> beam.FlatMap(pgn_io.index_file, games_per_chunk)
        | "SpreadChunks" >> beam.Reshuffle()
    )
    results = chunks | "Replay" >> beam.ParDo(ReplayChunk(settings)).with_outputs(
        ReplayChunk.SUMMARY, main="records"
    )
    shards = shard_writer.write_shards(results.records, output_dir, records_per_shard)
    shard_lists = beam.pvalue.AsDict(shards)
    _ = (
        results[ReplayChunk.SUMMARY]
        | "Stats" >> beam.CombineGlobally(job_stats.StatsFn())
        | "WriteStats"
        >> beam.Map(
            lambda stats, shard_map: job_stats.write_outputs(
                stats, output_dir, {**(job_info or {}), "shards": shard_map}
            ),
            shard_lists,
        )
    )


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", action="append", required=True, help="PGN glob (repeatable)")
    parser.add_argument("--output_dir", required=True)
    parser.add_argument("--view", choices=schema.VIEWS, default="single")
    parser.add_argument("--min_elo", type=int, default=None, help="both players >= N")
    parser.add_argument("--min_date", default=None, help="YYYY.MM.DD inclusive")
    parser.add_argument("--max_date", default=None, help="YYYY.MM.DD inclusive")
    parser.add_argument("--min_plies", type=int, default=2)
    parser.add_argument(
        "--fen_starts",
        action="store_true",
        help="keep games that start from a FEN (SetUp 1): puzzles, book games",
    )
    parser.add_argument("--validation", default="hash:0.05", help=splits.__doc__.split("\n")[0])
    parser.add_argument("--games_per_chunk", type=int, default=500)
    parser.add_argument("--records_per_shard", type=int, default=20_000)
    parser.add_argument(
        "--legal_actions",
        choices=("store", "omit"),
        default="store",
        help="store legal indices per step, or omit them (readers rebuild them from observations)",
    )
    parser.add_argument(
        "--terminal_reward",
        choices=game_replay.TERMINAL_REWARDS,
        default="checkmate",
        help="reward a game's last step with its result only after checkmate, or always",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace existing shards (at the end of a successful run)",
    )
    return parser.parse_known_args(argv)


def _prepare_output(output_dir: str, overwrite: bool) -> None:
    existing = []
    for split in schema.SPLITS:
        existing += [
            m.path
            for m in FileSystems.match([schema.shard_pattern(output_dir, split)])[0].metadata_list
        ]
    if existing and not overwrite:
        raise FileExistsError(
            f"{output_dir} already holds {len(existing)} shards; pass --overwrite to replace them"
        )
    # With --overwrite, old shards are replaced only when the new run finalizes.


def run(argv: list[str] | None = None) -> None:
    args, beam_args = parse_args(sys.argv[1:] if argv is None else argv)
    rules = game_filter.GameFilter(
        args.min_elo, args.min_date, args.max_date, args.min_plies, args.fen_starts
    )
    settings = game_processing.JobSettings(
        args.view,
        rules,
        splits.SplitRule.parse(args.validation),
        args.legal_actions == "store",
        args.terminal_reward,
    )
    _prepare_output(args.output_dir, args.overwrite)
    job_info = {
        "job": {
            "inputs": args.input,
            "view": args.view,
            "min_elo": args.min_elo,
            "min_date": args.min_date,
            "max_date": args.max_date,
            "min_plies": args.min_plies,
            "fen_starts": args.fen_starts,
            "validation": args.validation,
            "legal_actions": args.legal_actions,
            "terminal_reward": args.terminal_reward,
            "schema_version": schema.SCHEMA_VERSION,
        }
    }
    with beam.Pipeline(options=PipelineOptions(beam_args)) as pipeline:
        build_pipeline(
            pipeline,
            args.input,
            args.output_dir,
            settings,
            args.games_per_chunk,
            args.records_per_shard,
            job_info,
        )


if __name__ == "__main__":
    logging.getLogger().setLevel(logging.WARNING)
    run()
