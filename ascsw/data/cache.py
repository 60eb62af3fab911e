"""The default synthetic sets, generated once (deterministically) into a cache folder and reused."""
from __future__ import annotations

import os
from pathlib import Path

from ascsw.fsutil import atomic_dir, cache_root

DEFAULT_SEED = 2026
DEFAULT_SEQUENCES, DEFAULT_FRAMES = 12, 150  # 12: whether SW helps varies per sequence; 4 could not tell
# what a cached set holds, in its folder's name so that a set of another layout is never taken for this one:
# layout 2 added instance/ and distractor/ (rgb/, mask/ and depth/ are layout 1's, byte for byte)
LAYOUT = 2


def default_oblique(sequences: int = DEFAULT_SEQUENCES, frames: int = DEFAULT_FRAMES, seed: int = DEFAULT_SEED,
                    quiet: bool = False) -> Path:
    """Folder of the default oblique test sequences, rendering them on first use (a few minutes)."""
    from ascsw.data.io import write_oblique
    from ascsw.progress import progress_bar

    path = cache_root() / f"oblique-v{LAYOUT}-s{seed}-{sequences}x{frames}"
    if not (path / "dataset.json").is_file():
        what = "test" if seed == DEFAULT_SEED else f"seed {seed}"
        with progress_bar(sequences * frames, f"render oblique {what} sequences", disable=quiet) as bar, \
                atomic_dir(path, force=True) as tmp:
            write_oblique(tmp, sequences, frames, seed, progress=bar.update, workers=os.cpu_count() or 1)
    return path
