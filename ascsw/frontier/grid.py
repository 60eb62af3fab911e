"""The operating points ascsw-frontier compares: input size x resize policy x precision (x SW on/off per point).

Default sizes: the paper's 224x224 and aspect-correct sizes for a 4:3 camera, multiples of the encoder's stride
16 (240x320, 288x384, 352x480, 480x640). A letterboxed variant is added where the size's aspect differs from the
camera's by more than 5% (224x224 here): at the aspect-correct sizes letterboxing pads nothing or a few columns.
"""
from __future__ import annotations

import dataclasses
from typing import List, Sequence, Tuple

from ascsw.errors import AscswError
from ascsw.profiles.profile import Profile
from ascsw.runtime.contract import PRECISIONS, RESIZE_POLICIES

DEFAULT_SIZES = ((224, 224), (240, 320), (288, 384), (352, 480), (480, 640))
PAPER_SIZE = (224, 224)
LETTERBOX_ASPECT_GAP = 0.05
# the SW settings re-tuned per point: the paper's four kernels, windows and tolerances where the vote can act,
# and the match distance both bundled checkpoints chose on validation (160 px at 640x480)
SW_KERNELS = ((1, 1), (1, 2), (2, 1), (2, 2))
SW_WINDOWS = (5, 15, 35)
SW_TOLERANCES = (2, 5, 10)
SW_MATCH_DISTANCES = (160.0,)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One exported model: input size and resize policy (its precisions are scored from the same export)."""

    input_size: Tuple[int, int]
    resize: str

    @property
    def label(self) -> str:
        return f"{self.input_size[0]}x{self.input_size[1]}" + ("" if self.resize == "stretch" else f" {self.resize}")

    @property
    def key(self) -> str:
        return f"{self.input_size[0]}x{self.input_size[1]}-{self.resize}"


def variants(sizes: Sequence[Tuple[int, int]], resizes: Sequence[str], camera_hw: Tuple[int, int]) -> List[Variant]:
    """Every size with ``stretch``; with ``letterbox`` too where the aspect differs enough to matter."""
    bad = [r for r in resizes if r not in RESIZE_POLICIES]
    if bad:
        raise AscswError(f"--resize {', '.join(bad)}: choose from {', '.join(RESIZE_POLICIES)}")
    camera_aspect = camera_hw[1] / camera_hw[0]
    out = []
    for size in sizes:
        for r in resizes:
            gap = abs(size[1] / size[0] - camera_aspect) / camera_aspect
            if r == "letterbox" and gap <= LETTERBOX_ASPECT_GAP and "stretch" in resizes:
                continue  # letterboxing would pad (next to) nothing: the same point as stretch
            out.append(Variant(tuple(size), r))
    return out


def check_precisions(precisions: Sequence[str], profile: Profile) -> List[str]:
    """The precisions to score, each one the profile can run and estimate."""
    from ascsw.bench.estimate import peak_flops

    bad = [p for p in precisions if p not in PRECISIONS]
    if bad:
        raise AscswError(f"--precision {', '.join(bad)} is not a precision; valid: {', '.join(PRECISIONS)}")
    sw = profile.software
    for p in precisions:
        if p not in sw.precisions:
            reason = sw.refused_precisions.get(p, f"it runs {', '.join(sw.precisions)}")
            raise AscswError(f"--precision {p}: profile {profile.name} cannot run it ({reason})")
        if not profile.is_host and peak_flops(profile, p) <= 0:
            raise AscswError(f"--precision {p}: profile {profile.name} has no peak figure for {p}, so its latency "
                             "cannot be estimated; give the profile a peak or leave the precision out")
    return list(precisions)


def sw_grid() -> List[dict]:
    return [{"kernel": k, "window": w, "tolerance": t, "match_distance": d}
            for d in SW_MATCH_DISTANCES for k in SW_KERNELS for w in SW_WINDOWS for t in SW_TOLERANCES]
