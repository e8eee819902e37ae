#!/usr/bin/env bash
# The stock gphoto2 command against the PTP/IP camera simulator: summary,
# configuration, capture and download, file listing and deletion, first
# against the generic personality ("PTP/IP Camera", plain PTP), then against
# the Canon EOS personality (libgphoto2's Canon EOS code path: GetEvent
# polling, SetDevicePropValueEx, RemoteReleaseOn/Off, capture target).
#
# Usage: scripts/test-gphoto2-cli.sh [PATH-TO-ptpip-sim]
# The simulator binary defaults to $PTPIP_SIM, else
# ${CARGO_TARGET_DIR:-target}/debug/ptpip-sim (build it first with
# `cargo build -p ptpip-sim`). Every command runs under a hard kill timeout:
# libgphoto2's generic capture loop waits forever for events that never come.
set -euo pipefail

SIM="${1:-${PTPIP_SIM:-${CARGO_TARGET_DIR:-target}/debug/ptpip-sim}}"
command -v gphoto2 >/dev/null || { echo "FAIL: gphoto2 command not found" >&2; exit 1; }
[ -x "$SIM" ] || { echo "FAIL: simulator binary $SIM not found (cargo build -p ptpip-sim)" >&2; exit 1; }

WORK="$(mktemp -d)"
SIM_PID=""
cleanup() {
    if [ -n "$SIM_PID" ]; then kill "$SIM_PID" 2>/dev/null || true; wait "$SIM_PID" 2>/dev/null || true; fi
    rm -rf "$WORK"
}
trap cleanup EXIT
# libgphoto2 writes ~/.gphoto/settings: keep it out of the real home.
export HOME="$WORK/home"
mkdir -p "$HOME"
export LC_ALL=C LANGUAGE=

fail() { echo "FAIL: $*" >&2; echo "--- simulator log:" >&2; tail -n 30 "$WORK/sim.log" >&2 || true; exit 1; }

# A 2x2 picture on the top monitor: white, grey, dark grey, black.
{ printf 'hemi-screen 1 top 2 2 1\n'; printf '\377\377\377\200\200\200\100\100\100\000\000\000'; } > "$WORK/screen"

start_sim() {
    : >"$WORK/sim.out"
    timeout -k 5 300 "$SIM" --port 0 --screen-file "$WORK/screen" --overhead-ms 100 "$@" >"$WORK/sim.out" 2>"$WORK/sim.log" &
    SIM_PID=$!
    PORT=""
    for _ in $(seq 1 1200); do  # the lab precomputes its light transport first
        PORT="$(sed -n 's/^ptpip-sim listening on //p' "$WORK/sim.out")"
        [ -n "$PORT" ] && break
        kill -0 "$SIM_PID" 2>/dev/null || fail "simulator exited"
        sleep 0.1
    done
    [ -n "$PORT" ] || fail "simulator did not report its port"
    echo "simulator on $PORT ($*)"
}
stop_sim() { kill "$SIM_PID" 2>/dev/null || true; wait "$SIM_PID" 2>/dev/null || true; SIM_PID=""; }

start_sim --vendor generic
g() { timeout -k 3 30 gphoto2 --port "$PORT" --camera "PTP/IP Camera" "$@"; }

out="$(g --summary)" || fail "--summary"
grep -q "Hemi Simulated DSLR" <<<"$out" || fail "--summary lacks the model: $out"
echo "ok: --summary"

out="$(g --list-config)" || fail "--list-config"
for w in shutterspeed f-number iso batterylevel; do
    grep -q "/$w\$" <<<"$out" || fail "--list-config lacks $w: $out"
done
echo "ok: --list-config"

out="$(g --get-config batterylevel)" || fail "--get-config batterylevel"
grep -q "Current: 87%" <<<"$out" || fail "battery: $out"
out="$(g --get-config shutterspeed)" || fail "--get-config shutterspeed"
grep -q "Current: 0.0080s" <<<"$out" || fail "default shutter speed is not 1/125: $out"
echo "ok: --get-config"

# A value, not a bare integer (gphoto2 reads a bare integer as a choice index).
g --set-config shutterspeed=1/30 --set-config iso=400 --set-config f-number=f/5.6 >/dev/null || fail "--set-config"
out="$(g --get-config shutterspeed)" || fail "--get-config shutterspeed after set"
grep -q "Current: 0.0333s" <<<"$out" || fail "shutter speed not set: $out"
out="$(g --get-config iso)" || fail "--get-config iso"
grep -q "Current: 400" <<<"$out" || fail "iso not set: $out"
echo "ok: --set-config"

(cd "$WORK" && g --capture-image-and-download --filename "$WORK/shot1.jpg") >"$WORK/cap.log" 2>&1 \
    || { cat "$WORK/cap.log" >&2; fail "--capture-image-and-download"; }
