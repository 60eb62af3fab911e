"""ROS 1 bags read through rosbags get the same chunk cap as mcap bags (ascsw.runtime.io.mcap_chunks): rosbags
inflates a bz2 or lz4 chunk whole, whatever size it turns out to be (found beside the re-check's NEW-7: a chunk of
zeros inflates ~10^5 to 10^7 times). The cap is lowered here so that a 3 MiB chunk stands for a bomb."""
import numpy as np
import pytest

from ascsw.errors import AscswError

pytest.importorskip("rosbags")

COLOUR = "/camera/color/image_raw"


def ros1_bag(path, payload, compression):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    writer = Writer(path)
    if compression != "NONE":
        writer.set_compression(getattr(Writer.CompressionFormat, compression))
    writer.open()
    conn = writer.add_connection(COLOUR, "sensor_msgs/msg/Image", typestore=ts)
    stamp = T["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=0)
    msg = T["sensor_msgs/msg/Image"](header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="c"),
                                     height=1, width=payload // 3, encoding="rgb8", is_bigendian=0, step=payload,
                                     data=np.zeros(payload, np.uint8))
    writer.write(conn, 1_700_000_000_000_000_000, ts.serialize_ros1(msg, msg.__msgtype__))
    writer.close()
    return path


@pytest.mark.parametrize("compression", ["BZ2", "LZ4"])
def test_a_ros1_chunk_that_inflates_past_the_cap_is_refused_naming_the_file_and_cap(tmp_path, monkeypatch, compression):
    from ascsw.runtime.io import bags, mcap_chunks

    bag = ros1_bag(tmp_path / f"big_{compression}.bag", 3 << 20, compression)
    assert bag.stat().st_size < 200_000  # zeros: the chunk is small on disk
    monkeypatch.setattr(mcap_chunks, "MAX_BAG_CHUNK_BYTES", 1 << 20)
    with pytest.raises(AscswError, match=f"big_{compression}.bag.*more than the 1048576") as err:
        with bags.BagSource(bag, find_depth=False) as src:
            list(src.frames())
    assert "refused" in str(err.value)


@pytest.mark.parametrize("compression", ["NONE", "BZ2", "LZ4"])
def test_ros1_chunks_below_the_cap_read_as_before(tmp_path, compression):
    from ascsw.runtime.io import bags

    bag = ros1_bag(tmp_path / "ok.bag", 300, compression)
    with bags.BagSource(bag, find_depth=False) as src:
        (frame,) = list(src.frames())
    assert frame.error is None and frame.rgb.shape == (1, 100, 3)


@pytest.mark.parametrize("mode", ["message", "file"])
def test_a_compressed_ros2_sqlite3_bag_is_refused_before_rosbags_inflates_it(tmp_path, mode):
    """rosbags inflates a compressed sqlite3 bag's messages (or whole storage files) without a bound: refused, with
    the way out. The same bag uncompressed reads."""
    from ascsw.data.oblique import render_sequence
    from ascsw.data.rosbag import write_realsense_bag
    from ascsw.runtime.io.bags import BagSource

    seq = render_sequence(5, 0, frames=2, width=32, height=24, supersample=1)
    bag = tmp_path / "bag"
    write_realsense_bag(bag, list(seq), seq.info["intrinsics"], ros=2, storage="sqlite3")
    with BagSource(bag) as source:
        assert len(list(source.frames())) == 2
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert "compression_mode: ''" in text
    meta.write_text(text.replace("compression_mode: ''", f"compression_mode: {mode}")
                    .replace("compression_format: ''", "compression_format: zstd"))
    with pytest.raises(AscswError, match=f"compressed ROS 2 sqlite3 bag .compression_mode: {mode}.*ros2 bag decompress"):
        BagSource(bag)


def test_an_output_bag_named_with_yaml_syntax_reads_back(tmp_path):
    """An adversarial pass: `-o "x: b #c"` wrote `- path: x: b #c_0.mcap` into metadata.yaml, which rosbags could
    not parse; names are written as quoted scalars now."""
    from rosbags.highlevel import AnyReader

    from ascsw.runtime.io.bags import McapBagWriter

    path = tmp_path / "x: b #c läufe \U0001F600"  # and non-ASCII, beyond the BMP too
    writer = McapBagWriter(path)
    writer.write_mask(1_000, (0, 1_000), "camera", np.zeros((4, 6), np.uint8))
    writer.close()
    with AnyReader([path]) as reader:
        assert {c.topic for c in reader.connections} == {"/ascsw/cable_mask", "/ascsw/cable_points"}
        assert [t for _, t, _ in reader.messages()] == [1_000]
