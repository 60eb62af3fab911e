"""What a corpus holds: recordings found from folders, globs and list files, by one documented rule.

Each corpus entry is
* a list file (``.txt``, ``.list``): one path or glob per line, relative to the file; ``#`` starts a comment;
* a glob (``data/**/*.mcap``), expanded;
* a folder: itself when it is a recording (a ROS 2 bag folder with its metadata.yaml, or a labelled sequence),
  else the recordings directly inside it (so a folder of loose .mcap files gives one recording per file);
* a file: a bag (``.bag``, ``.mcap``, ``.db3``).
A recording is a bag (runtime/io/sources.py:input_kind) or a labelled sequence folder (``rgb/`` + ``mask/``, or
``images/`` + ``masks/``). Anything else an entry names is listed as skipped with the reason and the rest go on;
a corpus with no recording at all is an error.
"""
from __future__ import annotations

import glob
import hashlib
import re
from pathlib import Path
from typing import List, Sequence, Tuple

from ascsw.errors import AscswError

LIST_SUFFIXES = (".txt", ".list")
MAX_GLOB_MATCHES = 100_000  # paths one corpus glob may expand to (a corpus is thousands of recordings, not millions)


def recording_kind(path: Path) -> str:
    """'bag', 'sequence', or '' when the path is not a recording."""
    from ascsw.data.io import IMAGE_DIRS, MASK_DIRS
    from ascsw.runtime.io.sources import input_kind

    if not path.exists():
        return ""
    if path.is_dir():
        if any((path / d).is_dir() for d in IMAGE_DIRS) and any((path / d).is_dir() for d in MASK_DIRS):
            return "sequence"
        # a ROS 2 bag folder has its metadata.yaml; any other folder is a container of recordings
        return "bag" if (path / "metadata.yaml").is_file() else ""
    try:
        return "bag" if input_kind(path) == "bag" else ""
    except AscswError:
        return ""


def _entries(spec: str) -> List[Path]:
    p = Path(spec)
    if p.is_file() and p.suffix.lower() in LIST_SUFFIXES:
        from ascsw.runtime.documents import MAX_JSON_BYTES, read_limited

        out: List[Path] = []
        text = read_limited(p, MAX_JSON_BYTES, "corpus list", "a list names recordings, one a line").decode(
            "utf-8", errors="replace")
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                target = line if Path(line).is_absolute() else str(p.parent / line)
                out += (expand(target, f"{p}: {line}") if _is_glob(target) else []) or [Path(target)]
        return out
    if _is_glob(spec):
        return expand(spec, spec)
    return [p]


def _is_glob(spec: str) -> bool:
    return any(c in spec for c in "*?[")


def expand(pattern: str, entry: str) -> List[Path]:
    """The paths a glob matches, sorted. ``**`` descends into real folders only, never through a symbolic link to
    a folder: data trees hold links like ``latest -> .``, and glob.glob follows them (three such links made a
    corpus discover for ever). Hidden names match only a pattern that names them, as with glob. At most
    MAX_GLOB_MATCHES paths."""
    if "**" not in pattern:
        found = glob.glob(pattern)
    else:
        parts = Path(pattern).parts
        first = next(i for i, part in enumerate(parts) if _is_glob(part))
        anchors = [Path(*parts[:first])] if first else [Path(".")]
        rest = str(Path(*parts[first:]))
        found = []
        for anchor in anchors:
            for hit in anchor.glob(rest):  # pathlib's ** does not follow folder links
                if not any(q.startswith(".") for q in hit.relative_to(anchor).parts):
                    found.append(str(hit))
                if len(found) > MAX_GLOB_MATCHES:
                    break
    if len(found) > MAX_GLOB_MATCHES:
        raise AscswError(f"corpus entry {entry}: the glob matches more than {MAX_GLOB_MATCHES:,} paths; "
                         "name the recordings more narrowly (a folder, a list file, a tighter pattern)")
    return [Path(x) for x in sorted(found)]


def find_recordings(specs: Sequence[str]) -> Tuple[List[Path], List[Tuple[str, str]]]:
    """(recordings in a stable order without duplicates, [(entry, why it was skipped)])."""
    found: List[Path] = []
    skipped: List[Tuple[str, str]] = []
    for spec in specs:
        entries = _entries(spec)
        if not entries:
            skipped.append((spec, "the glob matches nothing"))
        for e in entries:
            if not e.exists():
                skipped.append((str(e), "does not exist"))
            elif recording_kind(e):
                found.append(e)
            elif e.is_dir():
                inner = sorted(c for c in e.iterdir() if not c.name.startswith("."))
                hits = [c for c in inner if recording_kind(c)]
                found += hits
                skipped += [(str(c), "not a bag or a labelled sequence folder") for c in inner
                            if c not in hits and (c.is_dir() or c.suffix.lower() not in (".json", ".md", ".yaml"))]
                if not hits:
                    skipped.append((str(e), "holds no recording"))
            else:
                skipped.append((str(e), "not a bag or a labelled sequence folder"))
    seen, unique = set(), []
    for r in found:
        key = str(r.resolve())
        if key not in seen:
            seen.add(key)
            unique.append(r)
    if not unique:
        listed = "; ".join(f"{e}: {why}" for e, why in skipped[:5])
        raise AscswError(f"the corpus {' '.join(specs)} holds no recording (bags or labelled sequence folders)"
                         + (f": {listed}" if listed else ""))
    return unique, skipped


def result_name(path: Path) -> str:
    """A stable file name for a recording's result: readable stem plus a hash of its absolute path."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", path.name)[:60] or "recording"
    return f"{stem}-{hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:10]}"
