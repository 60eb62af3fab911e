"""Evaluation with and without SW on labelled sequences in temporal order (what `ascsw-eval` does).

- scoring: confusion counts per sequence, pooled scores, the SW effect with its interval over sequences;
- predictors: bundles and checkpoints as raw-mask predictors, raw masks of whole sequences (bit-packed);
- sw_sweep: the paper's SW parameter sweep and its plot;
- job and report: the evaluation job ascsw-eval runs, and its markdown report;
- ground_truth, obstacles, obstacle_scoring: what the robot's costmap gets (each cable found or missed by distance,
  time to first detection, phantom obstacles and how long they last); objective: SW chosen by a robot objective;
  robot_plots: their pictures.
"""
from ascsw.evaluation.predictors import BundlePredictor, CheckpointPredictor, raw_masks
from ascsw.evaluation.scoring import (
    Counts,
    count,
    iou,
    most_consistent,
    score,
    scores_of,
    sw_effect,
    sw_effect_with_morphology,
    unpack,
    votes,
)
from ascsw.evaluation.sw_sweep import SWEEP_KERNELS, SWEEP_TOLERANCES, SWEEP_WINDOWS, plot_sweep, sweep

__all__ = ["BundlePredictor", "CheckpointPredictor", "Counts", "SWEEP_KERNELS", "SWEEP_TOLERANCES", "SWEEP_WINDOWS",
           "count", "iou", "most_consistent", "plot_sweep", "raw_masks", "score", "scores_of", "sw_effect",
           "sw_effect_with_morphology", "sweep", "unpack", "votes"]
