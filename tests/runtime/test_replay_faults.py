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

N = 10


@pytest.fixture(scope="module")
def frames():
    seq = render_sequence(31, 0, frames=N, width=160, height=120, supersample=1)
    return list(seq), seq.info["intrinsics"]


def summary_of(out):
    return json.loads((out / "summary.json").read_text())


def test_malformed_messages_are_counted_and_the_good_frames_replayed(tmp_path, tiny_bundle, frames, capsys):
    fs, k = frames
    bag = tmp_path / "bad_bag"
    bad_colour = {1: {"height": 0}, 2: {"step": 0}, 3: {"step": 10}, 4: {"data": np.zeros(10, np.uint8)},
                  5: {"encoding": "yuv422"}, 9: {"encoding": "16UC1", "step": 320}}
    # frame 8's depth arrives as a colour image: its depth is lost, its mask kept (not a shape error downstream)
    write_realsense_bag(bag, fs, k, ros=2, colour_fields=bad_colour,
                        depth_fields={6: {"step": 0}, 7: {"encoding": "8UC1"}, 8: {"encoding": "mono8", "step": 160}})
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
    assert "holds 10 bytes" in reasons and "holds 16UC1 images, not colour" in reasons
    assert s["depth_failed"] == 3 and {f["index"] for f in s["depth_failures"]} == {6, 7, 8}
    assert "holds mono8 images, not depth" in " ".join(f["error"] for f in s["depth_failures"])
    assert s["frames_with_points"] == 1  # frame 0 only: 6, 7 and 8 lost their depth, the rest their colour
    assert "3 with undecodable depth" in text.out
    assert s["depth_undecodable"] == 3 and s["depth_mismatched"] == 0
    assert "0 with depth not matching the colour image or the intrinsics" in text.out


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


def test_a_bad_camera_info_is_named_by_where_it_came_from(tmp_path, tiny_bundle, frames, capsys):
    """Issue 21 re-check NEW-12: camera_info K with NaN said "fx must be a finite number, got nan", naming neither
    the bag and topic nor --intrinsics."""
    fs, k = frames
    bag = tmp_path / "nank"
    write_realsense_bag(bag, fs[:2], {**k, "fx": float("nan")}, ros=2)
    out = tmp_path / "o"
    assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err.strip()
    assert "nank" in err and "/camera/camera/aligned_depth_to_color/camera_info" in err and "fx" in err, err
    assert "--intrinsics" in err and len(err.splitlines()) == 1 and not out.exists()
    assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                         "--intrinsics", "1e-300", "1e-300", "80", "60"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("ascsw-run: error: --intrinsics 1e-300 1e-300 80 60:") and "focal" in err, err


RUN_SLOWLY = """
import sys, time
from ascsw.runtime import pipeline
def slowed(real):
    def slow(self, *a, **k):
        time.sleep(0.2)
        return real(self, *a, **k)
    return slow
# what replay calls per frame: process, or finish where the network runs one frame ahead
pipeline.Pipeline.process = slowed(pipeline.Pipeline.process)
pipeline.Pipeline.finish = slowed(pipeline.Pipeline.finish)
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


# ---- a full disk: one message, exit 1, nothing half-written or reported complete ------------------------------

@pytest.fixture
def small_disk(tmp_path):
    """A 1 MB tmpfs (real ENOSPC), where this process may mount one (root with CAP_SYS_ADMIN); else skipped."""
    from tests.conftest import mounted_tmpfs

    with mounted_tmpfs(tmp_path / "disk", "size=1m") as mnt:
        yield mnt


def test_a_full_disk_loses_no_overlay_silently(tmp_path, tiny_bundle, small_disk, capsys):
    """The issue's case on a real full filesystem: --save-overlays used to lose 38 of 40 overlays with one libpng
    line and say exit 0, complete: true."""
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(40):  # noise compresses badly: 40 overlays of ~57 KB do not fit in 1 MB
        cv2.imwrite(str(frames / f"{i:03d}.png"), rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
    out = small_disk / "out"
    rc = run_cli.main([str(frames), "--bundle", str(tiny_bundle), "-o", str(out), "--save-overlays", "-q"])
    text = capsys.readouterr()
    assert rc == 1, text.out
    assert "No space left on device" in text.err and "Traceback" not in text.err
    assert len(text.err.strip().splitlines()) == 1 and "wrote" not in text.out
    assert list(small_disk.iterdir()) == []  # no output, no staging left behind


class _FillingStream:
    """A file whose writes fail with ENOSPC once ``room`` bytes have gone in (what a full disk does)."""

    def __init__(self, real, room):
        self.real, self.room = real, room

    def write(self, data):
        import errno

        if self.room < len(data):
            raise OSError(errno.ENOSPC, "No space left on device", self.real.name)
        self.room -= len(data)
        return self.real.write(data)

    def __getattr__(self, name):
        return getattr(self.real, name)


def test_a_full_disk_while_writing_the_output_bag_is_one_message(tmp_path, tiny_bundle, frames, monkeypatch, capsys):
    """Fault injected at the bag's write call (the bag writer's own file), for every machine."""
    import builtins

    from ascsw.runtime.io import bags

    fs, k = frames
    seqs = tmp_path / "s"
    from ascsw.data.io import write_oblique

    write_oblique(seqs, 1, 6, seed=3, width=160, height=120)
    monkeypatch.setattr(bags, "open", lambda *a, **kw: _FillingStream(builtins.open(*a, **kw), 500), raising=False)
    out = tmp_path / "out"
    rc = run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    text = capsys.readouterr()
    assert rc == 1 and "No space left on device" in text.err and "Traceback" not in text.err
    assert len(text.err.strip().splitlines()) == 1 and not out.exists() and not list(tmp_path.glob(".out*"))


def test_a_full_disk_while_writing_the_eval_report_is_one_message(tmp_path, tiny_bundle, monkeypatch, capsys):
    import errno
    from pathlib import Path

    from ascsw.cli import eval as eval_cli
    from ascsw.data.io import write_oblique

    seqs = tmp_path / "s"
    write_oblique(seqs, 1, 3, seed=3, width=160, height=120)
    real = Path.write_text

    def full(self, *a, **kw):
        if self.name.startswith(".eval.md"):
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "write_text", full)
    rc = eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(seqs), "-o", str(tmp_path / "eval.md"), "-q",
                        "--backend", "onnxruntime"])
    err = capsys.readouterr().err
    assert rc == 1 and "No space left on device" in err and "Traceback" not in err
    assert not (tmp_path / "eval.md").exists() and not list(tmp_path.glob(".eval.md*"))


# ---- two runs to one output ------------------------------------------------------------------------------------

RUN_UNTIL_FLAG = """
import os, sys, time
from ascsw.runtime import pipeline
flag = os.environ["ASCSW_TEST_GO"]
def waiting(real):
    def wait(self, *a, **k):
        deadline = time.time() + 300
        while not os.path.exists(flag) and time.time() < deadline:
            time.sleep(0.05)
        return real(self, *a, **k)
    return wait
