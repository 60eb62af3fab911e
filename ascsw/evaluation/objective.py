"""Choosing SW by what the robot needs: a stated objective instead of pixel IoU.

A profile names it (``[objective]``, ascsw.profiles; the default below when a profile has none):

- ``kind = "robot"``: keep cable recall within ``near_m`` (2 m) and cut phantom obstacles. A SW setting is eligible
  when, against SW off on the same sequences,
  (1) recall within near_m is not lowered: the 95% interval of the mean per-sequence change reaches zero or
  above, and the pooled recall falls by no more than ``recall_loss_max``;
  (2) phantoms are cut: the 95% interval of the mean per-sequence change in ``phantom_metric`` lies below zero;
  (3) where ``max_phantom`` (the r of "phantom-obstacle frames <= r") is set, the pooled phantom metric is at
  most r.
  Of the eligible settings, ``prefer`` picks:
  ``"fewer_phantoms"`` (default): the fewest phantoms (pooled phantom_metric; ties: the higher recall, then the
  shorter window: less lag). Recall is the constraint, already kept by every eligible setting; the phantoms are
  what is left to cut. ``"recall"``: the highest pooled recall within near_m (ties: fewer phantoms, then the
  shorter window), the issue's "maximise recall subject to phantoms <= r" with ``max_phantom`` as r; without a
  cap it picks the weakest filter that still cuts phantoms, since differences in recall among settings that all
  keep it are mostly noise. With none eligible the recommendation is SW off, and why.
  ``erosion_only`` (default true): the erosion alone, SW's morphology step without the vote (a one-frame window,
  scoring.MORPHOLOGY_ONLY), is a candidate too, judged by the same criteria and labelled "erosion only" wherever it
  is chosen. It is what the robot would run when it meets the objective: a cheaper filter with no lag, not the
  paper's temporal SW, and said to be so. Being cheap, it is tried on more kernels than the vote's grid
  (scoring.EROSION_KERNELS), unless the sweep's kernels are given. Settings whose vote cannot drop anything are
  that same filter and are judged as it (ties go to the one-frame window). false: voting settings only (the paper's convention).
- ``kind = "iou"``: the paper's measure, the surest 2-class mIoU gain (scoring.most_consistent), among voting
  settings only, as before.

Monotonicity makes (1) strict: with erosion SW can only remove pixels, so it can only lose detections; a
setting passes when on most sequences it loses none within near_m.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Optional

from ascsw.errors import AscswError
from ascsw.evaluation.obstacle_scoring import obstacle_effect
from ascsw.evaluation.obstacles import ObstacleSettings
from ascsw.profiles import OBJECTIVE_KINDS as KINDS  # the profile schema's one definition
from ascsw.profiles import OBJECTIVE_PREFER as PREFER  # which eligible setting wins (module docstring)
from ascsw.profiles import PHANTOM_METRICS
from ascsw.profiles.profile import Profile

OBSTACLE_KEYS = ("tolerance_m", "bands_m", "near_m", "cell_m", "min_points", "decay_frames")


@dataclasses.dataclass(frozen=True)
class Objective:
    kind: str = "robot"
    # the costmap cells wrongly marked, summed over frames, per frame: area x time. Not the obstacle count, which
    # rises when an erosion splits one phantom into several; not the share of frames with a phantom, which
    # saturates at 1 while a door threshold or a baseboard read as cable stays in view
    phantom_metric: str = "phantom_cells_per_frame"
    max_phantom: Optional[float] = None
    recall_loss_max: float = 0.01  # one (cable, frame) pair in a hundred within near_m
    erosion_only: bool = True  # the morphology alone may be chosen (robot kind), labelled as such
    prefer: str = "fewer_phantoms"  # which eligible setting wins: PREFER (module docstring)
    obstacles: ObstacleSettings = dataclasses.field(default_factory=ObstacleSettings)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise AscswError(f"objective kind {self.kind!r} unknown; valid: {', '.join(KINDS)}")
        if self.phantom_metric not in PHANTOM_METRICS:
            raise AscswError(f"objective phantom_metric {self.phantom_metric!r} unknown; valid: "
                             f"{', '.join(PHANTOM_METRICS)}")
        if self.prefer not in PREFER:
            raise AscswError(f"objective prefer {self.prefer!r} unknown; valid: {', '.join(PREFER)}")
        if not isinstance(self.erosion_only, bool):
            raise AscswError(f"objective erosion_only must be true or false, got {self.erosion_only!r}")
        for name in ("max_phantom", "recall_loss_max"):
            v = getattr(self, name)
            if v is None and name == "max_phantom":
                continue
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise AscswError(f"objective {name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_table(cls, table: Dict[str, Any], where: str = "objective") -> "Objective":
        """From a profile's [objective] table (every key optional)."""
        if not isinstance(table, dict):
            raise AscswError(f"{where} must be a table")
        own = ("kind", "phantom_metric", "max_phantom", "recall_loss_max", "erosion_only", "prefer")
        known = set(own) | set(OBSTACLE_KEYS)
        unknown = sorted(set(table) - known)
        if unknown:
            raise AscswError(f"{where}: unknown key {unknown[0]!r}; valid: {', '.join(sorted(known))}")
        obstacle = {k: (tuple(table[k]) if k == "bands_m" and isinstance(table[k], list) else table[k])
                    for k in OBSTACLE_KEYS if k in table}
        try:
            settings = ObstacleSettings(**obstacle)
            return cls(**{k: table[k] for k in own if k in table}, obstacles=settings)
        except AscswError as exc:
            raise AscswError(f"{where}: {exc}") from None
        except TypeError as exc:
            raise AscswError(f"{where}: {exc}") from None

    @classmethod
    def from_profile(cls, profile: Profile) -> "Objective":
        return cls.from_table(dict(profile.objective), f"profile {profile.path}: [objective]")

    def describe(self) -> str:
        if self.kind == "iou":
            return "the surest 2-class mIoU gain across sequences (the paper's measure)"
        cap = "" if self.max_phantom is None else f", {self.phantom_metric} <= {self.max_phantom:g}"
        near = f"cable recall within {self.obstacles.near_m:g} m"
        goal = f"minimise {self.phantom_metric}" if self.prefer == "fewer_phantoms" else f"maximise {near}"
        return (f"{goal} subject to SW cutting {self.phantom_metric} (95% interval of the per-sequence change below "
                f"zero{cap}) and not lowering {near} (its interval reaching zero, pooled loss <= "
                f"{self.recall_loss_max:g}); candidates: the "
                + ("voting settings and the erosion alone (no vote, labelled erosion only)" if self.erosion_only else
                   "voting settings only"))

    def to_dict(self) -> Dict[str, Any]:
        return {"kind": self.kind, "phantom_metric": self.phantom_metric, "max_phantom": self.max_phantom,
                "recall_loss_max": self.recall_loss_max, "erosion_only": self.erosion_only, "prefer": self.prefer,
                "obstacles": self.obstacles.to_dict(),
                "rule": self.describe()}


