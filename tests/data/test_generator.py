import json

import numpy as np

from ascsw.cli import data as data_cli
from ascsw.data.io import find_pairs, find_sequences, read_mask
from ascsw.data.oblique import render_sequence
from ascsw.data.topdown import topdown_sample


def test_topdown_is_deterministic_and_masks_are_binary():
    a, b = topdown_sample(7, 3, 128), topdown_sample(7, 3, 128)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], topdown_sample(8, 3, 128)[0])
    assert set(np.unique(a[1])) <= {0, 255}


def test_topdown_cable_pixels_carry_the_cable_colour():
    # a black floor with a white cable would separate trivially; instead check that masked pixels differ
    # from the floor right next to them on average (the mask sits on the drawn cable, not beside it)
    rgb, mask = next((s for s in (topdown_sample(1, i, 128) for i in range(20)) if s[1].any()))
    import cv2

    ring = cv2.dilate(mask, np.ones((5, 5), np.uint8)) & ~mask
    inside, around = rgb[mask > 0].mean(0), rgb[ring > 0].mean(0)
    assert np.abs(inside - around).max() > 10


def test_oblique_sequence_is_deterministic():
    a = list(render_sequence(3, 0, frames=3, width=160, height=120))
    b = list(render_sequence(3, 0, frames=3, width=160, height=120))
    for fa, fb in zip(a, b):
        assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.mask, fb.mask)
        assert np.array_equal(fa.depth, fb.depth)


def test_depth_is_geometrically_consistent_with_the_floor_and_wall():
    """Back-projected valid pixels lie on the floor plane (z = 0) or on the wall (x = wall_x)."""
    seq = render_sequence(5, 1, frames=2, width=320, height=240, depth_noise=False)
    frames, info = list(seq), seq.info
    k = info["intrinsics"]
    for f in frames:
        v, u = np.nonzero(f.depth)
        z = f.depth[v, u] / 1000.0
        pts = np.stack([(u - k["cx"]) / k["fx"] * z, (v - k["cy"]) / k["fy"] * z, z], 1)
        world = pts @ np.asarray(f.pose["rotation"]).T + np.asarray(f.pose["position"])
        on_floor = np.abs(world[:, 2]) < 0.004
        on_wall = np.abs(world[:, 0] - info["scene"]["wall_x"]) < 0.004 + 0.0005 * z
        assert (on_floor | on_wall).mean() > 0.999
        assert on_floor.mean() > 0.3
        assert 0.2 <= f.pose["height_m"] <= 0.5 and 19 <= f.pose["pitch_deg"] <= 61


def test_depth_noise_grows_with_distance():
    noisy = list(render_sequence(5, 1, frames=1, width=320, height=240))[0].depth.astype(float)
    clean = list(render_sequence(5, 1, frames=1, width=320, height=240, depth_noise=False))[0].depth.astype(float)
    valid = (noisy > 0) & (clean > 0)
    err = (noisy - clean)[valid]
    z = clean[valid] / 1000
    lo, hi = np.quantile(z, [0.25, 0.75])
    near, far = np.abs(err[z < lo]).mean(), np.abs(err[z > hi]).mean()
    assert hi > 1.3 * lo and far > 1.3 * near
    assert (noisy == 0).mean() > 0.005  # invalid pixels exist


def test_cables_persist_and_some_distractors_flicker():
    seq = render_sequence(11, 0, frames=30, width=160, height=120)
    frames, info = list(seq), seq.info
    assert all(f.mask.any() for f in frames)
    kinds = {d["kind"] for d in info["scene"]["distractors"]}
    assert {"baseboard", "flickering_shadow", "seams_and_grout"} <= kinds
    assert any(d["frames_on"] < d["period"] for d in info["scene"]["distractors"] if d["kind"] == "flickering_shadow")


def test_cli_writes_plain_files_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "ob"
    assert data_cli.main(["oblique", "-o", str(out), "--sequences", "1", "--frames", "3",
                          "--frame-size", "120x160", "-q"]) == 0
    seq = find_sequences(out)[0]
    assert len(seq) == 3 and seq.info["intrinsics"]["width"] == 160
    meta = json.loads((out / "seq_000" / "sequence.json").read_text())
    assert meta["depth_scale"] == 0.001 and len(meta["frames"]) == 3
    assert data_cli.main(["oblique", "-o", str(out), "--sequences", "1", "--frames", "1", "-q"]) == 1
    assert "--force" in capsys.readouterr().err
    td = tmp_path / "td"
    assert data_cli.main(["topdown", "-o", str(td), "-n", "4", "--frame-size", "64x64", "-q"]) == 0
    pairs = find_pairs(td)
    assert len(pairs) == 4 and read_mask(pairs[0][1]).shape == (64, 64)


