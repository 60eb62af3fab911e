"""One rule for every label mask, a folder's mask/ files and a bag's label topic alike (issue 21, adversarial
re-check NEW-9): a pixel is cable where its value is nonzero, 8- or 16-bit, read unchanged. Folder masks were
read as greyscale > 127, so a mono8 0/1 mask or a 16-bit 0/1000 mask read as no cable at all, silently, while a
bag's label topic counted nonzero. Colour masks are cable where any channel is nonzero; a mask with alpha or a
lossy (JPEG) mask is refused with a message naming it."""
import json
import types

import cv2
import numpy as np
import pytest

from ascsw.errors import AscswError

CABLE = np.zeros((24, 32), bool)
CABLE[10:14, 3:29] = True  # 104 cable pixels


def write(path, array):
    assert cv2.imwrite(str(path), array)
    return path


@pytest.mark.parametrize("name, array", [
    ("m255.png", CABLE.astype(np.uint8) * 255),
    ("m01.png", CABLE.astype(np.uint8)),  # the case: read as no cable
    ("m16.png", CABLE.astype(np.uint16) * 1000),  # the case: read as no cable
    ("m16_1.png", CABLE.astype(np.uint16)),
    ("palette_like.png", np.dstack([CABLE.astype(np.uint8) * 128, np.zeros_like(CABLE, np.uint8),
                                    np.zeros_like(CABLE, np.uint8)])),  # a colour mask, cable in one channel
    ("m01.bmp", CABLE.astype(np.uint8)),
])
def test_a_folder_mask_is_cable_where_nonzero(tmp_path, name, array):
    from ascsw.data.io import read_mask

    got = read_mask(write(tmp_path / name, array))
    assert got.dtype == bool and np.array_equal(got, CABLE), int(got.sum())


@pytest.mark.parametrize("name, array, words", [
    ("alpha.png", np.dstack([np.zeros((24, 32, 3), np.uint8), CABLE.astype(np.uint8) * 255]), "alpha"),
    ("lossy.jpg", CABLE.astype(np.uint8) * 255, "JPEG"),
])
def test_a_mask_whose_meaning_is_unclear_is_refused_naming_the_file(tmp_path, name, array, words):
    from ascsw.data.io import read_mask

    path = write(tmp_path / name, array)
    with pytest.raises(AscswError, match=words) as err:
        read_mask(path)
    assert name in str(err.value) and "nonzero" in str(err.value)


def test_the_rule_is_one_function_for_decoded_images():
    from ascsw.runtime.io.images import label_mask

    assert np.array_equal(label_mask(CABLE.astype(np.uint8), "x"), CABLE)
    assert np.array_equal(label_mask(np.repeat(CABLE[..., None], 3, 2).astype(np.uint8) * 7, "x"), CABLE)
    for bad in (np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 2), np.uint8)):
        with pytest.raises(AscswError, match="x:"):
            label_mask(bad, "x")


def frames_with(mask):
    from ascsw.data.oblique import render_sequence

    seq = render_sequence(4, 0, frames=3, width=32, height=24, supersample=1)
    return [types.SimpleNamespace(rgb=f.rgb, depth=f.depth, mask=mask) for f in seq], seq.info["intrinsics"]


@pytest.mark.parametrize("mask", [CABLE.astype(np.uint8), CABLE.astype(np.uint8) * 255, CABLE.astype(np.uint16) * 1000],
                         ids=["mono8 0/1", "mono8 0/255", "16UC1 0/1000"])
def test_a_bag_label_topic_follows_the_same_rule(tmp_path, mask):
    pytest.importorskip("rosbags")
    from ascsw.data.labelled_bag import LabelledBag
    from ascsw.data.rosbag import write_realsense_bag

    frames, k = frames_with(mask)
    write_realsense_bag(tmp_path / "bag", frames, k, mask_topic="/labels/cable")
    bag = LabelledBag(tmp_path / "bag", "/labels/cable")
    try:
        labels = [f.label for f in bag.frames()]
    finally:
        bag.close()
    assert len(labels) == 3 and all(lb is not None and np.array_equal(lb, CABLE) for lb in labels)


def test_a_bag_label_with_alpha_is_refused_per_frame_and_said(tmp_path):
    from ascsw.runtime.io.images import decode_label

    msg = types.SimpleNamespace(encoding="rgba8", height=2, width=2, step=8, is_bigendian=0, data=bytes(16))
    with pytest.raises(AscswError, match="/labels/cable.*alpha"):
        decode_label(msg, "/labels/cable")
    ok = types.SimpleNamespace(encoding="mono8", height=1, width=3, step=3, is_bigendian=0, data=bytes([0, 1, 200]))
    assert decode_label(ok, "/labels/cable").tolist() == [[False, True, True]]


def test_ascsw_eval_reads_a_0_1_mask_folder_as_it_reads_the_same_masks_at_0_255(tiny_bundle, tmp_path, capsys):
    """End to end: the same sequence with its masks rewritten as 0/1 and as 16-bit 0/1000 scores exactly as
    with the generator's 0/255 masks (the unchanged reader saw no cable in either)."""
    import shutil

    from ascsw.cli import eval as eval_cli
    from ascsw.data.io import write_oblique

    base = tmp_path / "m255"
    write_oblique(base, 1, 3, seed=4, width=160, height=120)
    variants = {"m01": lambda m: (m > 0).astype(np.uint8), "m16": lambda m: (m > 0).astype(np.uint16) * 1000}
    for name, convert in variants.items():
        shutil.copytree(base, tmp_path / name)
        for p in (tmp_path / name).glob("seq_000/mask/*.png"):
            write(p, convert(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)))

    def scores(data):
        assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "--format", "json", "-q",
                              "--sw", "off", "--obstacles", "off"]) == 0
        (row,) = json.loads(capsys.readouterr().out)["rows"]
        return {k: row[k] for k in ("cable_iou", "miou", "mean_frame_cable_iou", "frames")}

    want = scores(base)
    assert want["frames"] == 3
    for name in variants:
        assert scores(tmp_path / name) == want, name
