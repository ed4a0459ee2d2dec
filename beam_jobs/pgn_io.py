"""Opening (compressed) PGN files and cutting them into work items.

Each input file is read once, serially, by ``index_file``: it decompresses the
stream (gzip, bz2, xz/lzma, zstd, or plain), finds game boundaries and emits
``PgnChunk`` work items of ``games_per_chunk`` games. Plain files become byte
ranges that workers re-read with a seek; compressed files cannot be seeked, so
their chunks carry the decompressed text. Either way the expensive part
(replaying games) is spread over all workers. Paths go through
``apache_beam.io.filesystems.FileSystems``, so any filesystem Beam supports
(local, gs://, s3://, hdfs://) works wherever the workers can read the path.
"""

from __future__ import annotations

import bz2
import dataclasses
import gzip
import io
import lzma
import zlib
from collections.abc import Iterator

from beam_jobs import pgn_text

COMPRESSED_SUFFIXES = {".gz": "gzip", ".bz2": "bz2", ".xz": "xz", ".lzma": "xz", ".zst": "zstd"}
_READ_SIZE = 1 << 20


class CorruptInputError(RuntimeError):
    """A compressed input that is truncated or corrupt (message names the file)."""


@dataclasses.dataclass(frozen=True)
class PgnChunk:
    """A work item: games ``first_game .. first_game + num_games - 1`` of ``path``.

    ``start``/``end`` are byte offsets in the decompressed stream. ``text`` holds
    the bytes of the chunk for compressed inputs and is None for plain files,
    which the worker reads itself.
    """

    path: str
    start: int
    end: int
    first_game: int
    num_games: int
    text: bytes | None = None


def compression_of(path: str) -> str:
    """``plain`` or one of gzip, bz2, xz, zstd, from the file suffix."""
    for suffix, kind in COMPRESSED_SUFFIXES.items():
        if path.lower().endswith(suffix):
            return kind
    return "plain"


def _open_raw(path: str):
    from apache_beam.io.filesystem import CompressionTypes
    from apache_beam.io.filesystems import FileSystems

    return FileSystems.open(path, compression_type=CompressionTypes.UNCOMPRESSED)


class _ZstdReader(io.RawIOBase):
    """Multi-frame zstd reader that raises on truncated input."""

    def __init__(self, raw):
        import zstandard

        self._raw = raw
        self._dctx = zstandard.ZstdDecompressor()
        self._obj = self._dctx.decompressobj()
        self._pending = b""
        self._eof = False

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        while not self._pending and not self._eof:
            data = self._raw.read(_READ_SIZE)
            if not data:
                self._eof = True
                if not self._obj.eof:
                    raise EOFError("zstd stream ended before the end of its last frame")
                break
            while data:
                if self._obj.eof:
                    self._obj = self._dctx.decompressobj()
                out = self._obj.decompress(data)
                self._pending += out
                data = self._obj.unused_data if self._obj.eof else b""
        n = min(len(buffer), len(self._pending))
        buffer[:n] = self._pending[:n]
        self._pending = self._pending[n:]
        return n


def open_decompressed(path: str):
    """Binary file object of the decompressed content of ``path``."""
    raw = _open_raw(path)
    kind = compression_of(path)
    if kind == "plain":
        return raw
    if kind == "gzip":
        return gzip.GzipFile(fileobj=raw, mode="rb")
    if kind == "bz2":
        return bz2.BZ2File(raw, mode="rb")
    if kind == "xz":
        return lzma.LZMAFile(raw, mode="rb")
    return io.BufferedReader(_ZstdReader(raw), buffer_size=_READ_SIZE)


_DECOMPRESSION_ERRORS = (EOFError, OSError, lzma.LZMAError, zlib.error, ValueError)


def _lines(stream, path: str) -> Iterator[bytes]:
    try:
        while True:
            line = stream.readline()
            if not line:
                return
            yield line
    except _DECOMPRESSION_ERRORS as e:
        raise CorruptInputError(f"truncated or corrupt compressed input {path}: {e!r}") from e


def index_file(path: str, games_per_chunk: int = 500) -> Iterator[PgnChunk]:
    """Reads ``path`` once and yields its work items in file order.

    Raises CorruptInputError naming ``path`` when decompression fails.
    """
    plain = compression_of(path) == "plain"
    with open_decompressed(path) as stream:
        buf: list[bytes] = []
        start = end = 0
        first = count = 0
        for offset, game in pgn_text.split_games(_lines(stream, path)):
            if count == 0:
                start = offset
            if not plain:
                buf.append(game)
            count += 1
            end = offset + len(game)
            if count == games_per_chunk:
                yield PgnChunk(path, start, end, first, count, None if plain else b"".join(buf))
                first += count
                count = 0
                buf = []
        if count:
            yield PgnChunk(path, start, end, first, count, None if plain else b"".join(buf))


def read_chunk_games(chunk: PgnChunk) -> Iterator[tuple[int, bytes]]:
    """Yields ``(offset, game_bytes)`` for the games of ``chunk``."""
    if chunk.text is not None:
        yield from pgn_text.split_games(io.BytesIO(chunk.text), chunk.start)
        return
    with _open_raw(chunk.path) as f:
        f.seek(chunk.start)
        data = f.read(chunk.end - chunk.start)
    yield from pgn_text.split_games(io.BytesIO(data), chunk.start)
