#!/usr/bin/env bash
# Side by side on one machine, same model, frame and thread count: pepper-inference's pipeline
# (Rust, ONNX Runtime through ort) and ultralytics' ONNX predictor (Python).
#   bash tools/train-detector/bench.sh [RUNS] [THREADS]
set -euo pipefail
cd "$(dirname "$0")/../.."
RUNS=${1:-50}
THREADS=${2:-2}
PY=${TRAIN_PYTHON:-.local/train-venv/bin/python}
cargo bench -q -p pepper-inference --bench pipeline -- --runs "$RUNS" --threads "$THREADS"
"$PY" tools/train-detector/bench_ultralytics.py --runs "$RUNS" --threads "$THREADS"
