"""mcap bags are sized before they are inflated (issue 21, adversarial re-check NEW-7): a 52 kB file with one
zstd chunk declaring 1.5 GiB took 3.4 GB of memory before anything was refused, and under a memory cap failed
with an empty reason ("cannot read bag x.mcap: ; ..."). A chunk (or record) larger than the cap is refused from
what it declares, one message naming the file, the size and the cap; a chunk that inflates to more than it
declares is refused after at most its declared size has been inflated.

The bags here are made from the mcap library's own record classes, with the RealSense colour topic and the
runtime's Image schema; the inflated payload is compressed as a stream and never held in memory."""
import os
import subprocess
import sys

import pytest

from ascsw.errors import AscswError

COLOUR = "/camera/camera/color/image_raw"
T0 = 1_700_000_000_000_000_000


def _compressed_zeros(size: int, head: bytes, compression: str) -> bytes:
    """``head`` followed by ``size`` zero bytes, compressed as one zstd or lz4 frame, streamed in 16 MiB blocks."""
    block = bytes(min(size, 16 << 20))
    if compression == "zstd":
        import zstandard

        co = zstandard.ZstdCompressor(level=1, write_content_size=True).compressobj(size=len(head) + size)
        parts, flush = [co.compress(head)], co.flush
        compress = co.compress
    else:
        import lz4.frame

        co = lz4.frame.LZ4FrameCompressor()
        parts, flush, compress = [co.begin(), co.compress(head)], co.flush, co.compress
    left = size
    while left:
        n = min(left, len(block))
        parts.append(compress(block[:n]))
        left -= n
    parts.append(flush())
    return b"".join(parts)


def chunk_bag(path, payload: int, declared=None, index_declares=None, compression="zstd", indexed=True):
    """An mcap bag whose one chunk holds one colour message of ``payload`` zero bytes. The chunk record declares
    ``declared`` bytes once inflated (default: the truth), its index in the summary ``index_declares``
    (default: what the chunk declares); ``indexed=False`` writes no chunk index (readers then scan the file)."""
    import struct

    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics

    from ascsw.runtime.io.ros_messages import MESSAGE_DEFINITIONS

    # the Message record inside the chunk, by its layout (opcode, length, channel, sequence, log and publish
    # time, then the data): the library's Message.write would need the payload in memory
    head = struct.pack("<BQHIQQ", Opcode.MESSAGE, 2 + 4 + 8 + 8 + payload, 1, 0, T0, T0)
    inflated = len(head) + payload
    data = _compressed_zeros(payload, head, compression) if compression else head + bytes(payload)
    declared = inflated if declared is None else declared
    index_declares = declared if index_declares is None else index_declares

    def rec(r):
        b = RecordBuilder()
        r.write(b)
        return b.end()

    schema = Schema(id=1, name="sensor_msgs/msg/Image", encoding="ros2msg",
                    data=MESSAGE_DEFINITIONS["sensor_msgs/msg/Image"].encode())
    channel = Channel(id=1, topic=COLOUR, message_encoding="cdr", schema_id=1, metadata={})
    chunk = rec(Chunk(compression=compression, data=data, message_start_time=T0, message_end_time=T0,
                      uncompressed_crc=0, uncompressed_size=declared))
    with open(path, "wb") as f:
        f.write(b"\x89MCAP0\r\n" + rec(Header(profile="ros2", library="test")) + rec(schema) + rec(channel))
        offset = f.tell()
        f.write(chunk + rec(DataEnd(data_section_crc=0)))
        summary_start = f.tell()
        f.write(rec(schema) + rec(channel))
        f.write(rec(Statistics(message_count=1, schema_count=1, channel_count=1, attachment_count=0, metadata_count=0,
                               chunk_count=1, message_start_time=T0, message_end_time=T0,
                               channel_message_counts={1: 1})))
        if indexed:
            f.write(rec(ChunkIndex(message_start_time=T0, message_end_time=T0, chunk_start_offset=offset,
                                   chunk_length=len(chunk), message_index_offsets={}, message_index_length=0,
                                   compression=compression, compressed_size=len(data),
                                   uncompressed_size=index_declares)))
        f.write(rec(Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0)) + b"\x89MCAP0\r\n")
    return path


def read_all(path):
    from ascsw.runtime.io.bags import BagSource

    with BagSource(path) as src:
        return list(src.frames())


