#!/usr/bin/env bash
# Regenerate every recorded benchmark table and plot in benchmarks/results/ (about 100 minutes on 2 cores, most of
# it the two frontier runs; with their exports and masks cached, about 50: timed before the estimator scripts,
# bench_input_limits, bench_overhead, bench_sw_noisy, bench_mask_resize and ros_live joined it, which add several
# minutes, not timed as a whole since). Quick, on the tiny bundle: about 10 minutes. Needs the export extra (the
# PyTorch-eager comparison and the default export), [openvino] and [cluster]; ros_live also needs ROS 1 and
# .venv-ros (bash scripts/ros_env.sh) and is skipped, saying so, without them. Run from anywhere:
#
#   benchmarks/run_all.sh [--quick] [--bundle DIR] [--checkpoint CKPT] [--results DIR]
#
#   --quick          (ASCSW_BENCH_QUICK=1) every step on tiny generated data, a few frames and iterations and one
#                    small operating point: minutes, figures that mean nothing; needs --results
#   --bundle DIR     (ASCSW_BENCH_BUNDLE) measure this bundle instead of a fresh export of the checkpoint
#   --checkpoint C   (ASCSW_BENCH_CHECKPOINT) the checkpoint the frontier, the export and the evaluation use
#                    (default: the bundled ascnet; the evaluation adds deeplabv3plus_mobilenetv2)
#   --results DIR    (ASCSW_BENCH_RESULTS) write every result there instead of benchmarks/results/; the operating
#                    points recorded beside the checkpoint and the shipped estimator files are then left alone
#
# tests/benchmarks/test_every_benchmark.py runs it with --quick on the tiny test bundle (a slow test).
set -euo pipefail
absolute() { case "$1" in /*) echo "$1" ;; *) echo "$PWD/$1" ;; esac; }
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) export ASCSW_BENCH_QUICK=1 ;;
    --bundle|--checkpoint|--results)
      [ $# -ge 2 ] || { echo "run_all.sh: $1 needs a value (see --help)" >&2; exit 1; }
      case "$1" in
        --bundle) ASCSW_BENCH_BUNDLE=$(absolute "$2"); export ASCSW_BENCH_BUNDLE ;;
        --checkpoint) [ -e "$2" ] && ASCSW_BENCH_CHECKPOINT=$(absolute "$2") || ASCSW_BENCH_CHECKPOINT=$2  # a file or a bundled name
                      export ASCSW_BENCH_CHECKPOINT ;;
        --results) ASCSW_BENCH_RESULTS=$(absolute "$2"); export ASCSW_BENCH_RESULTS ;;
      esac
      shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_all.sh: unknown argument $1 (see --help)" >&2; exit 1 ;;
  esac
  shift
done
cd "$(dirname "$0")/.."
source scripts/env.sh
QUICK=${ASCSW_BENCH_QUICK:-0}
if [ "$QUICK" = 1 ] && [ -z "${ASCSW_BENCH_RESULTS:-}" ]; then
  echo "run_all.sh: --quick needs --results DIR: a quick run's figures must not replace the recorded ones" >&2
  exit 1
fi
if [ -n "${ASCSW_BENCH_BUNDLE:-}" ] && [ ! -f "$ASCSW_BENCH_BUNDLE/manifest.json" ]; then
  echo "run_all.sh: --bundle $ASCSW_BENCH_BUNDLE is not a bundle (no manifest.json); give an ascsw-export folder" >&2
  exit 1
fi
R=${ASCSW_BENCH_RESULTS:-benchmarks/results}
mkdir -p "$R"
CKPT=(); [ -n "${ASCSW_BENCH_CHECKPOINT:-}" ] && CKPT=("$ASCSW_BENCH_CHECKPOINT")
EVAL_MODELS=(--checkpoint "${ASCSW_BENCH_CHECKPOINT:-ascnet}")
[ -n "${ASCSW_BENCH_CHECKPOINT:-}" ] || EVAL_MODELS+=(--checkpoint deeplabv3plus_mobilenetv2)
RECORD=(); [ -z "${ASCSW_BENCH_RESULTS:-}" ] && RECORD=(--record)  # only a run into benchmarks/results/ records
DATA=(); FRONTIER=(); BENCH=(); LIGHTER=()
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
if [ "$QUICK" = 1 ]; then
  ascsw-data oblique -o "$WORK/test" --sequences 2 --frames 4 --frame-size 240x320 --seed 2026 --workers 1 -q
  ascsw-data oblique -o "$WORK/val" --sequences 2 --frames 4 --frame-size 240x320 --seed 2025 --workers 1 -q
  DATA=(--data "$WORK/test")
  FRONTIER=(--data "$WORK/test" --val-data "$WORK/val" --input-size 64x64 --precision int8 --frames 0 --duration 0.1
            --workers 1)
  BENCH=(--duration 0.2)
  LIGHTER=(--cover 0.05 --backends openvino --precisions fp32)  # the tiny test model's masks are empty
fi
STEPS=29
[ "$QUICK" = 1 ] || STEPS=$((STEPS + 1))  # eval_robot: full data sets only
[ -n "${ASCSW_BENCH_BUNDLE:-}" ] && STEPS=$((STEPS - 2))  # no exports
n=0
step() { n=$((n + 1)); echo "[$(date +%H:%M:%S)] run_all $n/$STEPS: $*" >&2; }

step "reference graphs"; python -m benchmarks.make_reference_graphs
step "estimator held out"; python -m benchmarks.estimator_loo
step "estimator on unseen points"; python -m benchmarks.estimator_unseen
# the operating points: recorded beside the checkpoint for ascsw-export --profile P (a run into benchmarks/results/)
step "frontier orin-nano"
ascsw-frontier "${CKPT[@]}" --profile orin-nano "${FRONTIER[@]}" "${RECORD[@]}" -o "$R/frontier_orin-nano" --force -q
step "frontier host"
ascsw-frontier "${CKPT[@]}" --profile host "${FRONTIER[@]}" "${RECORD[@]}" -o "$R/frontier_host" --force -q
step "frontier under the current estimator"
python -m benchmarks.estimator_frontier --recorded "$R/frontier_orin-nano.json" --with "$R/frontier_orin-nano.json"
if [ -n "${ASCSW_BENCH_BUNDLE:-}" ]; then
  B=$ASCSW_BENCH_BUNDLE
  SMALL=$B
else
  B=out/bundle
  SMALL=out/bundle-240x320  # the score-vs-mask resize question needs a network smaller than the camera
  step "export"   # always fresh: the checkpoint or its operating point may have changed
  ascsw-export "${CKPT[@]}" -o "$B" --force -q
  step "export at 240x320"
  ascsw-export "${CKPT[@]}" --input-size 240x320 -o "$SMALL" --force -q
  export ASCSW_BENCH_BUNDLE=$B
fi
for script in bench_inference bench_backends bench_runtime_stages bench_memory bench_threading bench_input_limits \
              bench_overhead bench_folded_graph bench_sw_noisy bench_compiled_stages; do
  step "$script"; python -m "benchmarks.$script" "$B"
done
step "bench_overhead around a lighter stand-in network"; python -m benchmarks.bench_overhead "$B" --lighter-network "${LIGHTER[@]}"
step "bench_mask_resize"; python -m benchmarks.bench_mask_resize "$SMALL"
step "bench_corpus"; python -m benchmarks.bench_corpus
step "eval with the SW sweep"
ascsw-eval "${EVAL_MODELS[@]}" "${DATA[@]}" --sweep -o "$R/eval.md" --force -q
step "eval (JSON)"; ascsw-eval "${EVAL_MODELS[@]}" "${DATA[@]}" --format json -o "$R/eval.json" --force -q
step "eval with the paper's SW"
ascsw-eval "${EVAL_MODELS[@]}" "${DATA[@]}" --paper-sw --format json -o "$R/eval_paper_sw.json" --force -q
step "eval of the bundle"; ascsw-eval --bundle "$B" "${DATA[@]}" --format json -o "$R/eval_default_bundle.json" --force -q
if [ "$QUICK" != 1 ]; then  # obstacle metrics, SW chosen by the robot objective (#23): the full data sets
  step "eval_robot"; python -m benchmarks.eval_robot --bundle "$B"
fi
step "eval of the bundle, int8 on onnxruntime"
ascsw-eval --bundle "$B" "${DATA[@]}" --precision int8 --backend onnxruntime --format json -o "$R/eval_int8.json" --force -q
for p in orin-nano orin-nano-4gb tx1 host; do
  step "ascsw-bench $p"
  ascsw-bench --profile "$p" --bundle "$B" --eval-json "$R/eval.json" "${BENCH[@]}" -o "$R/bench_$p.md" --force -q
done
step "ros_live"
ROS_PYTHON=${ASCSW_ROS_PYTHON:-$PWD/.venv-ros/bin/python}
if [ -x "$ROS_PYTHON" ] && command -v roscore >/dev/null 2>&1; then
  "$ROS_PYTHON" -m benchmarks.ros_live --bundle "$B"
else
  echo "run_all: ros_live skipped: no ROS 1 here ($ROS_PYTHON, roscore); bash scripts/ros_env.sh installs it" >&2
fi
echo "[$(date +%H:%M:%S)] run_all: done, results in $R" >&2
