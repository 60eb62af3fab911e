#!/usr/bin/env bash
# Regenerate every recorded benchmark table and plot in benchmarks/results/ (about 40 minutes on 2 cores).
# Needs the export extra (the PyTorch-eager comparison and the default export). Run from the repository root.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
R=benchmarks/results
mkdir -p "$R"
ascsw-export -o out/bundle --force -q   # always fresh: the bundled checkpoint may have changed
python -m benchmarks.make_reference_graphs
python -m benchmarks.bench_inference out/bundle
python -m benchmarks.bench_runtime_stages out/bundle
python -m benchmarks.bench_memory out/bundle 20000
python -m benchmarks.bench_threading out/bundle
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --sweep -o "$R/eval.md" --force -q
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --format json -o "$R/eval.json" --force -q
ascsw-eval --checkpoint ascnet --checkpoint deeplabv3plus_mobilenetv2 --paper-sw --format json -o "$R/eval_paper_sw.json" --force -q
ascsw-eval --bundle out/bundle --precision int8 --format json -o "$R/eval_int8.json" --force -q
for p in orin-nano orin-nano-4gb tx1 host; do
  ascsw-bench --profile "$p" --bundle out/bundle --eval-json "$R/eval.json" -o "$R/bench_$p.md" --force -q
done
