#!/usr/bin/env bash
# Installs the skycompass service: binary, unit, configuration, sysctl and a dedicated user.
# Run as root from the repository after `cargo build --release`.
set -euo pipefail
cd "$(dirname "$0")/.."
install -D -m 0755 target/release/skycompass /usr/local/bin/skycompass
install -D -m 0644 systemd/skycompass.service /etc/systemd/system/skycompass.service
install -D -m 0644 systemd/60-skycompass.conf /etc/sysctl.d/60-skycompass.conf
# Where the unit's Documentation= points.
install -D -m 0644 README.md /usr/share/doc/skycompass/README.md
if [ ! -e /etc/skycompass/skycompass.toml ]; then
    install -D -m 0644 config/skycompass.toml /etc/skycompass/skycompass.toml
fi
id -u skycompass >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin skycompass
sysctl --system >/dev/null
systemctl daemon-reload
echo "installed; edit /etc/skycompass/skycompass.toml, then: systemctl enable --now skycompass"
