"""Field data: a bad frame never costs the good ones; nothing is lost without a word; interrupted runs leave nothing."""
import json
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
from ascsw.cli import run as run_cli  # noqa: E402
from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402

N = 8


@pytest.fixture(scope="module")
def frames():
    seq = render_sequence(31, 0, frames=N, width=160, height=120, supersample=1)
    return list(seq), seq.info["intrinsics"]


def summary_of(out):
    return json.loads((out / "summary.json").read_text())


def test_malformed_messages_are_counted_and_the_good_frames_replayed(tmp_path, tiny_bundle, frames, capsys):
    fs, k = frames
    bag = tmp_path / "bad_bag"
    bad_colour = {1: {"height": 0}, 2: {"step": 0}, 3: {"step": 10}, 4: {"data": np.zeros(10, np.uint8)}, 5: {"encoding": "yuv422"}}
    write_realsense_bag(bag, fs, k, ros=2, colour_fields=bad_colour, depth_fields={6: {"step": 0}, 7: {"encoding": "8UC1"}})
    out = tmp_path / "out"
    rc = run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    text = capsys.readouterr()
    assert rc == 3, text.err  # written, but not complete
    assert "Traceback" not in text.err
    s = summary_of(out)
    assert s["frames"] == N and s["processed"] == N - len(bad_colour) and s["failed"] == len(bad_colour)
    assert {f["index"] for f in s["failures"]} == set(bad_colour)
    reasons = " ".join(f["error"] for f in s["failures"])
    assert "must be positive" in reasons and "shorter than a row" in reasons and "yuv422" in reasons
    assert "holds 10 bytes" in reasons
    assert s["depth_failed"] == 2 and {f["index"] for f in s["depth_failures"]} == {6, 7}
    assert s["frames_with_points"] == 1  # frame 0 only: 6 and 7 lost their depth, the rest their colour
    assert "2 with undecodable depth" in text.out


def test_video_whose_container_promises_more_frames_than_it_decodes(tmp_path, tiny_bundle, capsys):
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    rng = np.random.default_rng(0)
    for _ in range(20):
        w.write(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
    w.release()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    out = tmp_path / "out"
    rc = run_cli.main([str(cut), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    capsys.readouterr()
    s = summary_of(out)
    assert s["container_frames"] == 20 and s["frames"] < 20
    assert rc == 3 and any("the container says 20 frames" in n for n in s["notes"])


def test_output_that_is_an_input_is_refused_even_with_force(tmp_path, tiny_bundle, frames, capsys):
    from ascsw.data.io import write_oblique

    seqs = tmp_path / "seqs"
    write_oblique(seqs, 1, 2, seed=3, width=160, height=120)
    for out in (seqs / "seq_000", seqs, seqs / "seq_000" / "rgb", tiny_bundle):
        rc = run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "--force", "-q"])
        assert rc == 1 and "would destroy it" in capsys.readouterr().err
    assert len(list((seqs / "seq_000" / "rgb").iterdir())) == 2 and (tiny_bundle / "manifest.json").is_file()


def test_nan_intrinsics_are_refused(tmp_path, tiny_bundle, capsys):
    from ascsw.data.io import write_oblique
    from ascsw.errors import AscswError
    from ascsw.runtime import DepthProjector

    for bad in ({"fx": float("nan")}, {"cy": float("inf")}, {"depth_scale": float("nan")}):
        kw = {"fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 40.0, **bad}
        with pytest.raises(AscswError, match="finite"):
            DepthProjector(**kw)
    with pytest.raises(AscswError, match="finite"):
        DepthProjector(100, 100, 50, 40, height=float("nan"), pitch_deg=30)
    with pytest.raises(AscswError, match="finite"):
        DepthProjector.from_camera_info({"k": [float("nan"), 0, 1, 0, 1, 1, 0, 0, 1]})
    seqs = tmp_path / "s"
    write_oblique(seqs, 1, 2, seed=3, width=160, height=120)
    out = tmp_path / "o"
    assert run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                         "--intrinsics", "nan", "100", "80", "60"]) == 1
    assert "finite" in capsys.readouterr().err and not out.exists()
    meta = seqs / "seq_000" / "sequence.json"
    info = json.loads(meta.read_text())
    for change in ({"fps": 0}, {"fps": "fast"}, {"intrinsics": {**info["intrinsics"], "fy": None}}):
        meta.write_text(json.dumps({**info, **change}))
        assert run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 1
        err = capsys.readouterr().err
        assert "sequence.json" in err and "Traceback" not in err and not out.exists()


RUN_SLOWLY = """
import sys, time
from ascsw.runtime import pipeline
real = pipeline.Pipeline.process
def slow(self, *a, **k):
    time.sleep(0.2)
    return real(self, *a, **k)
pipeline.Pipeline.process = slow
from ascsw.cli.run import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_an_interrupted_run_leaves_nothing_behind_on_the_next_run(tmp_path, tiny_bundle, sig):
    from ascsw.data.io import write_oblique

    seqs = tmp_path / "s"
    write_oblique(seqs, 1, 30, seed=3, width=160, height=120)
    out = tmp_path / "out"
    args = [str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]
    proc = subprocess.Popen([sys.executable, "-c", RUN_SLOWLY] + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while not list(tmp_path.glob(".out.*.tmp")) and time.time() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(".out.*.tmp")), "the run never started staging"
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert not out.exists()
    if sig == signal.SIGTERM:
        assert proc.returncode == 143 and b"Traceback" not in err
        assert not list(tmp_path.glob(".out*")), "SIGTERM must remove the staging folder"
    else:
        assert list(tmp_path.glob(".out.*.tmp"))  # a killed process cannot clean up...
    assert run_cli.main(args[:-1] + ["-q"]) == 0  # ...so the next run writing there does
    assert out.is_dir() and not list(tmp_path.glob(".out*"))
