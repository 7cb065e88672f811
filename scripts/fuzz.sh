#!/usr/bin/env bash
# Coverage-guided fuzzing of the parsers (libFuzzer through libfuzzer-sys, on the stable
# toolchain: the coverage instrumentation is plain LLVM passes, no sanitizer).
#
#   scripts/fuzz.sh [SECONDS] [TARGET...]
#
# Builds the targets of fuzz/ and runs each for SECONDS (default 60) on its corpus in
# target/fuzz/corpus/TARGET, seeded from fuzz/seeds/TARGET, the fixtures and fixtures/repro.
# A crash, a leak past the RSS limit or a timeout fails the run and leaves the input in
# target/fuzz/artifacts/TARGET. Prints each target's executions and coverage.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
shift || true
all=(frame_file npy config mcap cdr nmea gpsd http)
targets=("${@:-${all[@]}}")
if [ "$#" -eq 0 ]; then targets=("${all[@]}"); fi

export RUSTFLAGS="-Cpasses=sancov-module \
 -Cllvm-args=-sanitizer-coverage-level=4 \
 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters \
 -Cllvm-args=-sanitizer-coverage-pc-table \
 -Cllvm-args=-sanitizer-coverage-trace-compares \
 --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
# An explicit target keeps the instrumentation off build scripts and proc macros.
host=$(rustc -vV | sed -n 's/^host: //p')
cargo build --release --manifest-path fuzz/Cargo.toml --target-dir target/fuzz/build --bins \
    --target "$host"
bin=target/fuzz/build/$host/release

seed() {
    local t=$1 dir=target/fuzz/corpus/$1
    mkdir -p "$dir" "target/fuzz/artifacts/$t"
    [ -d "fuzz/seeds/$t" ] && cp -n fuzz/seeds/"$t"/* "$dir"/ 2>/dev/null || true
    case $t in
        frame_file) cp -n fixtures/frames/* fixtures/repro/*.png fixtures/repro/*.tif "$dir"/ 2>/dev/null || true ;;
        mcap) cp -n fixtures/recordings/*/*.mcap fixtures/repro/*.mcap "$dir"/ 2>/dev/null || true ;;
        config) cp -n config/skycompass.toml fixtures/recordings/*/skycompass.toml "$dir"/ 2>/dev/null || true ;;
    esac
}

failed=0
for t in "${targets[@]}"; do
    seed "$t"
    log=target/fuzz/$t.log
    if "$bin/$t" -max_total_time="$seconds" -rss_limit_mb=2048 \
        -timeout=10 -max_len=4194304 -print_final_stats=1 \
        -artifact_prefix="target/fuzz/artifacts/$t/" "target/fuzz/corpus/$t" >"$log" 2>&1; then
        execs=$(grep -m1 '^stat::number_of_executed_units' "$log" | awk '{print $2}')
        cov=$(grep -E '^#[0-9]+.*(DONE|pulse|NEW|REDUCE)' "$log" | tail -1 | sed -E 's/.*cov: ([0-9]+).*ft: ([0-9]+).*/cov \1, ft \2/')
        echo "$t: ok, $execs executions in ${seconds}s, $cov, corpus $(ls "target/fuzz/corpus/$t" | wc -l) inputs"
    else
        failed=1
        echo "$t: FAILED (see $log and target/fuzz/artifacts/$t/)"
        tail -30 "$log"
    fi
done
exit $failed
