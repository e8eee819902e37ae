#!/usr/bin/env bash
# Checks the units in systemd/ with `systemd-analyze verify`, without a
# running systemd (works as root in a CI container).
#
# The units name installed binaries (/usr/local/bin/rigd, /usr/local/bin/fit)
# that a build machine does not have, so the units are copied to a temporary
# directory with those paths pointed at stub executables there; everything
# else is verified as written. `systemd-analyze verify` only warns about
# unknown keys and bad values, so any message about our units counts as a
# failure, not just its exit status.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
units_dir="$here/systemd"
command -v systemd-analyze >/dev/null 2>&1 || {
  echo "verify-systemd: systemd-analyze not found (apt-get install systemd)" >&2
  exit 1
}

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/bin"
for bin in rigd rigctl fit; do
  printf '#!/bin/sh\nexit 0\n' >"$tmp/bin/$bin"
  chmod 0755 "$tmp/bin/$bin"
done

units=()
for f in "$units_dir"/*.service; do
  name="$(basename "$f")"
  sed "s#/usr/local/bin/#$tmp/bin/#g" "$f" >"$tmp/$name"
  case "$name" in
    *@.service) units+=("$tmp/${name%@.service}@back.service") ;;  # a template: verify one instance
    *) units+=("$tmp/$name") ;;
  esac
done
[ ${#units[@]} -gt 0 ] || { echo "verify-systemd: no units in $units_dir" >&2; exit 1; }

status=0
out="$(cd "$tmp" && SYSTEMD_LOG_COLOR=0 systemd-analyze verify --man=no "${units[@]}" 2>&1)" || status=$?
# Messages about units outside ours (the host's targets) are shown but do
# not fail the check.
ours="$(printf '%s\n' "$out" | grep -E "$tmp|rigd\.service|fit-worker@" || true)"
if [ -n "$out" ]; then printf '%s\n' "$out" | sed "s#$tmp/#systemd/#g" >&2; fi
if [ "$status" -ne 0 ] || [ -n "$ours" ]; then
  echo "verify-systemd: FAILED (exit status $status)" >&2
  exit 1
fi
echo "verify-systemd: ${#units[@]} units OK ($(cd "$units_dir" && echo *.service))"
