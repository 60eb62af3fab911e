#!/usr/bin/env bash
# The main job on the bundled default: model figures, export + parity-verified bundle, a short evaluation.
# Creates .venv if needed (see env.sh). Outputs go to out/ (replaced on each run).
source "$(dirname "$0")/env.sh"
mkdir -p out
ascsw-info ascnet
ascsw-export -o out/bundle --force            # bundled ascnet, host profile: ONNX fp32 + int8, TorchScript, .pt2
ascsw-export --verify out/bundle              # what CI runs: hashes + parity against the PyTorch reference
ascsw-data oblique -o out/oblique-short --sequences 2 --frames 90 --force -q
ascsw-eval --bundle out/bundle --data out/oblique-short -o out/eval.md --force -q
