#!/usr/bin/env bash
# Installs the system packages skycompass needs to build and test on Debian bookworm.
# Idempotent; run as root (or through sudo). Safe to call from CI and from the quick start.
set -euo pipefail

# Build: pkg-config, libaravis-dev (the camera feature). Tests: aravis-tools (the stock fake
# camera), gpsd, gpsd-clients (gpspipe), python3-gps, libgps-dev (a libgps C client is
# compiled) and prometheus (promtool checks the metrics text). g++: libFuzzer
# (scripts/fuzz.sh) is C++. iproute2 and util-linux: the camera test that sets a loopback MTU
# and the ROS 2 test that runs DDS discovery, each in a network namespace of its own (ip,
# unshare). chromium and fonts-dejavu-core: the live view's page is loaded in headless Chromium
# (tests/live_view.rs).
packages=(pkg-config libaravis-dev libusb-1.0-0-dev aravis-tools gpsd gpsd-clients python3-gps
    libgps-dev prometheus g++ iproute2 util-linux chromium fonts-dejavu-core)

missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
    # Only promtool is wanted from prometheus: where systemd started its server on install,
    # stop it again.
    if [[ " ${missing[*]} " == *" prometheus "* ]] && [ -d /run/systemd/system ]; then
        "${sudo_cmd[@]}" systemctl disable --now prometheus.service >/dev/null 2>&1 || true
    fi
fi
