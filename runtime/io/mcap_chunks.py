"""Messages of an mcap file, every chunk and record sized before it is allocated.

The mcap library inflates a chunk by allocating what the compressed data say they hold (zstd: the size in its
own frame header, whatever the chunk record declares; lz4: all there is), so a 52 kB file whose one chunk
declared 1.5 GiB took 3.4 GB of memory before anything was refused. Here the library's own structures still do
the parsing (the summary with its chunk indexes, ``Chunk.read`` for a chunk record, ``breakup_chunk`` for the
records inside, ``StreamReader`` for a file without chunk indexes); what is added is the one rule, at the
point where the bytes enter: a record or an inflated chunk larger than ``MAX_BAG_CHUNK_BYTES`` is refused
from what it declares, before it is read or inflated, and a chunk is inflated through a bounded decompressor,
so one that holds more than it declares is refused after at most its declared size. Each refusal is one
AscswError naming the file, the size and the cap. The same bounded inflate serves ROS 1 bags' bz2 and lz4 chunks,
which rosbags reads (:func:`bounded_inflate`, used by ascsw.runtime.io.bags).

Order: with chunk indexes (what ros2 bag and the mcap writers produce), messages come in log-time order,
chunks read one at a time as the library does it. A file without them (ros2 bag's ``fastwrite`` preset) is
read in file order, which is the order it was recorded in; the library would sort the whole file in memory.
"""
from __future__ import annotations

import heapq
import io
from pathlib import Path
from typing import IO, Any, Dict, Iterator, List, Optional, Sequence, Tuple

from ascsw.errors import AscswError
from ascsw.runtime.limits import MAX_BAG_CHUNK_BYTES

RecordTriple = Tuple[Any, Any, Any]  # (schema or None, channel, message), as the mcap library yields them


def open_summary(stream: IO[bytes], path: Path) -> Any:
    """The file's summary (schemas, channels, statistics, chunk indexes), read with the record cap; every chunk
    index checked against the cap, so that a bag declaring an oversized chunk is refused before any work."""
    from mcap.reader import SeekingReader

    summary = SeekingReader(stream, record_size_limit=MAX_BAG_CHUNK_BYTES).get_summary()
    if summary is None:
        raise AscswError(f"{path}: no summary section (the recording did not finish); the mcap file cannot be read")
    for index in summary.chunk_indexes:
        check_chunk_size(path, max(index.uncompressed_size, index.compressed_size, index.chunk_length))
    return summary


def iter_messages(stream: IO[bytes], summary: Any, topics: Sequence[str], path: Path) -> Iterator[RecordTriple]:
    """(schema, channel, message) of ``topics``: in log-time order through the chunk indexes, else in file order."""
    wanted = set(topics)
    if summary.chunk_indexes:
        return _indexed(stream, summary, wanted, path)
    return _linear(stream, summary, wanted, path)


def bounded_inflate(compression: str, data: bytes, path: Path) -> bytes:
    """``data`` decompressed, refused once it passes the cap: for chunks whose format declares no size to check
    first (ROS 1 bags through rosbags, ascsw.runtime.io.bags)."""
    out = _inflate(compression, data, MAX_BAG_CHUNK_BYTES + 1, path)
    check_chunk_size(path, len(out), inflated=True)
    return out


def check_chunk_size(path: Path, size: int, inflated: bool = False) -> None:
    """The one cap on a bag's chunk or record: ``size`` declared (or, ``inflated``, reached while inflating)."""
    if size > MAX_BAG_CHUNK_BYTES:
        what = f"a chunk inflating to more than the {MAX_BAG_CHUNK_BYTES} bytes" if inflated else \
            f"a chunk or record of {size} bytes, more than the {MAX_BAG_CHUNK_BYTES}"
        raise AscswError(f"{path}: {what} a bag's chunk may hold (recorders write chunks of a few MiB); refused "
                         f"{'at the cap' if inflated else 'without reading it'}: the file is corrupt or made to "
                         "exhaust memory")


def _schema(summary: Any, channel: Any) -> Optional[Any]:
    return summary.schemas.get(channel.schema_id) if channel.schema_id else None  # 0: no schema


