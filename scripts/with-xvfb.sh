#!/usr/bin/env bash
# Runs a command with DISPLAY set to a private Xvfb server, then stops it.
#
#   scripts/with-xvfb.sh [--size WIDTHxHEIGHT] [--depth N] COMMAND [ARGS...]
#
# The server picks a free display number itself (-displayfd) and has one
# screen of 1024x768 at depth 24 unless told otherwise: the size of the
# monitors in the default configuration, with the 24-bit TrueColor visual
# the pattern window needs. -noreset keeps the server from resetting (and
# refusing connections for a moment) whenever its last client leaves, which
# tests opening and closing connections in turn would hit. The command's exit
# status is the script's.
set -euo pipefail

size=1024x768
depth=24
while [ $# -gt 0 ]; do
  case "$1" in
    --size) size="$2"; shift 2 ;;
    --depth) depth="$2"; shift 2 ;;
    --) shift; break ;;
    *) break ;;
  esac
done
if [ $# -eq 0 ]; then
  echo "usage: $0 [--size WxH] [--depth N] COMMAND [ARGS...]" >&2
  exit 2
fi
if ! command -v Xvfb >/dev/null 2>&1; then
  echo "with-xvfb: Xvfb is not installed (apt-get install xvfb; scripts/setup.sh does it)" >&2
  exit 1
fi

tmp=$(mktemp -d)
xvfb_pid=""
cleanup() {
  if [ -n "$xvfb_pid" ]; then
    kill "$xvfb_pid" 2>/dev/null || true
    wait "$xvfb_pid" 2>/dev/null || true
  fi
  rm -rf "$tmp"
}
trap cleanup EXIT INT TERM

Xvfb -displayfd 3 -screen 0 "${size}x${depth}" -nolisten tcp -noreset -br \
  3>"$tmp/display" 2>"$tmp/xvfb.log" &
xvfb_pid=$!

# Xvfb writes the display number once it accepts connections.
for _ in $(seq 1 200); do
  if [ -s "$tmp/display" ] && grep -q '^[0-9]\+$' "$tmp/display"; then
    break
  fi
  if ! kill -0 "$xvfb_pid" 2>/dev/null; then
    echo "with-xvfb: Xvfb exited before it was ready:" >&2
    cat "$tmp/xvfb.log" >&2
    exit 1
  fi
  sleep 0.05
done
if ! grep -q '^[0-9]\+$' "$tmp/display" 2>/dev/null; then
  echo "with-xvfb: Xvfb gave no display number within 10 s" >&2
  cat "$tmp/xvfb.log" >&2
  exit 1
fi
export DISPLAY=":$(tr -d '[:space:]' <"$tmp/display")"
echo "with-xvfb: DISPLAY=$DISPLAY (${size}x${depth})" >&2

status=0
"$@" || status=$?
exit "$status"
