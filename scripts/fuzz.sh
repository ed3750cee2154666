#!/bin/sh
# Longer fuzzing of milc's readers: the property tests of tests/fuzz.rs with
# MILC_FUZZ_SCALE times their default cases (default 10: ~1.1 million inputs);
# then issue 15's long checks (tests/safe_writes.rs with MILC_LONG=1):
# 20 concurrent MILC/DILC `learn` pairs on one folder, and 20 SIGKILLs at
# random points of `learn` on a 1e6-sample trial.
# Usage: scripts/fuzz.sh [scale]
set -eu
cd "$(dirname "$0")/.."
MILC_FUZZ_SCALE="${1:-10}" cargo test --test integration fuzz:: -- --test-threads 2
MILC_LONG=1 exec cargo test --test integration safe_writes::long_concurrency_and_kills -- --nocapture