def verdict(without: Dict[str, Any], with_sw: Dict[str, Any], objective: Objective) -> Dict[str, Any]:
    """Whether one SW setting's obstacle scores (``with_sw``) meet the robot objective against SW off."""
    effect = obstacle_effect(without, with_sw, ("near_recall", objective.phantom_metric))
    recall, phantom = effect["near_recall"], effect[objective.phantom_metric]
    reasons = []
    hi = recall["interval_95"][1]
    if recall["sequences"] == 0:
        reasons.append(f"no cable within {objective.obstacles.near_m:g} m to judge recall on")
    elif hi is None or hi < 0:
        reasons.append(f"lowers recall within {objective.obstacles.near_m:g} m (interval "
                       f"[{recall['interval_95'][0]:+.3f}, {hi:+.3f}])")
    elif recall["pooled_delta"] is not None and recall["pooled_delta"] < -objective.recall_loss_max:
        reasons.append(f"loses {-recall['pooled_delta']:.3f} of recall within {objective.obstacles.near_m:g} m "
                       f"(more than {objective.recall_loss_max:g})")
    if phantom["sequences"] == 0:
        reasons.append(f"no sequence to judge {objective.phantom_metric} on")
    elif phantom["interval_95"][1] is None or phantom["interval_95"][1] >= 0:
        lo, up = phantom["interval_95"]
        reasons.append(f"does not surely cut {objective.phantom_metric} (interval [{lo:+.3f}, {up:+.3f}])")
    if objective.max_phantom is not None and (with_sw.get(objective.phantom_metric) is None or
                                              with_sw[objective.phantom_metric] > objective.max_phantom):
        reasons.append(f"{objective.phantom_metric} {with_sw.get(objective.phantom_metric)} above "
                       f"{objective.max_phantom:g}")
    return {"eligible": not reasons, "reasons": reasons, "near_recall": recall,
            objective.phantom_metric: phantom}


