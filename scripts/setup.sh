#!/usr/bin/env bash
# Installs what the harvester needs beyond the Rust toolchain, idempotently, into the project:
#   .local/onnxruntime/   ONNX Runtime 1.31.1 (from the PyPI wheel; ort loads it at run time)
#   .local/venv/          Python tools the tests run: tools/requirements-ci.txt (py-motmetrics)
#                         and fairino-fws (scripts/setup-python.sh); never on the runtime path
# Only PyPI and Debian's apt are used; nothing is downloaded from anywhere else.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
LOCAL="$ROOT/.local"
mkdir -p "$LOCAL"

say() { echo "[setup] $*" >&2; }

need() { command -v "$1" >/dev/null 2>&1; }

if ! need cargo; then
  say "cargo not found: install the Rust toolchain (https://rustup.rs) first"; exit 1
fi
if ! need python3; then
  say "python3 not found: installing Debian's python3 (needs root)"
  apt-get update -qq && apt-get install -y -qq python3 python3-pip python3-venv
fi

# systemd-analyze checks the deployment unit in the tests.
if ! need systemd-analyze; then
  say "installing Debian's systemd (for systemd-analyze verify)"
  apt-get update -qq && apt-get install -y -qq systemd
fi

# --- ONNX Runtime for the inference stage -------------------------------------------------
ORT_VERSION=1.31.1
ORT_DIR="$LOCAL/onnxruntime"
ORT_LIB="$ORT_DIR/libonnxruntime.so.$ORT_VERSION"
if [ ! -f "$ORT_LIB" ]; then
  say "fetching ONNX Runtime $ORT_VERSION from PyPI (onnxruntime wheel, ~24 MB)"
  tmp=$(mktemp -d)
  python3 -m pip download -q --no-deps --only-binary=:all: "onnxruntime==$ORT_VERSION" -d "$tmp"
  mkdir -p "$ORT_DIR"
  python3 - "$tmp" "$ORT_DIR" <<'PY'
import glob, sys, zipfile, os
src, dst = sys.argv[1], sys.argv[2]
whl = glob.glob(os.path.join(src, "onnxruntime-*.whl"))[0]
with zipfile.ZipFile(whl) as z:
    for n in z.namelist():
        if n.startswith("onnxruntime/capi/libonnxruntime.so"):
            with z.open(n) as f, open(os.path.join(dst, os.path.basename(n)), "wb") as o:
                o.write(f.read())
PY
  rm -rf "$tmp"
  [ -f "$ORT_LIB" ] || { say "the wheel did not contain libonnxruntime.so.$ORT_VERSION"; exit 1; }
fi
say "ONNX Runtime: $ORT_LIB"

# --- Python tools for the tests (py-motmetrics, fairino-fws' fake controller) ---------------
# Every test that needs them fails under CI=true when they are missing (pepper_test_fixture::prereq), so
# this step is not optional: without python3-venv it installs it, and a failed pip install stops
# the set-up with its error.
REQ="$ROOT/tools/requirements-ci.txt"
VENV="$LOCAL/venv"
[ -f "$REQ" ] || { say "missing $REQ"; exit 1; }
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  rm -rf "$VENV"
  python3 -m venv "$VENV" 2>/dev/null || {
    say "installing Debian's python3-venv (needs root)"
    apt-get update -qq && apt-get install -y -qq python3-venv
    rm -rf "$VENV"
    python3 -m venv "$VENV"
  }
fi
stamp="$VENV/.requirements.sha"
want=$(sha256sum "$REQ" | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "installing the test tools from $REQ (py-motmetrics and its pinned dependencies)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --only-binary=:all: -r "$REQ"
  echo "$want" > "$stamp"
fi
"$VENV/bin/python" -c 'import motmetrics' || { say "motmetrics does not import in $VENV"; exit 1; }
# fairino-fws' FakeController for processes/hwio/tests/fws_conformance.rs (pinned, --no-deps).
bash "$ROOT/scripts/setup-python.sh" >&2
say "Python test tools: $VENV (motmetrics, fairino-fws)"

# --- Optional: the detector training tools (ultralytics, torch) --------------------------------
# Only with PEPPER_SETUP_TRAINING=1: CI never trains (it uses the committed ONNX model), and torch
# from PyPI is a ~3.2 GB download. Used by tools/train-detector/train.py and bench.sh.
if [ "${PEPPER_SETUP_TRAINING:-0}" = "1" ]; then
  TREQ="$ROOT/tools/train-detector/requirements.txt"
  TVENV="$LOCAL/train-venv"
  if [ ! -x "$TVENV/bin/python" ]; then
    say "creating $TVENV"
    python3 -m venv "$TVENV"
  fi
  tstamp="$TVENV/.requirements.sha"
  twant=$(sha256sum "$TREQ" | cut -d' ' -f1)
  if [ "$(cat "$tstamp" 2>/dev/null)" != "$twant" ]; then
    say "installing the training tools from $TREQ (torch: ~3.2 GB download)"
    "$TVENV/bin/python" -m pip install --disable-pip-version-check -r "$TREQ"
    echo "$twant" > "$tstamp"
  fi
  say "training tools: $TVENV/bin/python tools/train-detector/train.py --help"
fi
say "done"
