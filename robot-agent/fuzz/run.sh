#!/usr/bin/env bash
# Coverage-guided fuzzing of the ARCOS decoder for a bounded time, without
# cargo-fuzz: the same instrumentation flags cargo-fuzz passes, on nightly.
#   robot-agent/fuzz/run.sh [SECONDS]      (default 60)
# A crash leaves its input in robot-agent/fuzz/artifacts/ and exits non-zero.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
SECONDS_TO_RUN="${1:-60}"
TARGET=x86_64-unknown-linux-gnu
RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks" \
    cargo +nightly build --release --target "$TARGET" --bin decoder
mkdir -p corpus/decoder artifacts
"target/$TARGET/release/decoder" corpus/decoder -artifact_prefix=artifacts/ \
    -max_total_time="$SECONDS_TO_RUN" -max_len=4096
