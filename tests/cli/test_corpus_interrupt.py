"""A corpus run stopped midway says what it kept (issue 21 re-check: a SIGTERM'd corpus said "nothing was
written" though the finished recordings' results were kept for the resume). The real signal, to a real run of
workers, is in tests/corpus/test_corpus_faults.py; here the driver is stopped at a chosen point."""
import json

import pytest

from ascsw.fsutil import Terminated


@pytest.mark.parametrize("stop, code, word", [(Terminated, 143, "terminated"), (KeyboardInterrupt, 130, "interrupted")])
@pytest.mark.parametrize("finished", [0, 2])
def test_a_stopped_corpus_run_says_what_it_kept_and_how_to_resume(tiny_bundle, tmp_path, monkeypatch, capsys,
                                                                   stop, code, word, finished):
    from ascsw.cli import eval as eval_cli
    from ascsw.corpus import jobs

    out = tmp_path / "out"

    def run_then_stop(specs, job, out_dir, **kw):
        (out / "recordings").mkdir(parents=True)
        for i in range(finished):  # what the driver stores as each recording finishes
            (out / "recordings" / f"r{i}.json").write_text(json.dumps(
                {"recording": f"/data/r{i}", "ok": True, "job_key": job.key()}))
        (out / "recordings" / "other.json").write_text(json.dumps({"recording": "/x", "ok": True, "job_key": "k"}))
        raise stop()

    monkeypatch.setattr(jobs, "run_corpus", run_then_stop)
    rc = eval_cli.main(["--corpus", str(tmp_path / "c"), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == code and len(err.splitlines()) == 1 and err.startswith(f"ascsw-eval: {word}; "), err
    assert "nothing was written" not in err
    if finished:
        assert f"the results of the {finished} recording(s) that finished are kept in {out / 'recordings'}" in err
        assert "run the same command again to resume" in err
    else:
        assert "no recording had finished" in err
