"""Beam job: trajectory TFRecords -> the same trajectories with code sequences added.

Stage one's encoder labels every step of every trajectory with its discrete
code ``k_{t+1} = f_enc(s_t, a_t, s_{t+1})`` (``beam_jobs.schema``: ``codes``,
``num_codebooks``, ``codes_source``) for the transition-model stage. The encoder
is passed in as a picklable *labeller* with ``load()`` (restores the model once
per worker), ``label([(observations, actions, final_observation), ...]) ->
[codes int [T, M]]`` and the attributes ``num_codebooks`` and ``source``
(``learners.state_vqvae.encoding.CodeLabeller``; the command line is
``python -m pipeline.label_codes``). Shards are written as by the PGN job
(``beam_jobs.shard_writer``: per split, atomic finalisation, earlier output kept
if the job dies) plus ``DIR/labelling.json``: trajectories and steps per split,
code counts and perplexity per codebook, the labeller's source.
"""

from __future__ import annotations

import json
import logging

import apache_beam as beam
import numpy as np
from apache_beam.io.filesystems import FileSystems

from beam_jobs import schema, shard_writer


def match_record_paths(patterns: list[str]) -> list[str]:
    """Sorted shard paths of all ``patterns``; raises naming a pattern that matches none."""
    paths = set()
    for pattern in patterns:
        found = [m.path for m in FileSystems.match([pattern])[0].metadata_list]
        if not found:
            raise FileNotFoundError(f"--records {pattern!r} matches no files")
        paths.update(found)
    return sorted(paths)


def read_shard(path: str):
    """Serialized records of one TFRecord shard (GZIP, as every writer here)."""
    import tensorflow as tf

    dataset = tf.data.TFRecordDataset(path, compression_type=schema.COMPRESSION)
    try:
        yield from dataset.as_numpy_iterator()
    except tf.errors.DataLossError as e:
        raise OSError(f"corrupt or truncated shard {path}: {e}") from e


class LabelRecords(beam.DoFn):
    """[serialized] -> (split, labelled serialized) + per-batch summaries."""

    SUMMARY = "summary"

    def __init__(self, labeller):
        self._labeller = labeller

    def setup(self):
        self._labeller.load()

    def process(self, records: list[bytes]):
        import dataclasses

        trajs = [schema.deserialize(r) for r in records]
        codes = self._labeller.label(
            [(t.observations, t.actions, t.final_observation) for t in trajs]
        )
        m = self._labeller.num_codebooks
        stacked = np.concatenate(codes).reshape(-1, m) if codes else np.zeros((0, m), np.int64)
        width = int(stacked.max()) + 1 if stacked.size else 1
        counts = np.stack([np.bincount(stacked[:, j], minlength=width) for j in range(m)])
        steps = {split: 0 for split in schema.SPLITS}
        trajectories = {split: 0 for split in schema.SPLITS}
        for traj, c in zip(trajs, codes, strict=True):
            labelled = dataclasses.replace(
                traj, codes=c.astype("<i2"), codes_source=self._labeller.source
            )
            split = traj.meta.split
            steps[split] += traj.num_steps
            trajectories[split] += 1
            yield split, schema.serialize(labelled)
        yield beam.pvalue.TaggedOutput(
            self.SUMMARY, {"steps": steps, "trajectories": trajectories, "counts": counts}
        )


class SummaryFn(beam.CombineFn):
    """Sums the per-batch summaries of ``LabelRecords``."""

    def create_accumulator(self):
        return {"steps": {}, "trajectories": {}, "counts": None}

    def add_input(self, acc, s):
        return self.merge_accumulators([acc, s])

    def merge_accumulators(self, accs):
        out = self.create_accumulator()
        for a in accs:
            for key in ("steps", "trajectories"):
                for split, v in a[key].items():
                    out[key][split] = out[key].get(split, 0) + v
            c = a["counts"]
            if c is None:
                continue
            if out["counts"] is None:
                out["counts"] = c.copy()
            else:
                width = max(out["counts"].shape[1], c.shape[1])
                merged = np.zeros((c.shape[0], width), np.int64)
                merged[:, : out["counts"].shape[1]] += out["counts"]
                merged[:, : c.shape[1]] += c
                out["counts"] = merged
        return out

    def extract_output(self, acc):
        return acc


def summary_json(summary: dict, source: str, inputs: list[str], shards: dict) -> dict:
    counts = summary["counts"]
    per_codebook = []
    for row in counts if counts is not None else []:
        p = row[row > 0] / max(row.sum(), 1)
        per_codebook.append(
            {
                "codes_used": int((row > 0).sum()),
                "perplexity": float(np.exp(-(p * np.log(p)).sum())) if p.size else 0.0,
                "counts": [int(x) for x in row],
            }
        )
    return {
        "labeller": source,
        "inputs": inputs,
        "trajectories": summary["trajectories"],
        "steps": summary["steps"],
        "codebooks": per_codebook,
        "shards": shards,
    }


def write_summary(summary: dict, output_dir: str, source: str, inputs: list[str], shards) -> None:
    path = f"{output_dir}/labelling.json"
    with FileSystems.create(path) as f:
        f.write(json.dumps(summary_json(summary, source, inputs, shards), indent=1).encode())
    logging.info("wrote %s", path)


def build_pipeline(
    pipeline: beam.Pipeline,
    inputs: list[str],
    output_dir: str,
    labeller,
    source: str,
    records_per_batch: int = 256,
    records_per_shard: int = 20_000,
) -> None:
    """Adds the labelling job to ``pipeline`` (shards + labelling.json)."""
    paths = match_record_paths(inputs)
    batches = (
        pipeline
        | "Shards" >> beam.Create(paths)
        | "SpreadShards" >> beam.Reshuffle()
        | "Read" >> beam.FlatMap(read_shard)
        | "Batch" >> beam.BatchElements(min_batch_size=1, max_batch_size=records_per_batch)
    )
    results = batches | "Label" >> beam.ParDo(LabelRecords(labeller)).with_outputs(
        LabelRecords.SUMMARY, main="records"
    )
    shards = beam.pvalue.AsDict(
        shard_writer.write_shards(results.records, output_dir, records_per_shard)
    )
    _ = (
        results[LabelRecords.SUMMARY]
        | "Summary" >> beam.CombineGlobally(SummaryFn())
        | "WriteSummary" >> beam.Map(write_summary, output_dir, source, inputs, shards)
    )
