#!/bin/sh
# hdr against OpenCV's own CalibrateDebevec + MergeDebevec on an independent
# camera family (camera.py). Creates its virtual environment under
# target/bench-opencv/venv (numpy, Pillow, opencv-python-headless) and
# builds the release `hdr` binary. Extra arguments go to bench.py
# (`--cases 0-119`, `--subset even|odd`).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
work="$root/target/bench-opencv"
venv="$work/venv"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy pillow opencv-python-headless
fi
cargo build --quiet --release -p hdr --bin hdr --manifest-path "$root/Cargo.toml"
exec "$venv/bin/python" "$here/bench.py" --hdr "$root/target/release/hdr" --out "$work/cases" "$@"
