"""Bounded fuzzing per input kind: whatever the bytes, one AscswError (or a counted failure), never a traceback.

Each kind gets a few hundred seeded mutations of a valid input (a few seconds each): field values swapped for
other types and out-of-range numbers, truncations, random bytes. The property checked is the one users see:
the code either accepts the input or raises AscswError; any other exception is a bug. The nesting and size cases
(documents nested 1 to 100,000 levels, dotted TOML keys, documents over their size, image headers claiming any
size) check the second property that matters: nothing recurses or allocates without bound on the way.
"""
import copy
import json
import math
import random
import struct

import numpy as np
import pytest

from ascsw.errors import AscswError

WEIRD = [None, True, -1, 0, 1, 2.5, -1e9, 1e308, float("nan"), float("inf"), "", "x", "../x", [], [0], [0, 0, 0],
         {}, {"a": 1}, [1, 2, 3, 4], 255, 2 ** 40]


def mutate(obj, rng: random.Random, depth: int = 0):
    """A copy of a JSON-like object with one value somewhere replaced, removed or retyped."""
    obj = copy.deepcopy(obj)
    path, node = [], obj
    while isinstance(node, (dict, list)) and node and rng.random() < 0.75:
        key = rng.choice(list(node)) if isinstance(node, dict) else rng.randrange(len(node))
        path.append((node, key))
        node = node[key]
    if not path:
        return rng.choice(WEIRD)
    parent, key = path[-1]
    if isinstance(parent, dict) and rng.random() < 0.2:
        del parent[key]
    else:
        parent[key] = rng.choice(WEIRD)
    return obj


def accepts_or_refuses(fn, *args):
    """(True, value) when ``fn`` accepts, (False, error) when it refuses with AscswError; anything else propagates."""
    try:
        return True, fn(*args)
    except AscswError as exc:
        return False, exc


class Tally:
    """What a fuzz run did: each test asserts it both accepted and refused, so a parser that refuses (or accepts)
    everything does not pass by default."""

    def __init__(self):
        self.accepted = self.refused = 0

    def __call__(self, fn, *args):
        ok, value = accepts_or_refuses(fn, *args)
        if ok:
            self.accepted += 1
        else:
            self.refused += 1
        return ok, value

    def saw_both(self) -> bool:
        return self.accepted > 0 and self.refused > 0


def test_manifests(tiny_bundle):
    from ascsw.runtime.contract import Manifest

    good = json.loads((tiny_bundle / "manifest.json").read_text())
    good["graph_cost"] = good["graph_cost"][:3]  # keep each copy small
    rng = random.Random(1)
    tally = Tally()
    for _ in range(300):
        ok, manifest = tally(Manifest.from_dict, mutate(good, rng))
        if ok:  # what is accepted is a manifest in full: it round-trips through its own dict
            assert Manifest.from_dict(manifest.to_dict()).to_dict() == manifest.to_dict()
    assert tally.saw_both()
    for key in ("artifacts", "files", "metadata", "format_version"):  # a manifest without one of these is refused
        broken = copy.deepcopy(good)
        del broken[key]
        assert not accepts_or_refuses(Manifest.from_dict, broken)[0], key


def test_metadata_and_sw_settings(tiny_bundle):
    from ascsw.models.config import ModelConfig
    from ascsw.runtime.contract import ModelMetadata, SWSettings

    good = json.loads((tiny_bundle / "manifest.json").read_text())["metadata"]
    rng = random.Random(2)
    meta, sw = Tally(), Tally()
    for _ in range(300):
        m = mutate(good, rng)
        ok, md = meta(ModelMetadata.from_dict, m)
        if ok:
            assert ModelMetadata.from_dict(md.to_dict()) == md and len(md.input_size) == 2 and min(md.input_size) > 0
        accepts_or_refuses(ModelConfig.from_dict, m)
        ok, settings = sw(SWSettings.from_dict, mutate({"kernel": [2, 1], "window": 15, "tolerance": 10,
                                                        "match_distance": 160.0}, rng))
        if ok:
            assert settings.window >= 1 and settings.tolerance >= 0 and min(settings.kernel) >= 1
    assert meta.saw_both() and sw.saw_both()


