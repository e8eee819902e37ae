#!/usr/bin/env bash
# Checks the units in systemd/ with `systemd-analyze verify`, their
# exposure with `systemd-analyze security --offline` (at most 2.0), that
# restart limits can trip, and that the shipped config/rigd.toml gives the
# socket the unit's group; without a running systemd (works as root in a
# CI container).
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

# Exposure score: `systemd-analyze security --offline` rates each unit from
# 0 (locked down) to 10; the bound is part of the product's promise.
max_exposure="2.0"
for f in "$units_dir"/*.service; do
  name="$(basename "$f")"
  report="$(SYSTEMD_COLORS=0 systemd-analyze security --offline=true --no-pager "$f" 2>&1)" || true
  score="$(printf '%s\n' "$report" | sed -n 's/.*Overall exposure level for [^:]*: \([0-9][0-9.]*\).*/\1/p' | head -n 1)"
  if [ -z "$score" ]; then
    printf '%s\n' "$report" >&2
    echo "verify-systemd: FAILED: no exposure level for $name" >&2
    exit 1
  fi
  if awk -v s="$score" -v m="$max_exposure" 'BEGIN { exit !(s > m) }'; then
    printf '%s\n' "$report" | grep '✗' >&2 || true
    echo "verify-systemd: FAILED: $name exposure $score is above $max_exposure" >&2
    exit 1
  fi
  echo "verify-systemd: $name exposure $score (at most $max_exposure)"
done

# Seconds of a systemd time span as written in our units: `30`, `30s`,
# `10min`, `1h`, `infinity`; anything else fails the check.
seconds() {
  case "$1" in
    infinity) echo inf ;;
    *[0-9]min) echo $(( ${1%min} * 60 )) ;;
    *[0-9]h) echo $(( ${1%h} * 3600 )) ;;
    *[0-9]s) echo "${1%s}" ;;
    *[0-9]) echo "$1" ;;
    *) echo "verify-systemd: cannot read time span \`$1'" >&2; return 1 ;;
  esac
}
# The last assignment of KEY in a unit file, or DEFAULT.
setting() {
  local v
  v="$(sed -n "s/^$2=//p" "$1" | tail -n 1)"
  echo "${v:-$3}"
}

# Restart limits that trip: with Restart= on, a crash loop of
# StartLimitBurst tries takes at least StartLimitBurst x RestartSec and at
# most StartLimitBurst x (RestartSec + TimeoutStartSec); the limit only trips
# if the interval spans that, so StartLimitIntervalSec must exceed it.
for f in "$units_dir"/*.service; do
  name="$(basename "$f")"
  restart="$(setting "$f" Restart no)"
  [ "$restart" = no ] && continue
  burst="$(setting "$f" StartLimitBurst 5)"
  interval="$(seconds "$(setting "$f" StartLimitIntervalSec 10)")"
  delay="$(seconds "$(setting "$f" RestartSec 0)")"  # default 100 ms, counted as 0
  start="$(seconds "$(setting "$f" TimeoutStartSec 90)")"
  if [ "$start" = inf ] || [ "$interval" = inf ]; then
    echo "verify-systemd: FAILED: $name restarts but its start time or limit interval is unbounded" >&2
    exit 1
  fi
  need=$(( burst * (delay + start) ))
  if [ "$interval" -le "$need" ]; then
    echo "verify-systemd: FAILED: $name: StartLimitIntervalSec=$interval s does not exceed StartLimitBurst x (RestartSec + TimeoutStartSec) = $burst x ($delay + $start) = $need s, so a crash loop never stops" >&2
    exit 1
  fi
  echo "verify-systemd: $name restart limit trips: $burst starts in $interval s > $burst x ($delay + $start) s"
done

# The unit promises a group-readable socket: the shipped daemon settings
# must name the unit's group as control_group.
group="$(setting "$units_dir/rigd.service" Group "")"
if ! grep -Eq "^control_group *= *\"$group\"" "$here/config/rigd.toml" 2>/dev/null; then
  echo "verify-systemd: FAILED: config/rigd.toml does not set control_group = \"$group\" (rigd.service's Group=)" >&2
  exit 1
fi

echo "verify-systemd: ${#units[@]} units OK ($(cd "$units_dir" && echo *.service))"