PEAK = """
import sys
from ascsw.errors import AscswError
from ascsw.runtime.io.bags import BagSource
try:
    with BagSource(sys.argv[1]) as src:
        list(src.frames())
    print("read")
except AscswError as exc:
    print("refused:", exc)
# VmHWM: this process's own peak (ru_maxrss would include the parent's, carried over by fork and exec)
print(next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:")) // 1024)
"""


@pytest.mark.parametrize("indexed", [False, True], ids=["unindexed (the issue's file)", "with a chunk index"])
def test_the_issue_case_a_52_kb_bag_declaring_a_1_5_gib_chunk_is_refused_before_inflating(tmp_path, indexed):
    from ascsw.runtime.limits import MAX_BAG_CHUNK_BYTES

    if not os.path.exists("/proc/self/status"):
        pytest.skip("reads the peak memory from /proc (Linux)")
    bomb = chunk_bag(tmp_path / "bomb.mcap", int(1.5 * (1 << 30)), indexed=indexed)
    assert bomb.stat().st_size < 100_000
    out = subprocess.run([sys.executable, "-c", PEAK, str(bomb)], capture_output=True, text=True, timeout=600)
    lines = out.stdout.splitlines()
    assert len(lines) == 2, (out.stdout, out.stderr)
    message, peak_mb = lines[0], int(lines[1])
    assert message.startswith("refused:") and "bomb.mcap" in message, message
    assert str(int(1.5 * (1 << 30)) + 31) in message and str(MAX_BAG_CHUNK_BYTES) in message, message
    assert peak_mb < 400, peak_mb  # the unchanged reader peaked at 3.4 GB


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_chunk_that_inflates_to_more_than_it_declares_stops_at_what_it_declared(tmp_path, compression):
    """zstd decompresses to what its own frame header says and lz4 to whatever the data hold, whatever the chunk
    record declares: a chunk declaring 1 kB that inflates to 64 MiB must not be inflated past the 1 kB."""
    bag = chunk_bag(tmp_path / "liar.mcap", 64 << 20, declared=1000, compression=compression)
    with pytest.raises(AscswError, match="liar.mcap.*declares 1000 bytes.*more") as err:
        read_all(bag)
    assert "corrupt" in str(err.value)


def test_a_chunk_index_that_understates_its_chunk_is_not_trusted(tmp_path):
    from ascsw.runtime.limits import MAX_BAG_CHUNK_BYTES

    bag = chunk_bag(tmp_path / "index.mcap", MAX_BAG_CHUNK_BYTES + 1, index_declares=1000)
    with pytest.raises(AscswError, match=f"index.mcap.*{MAX_BAG_CHUNK_BYTES + 1 + 31} bytes.*{MAX_BAG_CHUNK_BYTES}"):
        read_all(bag)


def test_a_record_longer_than_the_cap_is_refused_by_its_length(tmp_path, monkeypatch):
    """An uncompressed chunk of 3 MiB with the record cap lowered to 1 MiB: refused from the record's length."""
    from ascsw.runtime.io import mcap_chunks

    monkeypatch.setattr(mcap_chunks, "MAX_BAG_CHUNK_BYTES", 1 << 20)
    for indexed in (False, True):
        bag = chunk_bag(tmp_path / f"long{indexed}.mcap", 3 << 20, compression="", indexed=indexed)
        with pytest.raises(AscswError, match=f"long{indexed}.mcap.*1048576"):
            read_all(bag)


def test_good_chunks_read_as_before(tmp_path):
    """Below the cap every compression reads, and the message is what was written."""
    from ascsw.runtime.io.bags import McapReader

    for compression in ("zstd", "lz4", ""):
        bag = chunk_bag(tmp_path / f"ok{compression}.mcap", 5000, compression=compression)
        reader = McapReader(bag)
        try:
            (topic, log_time, decode), = list(reader.messages([COLOUR]))
        finally:
            reader.close()
        assert topic == COLOUR and log_time == T0


def test_an_exception_without_words_never_becomes_an_empty_reason(tmp_path, monkeypatch):
    """Under a memory cap the unchanged reader said "cannot read bag x.mcap: ; the file is truncated": a
    MemoryError has no message of its own."""
    import mcap.records

    bag = chunk_bag(tmp_path / "small.mcap", 5000)

    def out_of_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(mcap.records.Chunk, "read", staticmethod(out_of_memory))
    with pytest.raises(AscswError) as err:
        read_all(bag)
    assert "small.mcap: ;" not in str(err.value) and "memory" in str(err.value), str(err.value)