def test_bundles_on_disk(tiny_bundle, tmp_path):
    """Mutated manifests written into a real bundle, loaded by the runtime."""
    import shutil

    from ascsw.runtime import Segmenter

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    good = json.loads((tiny_bundle / "manifest.json").read_text())
    rng = random.Random(3)
    tally = Tally()
    rgb = np.zeros((24, 32, 3), np.uint8)
    for _ in range(40):
        (b / "manifest.json").write_text(json.dumps(mutate(good, rng)))
        ok, seg = tally(lambda: Segmenter(b, precision="fp32", threads=1, backend="onnxruntime"))
        if ok:  # a bundle that loads segments
            assert seg.segment(rgb).shape == (24, 32)
    assert tally.saw_both()
    for cut in (0, 1, 10, 1000):
        (b / "manifest.json").write_bytes(json.dumps(good).encode()[:cut])
        with pytest.raises(AscswError):
            Segmenter(b, backend="onnxruntime")


def test_image_messages():
    from ascsw.runtime.io.images import decode_image

    class Msg:
        pass

    rng = random.Random(4)
    encodings = ["rgb8", "bgr8", "mono8", "rgba8", "16UC1", "32FC1", "mono16", "8UC1", "", "rgb8 "]
    raw, compressed = Tally(), Tally()
    for _ in range(400):
        m = Msg()
        m.encoding = rng.choice(encodings)
        m.height, m.width = rng.choice([0, 1, 2, 7, -1, 2 ** 31, 3]), rng.choice([0, 1, 5, -3, 2 ** 20, 4])
        m.step = rng.choice([0, 1, 3, 12, 64, -2, 2 ** 33])
        m.is_bigendian = rng.choice([0, 1])
        m.data = bytes(rng.getrandbits(8) for _ in range(rng.choice([0, 3, 48, 200])))
        ok, img = raw(decode_image, m, "/t")
        if ok:  # what decodes has the size its header states, from bytes that were there
            assert img.shape[:2] == (m.height, m.width) and m.height > 0 and m.width > 0
            assert m.step * m.height <= len(m.data) and m.encoding in encodings[:7]
        c = Msg()
        c.format = rng.choice(["png", "jpeg", "16UC1; compressedDepth", ""])
        c.data = m.data if rng.random() < 0.5 else b"\x89PNG\r\n\x1a\n" + m.data
        ok, _ = compressed(decode_image, c, "/c")
        assert not ok  # random bytes are never a decodable PNG or JPEG
    assert raw.saw_both() and compressed.refused == 400


def test_image_and_depth_files(tmp_path):
    from ascsw.runtime.io.sources import FolderSource

    rng = np.random.default_rng(5)
    folder = tmp_path / "f"
    (folder / "depth").mkdir(parents=True)
    for i in range(25):
        blob = rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        (folder / f"{i:03d}.png").write_bytes(b"\x89PNG\r\n\x1a\n" + blob if i % 2 else blob)
        (folder / "depth" / f"{i:03d}.png").write_bytes(blob[::-1])
    frames = list(FolderSource(folder).frames())
    assert len(frames) == 25 and all(f.error is not None for f in frames)  # each counted, none lost


def test_masks_and_depth_into_the_filter_and_projector():
    from ascsw.runtime import DepthProjector, SlidingWindowFilter

    rng = np.random.default_rng(6)
    shapes = [(0, 0), (0, 5), (1, 1), (3, 4), (5,), (2, 3, 3), (17, 9)]
    dtypes = [np.uint8, np.bool_, np.uint16, np.float32, np.int64, np.float64]
    proj = DepthProjector(50, 50, 4, 3, voxel_size=0.01)
    filtered, projected = Tally(), Tally()
    for _ in range(300):
        m = (rng.random(shapes[rng.integers(len(shapes))]) > 0.5).astype(dtypes[rng.integers(len(dtypes))])
        d = (rng.random(shapes[rng.integers(len(shapes))]) * 3000).astype(dtypes[rng.integers(len(dtypes))])
        ok, out = filtered(SlidingWindowFilter(kernel=(2, 1), window=3, tolerance=1).update, m)
        if ok:  # same shape and dtype back, only pixels the input had
            assert out.shape == m.shape and out.dtype == m.dtype and not np.any((out != 0) & (m == 0))
        ok, pts = projected(proj.project, m, d)
        if ok:
            assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 3 and np.isfinite(pts).all()
            assert len(pts) <= np.count_nonzero(m)
    assert filtered.saw_both() and projected.saw_both()


