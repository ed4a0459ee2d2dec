"""How a window table stores its items: Reverb-compressed columns or raw bytes.

An item holds G packed windows (``beam_jobs.readers.window_signature(group=G)``:
per key an array [G, L, ...]). ``config.replay.item_format`` picks how:

* ``columns`` (default): one tensor per key. Reverb compresses every chunk
  (snappy): ~2.5-3.5 KB of server memory per chess window (resident-set
  growth), and sampling pays the decompression (~0.8 ms of CPU per batch of
  256 windows on this project's 2-core machine).
* ``raw``: one byte string per key holding the same array in C order. Reverb
  stores strings uncompressed: ~7-12 KB per window (the packed window is
  6.7 KB), and Reverb's own sampling work drops to about a third
  (BENCHMARKS.md, "Chess data pipeline"). For learners that need more
  batches per second than the compressed table gives and have the memory.

A raw column's dtype and item shape live in its ``TensorSpec`` name,
``raw:<dtype>:<d0,d1,...>``, so a sampler needs nothing but the server's
signature. Reverb flattens a dict signature in sorted key order; ``layout``
returns the columns in that order.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import tensorflow as tf

FORMATS = ("columns", "raw")
_RAW_PREFIX = "raw"


@dataclasses.dataclass(frozen=True)
class Column:
    """One key of a window item: ``shape`` is the item's [G, L, ...]."""

    key: str
    dtype: np.dtype
    shape: tuple[int, ...]
    raw: bool


def check_format(item_format: str) -> str:
    if item_format not in FORMATS:
        raise ValueError(f"unknown replay item_format {item_format!r}; expected one of {FORMATS}")
    return item_format


def table_signature(columns_signature: dict, item_format: str) -> dict:
    """Table signature for ``item_format`` from the grouped window signature."""
    if check_format(item_format) == "columns":
        return dict(columns_signature)
    return {
        key: tf.TensorSpec(
            [],
            tf.string,
            name=f"{_RAW_PREFIX}:{np.dtype(spec.dtype.as_numpy_dtype).name}:"
            + ",".join(str(int(d)) for d in spec.shape),
        )
        for key, spec in columns_signature.items()
    }


def layout(signature: dict) -> tuple[Column, ...]:
    """The columns of a table signature (either format), in Reverb's flattening order."""
    columns = []
    for key in sorted(signature):
        spec = signature[key]
        if spec.dtype == tf.string:
            parts = (spec.name or "").split(":")
            if len(parts) != 3 or parts[0] != _RAW_PREFIX:
                raise ValueError(
                    f"column {key!r} is a string without a raw layout name "
                    f"('raw:<dtype>:<shape>'), got name {spec.name!r}"
                )
            shape = tuple(int(d) for d in parts[2].split(",") if d)
            columns.append(Column(key, np.dtype(parts[1]), shape, raw=True))
        else:
            shape = tuple(int(d) for d in spec.shape)
            columns.append(Column(key, np.dtype(spec.dtype.as_numpy_dtype), shape, raw=False))
    return tuple(columns)


def item_shape(signature: dict, key: str) -> tuple[int, ...]:
    """[G, L, ...] of ``key`` in an item of a table with ``signature``."""
    for column in layout(signature):
        if column.key == key:
            return column.shape
    raise KeyError(f"the table's items have no column {key!r}; they have {sorted(signature)}")


def windows_per_item(signature: dict) -> int:
    """G of a window table with ``signature``."""
    return item_shape(signature, "observation")[0]


def num_codebooks(signature: dict) -> int:
    """M of the ``codes`` column (0 when the table's windows carry none)."""
    return item_shape(signature, "codes")[-1] if "codes" in signature else 0


def encode_item(windows: dict, signature: dict) -> dict:
    """G packed windows (key -> array [G, L, ...]) -> one writer step for ``signature``."""
    step = {}
    for column in layout(signature):
        value = np.asarray(windows[column.key], dtype=column.dtype)
        if value.shape != column.shape:
            raise ValueError(
                f"window column {column.key!r} has shape {value.shape}, the table "
                f"expects {column.shape}"
            )
        step[column.key] = (
            np.array(np.ascontiguousarray(value).tobytes(), dtype=object) if column.raw else value
        )
    return step


def decode_batch(items: list[list[np.ndarray]], columns: tuple[Column, ...]) -> dict:
    """Sampled items (each its data tensors in ``columns`` order) -> packed batch.

    Returns key -> array [len(items) * G, L, ...].
    """
    batch = {}
    for j, column in enumerate(columns):
        if column.raw:
            blobs = [item[j].item() for item in items]
            size = int(np.prod(column.shape)) * column.dtype.itemsize
            wrong = [len(blob) for blob in blobs if len(blob) != size]
            if wrong:
                raise ValueError(
                    f"raw column {column.key!r}: an item holds {wrong[0]} bytes, "
                    f"its layout {column.dtype.name}{list(column.shape)} needs {size}"
                )
            parts = [np.frombuffer(b, column.dtype).reshape(column.shape) for b in blobs]
        else:
            parts = [item[j] for item in items]
        batch[column.key] = np.concatenate(parts)
    return batch
