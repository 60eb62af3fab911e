"""Numbers that create resources (threads, processes, seconds, frames, pixels) are bounded above and below in every
command: NaN, inf, negative, zero where it means nothing and absurdly large values each end in one message naming
the option and the range, before any work (the issue: --threads 0 silently became 2, -1 was printed in the report,
--duration -1/nan ran the minimum, inf hung, --threads 100000 took 3 GB on onnxruntime and 16 GB in ascsw-run)."""
import importlib
import os
import time

import pytest

BIG = "100000"


def run(tool, argv, capsys):
    main = importlib.import_module(f"ascsw.cli.{tool}").main
    t0 = time.time()
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out, time.time() - t0


CASES = [
    ("bench", ["--threads", "0"], "--threads"),
    ("bench", ["--threads", "-1"], "--threads"),
    ("bench", ["--threads", BIG], "--threads"),
    ("bench", ["--duration", "-1"], "--duration"),
    ("bench", ["--duration", "nan"], "--duration"),
    ("bench", ["--duration", "inf"], "--duration"),
    ("bench", ["--duration", "0"], "--duration"),
    ("bench", ["--duration", "1e9"], "--duration"),
    ("bench", ["--frame-size", "100000x100000"], "--frame-size"),
    # rendered at 1x1, the camera's focal length was under a pixel: the projector's message named --intrinsics
    ("bench", ["--frame-size", "1x1"], "--frame-size '1x1' is too small"),
    # inside the image cap, but rendering at 8192x4096 needs ~30 GB: the bench was killed for memory
    ("bench", ["--frame-size", "8192x4096"], "at most 8,294,400 pixels, 3840x2160"),
    ("data", ["oblique", "-o", "O", "--frame-size", "8192x4096"], "at most 8,294,400 pixels, 3840x2160"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--threads", BIG], "--threads"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--threads", "0"], "--threads"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--voxel", "nan"], "--voxel"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--voxel", "1e-9"], "--voxel"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--height", "inf"], "--height"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--height", "0.3", "--pitch", "nan"], "--pitch"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--height", "0.3", "--constant-z", "nan"], "--constant-z"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--pair-tolerance", "nan"], "--pair-tolerance"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--pitch", "30"], "--pitch"),  # without --height it had been ignored
    # the SW options say which option was typed (they had said "SW override: `kernel` ...; re-export the bundle")
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-window", "0"], "--sw-window"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-window", "1000000"], "--sw-window"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-kernel", "0", "1"], "--sw-kernel"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-kernel", "100", "100"], "--sw-kernel"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-tolerance", "-1"], "--sw-tolerance"),
    ("run", ["IN", "--bundle", "B", "-o", "O", "--sw-match-distance", "0"], "--sw-match-distance"),
    ("eval", ["--data", "D", "--sw-kernel", "0", "1"], "--sw-kernel"),
    ("eval", ["--data", "D", "--sw-window", "0"], "--sw-window"),
    ("eval", ["--data", "D", "--sw-match-distance", "nan"], "--sw-match-distance"),
    # the sweep's values had been checked by the filter only after every frame was read, and said "SW override"
    ("eval", ["--data", "D", "--sweep", "--sweep-windows", "5", "0"], "--sweep-windows"),
    ("eval", ["--data", "D", "--sweep", "--sweep-tolerances", "-1"], "--sweep-tolerances"),
    ("eval", ["--data", "D", "--sweep", "--sweep-match-distance", "0"], "--sweep-match-distance"),
    ("run", ["--corpus", "C", "--bundle", "B", "-o", "O", "--sw-kernel", "0", "1"], "--sw-kernel"),
    ("run", ["--corpus", "C", "--bundle", "B", "-o", "O", "--workers", BIG], "--workers"),
    ("run", ["--corpus", "C", "--bundle", "B", "-o", "O", "--workers", "0"], "--workers"),
    ("eval", ["--corpus", "C", "--bundle", "B", "-o", "O", "--workers", BIG], "--workers"),
    ("eval", ["--workers", "-3"], "--workers"),
    ("frontier", ["--threads", BIG], "--threads"),
    ("frontier", ["--duration", "inf"], "--duration"),
    ("frontier", ["--workers", BIG], "--workers"),
    ("frontier", ["--frames", "1000000000000"], "--frames"),
    ("frontier", ["--budget-ms", "nan"], "--budget-ms"),
    ("frontier", ["--input-size", "65536x65536"], "--input-size"),
    ("data", ["oblique", "-o", "O", "--workers", BIG], "--workers"),
    ("data", ["oblique", "-o", "O", "--frame-size", "50000x50000"], "--frame-size"),
    ("data", ["oblique", "-o", "O", "--frame-size", "8x8"], "--frame-size '8x8' is too small"),
    ("data", ["oblique", "-o", "O", "--frames", "100000000"], "--frames"),
    ("data", ["topdown", "-o", "O", "--frame-size", "1000000"], "--frame-size"),
    ("data", ["topdown", "-o", "O", "--hard-negatives", "nan"], "--hard-negatives"),
    ("data", ["topdown", "-o", "O", "--seed", "-1"], "--seed"),
    ("export", ["-o", "O", "--calib-frames", BIG], "--calib-frames"),
    ("export", ["-o", "O", "--parity-frames", BIG], "--parity-frames"),
    ("export", ["-o", "O", "--input-size", "16384x16384"], "--input-size"),
    ("train", ["D", "-o", "O", "--threads", BIG], "--threads"),
    ("train", ["D", "-o", "O", "--batch", BIG], "--batch"),
    ("train", ["D", "-o", "O", "--batch", "1"], "--batch"),  # had been a traceback from BatchNorm, after loading
    ("train", ["D", "-o", "O", "--lr", "nan"], "--lr"),
    ("train", ["D", "-o", "O", "--steps", "0"], "--steps"),
    ("train", ["D", "-o", "O", "--zoom-out", "inf"], "--zoom-out"),
    ("train", ["D", "-o", "O", "--input-size", "16384x16384"], "--input-size"),
]


