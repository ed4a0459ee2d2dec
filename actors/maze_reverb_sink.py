"""Maze episodes into a Reverb queue: the actor side (``ReverbEpisodeSink``).

Parallel actors (``actors.maze_collection.MazeCollector`` processes, each with its
own env seeds) put every finished episode as ONE item into a queue table; one
drain process (``pipeline.replay.maze_episodes.drain_episodes``) takes the items
out and writes the usual ``envs.maze.episode_files`` npz files, which the Beam job
``beam_jobs/maze_to_tfrecord.py`` reads unchanged.

Item (``ITEM_SPEC``; T steps, S image side), one step of one trajectory column
per field, so the ``EpisodeRecord`` is rebuilt exactly by ``item_to_record``:

  frames:        uint8 [T+1, S, S, 3]
  actions:       int64 [T]
  rewards:       float32 [T]
  positions:     float64 [T+1, 2]
  seed, episode_index, learner_step: int64 []
  policy:        string [] (UTF-8 bytes)

The table is a queue (FIFO sampler and remover, ``max_times_sampled=1`` and a
``Queue`` rate limiter, see ``pipeline.replay.maze_episodes.make_episode_table``):
when it holds ``max_size`` episodes a ``write`` blocks until the drain makes
room; nothing is ever evicted.

Index contract (``ReverbEpisodeSink.next_index``): indices are unique per seed
across restarts provided (1) each seed is played by one actor at a time
(parallel actors use disjoint seed ranges, e.g. ``env_base_seed``), and (2) the
actor keeps its ``index_dir`` between restarts or sees the drain's output
directory ``episodes_dir`` (best both). ``next_index(seed)`` is one past the
highest index of ``seed`` found in (a) ``index_dir``, a ledger in which an
index is reserved (fsynced) before its episode is sent, so it also covers
episodes still queued in Reverb or lost in flight (those leave a gap, never a
duplicate); (b) the npz files in ``episodes_dir``; (c) this sink's own writes.
With neither (a) nor (b) surviving a restart, numbering restarts at 0 and the
drain refuses the clash (``FileExistsError``) instead of overwriting.

Only this module's ``ReverbEpisodeSink`` and ``table_info`` need Reverb (imported
lazily); ``record_to_item``, ``item_to_record`` and ``IndexLedger`` are numpy only.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from envs.maze import episode_files as ef

# Field -> (numpy dtype, shape; None = varies per episode). ``object`` = string.
ITEM_SPEC: dict[str, tuple[Any, tuple[int | None, ...]]] = {
    "frames": (np.uint8, (None, None, None, 3)),
    "actions": (np.int64, (None,)),
    "rewards": (np.float32, (None,)),
    "positions": (np.float64, (None, 2)),
    "seed": (np.int64, ()),
    "episode_index": (np.int64, ()),
    "learner_step": (np.int64, ()),
    "policy": (object, ()),
}


def record_to_item(record: ef.EpisodeRecord) -> dict[str, np.ndarray]:
    """The Reverb item of ``record`` (validated against the episode-file contract)."""
    arrays = record.arrays()
    name = ef.episode_filename(record.seed, record.episode_index)
    ef._validate(arrays, f"{name} (Reverb item)")  # same checks as write_episode
    arrays["policy"] = np.array(str(record.policy).encode("utf-8"), dtype=object)
    return arrays


def item_to_record(item: Mapping[str, Any]) -> ef.EpisodeRecord:
    """Inverse of ``record_to_item`` (``item``: one sample's data, as numpy)."""
    missing = [k for k in ITEM_SPEC if k not in item]
    if missing:
        raise ValueError(f"Reverb episode item misses field(s) {missing}")
    policy = np.asarray(item["policy"]).item()
    if isinstance(policy, bytes):
        policy = policy.decode("utf-8")
    return ef.EpisodeRecord(
        frames=np.asarray(item["frames"], np.uint8),
        actions=np.asarray(item["actions"], np.int64),
        rewards=np.asarray(item["rewards"], np.float32),
        positions=np.asarray(item["positions"], np.float64),
        seed=int(np.asarray(item["seed"])),
        episode_index=int(np.asarray(item["episode_index"])),
        learner_step=int(np.asarray(item["learner_step"])),
        policy=str(policy),
    )


class IndexLedger:
    """Next episode index per seed, one small file per seed under ``directory``
    (``next-{seed:010d}``, replaced atomically and fsynced)."""

    def __init__(self, directory: str):
        self.directory = directory
        os.makedirs(directory, exist_ok=True)

    def _path(self, seed: int) -> str:
        return os.path.join(self.directory, f"next-{int(seed):010d}")

    def next_index(self, seed: int) -> int:
        try:
            with open(self._path(seed)) as f:
                text = f.read().strip()
        except FileNotFoundError:
            return 0
        try:
            return int(text)
        except ValueError as e:
            raise ValueError(f"episode index ledger {self._path(seed)} is corrupt: {text!r}") from e

    def reserve(self, seed: int, index: int) -> None:
        """Records that ``index`` of ``seed`` is taken (next index >= index + 1)."""
        if index + 1 <= self.next_index(seed):
            return
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".tmp-next-")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(f"{int(index) + 1}\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self._path(seed))
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise


def table_info(client, server_address: str, table: str, timeout_s: float = 10.0):
    """``reverb.TableInfo`` of ``table``; clear errors for a bad address or table.

    Raises ``ConnectionError`` naming ``server_address`` when no server answers
    within ``timeout_s`` and ``ValueError`` when it has no table ``table``.
    """
    import reverb

    try:
        infos = client.server_info(timeout=max(1, int(np.ceil(timeout_s))))
    except (reverb.errors.DeadlineExceededError, RuntimeError) as e:
        raise ConnectionError(
            f"no Reverb server answered at {server_address!r} within {timeout_s:g} s "
            f"(start one with `python -m pipeline.replay.maze_episodes --port PORT ...`): {e}"
        ) from e
    if table not in infos:
        raise ValueError(
            f"Reverb server at {server_address!r} has no table {table!r} (tables: {sorted(infos)})"
        )
    return infos[table]


class ReverbEpisodeSink:
    """``EpisodeSink`` putting each episode as one item into a Reverb queue table.

    Args:
      server_address: ``host:port`` of the Reverb server.
      table: the episode table (``pipeline.replay.maze_episodes``).
      episodes_dir: the drain's output directory, consulted by ``next_index``
        when this machine sees it (absent is fine).
      index_dir: the index ledger (see module docstring); None keeps the counter
        in memory only.
      timeout_s: how long ``write`` waits while the table is full before raising
        ``TimeoutError``; None waits as long as it takes (logging a warning every
        ``warn_every_s``). The episode of a timed-out write stays queued in this
        sink (``pending``) and goes in once there is room; ``flush``/``close``
        wait for it. Nothing is dropped, but a process that exits loses it.
      connect_timeout_s: how long the constructor waits for the server.
    """

    def __init__(
        self,
        server_address: str,
        table: str,
        episodes_dir: str | None = None,
        index_dir: str | None = None,
        timeout_s: float | None = None,
        connect_timeout_s: float = 10.0,
        warn_every_s: float = 60.0,
    ):
        import reverb

        self.server_address = server_address
        self.table = table
        self.episodes_dir = episodes_dir
        self.timeout_s = timeout_s
        self._warn_every_s = warn_every_s
        self._client = reverb.Client(server_address)
        info = table_info(self._client, server_address, table, connect_timeout_s)
        self.max_size = int(info.max_size)
        self._ledger = IndexLedger(index_dir) if index_dir else None
        self._next: dict[int, int] = {}
        self._dir_indices: dict[int, list[int]] | None = None
        self._pending: list = []  # (writer, file name) not yet confirmed by the server
        self.written = 0  # items the server confirmed

    def next_index(self, seed: int) -> int:
        seed = int(seed)
        if seed not in self._next:
            if self._dir_indices is None:
                self._dir_indices = ef.episode_indices(self.episodes_dir or "")
            on_disk = self._dir_indices.get(seed, [])
            candidates = [on_disk[-1] + 1 if on_disk else 0]
            if self._ledger is not None:
                candidates.append(self._ledger.next_index(seed))
            self._next[seed] = max(candidates)
        return self._next[seed]

    def write(self, record: ef.EpisodeRecord) -> str:
        """Sends ``record``; returns its file name once the table holds it.

        Raises ``ValueError`` (nothing sent) if its index is below
        ``next_index(seed)``, i.e. already used, and ``TimeoutError`` if the table
        stays full past ``timeout_s``: the episode was handed to Reverb anyway and
        goes in once there is room, as long as this sink stays open.
        """
        seed, index = int(record.seed), int(record.episode_index)
        if index < self.next_index(seed):
            raise ValueError(
                f"episode index {index} of seed {seed} is already used (next free: "
                f"{self.next_index(seed)}); indices must be unique per seed"
            )
        item = record_to_item(record)
        if self._ledger is not None:
            self._ledger.reserve(seed, index)
        self._next[seed] = index + 1
        writer = self._client.trajectory_writer(num_keep_alive_refs=1)
        try:
            writer.append(item)
            writer.create_item(self.table, 1.0, {k: writer.history[k][-1] for k in item})
        except BaseException:
            writer.close()
            raise
        name = ef.episode_filename(seed, index)
        self._pending.append((writer, name))
        self.flush()
        return name

    @property
    def pending(self) -> list[str]:
        """File names of sent episodes the table does not hold yet (oldest first)."""
        return [name for _, name in self._pending]

    def flush(self, timeout_s: float | None = -1.0) -> None:
        """Waits until the table holds every sent episode (``timeout_s`` -1: the
        sink's ``timeout_s``; None: as long as it takes); ``TimeoutError`` if not."""
        import reverb

        timeout_s = self.timeout_s if timeout_s == -1.0 else timeout_s
        start = time.monotonic()
        while self._pending:
            writer = self._pending[0][0]
            waited = time.monotonic() - start
            step = self._warn_every_s
            if timeout_s is not None:
                step = min(step, timeout_s - waited)
            try:
                writer.flush(timeout_ms=max(1, int(step * 1000)))
            except reverb.errors.DeadlineExceededError:
                waited = time.monotonic() - start
                if timeout_s is not None and waited >= timeout_s:
                    raise TimeoutError(
                        f"Reverb table {self.table!r} at {self.server_address!r} stayed full "
                        f"({self.max_size} episodes) for {waited:.1f} s; is the drain "
                        f"(python -m pipeline.replay.maze_episodes) running? Episode(s) "
                        f"{self.pending} are still queued in this sink and go in once there "
                        "is room (flush() or close() waits for them)."
                    ) from None
                logging.warning(
                    "Reverb table %r at %s full for %.0f s; waiting for the drain",
                    self.table,
                    self.server_address,
                    waited,
                )
                continue
            writer.close()
            self._pending.pop(0)
            self.written += 1

    def close(self, timeout_s: float | None = -1.0) -> None:
        """Waits for the pending episodes (as ``flush``)."""
        self.flush(timeout_s)

    def __enter__(self) -> ReverbEpisodeSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