def test_hard_negatives_add_structure_but_never_change_the_mask():
    plain_rgb, plain_mask = topdown_sample(5, 2, 96)
    rgb, mask = topdown_sample(5, 2, 96, hard_negatives=1.0)
    assert np.array_equal(mask, plain_mask)  # negatives are not cables
    assert not np.array_equal(rgb, plain_rgb)
    again = topdown_sample(5, 2, 96, hard_negatives=1.0)
    assert np.array_equal(again[0], rgb)


def test_parallel_rendering_writes_the_same_files_as_serial(tmp_path):
    from ascsw.data.io import write_oblique

    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    write_oblique(serial, 2, 2, seed=5, width=80, height=60)
    done = []
    write_oblique(parallel, 2, 2, seed=5, width=80, height=60, progress=done.append, workers=2)
    assert sum(done) == 4
    files = sorted(p.relative_to(serial) for p in serial.rglob("*") if p.is_file())
    assert len(files) == 2 * 5 * 2 + 2 + 1  # rgb, mask, depth, instance, distractor per frame
    for rel in files:
        assert (serial / rel).read_bytes() == (parallel / rel).read_bytes(), rel


def _floor_px_of(frame, k, depth, ids):
    """World floor points of the pixels where ``ids`` is nonzero, as floor-texture pixel coordinates."""
    from ascsw.data.oblique import _floor_px

    v, u = np.nonzero(ids & (depth > 0))
    z = depth[v, u] / 1000.0
    pts = np.stack([(u - k["cx"]) / k["fx"] * z, (v - k["cy"]) / k["fy"] * z, z], 1)
    world = pts @ np.asarray(frame.pose["rotation"]).T + np.asarray(frame.pose["position"])
    fx, fy = _floor_px(world[:, 0], world[:, 1])
    return np.round(fy).astype(int), np.round(fx).astype(int)


def test_instances_cover_the_mask_and_each_lies_on_its_own_cable():
    import cv2

    seq = render_sequence(2026, 5, frames=4, depth_noise=False)
    frames, k, scene = list(seq), seq.info["intrinsics"], seq.scene
    ids = [c["instance_id"] for c in seq.info["scene"]["cables"]]
    assert ids == list(range(1, len(scene.cable_layers) + 1)) and len(ids) >= 2
    union = np.zeros_like(scene.cable_mask)
    for layer in scene.cable_layers:
        union |= (layer > 0).astype(np.uint8)
    assert np.array_equal(union, scene.cable_mask)  # the layers are the cables, all of them
    seen = set()
    for f in frames:
        assert np.array_equal(f.instances > 0, f.mask > 0)
        for cable in np.unique(f.instances[f.instances > 0]):
            rows, cols = _floor_px_of(f, k, f.depth, f.instances == cable)
            near = {c: cv2.dilate(layer, np.ones((7, 7), np.uint8))[rows, cols] > 0
                    for c, layer in zip(ids, scene.cable_layers)}
            # on its own cable; a pixel can be near another cable only where they cross
            assert near[cable].mean() > 0.97, (f.index, cable, near[cable].mean())
            others = [near[c].mean() for c in ids if c != cable]
            assert not others or max(others) < 0.5
            seen.add(int(cable))
    assert len(seen) >= 2


def test_distractor_pixels_follow_each_shadows_flicker():
    seq = render_sequence(2026, 5, frames=40, width=320, height=240)
    frames = list(seq)
    shadows = {d["distractor_id"]: d for d in seq.info["scene"]["distractors"] if d["kind"] == "flickering_shadow"}
    on_in = {s: [] for s in shadows}
    for f in frames:
        present = set(np.unique(f.distractors).tolist()) - {0}
        for s, d in shadows.items():
            lit = (f.index + d["phase"]) % d["period"] < d["frames_on"]
            if s in present:
                assert lit, (f.index, s)  # a shadow's pixels appear only while it is on
            on_in[s].append(s in present)
    flickering = [s for s, seen in on_in.items() if any(seen) and not all(seen)]
    assert flickering, on_in  # some shadow is seen on and off
    assert any(255 in np.unique(f.distractors) for f in frames)  # the door threshold, seen in this sequence
    assert any(254 in np.unique(f.distractors) for f in frames)  # the baseboard


def test_instance_and_distractor_images_are_written_and_read_back(tmp_path):
    from ascsw.data.io import write_oblique

    write_oblique(tmp_path / "ob", 1, 3, seed=2026, width=160, height=120)
    seq = find_sequences(tmp_path / "ob")[0]
    rendered = list(render_sequence(2026, 0, frames=3, width=160, height=120))
    assert seq.has_instances
    for i, f in enumerate(rendered):
        assert np.array_equal(seq.instances(i), f.instances) and np.array_equal(seq.distractors(i), f.distractors)
