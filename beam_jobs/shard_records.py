"""TFRecord shards read past truncated or corrupt files.

``tolerant_records(files, compression, corrupt)`` reads the serialized records
(tf.string []) of each shard in order, like ``tf.data.TFRecordDataset``, but a
shard that cannot be read to its end (truncated mid-record, garbage bytes, not
gzip at all) ends at its first bad record: ``corrupt`` (a ``CorruptShards``)
logs a warning naming the file, the records read before the bad one and the
error, and the reading goes on with the other shards. The records before the
bad one are kept (read again on every pass over the shard; the warning is
logged once). When every shard of the dataset has failed before its first
record, the next shard it opens raises ``ValueError`` naming them (a repeated
dataset of unreadable shards would otherwise spin without yielding).
"""

from __future__ import annotations

import logging
import threading

import tensorflow as tf

log = logging.getLogger(__name__)

_CHUNK = 64  # records per generator step (amortises the Python call per element)


class CorruptShards:
    """The shards found truncated or corrupt: path -> (records read before, error).

    ``who`` names the reader in the warnings (e.g. ``feeder 0``). Shared by the
    reading threads of one dataset (and safe to share across datasets).
    """

    def __init__(self, who: str = "reader"):
        self.who = who
        self.shards: dict[str, tuple[int, str]] = {}
        self._lock = threading.Lock()

    def report(self, path: str, records: int, error: BaseException) -> None:
        """Records that ``path`` failed after ``records`` good records (warns once)."""
        message = getattr(error, "message", None) or str(error)
        with self._lock:
            first = path not in self.shards
            self.shards[path] = (records, message)
        if first:
            log.warning(
                "%s: TFRecord shard %s is truncated or corrupt after %d records (%s); "
                "skipping the rest of it, going on with the other shards",
                self.who,
                path,
                records,
                message,
            )

    def unreadable(self, paths: list[str]) -> bool:
        """Whether every one of ``paths`` failed before its first record."""
        with self._lock:
            return all(self.shards.get(p, (1, ""))[0] == 0 for p in paths)


def _shard_reader(paths: list[str], compression: str, corrupt: CorruptShards):
    options = tf.io.TFRecordOptions(compression_type=compression)

    def read(path: bytes):
        path = path.decode()
        if corrupt.unreadable(paths):
            raise ValueError(
                f"{corrupt.who}: none of the {len(paths)} TFRecord shards can be read: "
                + "; ".join(f"{p}: {corrupt.shards[p][1]}" for p in paths)
            )
        if corrupt.shards.get(path, (1, ""))[0] == 0:
            return  # known to fail at its first record
        count, chunk = 0, []
        try:
            for record in tf.compat.v1.io.tf_record_iterator(path, options):
                chunk.append(record)
                if len(chunk) == _CHUNK:
                    yield chunk
                    count, chunk = count + len(chunk), []
        except tf.errors.DataLossError as e:
            corrupt.report(path, count + len(chunk), e)
        if chunk:
            yield chunk

    return read


def tolerant_records(
    files: tf.data.Dataset,
    paths: list[str],
    compression: str,
    corrupt: CorruptShards,
    cycle_length: int,
    deterministic: bool,
) -> tf.data.Dataset:
    """Records (tf.string []) of the shards in ``files`` (a dataset of ``paths``).

    ``files`` may be shuffled or repeated; ``paths`` lists the shards it holds
    (to tell when none can be read). Shards are interleaved ``cycle_length`` at
    a time, one record of each in turn, as ``readers.trajectory_dataset`` does.
    """
    read = _shard_reader(list(paths), compression, corrupt)
    spec = tf.TensorSpec([None], tf.string)  # up to _CHUNK records per Python call
    return files.interleave(
        lambda f: tf.data.Dataset.from_generator(read, args=(f,), output_signature=spec).unbatch(),
        cycle_length=cycle_length,
        num_parallel_calls=tf.data.AUTOTUNE,
        deterministic=deterministic,
    )
