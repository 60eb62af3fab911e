#!/usr/bin/env bash
# Regenerate every recorded benchmark table and plot in benchmarks/results/ (about 100 minutes on 2 cores, most of
# it the two frontier runs; with their exports and masks cached, about 50). Needs the export extra (the
# PyTorch-eager comparison and the default export), [openvino] and [cluster]. Run from the repository root.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
R=benchmarks/results
mkdir -p "$R"
python -m benchmarks.make_reference_graphs
python -m benchmarks.estimator_loo
# the operating points: recorded beside the bundled checkpoint for ascsw-export --profile P
ascsw-frontier --profile orin-nano --record -o "$R/frontier_orin-nano" --force -q
ascsw-frontier --profile host --record -o "$R/frontier_host" --force -q
ascsw-export -o out/bundle --force -q   # always fresh: the bundled checkpoint or its operating point may have changed
python -m benchmarks.bench_inference out/bundle
python -m benchmarks.bench_backends out/bundle
python -m benchmarks.bench_runtime_stages out/bundle
python -m benchmarks.bench_memory out/bundle 20000
python -m benchmarks.bench_threading out/bundle
python -m benchmarks.bench_corpus
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --sweep -o "$R/eval.md" --force -q
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --format json -o "$R/eval.json" --force -q
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --paper-sw --format json -o "$R/eval_paper_sw.json" --force -q
ascsw-eval --bundle out/bundle --format json -o "$R/eval_default_bundle.json" --force -q
ascsw-eval --bundle out/bundle --precision int8 --backend onnxruntime --format json -o "$R/eval_int8.json" --force -q
python -m benchmarks.eval_robot --bundle out/bundle   # obstacle metrics; SW chosen by the robot objective (#23)
for p in orin-nano orin-nano-4gb tx1 host; do
  ascsw-bench --profile "$p" --bundle out/bundle --eval-json "$R/eval.json" -o "$R/bench_$p.md" --force -q
done
