#!/usr/bin/env bash
# The whole test suite, as CI runs it: system packages, the Python tools of the
# interoperability tests, formatting, lints, tests, a short run of every fuzz target.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
venv=target/interop-venv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import mcap, mcap_ros2, rosbags, numpy, pynmea2, scipy, astropy, pyskylumos, cyclonedds, websockets" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check mcap mcap-ros2-support rosbags numpy pynmea2 \
        scipy 'astropy>=8,<9' cyclonedds websockets
    # pyskylumos (the independent sky renderer of tests/trust.rs) declares Python ≥ 3.12 for
    # its PEP 695 type aliases alone; bookworm has 3.11, so the aliases become assignments.
    "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps --ignore-requires-python pyskylumos==0.1.3
    site=$("$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
    sed -i 's/^type \([A-Za-z_]*\) = /\1 = /' "$site/pyskylumos/_types.py"
    "$venv/bin/python" -c "import pyskylumos.sky_models.Pan, pyskylumos.sky_models.QuEEN"
fi
export SKYCOMPASS_PYTHON="$PWD/$venv/bin/python"
# The suite needs no debug info (the release profile keeps it for benchmarks and profiling):
# without it, building and linking the test binaries and fuzz targets is quicker.
export CARGO_PROFILE_RELEASE_DEBUG=0
cargo fmt --all -- --check
# The default build with the Foxglove WebSocket listener (the foxglove feature), linted and
# tested in the same build.
cargo clippy --release --features foxglove --all-targets -- -D warnings
# Everything but the camera builds and lints without libaravis.
cargo clippy --release --no-default-features --all-targets -- -D warnings
cargo test --release --features foxglove --lib --bins --tests
# Every parser's fuzz target for a few seconds (scripts/fuzz.sh SECONDS for longer runs).
scripts/fuzz.sh 5