[ -s "$WORK/shot1.jpg" ] || fail "no file downloaded"
[ "$(head -c 2 "$WORK/shot1.jpg" | od -An -tx1 | tr -d ' ')" = "ffd8" ] || fail "download is not a JPEG"
grep -qa "Exif" "$WORK/shot1.jpg" || fail "JPEG has no EXIF"
echo "ok: --capture-image-and-download ($(stat -c %s "$WORK/shot1.jpg") bytes)"

out="$(g --list-files)" || fail "--list-files"
grep -q "IMG_0001.JPG" <<<"$out" && fail "captured file was not deleted from the card after download"
(cd "$WORK" && g --capture-image-and-download --keep --filename "$WORK/shot2.jpg") >"$WORK/cap.log" 2>&1 \
    || { cat "$WORK/cap.log" >&2; fail "--capture-image-and-download --keep"; }
out="$(g --list-files)" || fail "--list-files"
grep -q "IMG_0002.JPG" <<<"$out" || fail "--list-files lacks the kept shot: $out"
echo "ok: --list-files"

(cd "$WORK" && g --get-file 1 --filename "$WORK/got.jpg") >/dev/null || fail "--get-file"
cmp -s "$WORK/got.jpg" "$WORK/shot2.jpg" || fail "--get-file differs from the downloaded shot"
g --delete-all-files --recurse >/dev/null || fail "--delete-all-files"
out="$(g --list-files)" || fail "--list-files after delete"
grep -q "IMG_" <<<"$out" && fail "files left after --delete-all-files: $out"
echo "ok: --get-file, --delete-all-files"

echo "PASS: gphoto2 CLI against the generic simulator"
stop_sim

# --- Canon EOS personality ---------------------------------------------
rm -rf "$HOME/.gphoto"
start_sim --vendor canon-eos
out="$(g --summary)" || fail "canon: --summary"
grep -q "Manufacturer: Canon Inc." <<<"$out" || fail "canon: --summary lacks the maker: $out"
grep -q "Model: Canon EOS 5D Mark II" <<<"$out" || fail "canon: --summary lacks the model: $out"
grep -q "Vendor Extension ID: 0xb" <<<"$out" || fail "canon: vendor extension is not Canon's: $out"
grep -q "Canon EOS Capture" <<<"$out" || fail "canon: libgphoto2 did not take its EOS path: $out"
echo "ok: canon --summary"

out="$(g --get-config shutterspeed)" || fail "canon: --get-config shutterspeed"
grep -q "Current: 1/125" <<<"$out" || fail "canon: default shutter speed is not 1/125: $out"
grep -q "Choice: .* 1/4000" <<<"$out" || fail "canon: shutter speed choices missing: $out"
g --set-config shutterspeed=1/30 --set-config iso=400 --set-config aperture=5.6 >/dev/null || fail "canon: --set-config"
out="$(g --get-config shutterspeed --get-config iso --get-config aperture)" || fail "canon: --get-config after set"
grep -q "Current: 1/30" <<<"$out" || fail "canon: shutter speed not set: $out"
grep -q "Current: 400" <<<"$out" || fail "canon: iso not set: $out"
grep -q "Current: 5.6" <<<"$out" || fail "canon: aperture not set: $out"
out="$(g --get-config batterylevel --get-config availableshots)" || fail "canon: battery/shots"
grep -q "Current: 75%" <<<"$out" || fail "canon: battery (87% is the 75% step): $out"
echo "ok: canon --get-config / --set-config"

# Capture target RAM: the shot is fetched from RAM, nothing reaches the card.
g --set-config capturetarget="Internal RAM" >/dev/null || fail "canon: capturetarget RAM"
(cd "$WORK" && g --capture-image-and-download --filename "$WORK/eos_ram.jpg") >"$WORK/cap.log" 2>&1 \
    || { cat "$WORK/cap.log" >&2; fail "canon: capture to RAM"; }
[ "$(head -c 2 "$WORK/eos_ram.jpg" | od -An -tx1 | tr -d ' ')" = "ffd8" ] || fail "canon: RAM download is not a JPEG"
grep -q "/capt0000.jpg" "$WORK/cap.log" || fail "canon: RAM shot not reported as capt0000.jpg: $(cat "$WORK/cap.log")"
# Capture target card: the shot lands in DCIM/100CANON.
g --set-config capturetarget="Memory card" >/dev/null || fail "canon: capturetarget card"
(cd "$WORK" && g --capture-image-and-download --keep --filename "$WORK/eos_card.jpg") >"$WORK/cap.log" 2>&1 \
    || { cat "$WORK/cap.log" >&2; fail "canon: capture to card"; }
grep -q "DCIM/100CANON/IMG_0002.JPG" "$WORK/cap.log" || fail "canon: card shot not in 100CANON: $(cat "$WORK/cap.log")"
grep -qa "Exif" "$WORK/eos_card.jpg" || fail "canon: JPEG has no EXIF"
out="$(g --list-files)" || fail "canon: --list-files"
grep -q "IMG_0002.JPG" <<<"$out" || fail "canon: --list-files lacks the kept shot: $out"
echo "ok: canon capturetarget, --capture-image-and-download, --list-files"

echo "PASS: gphoto2 CLI against the simulator (generic and Canon EOS)"