def candidates(sweep_rows: List[Dict[str, Any]], objective: Objective) -> List[Dict[str, Any]]:
    """The sweep rows the robot objective may choose from: settings that vote, and, where the objective allows
    it, the erosion alone (every setting whose vote drops nothing and whose kernel erodes)."""
    from ascsw.evaluation.scoring import morphology_only, votes

    return [r for r in sweep_rows if votes(r) or (objective.erosion_only and morphology_only(r))]


def kind_of(sw: Optional[Dict[str, Any]]) -> str:
    """"off", "erosion only" (the morphology without the vote) or "sw" (the temporal filter)."""
    from ascsw.evaluation.scoring import votes

    return "off" if not sw else ("sw" if votes(sw) else "erosion only")


def choose_sw(sweep_rows: List[Dict[str, Any]], without: Dict[str, Any], objective: Objective) -> Dict[str, Any]:
    """The SW setting the objective picks from sweep rows (each with its ``obstacles`` scores for a robot
    objective), against ``without`` (the SW-off row). Returns {"sw": setting or None for off, "kind" ("sw",
    "erosion only" or "off"), "row", "rule", "note", "eligible", "considered"}."""
    from ascsw.evaluation.scoring import most_consistent, votes

    if objective.kind == "iou":
        row = most_consistent(sweep_rows, without)
        return {"sw": _setting(row), "kind": "sw", "row": row, "rule": objective.describe(), "eligible": None,
                "considered": len(sweep_rows), "note": f"surest mIoU gain at {_label(row)}"}
    base = without.get("obstacles")
    if base is None:
        raise AscswError("the robot objective needs obstacle metrics: the data have no depth and intrinsics "
                         "(choose with kind = \"iou\", or give sequences with depth/ and sequence.json)")
    judged = [(r, verdict(base, r["obstacles"], objective)) for r in candidates(sweep_rows, objective)
              if r.get("obstacles")]
    eligible = [(r, v) for r, v in judged if v["eligible"]]
    erosion = sum(not votes(r) for r, _ in judged)
    what = f"{len(judged)} SW settings" + (f" ({len(judged) - erosion} voting, {erosion} erosion only)" if erosion else "")
    out = {"rule": objective.describe(), "eligible": len(eligible), "considered": len(judged)}
    if not eligible:
        lowers = sum(any("recall" in x for x in v["reasons"]) for _, v in judged)
        no_cut = sum(any("cut" in x for x in v["reasons"]) for _, v in judged)
        return {**out, "sw": None, "kind": "off", "row": None,
                "note": f"SW off: none of the {what} meets the objective ({lowers} lower recall "
                        f"within {objective.obstacles.near_m:g} m, {no_cut} do not surely cut "
                        f"{objective.phantom_metric})"}

    def key(item):
        r, _ = item
        o = r["obstacles"]
        phantoms = o[objective.phantom_metric]
        recall, fewer = o["near_recall"], -(math.inf if phantoms is None else phantoms)  # unknown: never the fewest
        return (fewer, recall, -r["window"]) if objective.prefer == "fewer_phantoms" else (recall, fewer, -r["window"])

    row, v = max(eligible, key=key)
    p = v[objective.phantom_metric]
    return {**out, "sw": _setting(row), "kind": kind_of(row), "row": row, "verdict": v,
            "note": f"{_label(row)}: recall within {objective.obstacles.near_m:g} m {row['obstacles']['near_recall']:.3f} "
                    f"(SW off {base['near_recall']:.3f}), {objective.phantom_metric} {p['with']:.3f} (off "
                    f"{p['without']:.3f}, per-sequence change in [{p['interval_95'][0]:+.3f}, {p['interval_95'][1]:+.3f}])"
                    f"; {len(eligible)} of the {what} meet the objective"}


def _setting(row: Dict[str, Any]) -> Dict[str, Any]:
    from ascsw.evaluation.scoring import MORPHOLOGY_ONLY, votes

    if not votes(row):  # the erosion alone in its one form: a one-frame window, no match distance to keep
        return {"kernel": list(row["kernel"]), **MORPHOLOGY_ONLY,
                **({"morph": row["morph"]} if row.get("morph", "erode") != "erode" else {})}
    out = {"kernel": list(row["kernel"]), "window": row["window"], "tolerance": row["tolerance"]}
    if row.get("match_distance") is not None:
        out["match_distance"] = row["match_distance"]
    if row.get("morph", "erode") != "erode":
        out["morph"] = row["morph"]
    return out


def _label(row: Dict[str, Any]) -> str:
    from ascsw.evaluation.report import describe_sw

    return describe_sw(row)
