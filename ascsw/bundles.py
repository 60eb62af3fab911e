"""The default bundle (the bundled ascnet exported for the host, in the user's cache) and the one rule for when a
cached export is stale; used by ascsw-bench, ascsw-eval and the benchmarks wherever no bundle is given."""
from __future__ import annotations

from pathlib import Path

from ascsw.errors import AscswError
from ascsw.runtime.bundle import MANIFEST, Bundle


def default_bundle(quiet: bool = False) -> Path:
    """The default export (bundled ascnet, host profile), made on first use where torch is installed."""
    from ascsw.fsutil import cache_root

    path = cache_root() / "bundles" / "default-host"
    if (path / MANIFEST).is_file() and is_current(path):
        return path
    try:
        import torch  # noqa: F401
    except ImportError:
        raise AscswError(f"no bundle given and no default export at {path}; run `ascsw-export -o {path}` on a "
                         "machine with the [export] extra and copy it here, or pass --bundle DIR") from None
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions

    if not quiet:
        print(f"no --bundle: exporting the bundled ascnet to {path} first", flush=True)
    build(ExportOptions(out=str(path), quiet=quiet, force=True, command="ascsw-bench (default export)"))
    return path


def is_current(bundle: Path) -> bool:
    """False when the cached default export is stale: unreadable, an older bundle format, made from a bundled
    checkpoint that changed since (a new release re-tuned its SW setting, say), or before another host operating
    point was recorded for it. A user's own export cached there is kept."""
    from ascsw import checkpoint
    from ascsw.fsutil import sha256_file
    from ascsw.runtime.contract import FORMAT_VERSION

    try:
        manifest = Bundle(bundle).manifest
    except AscswError:
        return False
    name = str(manifest.source_checkpoint.get("name"))
    if manifest.format_version != FORMAT_VERSION:
        return False
    if name not in checkpoint.list_bundled():
        return True
    path = checkpoint.bundled(name)
    chosen = checkpoint.operating_points(path).get("host", {}).get("provenance")
    return sha256_file(path) == manifest.source_checkpoint.get("sha256") and manifest.metadata.operating_point == chosen
