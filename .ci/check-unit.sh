#!/usr/bin/env bash
# Checks the systemd unit's sandboxing: `systemd-analyze security` must rate
# systemd/ptzloc.service at an exposure of 2.0 or less. Run from the repo root.
set -euo pipefail
cd "$(dirname "$0")/.."

# An optional argument checks another unit file (used to test the check itself).
unit=${1:-systemd/ptzloc.service}
# --threshold is in tenths on systemd-analyze's 0..100 scale: 20 means 2.0.
threshold=20

if ! command -v systemd-analyze >/dev/null 2>&1; then
  sudo_=""; [ "$(id -u)" -ne 0 ] && sudo_="sudo"
  $sudo_ apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq systemd >/dev/null
fi

rc=0
report=$(systemd-analyze security --offline=yes --threshold="$threshold" "$unit" 2>&1) || rc=$?
if [ "$rc" -ne 0 ]; then
  # Show every check so the failing directive is visible.
  printf '%s\n' "$report"
  echo "FAIL: $unit exposure is above $((threshold / 10)).$((threshold % 10)) (or the unit did not parse)" >&2
  exit "$rc"
fi
printf '%s\n' "$report" | grep 'Overall exposure level'
echo "ok: $unit within the $((threshold / 10)).$((threshold % 10)) threshold"