# what replay calls per frame: process, or finish where the network runs one frame ahead
pipeline.Pipeline.process = waiting(pipeline.Pipeline.process)
pipeline.Pipeline.finish = waiting(pipeline.Pipeline.finish)
from ascsw.cli.run import main
sys.exit(main(sys.argv[1:]))
"""


def test_two_overlapping_runs_to_one_output_never_both_say_wrote(tmp_path, tiny_bundle):
    """The issue's case: the first run starts, the second starts and finishes while the first is still writing;
    both used to say "wrote", the second's output silently replaced by the first's. The first run is held (at its
    first frame) until the second has finished, so the overlap is certain."""
    import os

    from ascsw.data.io import write_oblique

    seqs = tmp_path / "s"
    write_oblique(seqs, 1, 4, seed=3, width=160, height=120)
    out = tmp_path / "out"
    args = [str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]
    go = tmp_path / "go"
    first = subprocess.Popen([sys.executable, "-c", RUN_UNTIL_FLAG] + args, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env={**os.environ, "ASCSW_TEST_GO": str(go)})
    deadline = time.time() + 120
    while not list(tmp_path.glob(".out.*.tmp")) and time.time() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(".out.*.tmp")), "the first run never started staging"
    second = subprocess.run([sys.executable, "-m", "ascsw.cli.run"] + args, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and "wrote" in second.stdout, second.stderr
    written = (out / "summary.json").read_bytes()
    go.write_text("go")
    first_out, first_err = first.communicate(timeout=300)
    assert first.returncode == 1 and "wrote" not in first_out, (first_out, first_err)
    assert "appeared while this run was writing" in first_err and "Traceback" not in first_err, first_err
    assert len(first_err.strip().splitlines()) == 1
    assert (out / "summary.json").read_bytes() == written  # the second run's output, whole and untouched
    assert not list(tmp_path.glob(".out*"))


def test_a_run_that_processes_no_frame_writes_nothing_even_with_force(tmp_path, tiny_bundle, capsys):
    """An adversarial pass: a folder of undecodable images replaced a good earlier output (--force) with an empty
    bag, and exited 1, which says nothing was written."""
    from ascsw.data.io import write_oblique

    seqs = tmp_path / "seqs"
    write_oblique(seqs, 1, 3, seed=3, width=160, height=120)
    out = tmp_path / "o"
    assert run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 0
    good = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    for png in (seqs / "seq_000" / "rgb").glob("*.png"):
        png.write_bytes(b"not a png")
    capsys.readouterr()
    assert run_cli.main([str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(out), "-q", "--force"]) == 1
    err = capsys.readouterr().err.strip()
    assert "no frame could be processed (3 read, 3 failed: frame 0:" in err and "left as it was" in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == good
    assert not list(tmp_path.glob(".o.*"))  # the staging folder is gone
