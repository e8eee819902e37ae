#!/usr/bin/env bash
# The main job on the embedded default: a full simulated capture of all four
# sides, HDR merge, fit and relight, ending with pictures and a report in
# out/demo (or the directory given as the first argument).
#
# Built in the `demo` profile (root Cargo.toml: full optimisation only for
# the crates the demo spends its time in), only the one program it runs
# (`rigd` is the daemon, the operator and the merge and fit workers), with
# the virtual lab (feature `sim`) and without hardware backends (it runs on
# the simulated lab; which backend runs is chosen by the configuration, the
# features only decide what is compiled in). It ends with an HTML report ($out/index.html) and the
# command that starts the live relighting viewer on the result.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
out="${1:-out/demo}"
cargo build --profile demo -p rigd --bin rigd --no-default-features --features sim
rigd="${CARGO_TARGET_DIR:-target}/demo/rigd"
"$rigd" demo --out "$out"
echo
echo "HTML report (opens from the file system): $out/index.html"
echo "Live relighting viewer on the result:      $rigd view --session $out/session"
