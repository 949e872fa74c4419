#!/usr/bin/env bash
# The main job on a machine without hardware: install what is missing, build, and run the
# simulated harvest. Extra arguments go to `pepper run` (e.g. --duration-s 30).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/pepper-harvester-target}"
bash scripts/setup.sh
cargo build --release --workspace --bins
exec "$CARGO_TARGET_DIR/release/pepper" run --config config/sim.toml "$@"
