#!/usr/bin/env bash
# The whole test suite: system packages, formatting, unit files, the stock
# gphoto2 command against the PTP/IP simulator, then every crate's tests with
# an X server (Xvfb) for the display backend.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export CARGO_TERM_COLOR=never
# A clean CI clone gains nothing from incremental caches; they cost gigabytes.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== build"
cargo build --workspace --all-targets

echo "== systemd units"
scripts/verify-systemd.sh

echo "== stock gphoto2 against the PTP/IP simulator"
scripts/test-gphoto2-cli.sh

echo "== cargo test (under Xvfb)"
scripts/with-xvfb.sh cargo test --workspace --no-fail-fast
