"""Corpora under faults: a recording that never finishes costs only itself (per-recording timeout); SIGTERM ends
driver and workers without a traceback and keeps what finished; -o is checked like every other output."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    from ascsw.data.io import write_oblique

    root = tmp_path_factory.mktemp("corpus")
    write_oblique(root / "seqs", 3, 4, seed=61, width=160, height=120)
    return root / "seqs"


def cli(tool, args, capsys):
    from ascsw.cli import eval as eval_cli
    from ascsw.cli import run as run_cli

    rc = {"eval": eval_cli, "run": run_cli}[tool].main(args)
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out


@pytest.mark.parametrize("tool", ["eval", "run"])
def test_corpus_output_that_is_a_file_an_input_or_the_bundle_is_refused(corpus, tiny_bundle, tmp_path, tool, capsys):
    """The issue's case: a traceback, or results written into the input and into the bundle."""
    a_file = tmp_path / "notes.md"
    a_file.write_text("mine")
    before = sorted(str(p) for p in corpus.rglob("*")), sorted(str(p) for p in tiny_bundle.rglob("*"))
    for out, words in ((a_file, "is a file"), (corpus / "seq_000", "would destroy it"), (corpus, "would destroy it"),
                       (corpus / "seq_001" / "rgb", "would destroy it"), (tiny_bundle, "would destroy it"),
                       (tiny_bundle / "parity", "would destroy it")):
        rc, text = cli(tool, ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                              "--backend", "onnxruntime"], capsys)
        assert rc == 1 and words in text.err and len(text.err.strip().splitlines()) == 1, (out, text.err)
    assert a_file.read_text() == "mine"
    assert (sorted(str(p) for p in corpus.rglob("*")), sorted(str(p) for p in tiny_bundle.rglob("*"))) == before


@pytest.mark.parametrize("tool", ["eval", "run"])
def test_corpus_output_inside_the_folder_given_as_the_corpus_is_refused(corpus, tiny_bundle, tool, capsys):
    """It had been accepted: reports and bags written into the input, listed by its next run as a recording that
    could not be read."""
    before = sorted(str(p) for p in corpus.rglob("*"))
    rc, text = cli(tool, ["--corpus", str(corpus), "--bundle", str(tiny_bundle), "-o", str(corpus / "results"), "-q",
                          "--backend", "onnxruntime"], capsys)
    lines = text.err.strip().splitlines()
    assert rc == 1 and "lies inside the corpus folder" in text.err and len(lines) == 1, text.err
    assert sorted(str(p) for p in corpus.rglob("*")) == before


def test_corpus_output_that_is_an_unrelated_folder_is_refused(corpus, tiny_bundle, tmp_path, capsys):
    mine = tmp_path / "documents"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    rc, text = cli("eval", ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(mine), "-q"], capsys)
    assert rc == 1 and "not a corpus output" in text.err and sorted(os.listdir(mine)) == ["thesis.tex"]


def test_a_recording_that_never_finishes_times_out_alone(corpus, tiny_bundle, tmp_path, monkeypatch, capsys):
    """One recording hangs (the test hook blocks its unit as a read that never returns would); with a per-recording
    timeout it is reported failed and the others finish."""
    from ascsw.corpus.units import HANG_ENV

    monkeypatch.setenv(HANG_ENV, "seq_001")
    out = tmp_path / "out"
    t0 = time.time()
    rc, _ = cli("eval", ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                         "--backend", "onnxruntime", "--workers", "2", "--recording-timeout", "20"], capsys)
    report = json.loads((out / "report.json").read_text())
    assert rc == 3 and report["finished"] == 2, report["failed"]
    (failed,) = report["failed"]
    assert failed["recording"].endswith("seq_001") and "timed out after 20 s" in failed["error"]
    assert time.time() - t0 < 600


def test_a_hanging_recording_in_one_process_mode_times_out_too(corpus, tiny_bundle, tmp_path, monkeypatch, capsys):
    from ascsw.corpus.units import HANG_ENV

    monkeypatch.setenv(HANG_ENV, "seq_000")
    out = tmp_path / "out"
    rc, _ = cli("run", ["--corpus", f"{corpus}/seq_000", f"{corpus}/seq_002", "--bundle", str(tiny_bundle), "-o",
                        str(out), "-q", "--backend", "onnxruntime", "--workers", "1", "--recording-timeout", "15"],
                capsys)
    report = json.loads((out / "report.json").read_text())
    assert rc == 3 and report["finished"] == 1 and "timed out" in report["failed"][0]["error"]


def test_fifo_recordings_are_refused_not_waited_on(corpus, tiny_bundle, tmp_path, capsys):
    """A named pipe called .mcap used to hang the whole corpus (open() waits for a writer forever)."""
    fifo = tmp_path / "stream.mcap"
    os.mkfifo(fifo)
    from ascsw.errors import AscswError
    from ascsw.runtime.io.sources import input_kind

    with pytest.raises(AscswError, match="not a regular file"):
        input_kind(fifo)
    out = tmp_path / "out"
    rc, text = cli("eval", ["--corpus", f"{corpus}/seq_000", str(fifo), "--bundle", str(tiny_bundle), "-o", str(out),
                            "-q", "--backend", "onnxruntime", "--workers", "1"], capsys)
    report = json.loads((out / "report.json").read_text())
    assert report["finished"] == 1 and any(str(fifo) in e for e, _ in report["skipped_entries"])


@pytest.mark.parametrize("value, words", [("0", "--recording-timeout"), ("nan", "--recording-timeout"),
                                          ("inf", "--recording-timeout"), ("-5", "--recording-timeout"),
                                          ("1e9", "out of range")])
def test_the_timeout_itself_is_bounded(corpus, tiny_bundle, tmp_path, capsys, value, words):
    rc, text = cli("eval", ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"),
                            "--recording-timeout", value, "-q"], capsys)
    assert rc == 1 and words in text.err and not (tmp_path / "o").exists()


def test_sigterm_ends_driver_and_workers_without_a_traceback(corpus, tiny_bundle, tmp_path):
    """The issue's case: SIGTERM to the run (as `docker stop` or systemd sends it to every process of the group)
    used to print worker tracebacks. What finished is kept for the resume."""
    from ascsw.corpus.units import HANG_ENV

    out = tmp_path / "out"
    env = {**os.environ, HANG_ENV: "seq_002"}
    proc = subprocess.Popen([sys.executable, "-m", "ascsw.cli.eval", "--corpus", f"{corpus}/seq_*", "--bundle",
                             str(tiny_bundle), "-o", str(out), "--backend", "onnxruntime", "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and len(list((out / "recordings").glob("*.json"))) < 2:
        time.sleep(0.2)
    assert len(list((out / "recordings").glob("*.json"))) == 2, "the two good recordings never finished"
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert "2 recording(s) that finished are kept" in err and "run the same command again" in err, err[-400:]
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert not left, f"processes of the run still alive: {left}"
    assert len(list((out / "recordings").glob("*.json"))) == 2


def test_two_corpus_runs_to_one_output_do_not_interleave(corpus, tiny_bundle, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from ascsw.fsutil import hold_output_lock; "
                               "lock = hold_output_lock(sys.argv[1], '-o'); print('held', flush=True); time.sleep(60)",
                               str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc, text = cli("eval", ["--corpus", f"{corpus}/seq_*", "--bundle", str(tiny_bundle), "-o", str(out), "-q"],
                       capsys)
        assert rc == 1 and "another run is writing" in text.err
    finally:
        holder.kill()
        holder.wait()
    shutil.rmtree(out)