def _indexed(stream: IO[bytes], summary: Any, topics: set, path: Path) -> Iterator[RecordTriple]:
    """What the library's SeekingReader does in log-time order: a heap of chunk indexes (by their first message's
    time) and messages (by log time); a chunk is read when it reaches the top, so only overlapping chunks are
    held. Ties go to file position, as in the library."""
    from mcap.records import Message

    wanted = {cid for cid, ch in summary.channels.items() if ch.topic in topics}
    heap: List[Tuple[int, int, int, int, Any]] = []  # (time, chunk offset, position in chunk, kind, item)
    for index in summary.chunk_indexes:
        if index.message_index_offsets and not wanted.intersection(index.message_index_offsets):
            continue  # the index lists the chunk's channels, none of them wanted
        heapq.heappush(heap, (index.message_start_time, index.chunk_start_offset, -1, 0, index))
    while heap:
        _, offset, _, kind, item = heapq.heappop(heap)
        if kind == 1:
            yield item
            continue
        for position, record in enumerate(_chunk_records(_read_chunk(stream, item, path), path)):
            if isinstance(record, Message) and record.channel_id in wanted:
                channel = summary.channels[record.channel_id]
                heapq.heappush(heap, (record.log_time, offset, position, 1, (_schema(summary, channel), channel, record)))


def _read_chunk(stream: IO[bytes], index: Any, path: Path) -> Any:
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Chunk

    stream.seek(index.chunk_start_offset)
    data = ReadDataStream(stream)
    opcode, length = data.read1(), data.read8()
    if opcode != Opcode.CHUNK:
        raise AscswError(f"{path}: a chunk index points at a record that is not a chunk (opcode {opcode}); the file "
                         "is corrupt")
    check_chunk_size(path, length)  # the record's own length, whatever its index said
    return Chunk.read(data)


def _linear(stream: IO[bytes], summary: Any, topics: set, path: Path) -> Iterator[RecordTriple]:
    """Every record in file order, chunks emitted whole (not inflated by the library) and inflated here."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: Dict[int, Any] = dict(summary.schemas)
    channels: Dict[int, Any] = dict(summary.channels)
    stream.seek(0)
    reader = StreamReader(stream, skip_magic=False, emit_chunks=True, record_size_limit=MAX_BAG_CHUNK_BYTES)
    for record in reader.records:
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        for r in _chunk_records(record, path) if isinstance(record, Chunk) else [record]:
            channel = channels.get(r.channel_id) if isinstance(r, Message) else None
            if channel is not None and channel.topic in topics:
                yield schemas.get(channel.schema_id) if channel.schema_id else None, channel, r


def _chunk_records(chunk: Any, path: Path) -> List[Any]:
    """The records of a chunk, inflated with a bound: at most what it declares (and the cap), one byte more to
    tell a chunk that holds more than it says."""
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    declared = int(chunk.uncompressed_size)
    check_chunk_size(path, declared)
    data = _inflate(chunk.compression, chunk.data, declared + 1, path)
    if len(data) != declared:
        raise AscswError(f"{path}: a chunk declares {declared} bytes once inflated but holds "
                         f"{'more' if len(data) > declared else len(data)}; the file is corrupt")
    plain = Chunk(compression="", data=data, message_start_time=chunk.message_start_time,
                  message_end_time=chunk.message_end_time, uncompressed_crc=chunk.uncompressed_crc,
                  uncompressed_size=declared)
    return breakup_chunk(plain)


def _inflate(compression: str, data: bytes, limit: int, path: Path) -> bytes:
    """At most ``limit`` bytes of ``data`` decompressed (a decoder may hand them over in several reads)."""
    if compression == "":
        return data[:limit]
    if compression == "zstd":
        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
        read, close = reader.read, reader.close
    elif compression in ("lz4", "bz2"):  # bz2: ROS 1 bags
        if compression == "lz4":
            import lz4.frame

            decompressor = lz4.frame.LZ4FrameDecompressor()
        else:
            import bz2

            decompressor = bz2.BZ2Decompressor()
        pending = [data]

        def read(n: int) -> bytes:
            if decompressor.eof:
                return b""
            return decompressor.decompress(pending.pop() if pending else b"", max_length=n)

        def close() -> None:
            pass
    else:
        raise AscswError(f"{path}: a chunk compressed with {compression!r}, which bags do not use (zstd, lz4, bz2 or "
                         "none); the file is corrupt or from an unknown writer")
    parts: List[bytes] = []
    got = 0
    try:
        while got < limit:
            block = read(limit - got)
            if not block:
                break
            parts.append(block)
            got += len(block)
    finally:
        close()
    return parts[0] if len(parts) == 1 else b"".join(parts)