def test_profile_toml(tmp_path):
    import tomllib

    from ascsw.profiles import PROFILE_DIR, load_profile

    good = tomllib.loads((PROFILE_DIR / "orin-nano.toml").read_text())
    rng = random.Random(7)
    path = tmp_path / "p.toml"

    def toml(v):
        if isinstance(v, dict):
            return "{" + ", ".join(f'"{k}" = {toml(x)}' for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(toml(x) for x in v if x is not None) + "]"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else "inf"
        if isinstance(v, (int, float)):
            return repr(v)
        return json.dumps(str(v))

    tally = Tally()
    for _ in range(150):
        m = mutate(good, rng)
        if not isinstance(m, dict):
            continue
        lines = [f"{k} = {toml(v)}" for k, v in m.items() if v is not None]
        path.write_text("\n".join(lines))
        ok, profile = tally(load_profile, str(path))
        if ok:  # an accepted profile has what every consumer reads
            assert profile["name"] and profile["schema"] == 1
    assert tally.saw_both()
    path.write_text("schema = 1\nname = [unclosed")
    with pytest.raises(AscswError, match="not valid TOML"):
        load_profile(str(path))


def test_checkpoint_headers(tmp_path):
    from ascsw.checkpoint import read_state_dict

    rng = random.Random(8)
    path = tmp_path / "c.safetensors"
    header = {"__metadata__": {"format": "ascsw-checkpoint", "ascsw": json.dumps({"config": {"architecture": "ascnet"}})},
              "w": {"dtype": "F32", "shape": [2, 2], "data_offsets": [0, 16]}}
    tally = Tally()
    for _ in range(200):
        h = json.dumps(mutate(header, rng)).encode()
        body = bytes(16)
        cut = rng.random() < 0.3
        if cut:
            h = h[: rng.randrange(len(h))]
        wrong_size = rng.random() >= 0.8
        size = len(h) if not wrong_size else rng.choice([0, 2 ** 40, len(h) + 100])
        path.write_bytes(struct.pack("<Q", size) + h + body)
        ok, result = tally(read_state_dict, path)
        if cut or wrong_size:  # a header cut short or a size that is not the header's is always refused
            assert not ok, (h, size)
        elif ok:
            state, _ = result
            assert all(tuple(v.shape) == (2, 2) for v in state.values())
    assert tally.saw_both()


# ---- nesting and size: every parser refuses what would recurse or allocate without bound -----------------------

def nested_text(rng: random.Random, depth: int) -> str:
    """A JSON value nested ``depth`` levels, mixing arrays and objects; sometimes cut short or padded."""
    opens, closes = [], []
    for _ in range(depth):
        if rng.random() < 0.5:
            opens.append("[")
            closes.append("]")
        else:
            opens.append('{"k": ')
            closes.append("}")
    inner = rng.choice(["1", '"[[[{{"', "[]", "{}", "null"])
    text = "".join(opens) + inner + "".join(reversed(closes))
    if rng.random() < 0.2:
        text = text[: rng.randrange(len(text) + 1)]
    return text


DEPTHS = [1, 2, 10, 63, 64, 65, 100, 999, 1000, 5000, 100_000]


def test_nested_json_in_every_json_reader(tiny_bundle, tmp_path):
    """Manifests (through the Bundle), sequence.json, stored corpus results, embedded metadata, safetensors
    headers: whatever the nesting, accepted or one AscswError; never a RecursionError."""
    import shutil

    from ascsw.corpus.jobs import _load_done
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.documents import MAX_DEPTH, load_json
    from ascsw.runtime.io.sources import read_sequence_json
    from ascsw.runtime.segmenter import read_onnx_metadata

    rng = random.Random(9)
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    good = (tiny_bundle / "manifest.json").read_text()
    seq = tmp_path / "sequence.json"
    results = tmp_path / "recordings"
    results.mkdir()
    for i in range(60):
        depth = rng.choice(DEPTHS)
        doc = nested_text(rng, depth)
        try:
            load_json(doc, "x")
            assert depth <= MAX_DEPTH  # anything deeper must have been refused
        except AscswError:
            pass
        (b / "manifest.json").write_text(good[:-1] + ', "x": ' + doc + "}")
        accepts_or_refuses(Bundle, b)
        seq.write_text('{"fps": 30, "x": ' + doc + "}")
        accepts_or_refuses(read_sequence_json, seq)
        (results / f"{i}.json").write_text(doc)
        _load_done(results, "key")  # never raises: a damaged result is redone
        accepts_or_refuses(read_onnx_metadata, _onnx_with_metadata(doc), "m.onnx")


def _onnx_with_metadata(text: str) -> bytes:
    """A minimal ModelProto (field 14: metadata_props {key, value}), hand-encoded so no onnx is needed."""
    def varint(n):
        out = b""
        while True:
            byte, n = n & 0x7F, n >> 7
            out += bytes([byte | (0x80 if n else 0)])
            if not n:
                return out

    def field(num, payload):
        return varint(num << 3 | 2) + varint(len(payload)) + payload

    entry = field(1, b"ascsw") + field(2, text.encode())
    return field(14, entry)


def test_nested_and_dotted_toml_profiles(tmp_path):
    from ascsw.profiles import PROFILE_DIR, load_profile

    rng = random.Random(10)
    base = (PROFILE_DIR / "orin-nano.toml").read_text()
    path = tmp_path / "p.toml"
    for _ in range(40):
        depth = rng.choice(DEPTHS)
        kind = rng.randrange(4)
        if kind == 0:
            extra = "x = " + "[" * depth + "]" * depth
        elif kind == 1:
            extra = "x = " + "{a = " * depth + "1" + "}" * depth
        elif kind == 2:
            extra = "x" + ".x" * depth + " = 1"
        else:
            extra = "[" + ".".join(["t"] * depth) + "]\ny = 1"
        if rng.random() < 0.2:
            extra = extra[: rng.randrange(len(extra) + 1)]
        path.write_text(base + "\n[extra]\n" + extra + "\n" if kind < 3 else base + "\n" + extra + "\n")
        accepts_or_refuses(load_profile, str(path))


def test_documents_larger_than_their_kind(tmp_path):
    from ascsw.runtime.documents import load_json, load_toml, read_json

    rng = random.Random(11)
    for _ in range(30):
        cap = rng.choice([10, 100, 1000])
        n = rng.randrange(0, 3 * cap)
        doc = json.dumps(["x" * n])
        try:
            load_json(doc, "d.json", max_bytes=cap)
            assert len(doc) <= cap
        except AscswError:
            assert len(doc) > cap
        p = tmp_path / "d.json"
        p.write_text(doc)
        try:
            read_json(p, max_bytes=cap)
            assert len(doc) <= cap
        except AscswError as exc:
            assert "larger than" in str(exc)
        accepts_or_refuses(load_toml, f'a = "{"y" * n}"', "p.toml", cap)


def test_image_headers_claiming_any_size():
    """Random sizes written into real PNG, JPEG and BMP headers: decoded within the pixel cap, else one
    AscswError; never an allocation of what the header claims above the cap."""
    import cv2

    from ascsw.runtime.io.images import MAX_IMAGE_PIXELS, decode_encoded

    rng = random.Random(12)
    small = np.zeros((4, 6, 3), np.uint8)
    png = bytearray(cv2.imencode(".png", small)[1].tobytes())
    jpg = bytearray(cv2.imencode(".jpg", small)[1].tobytes())
    bmp = bytearray(cv2.imencode(".bmp", small)[1].tobytes())
    sof = jpg.index(b"\xff\xc0")
    sides = [0, 1, 4, 6, 255, 4096, 8191, 8192, 32767, 32768, 65535]
    for _ in range(300):
        w, h = rng.choice(sides), rng.choice(sides)
        kind = rng.randrange(3)
        if kind == 0:
            data = bytearray(png)
            data[16:24] = struct.pack(">II", w, h)
        elif kind == 1:
            data = bytearray(jpg)
            data[sof + 5:sof + 9] = struct.pack(">HH", h, w)
        else:
            data = bytearray(bmp)
            data[18:26] = struct.pack("<ii", w, -h if rng.random() < 0.5 else h)
        if rng.random() < 0.3:
            data = data[: rng.randrange(len(data) + 1)]
        try:
            img = decode_encoded(bytes(data), "x")
            assert img.shape[0] * img.shape[1] <= MAX_IMAGE_PIXELS
        except AscswError:
            pass
