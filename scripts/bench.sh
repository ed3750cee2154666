#!/usr/bin/env bash
# Speed and memory of milc at scale (issue 5): builds the release binary,
# generates 2x2 MILC trials of N = 4e3 .. 1e6 on configs/axis_x.toml, times
# `milc learn` as a whole process under /usr/bin/time -v, and the lifted
# solver against the Riccati one in process. Prints a table and ratios.
#   scripts/bench.sh          # N = 1000, 2000 for the lifted solver
#   scripts/bench.sh --full   # also N = 4000 (minutes, ~2 GB)
#   scripts/bench.sh --instructions   # also the law's cost as an instruction count (valgrind, ~3 min)
#   scripts/bench.sh --constrained    # only on_limit = "constrain" at N = 1e5, 1e6 (issue 24, ~2 min)
set -euo pipefail
cd "$(dirname "$0")/.."
command -v /usr/bin/time >/dev/null || { echo "needs /usr/bin/time: apt-get install -y time" >&2; exit 2; }
cargo build --release --quiet
cargo bench --quiet --bench scale -- "$@"
