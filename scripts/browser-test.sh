#!/usr/bin/env bash
# Drives the operator page in headless Debian chromium through playwright-core
# (tools/browser-test): live image updates, the depth scale, sparklines and outcome counts,
# panels that fit at 1280 px, actions refused without the token, stop accepted with it, a
# screenshot in target/browser-test/ (or $1). Installs chromium (apt) and the locked
# npm package into tools/browser-test/node_modules when missing.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/pepper-harvester-target}"
out="${1:-$CARGO_TARGET_DIR/browser-test}"
if [ ! -x /usr/bin/chromium ]; then
    echo "browser-test: installing Debian chromium"
    sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
    # A fresh machine may have no package lists yet.
    $sudo_cmd apt-get update -qq
    $sudo_cmd apt-get install -y -q chromium
fi
if [ ! -d tools/browser-test/node_modules/playwright-core ]; then
    echo "browser-test: npm ci (playwright-core, no browser download)"
    (cd tools/browser-test && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --no-audit --no-fund)
fi
bin="${PEPPER_BIN_DIR:-}"
if [ -z "$bin" ]; then
    echo "browser-test: building pepper and the stage binaries"
    cargo build -q -p pepper-supervisor -p pepper-capture -p pepper-probe -p pepper-sim -p pepper-hwio -p pepper-operator --bins
    bin="$CARGO_TARGET_DIR/debug"
fi
timeout 300 node tools/browser-test/test.mjs "$bin/pepper" "$out"
