"""`--corpus` for ascsw-eval and ascsw-run: one unit per recording, in local processes or as Ray tasks, results
under -o OUTDIR (resumable), the pooled report written there and printed."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Optional, Union

from ascsw.cli._common import EXIT_PARTIAL


def corpus_main(kind: str, args, sw: Union[Dict[str, Any], bool, None],
                obstacles: Optional[Dict[str, Any]] = None) -> int:
    """``kind`` "eval" or "run"; ``sw`` the SlidingWindowFilter options (None: the bundle's recommended setting;
    False: replayed without the filter); ``obstacles`` (eval) the obstacle metrics' settings, None: IoU only."""
    from ascsw.corpus.jobs import markdown, run_corpus
    from ascsw.corpus.units import Job
    from ascsw.errors import AscswError
    from ascsw.fsutil import Terminated, atomic_file
    from ascsw.runtime.bundle import Bundle

    if not args.corpus:
        raise AscswError("--ray goes with --corpus SPEC ...")
    bundles = args.bundle if isinstance(args.bundle, list) else [args.bundle]
    if len(bundles) != 1 or not args.out:
        raise AscswError("--corpus needs one --bundle DIR and -o OUTDIR (per-recording results are kept there)")
    bundle = Bundle(bundles[0], expect_sha256=getattr(args, "expect_sha256", None))
    parallel = args.workers > 1 or bool(args.ray)
    job = Job(kind=kind, manifest_sha256=bundle.manifest_sha256, bundle_path=str(Path(bundles[0]).resolve()),
              precision=args.precision, backend=args.backend, threads=1 if parallel else getattr(args, "threads", None),
              sw=sw, mask_topic=getattr(args, "label_topic", None), colour_topic=getattr(args, "colour_topic", None),
              out_dir=str(Path(args.out).resolve()) if kind == "run" else None, obstacles=obstacles)
    try:
        report = run_corpus(args.corpus, job, args.out, workers=max(1, args.workers), ray_address=args.ray,
                            quiet=args.quiet, timeout_s=getattr(args, "recording_timeout", None))
    except (KeyboardInterrupt, Terminated) as stop:  # said by run_cli: what finished is kept for the resume
        stop.kept = kept_for_resume(Path(args.out), job)
        raise
    as_json = json.dumps(report, indent=2, default=str)
    for name, content in (("report.json", as_json), ("report.md", markdown(report))):
        with atomic_file(Path(args.out) / name, force=True) as tmp:
            tmp.write_text(content)
    print(as_json if getattr(args, "format", "md") == "json" else markdown(report))
    return 0 if not report["failed"] else EXIT_PARTIAL


def kept_for_resume(out: Path, job) -> str:
    """What a corpus run stopped midway keeps: each finished recording's result (and, for a replay, its bag),
    which a run of the same command finds and does not redo."""
    from ascsw.corpus.jobs import _load_done

    done = len(_load_done(out / "recordings", job.key()))
    if not done:
        return "no recording had finished, so no result was kept"
    where = f"{out / 'recordings'}" + (f" (their bags in {out / 'bags'})" if job.kind == "run" else "")
    return (f"the results of the {done} recording(s) that finished are kept in {where}: run the same command again to "
            "resume (finished recordings are not redone)")
