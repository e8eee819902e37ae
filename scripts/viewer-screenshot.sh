#!/usr/bin/env bash
# A screenshot of the relighting viewer on the demo's result, beside the
# virtual lab's ground truth: docs/img/viewer-demo.png. Run scripts/demo.sh
# first (it leaves out/demo/session and target/demo/rigd).
set -euo pipefail
cd "$(dirname "$0")/.."
rigd="${CARGO_TARGET_DIR:-target}/demo/rigd"
session="${1:-out/demo/session}"
out="${2:-docs/img/viewer-demo.png}"
log=$(mktemp)
"$rigd" view --session "$session" --listen 127.0.0.1:0 >"$log" 2>/dev/null &
viewer=$!
trap 'kill $viewer 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq 100); do grep -q '^viewer: ' "$log" && break; sleep 0.1; done
url=$(sed -n 's/^viewer: //p' "$log")
base=${url%%/\?*}
# The ground truth is precomputed in the background; wait until it answers.
for _ in $(seq 300); do
  [ "$(curl -s -o /dev/null -w '%{http_code}' "$base/truth.png?env=sky")" = 200 ] && break
  sleep 0.1
done
chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1100,560 \
  --screenshot="$out" "$url&env=sky&rot=40&stops=0" 2>/dev/null
echo "$out"
