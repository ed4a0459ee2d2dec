"""Writing (split, record) pairs to sharded, GZIP-compressed TFRecord files.

Beam's own ``WriteToTFRecord`` needs a crc32c package that this environment
lacks, so records are written with ``tf.io.TFRecordWriter`` (any filesystem TF
supports: local, gs://, hdfs://, s3 via tensorflow-io):

1. ``WriteBundleShards`` writes each bundle's records to temporary files under
   ``DIR/SPLIT/.tmp-<job>/`` (rolling over every ``records_per_shard``) and
   emits ``(split, (temp_path, num_records))``.
2. ``finalize_split`` renames the temp files of a split, in sorted order, to
   ``DIR/SPLIT/trajectories-SSSSS-of-NNNNN.tfrecord.gz`` and removes the temp
   folder, after deleting the split's shards of an earlier run. Files of
   failed, retried bundles are never listed, so they vanish with the folder.
   If the job dies, existing final shards are untouched (an earlier run's
   dataset stays valid); only the temp folder is left behind.
"""

from __future__ import annotations

import uuid

import apache_beam as beam
from apache_beam.transforms.window import GlobalWindow
from apache_beam.utils.windowed_value import WindowedValue

from beam_jobs import schema


def temp_dir(output_dir: str, split: str, job_token: str) -> str:
    return f"{output_dir}/{split}/.tmp-{job_token}"


class WriteBundleShards(beam.DoFn):
    """(split, serialized) -> per-bundle temp shard files (emitted at bundle end)."""

    def __init__(self, output_dir: str, job_token: str, records_per_shard: int = 20_000):
        self._output_dir = output_dir
        self._token = job_token
        self._records_per_shard = records_per_shard

    def start_bundle(self):
        self._writers = {}  # split -> [writer, path, count]
        self._done = []

    def _roll(self, split: str):
        import tensorflow as tf

        entry = self._writers.pop(split, None)
        if entry is not None:
            entry[0].close()
            self._done.append((split, (entry[1], entry[2])))
        folder = temp_dir(self._output_dir, split, self._token)
        tf.io.gfile.makedirs(folder)
        path = f"{folder}/{uuid.uuid4().hex}{schema.RECORD_SUFFIX}"
        options = tf.io.TFRecordOptions(compression_type=schema.COMPRESSION)
        self._writers[split] = [tf.io.TFRecordWriter(path, options), path, 0]

    def process(self, element):
        split, record = element
        entry = self._writers.get(split)
        if entry is None or entry[2] >= self._records_per_shard:
            self._roll(split)
            entry = self._writers[split]
        entry[0].write(record)
        entry[2] += 1

    def finish_bundle(self):
        for entry_split in list(self._writers):
            entry = self._writers.pop(entry_split)
            entry[0].close()
            self._done.append((entry_split, (entry[1], entry[2])))
        for item in self._done:
            yield WindowedValue(item, GlobalWindow().max_timestamp(), [GlobalWindow()])
        self._done = []


def finalize_split(item, output_dir: str, job_token: str) -> tuple[str, list[dict]]:
    """(split, [(temp_path, count)]) -> (split, [shard dicts]) after renaming."""
    import tensorflow as tf

    split, files = item
    files = sorted(files)
    total = len(files)
    for old in tf.io.gfile.glob(schema.shard_pattern(output_dir, split)):
        tf.io.gfile.remove(old)  # shards of an earlier run (--overwrite)
    shards = []
    for i, (path, count) in enumerate(files):
        final = f"{output_dir}/{split}/trajectories-{i:05d}-of-{total:05d}{schema.RECORD_SUFFIX}"
        tf.io.gfile.rename(path, final, overwrite=True)
        shards.append({"path": final, "records": count})
    folder = temp_dir(output_dir, split, job_token)
    if tf.io.gfile.exists(folder):
        tf.io.gfile.rmtree(folder)
    return split, shards


def write_shards(records, output_dir: str, records_per_shard: int = 20_000):
    """Composite step: returns a PCollection of (split, [shard dicts])."""
    token = uuid.uuid4().hex[:12]
    return (
        records
        | "WriteBundleShards" >> beam.ParDo(WriteBundleShards(output_dir, token, records_per_shard))
        | "GroupShardsBySplit" >> beam.GroupByKey()
        | "FinalizeShards" >> beam.Map(finalize_split, output_dir, token)
    )
