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
# setup.sh installed everything every test needs: from here a test that cannot run fails
# instead of skipping (pepper_test_fixture::prereq), on CI and on a workstation alike.
export PEPPER_REQUIRE_ALL=1
# The RealSense backend is built and tested too (bag playback; no camera needed). Its
# librealsense comes from PyPI's pyrealsense2 wheel unless the system has one.
if ! pkg-config --exists realsense2 2>/dev/null; then
  PKG_CONFIG_PATH="$(bash scripts/setup-realsense.sh)${PKG_CONFIG_PATH:+:$PKG_CONFIG_PATH}"
  export PKG_CONFIG_PATH
fi
# One feature set for every command, so nothing is rebuilt between them.
FEATURES=(--features pepper-capture/realsense,pepper-integration-tests/realsense)
echo "[test] cargo fmt --check"
cargo fmt --all -- --check
echo "[test] cargo clippy"
cargo clippy --workspace --all-targets "${FEATURES[@]}" -- -D warnings
echo "[test] building binaries (the integration tests spawn them)"
cargo build --workspace --bins "${FEATURES[@]}"
echo "[test] systemd unit"
bash deploy/systemd/verify.sh "$CARGO_TARGET_DIR/debug/pepper"
echo "[test] cargo test"
cargo test --workspace "${FEATURES[@]}"
echo "[test] operator page in headless chromium (screenshot in $CARGO_TARGET_DIR/browser-test/)"
PEPPER_BIN_DIR="$CARGO_TARGET_DIR/debug" bash scripts/browser-test.sh "$CARGO_TARGET_DIR/browser-test"
