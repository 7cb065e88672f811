#!/usr/bin/env bash
# The whole test suite, as CI runs it: system packages, the Python tools of the
# interoperability tests, formatting, lints, tests, a short run of every fuzz target.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
venv=target/interop-venv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import mcap, mcap_ros2, rosbags, numpy, pynmea2" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check mcap mcap-ros2-support rosbags numpy pynmea2
fi
export SKYCOMPASS_PYTHON="$PWD/$venv/bin/python"
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
# Everything but the camera builds and lints without libaravis.
cargo clippy --release --no-default-features --all-targets -- -D warnings
cargo test --release --lib --bins --tests
# Every parser's fuzz target for a few seconds (scripts/fuzz.sh SECONDS for longer runs).
scripts/fuzz.sh 5
