#!/usr/bin/env bash
# Runs `systemd-analyze verify` on the unit. The unit names the robot's install paths, which do
# not exist on a build machine, so a copy with ExecStart pointing at this build is verified.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin="${1:?usage: verify.sh PATH_TO_PEPPER_BINARY}"
command -v systemd-analyze >/dev/null || { echo "systemd-analyze missing (apt-get install systemd)" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sed "s#/opt/pepper-harvester/bin/pepper#$(readlink -f "$bin")#" deploy/systemd/pepper-harvester.service \
  > "$tmp/pepper-harvester.service"
out=$(SYSTEMD_LOG_LEVEL=warning systemd-analyze verify --man=no "$tmp/pepper-harvester.service" 2>&1 || true)
# Warnings about the robot's user/paths not existing here are expected; anything else fails.
bad=$(printf '%s\n' "$out" | grep -v -e '^$' -e 'pepper-harvester/docs/deploy.md' -e 'User=' -e "Failed to resolve" || true)
if [ -n "$bad" ]; then
  printf 'systemd-analyze verify reported:\n%s\n' "$out" >&2
  exit 1
fi
echo "[verify] deploy/systemd/pepper-harvester.service: ok"
