#!/usr/bin/env bash
# Creates the project-local Python environment .local/venv (git-ignored) with PyPI's
# fairino-fws, whose fws.testing.FakeController the FR5 driver's conformance tests run
# against (processes/hwio/tests/fws_conformance.rs). Idempotent: a second run changes
# nothing when the pinned version is already installed.
#
# Only the fake controller is used, and it needs nothing beyond the standard library, so the
# package is installed without its web-gateway dependencies (FastAPI, uvicorn, pydantic).
set -euo pipefail

FWS_VERSION="0.1.0a14"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.local/venv"
py="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
    echo "setup-python: creating $venv"
    mkdir -p "$root/.local"
    "$py" -m venv "$venv"
fi

have="$("$venv/bin/python" -c 'import importlib.metadata as m; print(m.version("fairino-fws"))' 2>/dev/null || true)"
if [ "$have" != "$FWS_VERSION" ]; then
    echo "setup-python: installing fairino-fws==$FWS_VERSION (have: ${have:-none})"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps "fairino-fws==$FWS_VERSION"
fi

"$venv/bin/python" -c 'from fws.testing.fake_controller import FakeController' \
    || { echo "setup-python: fws.testing.FakeController does not import" >&2; exit 1; }
echo "setup-python: ready ($venv, fairino-fws $FWS_VERSION)"
