#!/usr/bin/env bash
# Runs every libFuzzer target (fuzz/, nightly) for SECONDS each and prints executions and
# crashes per target. Not part of CI, which runs the stable property tests instead
# (fuzz-checks/tests/random_bytes.rs). Needs `rustup toolchain install nightly` and
# `cargo install cargo-fuzz`. Usage: scripts/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
shift || true
# The instrumented nightly build is kept apart from the stable one (it rebuilds every
# dependency with sanitizer coverage: over an hour on a loaded 2-core machine).
fuzz_target_dir="${PEPPER_FUZZ_TARGET_DIR:-/var/tmp/pepper-fuzz-target}"
command -v cargo-fuzz >/dev/null || { echo "fuzz: cargo-fuzz not found (cargo install cargo-fuzz)" >&2; exit 1; }
# The seeds come from the stable build (the same seeds the property tests mutate).
cargo run -q -p pepper-fuzz-checks --example write_seeds -- fuzz/corpus >/dev/null
export CARGO_TARGET_DIR="$fuzz_target_dir"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cd fuzz && cargo +nightly fuzz list)
mkdir -p fuzz/logs
for t in "${targets[@]}"; do
  echo "[fuzz] $t for ${secs}s"
  (cd fuzz && cargo +nightly fuzz run "$t" "corpus/$t" -- -max_total_time="$secs" -rss_limit_mb=2048 \
      -print_final_stats=1 >"logs/$t.log" 2>&1) || echo "[fuzz] $t: FAILED (fuzz/logs/$t.log, fuzz/artifacts/$t/)"
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "fuzz/logs/$t.log" | grep -o '[0-9]*$' || echo "?")
  cov=$(grep -o 'cov: [0-9]*' "fuzz/logs/$t.log" | tail -1 || true)
  echo "[fuzz] $t: $runs executions, $cov, corpus $(ls "fuzz/corpus/$t" | wc -l) inputs"
done
