"""Corpora: which entries are recordings, pooled results equal one evaluation, faults and resume; Ray gives the
same figures as the local run."""
import json
import shutil
import socket
import time

import pytest

from ascsw.errors import AscswError


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """Three labelled sequence folders, a labelled ROS 2 bag, a broken bag and a stray text file."""
    from ascsw.data.io import write_oblique

    root = tmp_path_factory.mktemp("corpus")
    write_oblique(root / "seqs", 3, 6, seed=51, width=160, height=120)
    for s in sorted((root / "seqs").iterdir()):
        if s.is_dir():
            shutil.move(str(s), root / s.name)
    shutil.rmtree(root / "seqs")
    try:
        from ascsw.data.oblique import render_sequence
        from ascsw.data.rosbag import write_realsense_bag

        seq = render_sequence(52, 0, frames=6, width=160, height=120, supersample=1)
        write_realsense_bag(root / "labelled_bag", list(seq), seq.info["intrinsics"], ros=2,
                            mask_topic="/labels/cable_mask")
    except ImportError:
        pass
    (root / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    (root / "notes.txt.bak").write_text("not a recording")
    return root


def test_what_a_corpus_holds(corpus, tmp_path):
    from ascsw.corpus.recordings import find_recordings

    found, skipped = find_recordings([str(corpus)])
    names = {p.name for p in found}
    assert {"seq_000", "seq_001", "seq_002", "broken.mcap"} <= names  # a bag by its name; reading it will fail
    assert any("notes.txt.bak" in e for e, _ in skipped)
    listing = tmp_path / "corpus.txt"
    listing.write_text(f"# two of them\n{corpus}/seq_000\n{corpus}/seq_00[12]\n{tmp_path}/missing\n")
    found, skipped = find_recordings([str(listing)])
    assert [p.name for p in found] == ["seq_000", "seq_001", "seq_002"] and skipped == [(f"{tmp_path}/missing", "does not exist")]
    assert [p.name for p in find_recordings([f"{corpus}/seq_*"])[0]] == ["seq_000", "seq_001", "seq_002"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(AscswError, match="holds no recording"):
        find_recordings([str(empty)])


def run_eval(args, capsys):
    from ascsw.cli import eval as eval_cli

    rc = eval_cli.main(args)
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out


def test_local_corpus_pools_like_one_evaluation_and_reports_the_bad_recording(corpus, tiny_bundle, tmp_path, capsys):
    from ascsw import evaluation as ev
    from ascsw.data.io import find_sequences
    from ascsw.evaluation import BundlePredictor

    out = tmp_path / "out"
    rc, _ = run_eval(["--corpus", f"{corpus}/seq_*", str(corpus / "broken.mcap"), "--bundle", str(tiny_bundle),
                      "-o", str(out), "--workers", "2", "--backend", "onnxruntime", "-q"], capsys)
    report = json.loads((out / "report.json").read_text())
    assert rc == 3 and report["finished"] == 3 and [f["recording"] for f in report["failed"]] == [str(corpus / "broken.mcap")]
    assert "cannot read bag" in report["failed"][0]["error"]
    # the same three sequences evaluated as one data set: identical pooled counts
    seqs = [s for s in find_sequences(corpus) if s.root.name.startswith("seq_")]
    pred = BundlePredictor(str(tiny_bundle), backend="onnxruntime")
    masks = ev.raw_masks(pred, seqs)
    sw = report["pooled"]["sw"]
    for key, cfg in (("without_sw", None), ("with_sw", {**sw, "kernel": tuple(sw["kernel"])})):
        direct = ev.score(masks, cfg)
        for m in ("cable_iou", "miou", "frames"):
            assert report["pooled"][key][m] == pytest.approx(direct[m], abs=1e-12)
    assert len(list((out / "recordings").glob("*.json"))) == 3


def test_an_interrupted_run_resumes_and_a_lost_worker_is_retried(corpus, tiny_bundle, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    args = ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(out), "--workers", "2",
            "--backend", "onnxruntime", "-q", "--format", "json"]
    monkeypatch.setenv("ASCSW_TEST_LOSE_WORKER_ONCE", str(tmp_path / "lost.flag"))
    rc, _ = run_eval(args, capsys)
    first = json.loads((out / "report.json").read_text())
    assert rc == 0 and first["finished"] == 3 and not first["failed"] and (tmp_path / "lost.flag").exists()
    # an interrupted run: one recording's result is gone (never written); the re-run does only that one
    victim = sorted((out / "recordings").glob("*.json"))[1]
    victim.unlink()
    rc, _ = run_eval(args, capsys)
    again = json.loads((out / "report.json").read_text())
    assert rc == 0 and again["resumed"] == 2 and again["finished"] == 3
    assert again["pooled"] == first["pooled"]


def test_bad_ray_address_and_empty_corpus_are_one_message(corpus, tiny_bundle, tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    t0 = time.time()
    rc, out = run_eval(["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"),
                        "--ray", f"127.0.0.1:{port}", "-q"], capsys)
    assert rc == 1 and "cannot reach a Ray cluster there" in out.err and time.time() - t0 < 30
    assert not (tmp_path / "o").exists()  # the failed run made -o and its recordings/, and had left them
    tampered = tmp_path / "tampered"
    shutil.copytree(tiny_bundle, tampered)
    data = bytearray((tampered / "model.onnx").read_bytes())
    data[len(data) // 2] ^= 1
    (tampered / "model.onnx").write_bytes(bytes(data))
    rc, out = run_eval(["--corpus", f"{corpus}/seq_*", "--bundle", str(tampered), "-o", str(tmp_path / "o"), "-q",
                        "--backend", "onnxruntime"], capsys)
    assert rc == 1 and "sha256" in out.err, out.err
    assert not (tmp_path / "o").exists()  # stopped before recordings/ was made: the -o it made had stayed
    rc, out = run_eval(["--corpus", str(tmp_path / "nothing*"), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"),
                        "-q"], capsys)
    assert rc == 1 and "holds no recording" in out.err


def test_corpus_replay_writes_a_bag_per_recording(corpus, tiny_bundle, tmp_path, capsys):
    from ascsw.cli import run as run_cli

    out = tmp_path / "replayed"
    rc = run_cli.main(["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                       "--workers", "2", "--backend", "onnxruntime"])
    capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    assert rc == 0 and report["finished"] == 3
    assert all((out / "bags" / p.stem / "metadata.yaml").is_file() for p in (out / "recordings").glob("*.json"))


@pytest.mark.slow
def test_ray_cluster_gives_the_local_figures(corpus, tiny_bundle, tmp_path, capsys, monkeypatch):
    """A Ray head on 127.0.0.1 with 2 CPUs, started here; the same corpus, the same JSON figures."""
    pytest.importorskip("ray")
    from ascsw.corpus.units import HANG_ENV
    from ascsw.testbeds.cluster import LocalHead

    # stopped by its own process group: `ray stop` would stop every Ray node on the machine; the cluster's
    # workers only (not this driver) hang on a recording named never_finishes
    with LocalHead(tmp_path / "head", cpus=2, env={HANG_ENV: "never_finishes"}) as head:
        monkeypatch.setenv("RAY_AUTH_TOKEN", head.env["RAY_AUTH_TOKEN"])  # Ray >= 2.61 authenticates every cluster
        monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
        common = ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "--backend", "onnxruntime", "-q"]
        rc, _ = run_eval(common + ["-o", str(tmp_path / "local"), "--workers", "2"], capsys)
        assert rc == 0
        rc, _ = run_eval(common + ["-o", str(tmp_path / "ray"), "--ray", head.address], capsys)
        assert rc == 0
        local = json.loads((tmp_path / "local" / "report.json").read_text())
        ray = json.loads((tmp_path / "ray" / "report.json").read_text())
        assert ray["execution"]["nodes"] >= 1 and ray["finished"] == local["finished"] == 3
        assert ray["pooled"] == local["pooled"]
        assert [r["on"] for r in ray["per_recording"]] == [r["on"] for r in local["per_recording"]]
        # a recording that never finishes, on the cluster: the per-recording timeout applies inside each task
        hang = tmp_path / "never_finishes"
        shutil.copytree(corpus / "seq_000", hang)
        rc, _ = run_eval(["--corpus", str(hang), str(corpus / "seq_001"), "--bundle", str(tiny_bundle), "--backend",
                          "onnxruntime", "-q", "-o", str(tmp_path / "ray_hang"), "--ray", head.address,
                          "--recording-timeout", "30"], capsys)
        hung = json.loads((tmp_path / "ray_hang" / "report.json").read_text())
        assert rc == 3 and hung["finished"] == 1 and "timed out after 30 s" in hung["failed"][0]["error"]
