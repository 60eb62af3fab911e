"""Plain-file layouts (PNG + JSON sidecars) that a user's own data can mimic.

Top-down set:  DIR/images/NNNNNN.png (RGB), DIR/masks/NNNNNN.png (0/255), DIR/dataset.json
Oblique set:   DIR/seq_NNN/{rgb,mask,depth,instance,distractor}/NNNNNN.png, DIR/seq_NNN/sequence.json
               (intrinsics, depth scale, fps, per-frame stamp and pose); depth is uint16 millimetres, 0 = invalid;
               instance/ holds each cable pixel's instance id (uint8, 0 = no cable, the same id for a cable in
               every frame), distractor/ the distractor pixels visible in the frame (uint8 ids; the legend is
               in sequence.json, scene.distractors).
Masks, here and on a bag's label topic: cable where the value is nonzero, 8- or 16-bit, read unchanged (0/1,
0/255 and 0/1000 masks alike; a colour mask is cable where any channel is nonzero; masks with alpha and JPEG
masks are refused by name).
A user's labelled sequence needs only rgb/ and mask/ (or images/ and masks/); depth/, instance/ and
sequence.json are optional (obstacle-level evaluation needs depth/ and the intrinsics; without instance/ it
takes each frame's connected components of the mask as the cables).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Tuple

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.io.frames import LabelledFrame
from ascsw.runtime.io.images import read_image_file, read_label_file
from ascsw.runtime.io.sources import IMAGE_EXTS, read_sequence_json

IMAGE_DIRS, MASK_DIRS = ("images", "rgb"), ("masks", "mask")
INSTANCE_DIR, DISTRACTOR_DIR = "instance", "distractor"


def write_png(path: Path, array: np.ndarray, rgb: bool = False) -> None:
    """A checked write: a full disk raises (OSError), it is never a PNG silently missing."""
    from ascsw.runtime.io.images import write_png as write_checked

    write_checked(path, cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if rgb else array)


def read_rgb(path: Path | str) -> np.ndarray:
    """Sized from its header before decoding, like every image the runtime reads (ascsw.runtime.io.images)."""
    if not Path(path).is_file():
        raise AscswError(f"cannot read image {path}: missing, unreadable or not an image")
    return cv2.cvtColor(read_image_file(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_mask(path: Path | str) -> np.ndarray:
    """A label mask as bool, by the one rule for every label source: cable where the value is nonzero, read
    unchanged (0/1, 0/255, 16-bit); see ascsw.runtime.io.images.label_mask."""
    if not Path(path).is_file():
        raise AscswError(f"cannot read mask {path}: missing or not a regular file")
    return read_label_file(path)


def find_pairs(root: Path | str) -> List[Tuple[Path, Path]]:
    """(image, mask) pairs matched by file stem, from images/+masks/ or rgb/+mask/."""
    root = Path(root)
    img_dir = next((root / d for d in IMAGE_DIRS if (root / d).is_dir()), None)
    mask_dir = next((root / d for d in MASK_DIRS if (root / d).is_dir()), None)
    if img_dir is None or mask_dir is None:
        raise AscswError(f"{root} is not an image/mask folder: expected subfolders images/ and masks/ "
                         "(or rgb/ and mask/) holding files with matching names")
    masks = {p.stem: p for p in mask_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS}
    pairs = [(p, masks[p.stem]) for p in sorted(img_dir.iterdir())
             if p.suffix.lower() in IMAGE_EXTS and p.stem in masks]
    if not pairs:
        raise AscswError(f"{root}: no image in {img_dir.name}/ has a mask of the same name in {mask_dir.name}/")
    return pairs


def write_topdown(out: Path, count: int, seed: int, size: int = 256, hard_negatives: float = 0.0,
                  progress: Optional[Callable[[int], None]] = None) -> None:
    from ascsw.data.topdown import topdown_sample

    (out / "images").mkdir(parents=True)
    (out / "masks").mkdir()
    for i in range(count):
        rgb, mask = topdown_sample(seed, i, size, hard_negatives)
        write_png(out / "images" / f"{i:06d}.png", rgb, rgb=True)
        write_png(out / "masks" / f"{i:06d}.png", mask)
        if progress:
            progress(1)
    (out / "dataset.json").write_text(json.dumps(
        {"kind": "topdown", "view": "manipulator", "seed": seed, "count": count, "size": size,
         "hard_negatives": hard_negatives,
         "generator": "ascsw.data.topdown.topdown_sample"}, indent=2))


def _write_sequence(out: Path, seed: int, index: int, frames: int, width: int, height: int,
                    progress: Optional[Callable[[int], None]] = None) -> int:
    from ascsw.data.oblique import render_sequence

    seq = out / f"seq_{index:03d}"
    for sub in ("rgb", "mask", "depth", INSTANCE_DIR, DISTRACTOR_DIR):
        (seq / sub).mkdir(parents=True)
    records = []
    rendered = render_sequence(seed, index, frames=frames, width=width, height=height)
    for f in rendered:
        name = f"{f.index:06d}.png"
        write_png(seq / "rgb" / name, f.rgb, rgb=True)
        write_png(seq / "mask" / name, f.mask)
        write_png(seq / "depth" / name, f.depth)
        write_png(seq / INSTANCE_DIR / name, f.instances)
        write_png(seq / DISTRACTOR_DIR / name, f.distractors)
        records.append({"file": name, "stamp": f.stamp, "pose": f.pose})
        if progress:
            progress(1)
    info = dict(rendered.info)
    (seq / "sequence.json").write_text(json.dumps(
        {"kind": "oblique", "view": "mobile_robot", "seed": seed, "index": index, "depth_scale": 0.001,
         "depth_encoding": "16UC1", "colour_encoding": "rgb8", **info, "frames": records}, indent=1))
    return frames


def write_oblique(out: Path, sequences: int, frames: int, seed: int, width: int = 640, height: int = 480,
                  progress: Optional[Callable[[int], None]] = None, workers: int = 1) -> None:
    """Render the sequences into ``out``; with ``workers`` > 1 whole sequences render in parallel processes
    (each is a pure function of seed and index, so the files are the same either way)."""
    if workers > 1 and sequences > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        from ascsw.fsutil import quiet_worker

        with ProcessPoolExecutor(min(workers, sequences), initializer=quiet_worker) as pool:
            jobs = [pool.submit(_write_sequence, out, seed, s, frames, width, height) for s in range(sequences)]
            try:
                for job in as_completed(jobs):
                    done = job.result()  # re-raises a worker's error here
                    if progress:
                        progress(done)
            except BrokenProcessPool:
                raise AscswError("a rendering worker process was killed (out of memory, or a signal); nothing was "
                                 "written: try fewer --workers") from None
    else:
        for s in range(sequences):
            _write_sequence(out, seed, s, frames, width, height, progress)
    (out / "dataset.json").write_text(json.dumps(
        {"kind": "oblique", "seed": seed, "sequences": sequences, "frames": frames,
         "width": width, "height": height}, indent=2))


class Sequence:
    """A labelled sequence folder in temporal order: rgb/, mask/, optional depth/ and sequence.json."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.pairs = find_pairs(self.root)
        meta = self.root / "sequence.json"
        self.info: Dict[str, object] = read_sequence_json(meta) if meta.is_file() else {}

    def __len__(self) -> int:
        return len(self.pairs)

    def frames(self) -> Iterator[LabelledFrame]:
        for img, mask in self.pairs:
            depth_path = self.root / "depth" / img.name
            depth = read_image_file(depth_path, cv2.IMREAD_UNCHANGED) if depth_path.is_file() else None
            yield LabelledFrame(read_rgb(img), read_mask(mask), depth)

    @property
    def has_instances(self) -> bool:
        return (self.root / INSTANCE_DIR).is_dir()

    def instances(self, index: int) -> Optional[np.ndarray]:
        """Frame ``index``'s cable instance ids (uint8, 0 = none), or None when the sequence has no instance/
        or this frame has no instance image."""
        return self._ids(INSTANCE_DIR, index)

    def distractors(self, index: int) -> Optional[np.ndarray]:
        """Frame ``index``'s distractor ids (synthetic sequences), or None."""
        return self._ids(DISTRACTOR_DIR, index)

    def _ids(self, folder: str, index: int) -> Optional[np.ndarray]:
        path = self.root / folder / self.pairs[index][1].name
        if not path.is_file():
            path = path.with_name(self.pairs[index][0].name)
            if not path.is_file():
                return None
        ids = read_image_file(path, cv2.IMREAD_UNCHANGED)
        if ids is None or ids.ndim != 2:
            raise AscswError(f"{path}: an instance or distractor image must be one channel of integer ids")
        return ids


def load_sequences(data: Path | str, mask_topic: Optional[str] = None, colour_topic: Optional[str] = None) -> list:
    """Labelled sequences from a folder (see find_sequences) or a bag with a label topic (one sequence)."""
    from ascsw.runtime.io.sources import input_kind

    path = Path(data)
    if not path.exists():
        raise AscswError(f"data {path} does not exist; give labelled sequence folders or a bag with --label-topic")
    if input_kind(path) == "bag":
        from ascsw.data.labelled_bag import LabelledBag

        return [LabelledBag(path, mask_topic, colour_topic)]
    return find_sequences(path)


def find_sequences(root: Path | str) -> List[Sequence]:
    """One folder of frames, or a folder of such sequence folders."""
    root = Path(root)
    if not root.is_dir():
        raise AscswError(f"data folder {root} does not exist")
    if any((root / d).is_dir() for d in IMAGE_DIRS):
        return [Sequence(root)]
    seqs = [Sequence(p) for p in sorted(root.iterdir()) if p.is_dir() and any((p / d).is_dir() for d in IMAGE_DIRS)]
    if not seqs:
        raise AscswError(f"{root} holds no labelled sequence (folders with rgb/ and mask/)")
    return seqs
