#!/usr/bin/env bash
# Installs the system packages skycompass needs to build and test on Debian bookworm.
# Idempotent; run as root (or through sudo). Safe to call from CI and from the quick start.
set -euo pipefail

# g++: libFuzzer (scripts/fuzz.sh) is C++.
packages=(pkg-config libaravis-dev libusb-1.0-0-dev aravis-tools g++)

missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq "${missing[@]}"
fi
