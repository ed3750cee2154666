#!/bin/sh
# Longer fuzzing of milc's readers: the property tests of tests/fuzz.rs with
# MILC_FUZZ_SCALE times their default cases (default 10: ~1.1 million inputs).
# Usage: scripts/fuzz.sh [scale]
set -eu
cd "$(dirname "$0")/.."
MILC_FUZZ_SCALE="${1:-10}" exec cargo test --test integration fuzz:: -- --test-threads 2
