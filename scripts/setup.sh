#!/usr/bin/env bash
# Installs the system packages the build and the tests need, when missing.
# Safe to run repeatedly; does nothing when everything is present.
set -euo pipefail

packages=(
  pkg-config libclang-dev
  libgphoto2-dev gphoto2 libexif-dev
  libusb-1.0-0-dev libudev-dev
  xvfb x11-utils
  chromium fonts-dejavu-core
  libraw-bin libimage-exiftool-perl
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# systemd-analyze verifies the unit files.
command -v systemd-analyze >/dev/null 2>&1 || missing+=(systemd)

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install the Rust toolchain (rustup) first" >&2
  exit 1
fi
