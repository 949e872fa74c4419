#!/usr/bin/env bash
# The test command (README, and CI through .ci/run): install what is missing, check formatting
# and lints, build every binary, run every test.
set -euo pipefail
cd "$(dirname "$0")/.."
# A build directory outside the clone lets repeated runs on one machine reuse the build; an
# empty one works too.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/pepper-harvester-target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

bash scripts/setup.sh
echo "[test] cargo fmt --check"
cargo fmt --all -- --check
echo "[test] cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "[test] building binaries (the integration tests spawn them)"
cargo build --workspace --bins
echo "[test] systemd unit"
bash deploy/systemd/verify.sh "$CARGO_TARGET_DIR/debug/pepper"
echo "[test] cargo test"
cargo test --workspace
