"""Reverb table definitions from an ml_collections config (``configs.data``).

Config fields (``config.replay``): ``table`` (name), ``max_size``,
``sampler`` (uniform | fifo | lifo | prioritized | heap_min | heap_max),
``priority_exponent`` (prioritized only), ``remover`` (fifo | lifo | uniform),
``max_times_sampled`` (0 = unlimited), ``rate_limiter`` with ``kind``
(min_size | sample_to_insert | queue), ``min_size_to_sample``,
``samples_per_insert``, ``error_buffer``; ``windows_per_item`` (G: each item
holds G windows, shapes [G, L, ...]; sampling B/G items per batch cuts Reverb's
per-item overhead, at the price of the G windows of an item always arriving
together); ``item_format`` (``columns``: Reverb-compressed, the default; ``raw``:
uncompressed bytes, ~3-4x the memory and about a third of Reverb's sampling CPU; see
``item_format``); plus ``config.windows.length``.
"""

from __future__ import annotations

import reverb

from beam_jobs import readers
from pipeline.replay import item_format


def make_selector(name: str, priority_exponent: float = 1.0):
    selectors = {
        "uniform": reverb.selectors.Uniform,
        "fifo": reverb.selectors.Fifo,
        "lifo": reverb.selectors.Lifo,
        "heap_min": lambda: reverb.selectors.MinHeap(),
        "heap_max": lambda: reverb.selectors.MaxHeap(),
        "prioritized": lambda: reverb.selectors.Prioritized(priority_exponent),
    }
    if name not in selectors:
        raise ValueError(f"unknown selector {name!r}; expected one of {sorted(selectors)}")
    return selectors[name]()


def make_rate_limiter(cfg):
    kind = cfg.kind
    if kind == "min_size":
        return reverb.rate_limiters.MinSize(cfg.min_size_to_sample)
    if kind == "sample_to_insert":
        return reverb.rate_limiters.SampleToInsertRatio(
            samples_per_insert=cfg.samples_per_insert,
            min_size_to_sample=cfg.min_size_to_sample,
            error_buffer=cfg.error_buffer,
        )
    if kind == "queue":
        return reverb.rate_limiters.Queue(cfg.min_size_to_sample)
    raise ValueError(f"unknown rate limiter {kind!r}; expected min_size, sample_to_insert, queue")


def make_window_table(config) -> reverb.Table:
    """The window table (item = G packed windows, ``readers.window_signature``)."""
    replay = config.replay
    return reverb.Table(
        name=replay.table,
        sampler=make_selector(replay.sampler, replay.priority_exponent),
        remover=make_selector(replay.remover),
        max_size=replay.max_size,
        rate_limiter=make_rate_limiter(replay.rate_limiter),
        max_times_sampled=replay.max_times_sampled,
        signature=item_format.table_signature(
            readers.window_signature(
                config.windows.length,
                packed=True,
                group=replay.windows_per_item,
                num_codebooks=config.windows.num_codebooks,
            ),
            replay.item_format,
        ),
    )


def signature(server_address: str, table: str) -> dict:
    """The signature of a running table; a clear error when the server lacks it."""
    info = reverb.Client(server_address).server_info()
    if table not in info:
        raise ValueError(
            f"table {table!r} is not on the Reverb server at {server_address}; "
            f"it has {sorted(info)}"
        )
    return info[table].signature


def windows_per_item(server_address: str, table: str) -> int:
    """G of a running window table, read from its signature."""
    return item_format.windows_per_item(signature(server_address, table))


def num_codebooks(server_address: str, table: str) -> int:
    """M of a running window table's ``codes`` (0 when its windows carry none)."""
    return item_format.num_codebooks(signature(server_address, table))


def start_server(config, port: int | None = None) -> reverb.Server:
    """A local Reverb server holding the window table; ``server.port`` tells where."""
    return reverb.Server([make_window_table(config)], port=port)
