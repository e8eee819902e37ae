#!/usr/bin/env bash
# Re-examines fit's measured constants (crates/fit/src/tuning.rs) on members
# of the virtual lab's scene family: for each setting, builds the vlab
# acceptance bench with those constant values in a scratch worktree of HEAD
# and prints, per pattern set, fast + select's error over the report's
# search (geometric mean and worst over the object and floor classes of
# every member).
#
#   scripts/tuning-sweep.sh [--members "0 2 4 6"] SETTING...
#
# A SETTING is `base` (the constants as they are) or NAME=VALUE[,NAME=VALUE]
# for constants of tuning.rs, e.g. `TWO_TERM_EXPLAINS=0.5` or
# `SHEAR_GAIN=1.0,TWO_TERM_EXPLAINS=1.0`. Even members are the tuning half;
# odd ones are held out (look at them only to report).
set -euo pipefail
members="0 2 4 6"
if [[ "${1:-}" == "--members" ]]; then
    members=$2
    shift 2
fi
[[ $# -gt 0 ]] || { sed -n '2,15p' "$0"; exit 2; }
root=$(git rev-parse --show-toplevel)
scratch=$(mktemp -d)
trap 'git -C "$root" worktree remove --force "$scratch/tree" >/dev/null 2>&1 || true; rm -rf "$scratch"' EXIT
git -C "$root" worktree add --detach "$scratch/tree" HEAD >/dev/null
# A target directory of its own: the scratch tree's crates have the same
# names and versions as the checkout's, so building them into the
# checkout's target directory would leave cargo taking the patched
# constants for a fresh build of the checkout. (The first setting builds
# the dependencies once, a few minutes.)
export CARGO_TARGET_DIR="$root/target/tuning-sweep"
tuning="$scratch/tree/crates/fit/src/tuning.rs"
printf '| setting | members | report9 geo | report9 worst | moments11 geo | moments11 worst |\n|---|---|---|---|---|---|\n'
for setting in "$@"; do
    git -C "$scratch/tree" checkout -q -- crates/fit/src/tuning.rs
    if [[ "$setting" != base ]]; then
        IFS=',' read -ra pairs <<< "$setting"
        for kv in "${pairs[@]}"; do
            name=${kv%%=*}
            value=${kv#*=}
            sed -i -E "s/^(pub const $name: f64 = )[0-9.e-]+;/\1$value;/" "$tuning"
            grep -q "^pub const $name: f64 = $value;" "$tuning" || {
                echo "no f64 constant $name in crates/fit/src/tuning.rs" >&2
                exit 2
            }
        done
    fi
    bench=$(cd "$scratch/tree" && cargo bench -p fit --bench vlab_acceptance --no-run 2>&1 \
        | sed -n 's/.*(\(.*vlab_acceptance-[0-9a-f]*\)).*/\1/p' | tail -1)
    [[ -x "$bench" ]] || { echo "building the bench failed for $setting" >&2; exit 1; }
    summaries=""
    for m in $members; do
        summaries+=$("$bench" --quick --family "$m" | grep '^summary ')$'\n'
    done
    # summary <set> fast+select/paper: n N sum_log S worst W
    echo "$summaries" | awk -v setting="$setting" -v members="$members" '
        $1 == "summary" { n[$2] += $5; s[$2] += $7; if ($9 > w[$2]) w[$2] = $9 }
        END {
            printf "| %s | %s | %.4f | %.3f | %.4f | %.3f |\n", setting, members,
                exp(s["report9"] / n["report9"]), w["report9"],
                exp(s["moments11"] / n["moments11"]), w["moments11"]
        }'
done