@pytest.mark.parametrize("tool, argv, option", CASES, ids=[f"{t} {' '.join(a[-2:])}" for t, a, _ in CASES])
def test_resource_numbers_out_of_range_are_one_message_before_any_work(tmp_path, tool, argv, option, capsys):
    argv = [str(tmp_path / a) if a in ("IN", "B", "O", "C", "D") else a for a in argv]
    if tool in ("export", "train", "frontier"):
        pytest.importorskip("torch")
    rc, out, seconds = run(tool, argv, capsys)
    assert rc == 1, (out.out, out.err)
    assert option in out.err and "Traceback" not in out.err and len(out.err.strip().splitlines()) == 1, out.err
    assert "re-export the bundle" not in out.err, out.err  # the user typed an option: the fix is the option
    assert not (tmp_path / "O").exists()


def test_the_bounds_name_the_range_and_scale_with_the_machine(capsys):
    from ascsw.runtime.limits import max_threads, max_workers

    rc, out, _ = run("bench", ["--threads", BIG], capsys)
    assert f"1 to {max_threads()}" in out.err
    assert max_threads() >= 4 * (os.cpu_count() or 1) and max_workers() >= 2 * (os.cpu_count() or 1)


def test_the_runtime_api_refuses_absurd_threads_too(tiny_bundle):
    from ascsw.errors import AscswError
    from ascsw.runtime import Pipeline

    for bad in (0, -1, 10 ** 5, 2.5, True):
        with pytest.raises(AscswError, match="threads"):
            Pipeline.from_bundle(tiny_bundle, threads=bad, backend="onnxruntime")


def test_sane_values_still_run(tiny_bundle, tmp_path, capsys):
    rc, out, _ = run("bench", ["--bundle", str(tiny_bundle), "--threads", "1", "--duration", "0.2", "--precision",
                               "fp32", "--sw", "off", "--backend", "onnxruntime", "-o", str(tmp_path / "r.md"), "-q"],
                     capsys)
    assert rc == 0, out.err
    assert ", 1 inference threads;" in (tmp_path / "r.md").read_text()
