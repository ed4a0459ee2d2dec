"""Beam job: maze episode files (npz) -> sharded TFRecord episodes + stats.json.

Usage::

  python -m beam_jobs.maze_to_tfrecord --input 'episodes/*.npz' [--input ...] \\
      --output_dir DIR [--test_fraction 0.1 | --test_seeds 1,2,3] [--num_shards 4] \\
      [--overwrite] [Beam pipeline options]

Unknown flags are Beam pipeline options and pass through unchanged (as in
``beam_jobs.pgn_to_tfrecord``). Output layout::

  DIR/train/episodes-SSSSS-of-NNNNN.tfrecord.gz   (schema: beam_jobs.maze_schema)
  DIR/test/episodes-SSSSS-of-NNNNN.tfrecord.gz
  DIR/stats.json

Input files follow the collector's contract: compressed npz named
``episode-{seed:010d}-{episode_index:06d}.npz`` with the keys
``maze_schema.EPISODE_KEYS`` (frames uint8 [T+1, S, S, 3], actions int64 [T],
rewards float32 [T], positions float64 [T+1, 2], seed, episode_index,
learner_step int64 scalars, policy str scalar). The split is by env seed, so no
maze layout is in both splits. A file that cannot be read or breaks the
contract (also a name that disagrees with the seed / index inside) is skipped
and listed in ``stats.json`` with its path and reason; it never stops the job.
Hidden files (base name starting with ``.``, e.g. the collector's
``.tmp-episode-*.npz`` being written) are ignored and counted. Each non-empty
split gets exactly ``--num_shards`` files (an episode's shard is a hash of its
seed and index; a shard may be empty). Shards are written to
``DIR/SPLIT/.tmp-<job>/`` and renamed, replacing an earlier run's shards of both
splits, only when every shard is written.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import hashlib
import io
import json
import logging
import posixpath
import re
import sys
import uuid

import apache_beam as beam
import numpy as np
from apache_beam.io.filesystems import FileSystems
from apache_beam.options.pipeline_options import PipelineOptions

from beam_jobs import maze_schema, shard_writer

MAX_LISTED_SKIPS = 200
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
_FILE_NAME = re.compile(r"^episode-(\d{10})-(\d{6})\.npz$")


def _unit_hash(text: str) -> float:
    """Stable hash of ``text`` in [0, 1) (same on every machine and run)."""
    digest = hashlib.sha256(text.encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


@dataclasses.dataclass(frozen=True)
class SeedSplit:
    """Train/test assignment by env seed: an explicit list, else a hash fraction."""

    test_fraction: float = 0.1
    test_seeds: tuple[int, ...] | None = None

    def __post_init__(self):
        if not 0.0 <= self.test_fraction <= 1.0:
            raise ValueError(f"test_fraction must be in [0, 1], got {self.test_fraction}")

    def split_of(self, seed: int) -> str:
        """``train`` or ``test``."""
        if self.test_seeds is not None:
            return "test" if int(seed) in self.test_seeds else "train"
        return "test" if _unit_hash(f"maze-split:{int(seed)}") < self.test_fraction else "train"


@dataclasses.dataclass(frozen=True)
class Kept:
    split: str
    seed: int
    steps: int
    episode_return: float
    learner_step: int


@dataclasses.dataclass(frozen=True)
class Skipped:
    path: str
    reason: str  # unreadable | missing_key | bad_episode
    detail: str


def load_episode_file(path: str) -> dict:
    """Reads one episode npz (any Beam filesystem) into a dict of its
    ``maze_schema.EPISODE_KEYS``; raises ``maze_schema.MissingKeyError`` for a
    missing key, ``EpisodeFormatError`` for a non-scalar scalar or a contract
    file name that disagrees with the seed / episode_index inside, other
    exceptions when the file is not a readable npz.

    Private loader written to the collector's contract before
    ``envs/maze/episode_files.py`` existed; unlike its ``load_episode`` it reads
    through Beam's ``FileSystems`` (gs://, hdfs://, ...) and leaves dtype and
    shape checks to ``maze_schema.check_episode``.
    """
    with FileSystems.open(path, compression_type="uncompressed") as f:
        data = f.read()
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        missing = [k for k in maze_schema.EPISODE_KEYS if k not in npz.files]
        if missing:
            raise maze_schema.MissingKeyError(f"missing key(s) {missing}")
        episode = {k: npz[k] for k in maze_schema.EPISODE_KEYS}
    for key in maze_schema.SCALAR_KEYS:
        if episode[key].shape != ():
            raise maze_schema.EpisodeFormatError(
                f"{key} must be a scalar, got {episode[key].shape}"
            )
        episode[key] = episode[key].item()
    try:
        for key in ("seed", "episode_index", "learner_step"):
            episode[key] = int(episode[key])
    except (TypeError, ValueError) as e:
        raise maze_schema.EpisodeFormatError(f"{key} must be an integer: {e}") from e
    match = _FILE_NAME.match(posixpath.basename(path.replace("\\", "/")))
    named = match and (int(match.group(1)), int(match.group(2)))
    if named and named != (episode["seed"], episode["episode_index"]):
        raise maze_schema.EpisodeFormatError(
            f"name says (seed, episode_index)={named}, contents say "
            f"({episode['seed']}, {episode['episode_index']})"
        )
    return episode


class ReadEpisode(beam.DoFn):
    """path -> ((split, shard), record) main output and a Kept/Skipped summary."""

    SUMMARY = "summary"

    def __init__(self, rule: SeedSplit, num_shards: int):
        self._rule = rule
        self._num_shards = num_shards

    def process(self, path: str):
        try:
            episode = load_episode_file(path)
        except maze_schema.EpisodeFormatError as e:
            reason = "missing_key" if isinstance(e, maze_schema.MissingKeyError) else "bad_episode"
            yield beam.pvalue.TaggedOutput(self.SUMMARY, Skipped(path, reason, str(e)))
            return
        except Exception as e:  # any unreadable file is skipped, never fatal
            detail = f"{type(e).__name__}: {e}"
            yield beam.pvalue.TaggedOutput(self.SUMMARY, Skipped(path, "unreadable", detail))
            return
        try:
            split = self._rule.split_of(episode["seed"])
            record = maze_schema.encode_episode({**episode, "split": split, "source": path})
        except Exception as e:  # contract broken (shapes, dtypes, scalar types)
            detail = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
            yield beam.pvalue.TaggedOutput(self.SUMMARY, Skipped(path, "bad_episode", detail))
            return
        key = f"{episode['seed']}/{episode['episode_index']}"
        shard = int(_unit_hash(f"maze-shard:{key}") * self._num_shards)
        yield (split, shard), record
        summary = Kept(
            split,
            int(episode["seed"]),
            len(episode["actions"]),
            float(np.sum(episode["rewards"], dtype=np.float64)),
            int(episode["learner_step"]),
        )
        yield beam.pvalue.TaggedOutput(self.SUMMARY, summary)


def write_shard(item, output_dir: str, job_token: str) -> tuple[str, int, str, int]:
    """((split, shard), records) -> (split, shard, temp_path, count)."""
    import tensorflow as tf

    (split, shard), records = item
    folder = shard_writer.temp_dir(output_dir, split, job_token)
    tf.io.gfile.makedirs(folder)
    path = f"{folder}/{shard:05d}-{uuid.uuid4().hex}{maze_schema.RECORD_SUFFIX}"
    count = 0
    options = tf.io.TFRecordOptions(compression_type=maze_schema.COMPRESSION)
    with tf.io.TFRecordWriter(path, options) as writer:
        for record in records:
            writer.write(record)
            count += 1
    return split, shard, path, count


def finalize_shards(written, output_dir: str, job_token: str, num_shards: int) -> dict:
    """Renames the temp shards of every split to their final names (empty files
    for shards without episodes), after deleting an earlier run's shards of both
    splits; returns split -> [{path, records}]."""
    import tensorflow as tf

    by_split = {split: {} for split in maze_schema.SPLITS}
    for split, shard, path, count in written:
        by_split[split][shard] = (path, count)
    result = {}
    for split, shards in by_split.items():
        for old in tf.io.gfile.glob(maze_schema.shard_pattern(output_dir, split)):
            tf.io.gfile.remove(old)  # shards of an earlier run (--overwrite)
        if not shards:
            result[split] = []
            continue
        result[split] = []
        for index in range(num_shards):
            final = maze_schema.shard_name(output_dir, split, index, num_shards)
            path, count = shards.get(index, (None, 0))
            if path is None:
                options = tf.io.TFRecordOptions(compression_type=maze_schema.COMPRESSION)
                tf.io.TFRecordWriter(final, options).close()
            else:
                tf.io.gfile.rename(path, final, overwrite=True)
            result[split].append({"path": final, "records": count})
        folder = shard_writer.temp_dir(output_dir, split, job_token)
        if tf.io.gfile.exists(folder):
            tf.io.gfile.rmtree(folder)
    return result


def _new_acc() -> dict:
    return {"read": 0, "skipped": [], "splits": {}, "returns": [], "learner_steps": []}


class StatsFn(beam.CombineFn):
    """Combines Kept / Skipped summaries into the ``stats.json`` dict."""

    def create_accumulator(self):
        return _new_acc()

    def add_input(self, acc, summary):
        acc["read"] += 1
        if isinstance(summary, Skipped):
            acc["skipped"].append((summary.path, summary.reason, summary.detail))
            return acc
        entry = acc["splits"].setdefault(summary.split, {"episodes": 0, "steps": 0, "seeds": set()})
        entry["episodes"] += 1
        entry["steps"] += summary.steps
        entry["seeds"].add(summary.seed)
        acc["returns"].append(summary.episode_return)
        acc["learner_steps"].append(summary.learner_step)
        return acc

    def merge_accumulators(self, accumulators):
        out = _new_acc()
        for acc in accumulators:
            out["read"] += acc["read"]
            out["skipped"] += acc["skipped"]
            for split, entry in acc["splits"].items():
                target = out["splits"].setdefault(
                    split, {"episodes": 0, "steps": 0, "seeds": set()}
                )
                target["episodes"] += entry["episodes"]
                target["steps"] += entry["steps"]
                target["seeds"] |= entry["seeds"]
            out["returns"] += acc["returns"]
            out["learner_steps"] += acc["learner_steps"]
        return out

    def extract_output(self, acc):
        return summarize(acc)


def summarize(acc: dict) -> dict:
    """JSON-ready statistics (see ``beam_jobs/README.md``) from an accumulator."""
    skipped = sorted(acc["skipped"])
    splits = {}
    for split in maze_schema.SPLITS:
        entry = acc["splits"].get(split, {"episodes": 0, "steps": 0, "seeds": set()})
        splits[split] = {
            "episodes": entry["episodes"],
            "steps": entry["steps"],
            "num_seeds": len(entry["seeds"]),
            "seeds": sorted(entry["seeds"]),
        }
    returns = np.asarray(acc["returns"], np.float64)
    episode_return = {}
    if returns.size:
        episode_return = {"mean": float(returns.mean()), "min": float(returns.min())}
        for q in QUANTILES:
            episode_return[f"p{round(q * 100)}"] = float(np.quantile(returns, q))
        episode_return["max"] = float(returns.max())
    steps = acc["learner_steps"]
    return {
        "files_read": acc["read"],
        "episodes": sum(s["episodes"] for s in splits.values()),
        "steps": sum(s["steps"] for s in splits.values()),
        "files_skipped": len(skipped),
        "skipped": dict(sorted(collections.Counter(r for _, r, _ in skipped).items())),
        "skipped_files": [
            {"path": p, "reason": r, "detail": d} for p, r, d in skipped[:MAX_LISTED_SKIPS]
        ],
        "splits": splits,
        "episode_return": episode_return,
        "learner_step": {"min": min(steps), "max": max(steps)} if steps else {},
    }


def write_stats(stats: dict, shards: dict, output_dir: str, job_info: dict) -> None:
    stats = {**stats, "shards": shards, **job_info}
    with FileSystems.create(f"{output_dir.rstrip('/')}/stats.json") as f:
        f.write(json.dumps(stats, indent=1).encode("utf-8"))


def match_paths(pattern: str) -> list[str]:
    """Sorted paths matching ``pattern``; raises if there are none."""
    paths = sorted(m.path for m in FileSystems.match([pattern])[0].metadata_list)
    if not paths:
        raise FileNotFoundError(f"--input {pattern!r} matches no files")
    return paths


def build_pipeline(
    pipeline: beam.Pipeline,
    inputs: list[str],
    output_dir: str,
    rule: SeedSplit,
    num_shards: int = 4,
    job_info: dict | None = None,
) -> None:
    """Adds the whole job to ``pipeline`` (shards of both splits, stats.json)."""
    matched = sorted({p for pattern in inputs for p in match_paths(pattern)})
    paths = [p for p in matched if not posixpath.basename(p.replace("\\", "/")).startswith(".")]
    job_info = {**(job_info or {}), "hidden_files_ignored": len(matched) - len(paths)}
    token = uuid.uuid4().hex[:12]
    results = (
        pipeline
        | "Paths" >> beam.Create(paths)
        | "SpreadFiles" >> beam.Reshuffle()
        | "ReadEpisodes"
        >> beam.ParDo(ReadEpisode(rule, num_shards)).with_outputs(
            ReadEpisode.SUMMARY, main="records"
        )
    )
    shards = (
        results.records
        | "GroupByShard" >> beam.GroupByKey()
        | "WriteShards" >> beam.Map(write_shard, output_dir, token)
        | "AllShards" >> beam.combiners.ToList()
        | "Finalize" >> beam.Map(finalize_shards, output_dir, token, num_shards)
    )
    _ = (
        results[ReadEpisode.SUMMARY]
        | "Stats" >> beam.CombineGlobally(StatsFn())
        | "WriteStats"
        >> beam.Map(write_stats, beam.pvalue.AsSingleton(shards), output_dir, job_info)
    )


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", action="append", required=True, help="npz glob (repeatable)")
    parser.add_argument("--output_dir", required=True)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--test_fraction", type=float, default=0.1, help="by hash of the env seed")
    group.add_argument("--test_seeds", default=None, help="comma-separated env seeds for test")
    parser.add_argument("--num_shards", type=int, default=4, help="files per split")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty DIR; old shards are replaced at the end of a successful run",
    )
    return parser.parse_known_args(argv)


def _prepare_output(output_dir: str, overwrite: bool) -> None:
    import tensorflow as tf

    if tf.io.gfile.isdir(output_dir) and tf.io.gfile.listdir(output_dir) and not overwrite:
        raise FileExistsError(
            f"{output_dir} is not empty; pass --overwrite to replace its shards and stats.json"
        )


def run(argv: list[str] | None = None) -> None:
    args, beam_args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.num_shards < 1:
        raise ValueError(f"--num_shards must be >= 1, got {args.num_shards}")
    test_seeds = None
    if args.test_seeds is not None:
        test_seeds = tuple(sorted({int(s) for s in args.test_seeds.split(",") if s.strip()}))
    rule = SeedSplit(args.test_fraction, test_seeds)
    _prepare_output(args.output_dir, args.overwrite)
    job_info = {
        "job": {
            "inputs": args.input,
            "test_fraction": None if test_seeds is not None else args.test_fraction,
            "test_seeds": list(test_seeds) if test_seeds is not None else None,
            "num_shards": args.num_shards,
            "schema_version": maze_schema.SCHEMA_VERSION,
        }
    }
    with beam.Pipeline(options=PipelineOptions(beam_args)) as pipeline:
        build_pipeline(pipeline, args.input, args.output_dir, rule, args.num_shards, job_info)


if __name__ == "__main__":
    logging.getLogger().setLevel(logging.WARNING)
    run()
