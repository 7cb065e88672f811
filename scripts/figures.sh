#!/usr/bin/env bash
# Draws the README's figures (docs/figures/) from the bundled recording of a turning vehicle:
# `skycompass evaluate` on fixtures/recordings/turning, its heading error figure and its
# Fig. 6 of frame 15 (heading 0°, the sun outside the 88° FOV).
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/figures
cargo run --release --no-default-features -- evaluate \
    --recording fixtures/recordings/turning/turning.mcap \
    --config fixtures/recordings/turning/skycompass.toml \
    --figure-frames 15 --out "$out"
mkdir -p docs/figures
cp "$out/heading_error.png" "$out/aop_frame_15.png" docs/figures/
echo "wrote docs/figures/heading_error.png and docs/figures/aop_frame_15.png"
