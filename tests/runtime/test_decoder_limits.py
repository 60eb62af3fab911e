"""Every image decoder sizes an image from its header before decoding it: decompression bombs (PNG, JPEG, BMP),
formats whose size cannot be read first and oversized videos are refused per frame, with one message, before any
pixel is allocated; the good frames of the same input go on."""
import json
import os
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest

from ascsw.errors import AscswError


def png_bomb(path, width, height, chunk_rows=2000):
    """A real 8-bit greyscale PNG of ``width`` x ``height`` black pixels: a few MB of file, width x height bytes
    once decoded (what the issue found: 2.6 MB on disk, 30000 x 30000 pixels)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    z = zlib.compressobj(9)
    row_block = b"\x00" * ((width + 1) * chunk_rows)  # filter byte 0 + black pixels
    parts = []
    for start in range(0, height, chunk_rows):
        rows = min(chunk_rows, height - start)
        parts.append(z.compress(row_block[: (width + 1) * rows]))
    parts.append(z.flush())
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b""))
    return path


def jpeg_claiming(width, height):
    """A valid small JPEG whose frame header (SOF0) is rewritten to claim width x height."""
    ok, buf = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    data = bytearray(buf.tobytes())
    i = data.index(b"\xff\xc0")
    data[i + 5:i + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def bmp_claiming(width, height):
    ok, buf = cv2.imencode(".bmp", np.zeros((4, 4, 3), np.uint8))
    data = bytearray(buf.tobytes())
    data[18:26] = struct.pack("<ii", width, height)
    return bytes(data)


def good_png(rgb):
    return cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()


def test_the_issue_case_a_30000_square_png_bomb_in_an_image_folder_is_one_failed_frame(tmp_path):
    from ascsw.runtime.io.sources import FolderSource

    folder = tmp_path / "frames"
    folder.mkdir()
    rgb = np.random.default_rng(0).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    (folder / "000.png").write_bytes(good_png(rgb))
    png_bomb(folder / "001.png", 30000, 30000)
    (folder / "002.png").write_bytes(good_png(rgb))
    assert (folder / "001.png").stat().st_size < 4 << 20
    frames = list(FolderSource(folder).frames())
    assert [f.error is None for f in frames] == [True, False, True]
    assert "30000x30000" in frames[1].error and "pixels" in frames[1].error and "001.png" in frames[1].error
    np.testing.assert_array_equal(frames[2].rgb, rgb)


MEASURE_RSS = """
import sys
from ascsw.runtime.io.sources import FolderSource
frames = list(FolderSource(sys.argv[1]).frames())
# VmHWM: this process's own peak (ru_maxrss would include the parent's, carried over by fork and exec)
peak_kb = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(sum(f.error is not None for f in frames), peak_kb // 1024)
"""


def test_a_bomb_costs_no_memory(tmp_path):
    """Refused from its header: the peak memory of reading the folder stays that of the imports (the unchanged
    code decoded the 12000 x 12000 image into a 432 MB array)."""
    if not os.path.exists("/proc/self/status"):
        pytest.skip("reads the peak memory from /proc (Linux)")
    folder = tmp_path / "frames"
    folder.mkdir()
    png_bomb(folder / "000.png", 12000, 12000)
    out = subprocess.run([sys.executable, "-c", MEASURE_RSS, str(folder)], capture_output=True, text=True, timeout=300)
    failed, peak_mb = (int(x) for x in out.stdout.split())
    assert failed == 1 and peak_mb < 300, (failed, peak_mb)


@pytest.mark.parametrize("make, words", [
    (lambda: jpeg_claiming(60000, 60000), "60000x60000"),
    (lambda: bmp_claiming(40000, 40000), "40000x40000"),
    (lambda: bmp_claiming(40000, -40000), "40000x40000"),  # a top-down BMP (negative height)
    (lambda: b"II*\x00" + bytes(200), "PNG, JPEG or BMP"),  # a TIFF named .png: OpenCV would decode it
    (lambda: b"RIFF\x00\x00\x00\x00WEBPVP8 " + bytes(64), "PNG, JPEG or BMP"),
    (lambda: b"\xff\xd8\xff\xda" + bytes(64), "size"),  # a JPEG scan before any frame header
])
def test_other_bombs_and_unsizable_formats_in_a_folder_are_refused_per_frame(tmp_path, make, words):
    from ascsw.runtime.io.sources import FolderSource

    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "000.png").write_bytes(make())
    (folder / "001.png").write_bytes(good_png(np.zeros((8, 8, 3), np.uint8)))
    frames = list(FolderSource(folder).frames())
    assert frames[0].error is not None and words in frames[0].error, frames[0].error
    assert frames[1].error is None


def test_a_depth_bomb_costs_its_frame_its_depth_only(tmp_path):
    from ascsw.runtime.io.sources import FolderSource

    folder = tmp_path / "frames"
    (folder / "depth").mkdir(parents=True)
    (folder / "000.png").write_bytes(good_png(np.zeros((8, 8, 3), np.uint8)))
    png_bomb(folder / "depth" / "000.png", 20000, 20000)
    (frame,) = FolderSource(folder).frames()
    assert frame.error is None and frame.depth is None and "20000x20000" in frame.depth_error


def test_compressed_messages_are_sized_before_decoding():
    from ascsw.runtime.io.images import MAX_IMAGE_PIXELS, decode_image

    class Msg:
        pass

    for data, fmt in ((jpeg_claiming(60000, 60000), "jpeg"), (bmp_claiming(40000, 40000), "bmp"),
                      (b"\x00" * 12 + jpeg_claiming(60000, 60000), "16UC1; compressedDepth")):
        m = Msg()
        m.format, m.data = fmt, data
        with pytest.raises(AscswError, match="pixels"):
            decode_image(m, "/camera/color/image_raw/compressed")
    raw = Msg()  # a raw Image claiming more pixels than the cap (the buffer length alone would not catch it)
    raw.encoding, raw.height, raw.width, raw.step, raw.is_bigendian = "mono8", 8192, 8192, 8192, 0
    raw.data = np.zeros(8192 * 8192, np.uint8)
    assert 8192 * 8192 > MAX_IMAGE_PIXELS
    with pytest.raises(AscswError, match="pixels"):
        decode_image(raw, "/t")
    ok = Msg()
    ok.format, ok.data = "png", good_png(np.full((5, 7, 3), 9, np.uint8))
    assert decode_image(ok, "/t").shape == (5, 7, 3)


def test_evaluation_and_calibration_readers_share_the_cap(tmp_path):
    from ascsw.data.io import read_mask, read_rgb

    bomb = png_bomb(tmp_path / "x.png", 20000, 20000)
    for reader in (read_rgb, read_mask):
        with pytest.raises(AscswError, match="20000x20000"):
            reader(bomb)


def test_a_video_of_oversized_frames_is_refused_before_decoding(tmp_path):
    from ascsw.runtime.io.images import MAX_IMAGE_PIXELS
    from ascsw.runtime.io.sources import VideoSource

    w, h = 8192, 4352  # 35.7 Mpx, just over the cap
    assert w * h > MAX_IMAGE_PIXELS
    path = tmp_path / "big.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (w, h))
    if not writer.isOpened():
        pytest.skip("this OpenCV cannot write MJPG")
    writer.write(np.zeros((h, w, 3), np.uint8))
    writer.release()
    with pytest.raises(AscswError, match=f"{w}x{h}"):
        VideoSource(path)


def test_ascsw_run_on_a_folder_with_a_bomb_replays_the_rest(tmp_path, tiny_bundle, capsys):
    from ascsw.cli import run as run_cli

    folder = tmp_path / "frames"
    folder.mkdir()
    rgb = np.random.default_rng(1).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    for i in (0, 2):
        (folder / f"{i:03d}.png").write_bytes(good_png(rgb))
    png_bomb(folder / "001.png", 30000, 30000)
    out = tmp_path / "out"
    rc = run_cli.main([str(folder), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == 3 and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["processed"] == 2 and s["failed"] == 1 and "30000x30000" in s["failures"][0]["error"]
