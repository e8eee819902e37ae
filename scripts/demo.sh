#!/usr/bin/env bash
# The main job on the embedded default: a full simulated capture of all four
# sides, HDR merge, fit and relight, ending with pictures and a report in
# out/demo (or the directory given as the first argument).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
out="${1:-out/demo}"
cargo build --release -p rigd --bins -p fit -p hdr
exec target/release/rigd demo --out "$out"
