#!/usr/bin/env bash
# Speed and memory of milc at scale: builds the release binary, generates
# 2x2 MILC trials of N = 4e3 .. 1e6 on configs/axis_x.toml, times `milc
# learn` as a whole process under /usr/bin/time -v, and the lifted solver
# against the Riccati one in process; with python3 and numpy, against
# scripts/bench_numpy.py (the same updates scripted in numpy, timed now).
# Prints tables and ratios.
#   scripts/bench.sh                  # the default figures
#   scripts/bench.sh --baseline REV   # also side by side with milc at REV (built in target/baseline)
#   scripts/bench.sh --huge           # also N = 1e7 (a 0.9 GB trial, removed after; minutes)
#   scripts/bench.sh --certify        # only the certify / tune row
#   scripts/bench.sh --numpy          # only learn at N = 4000, 4e4 against scripts/bench_numpy.py (minutes)
#   scripts/bench.sh --side-only ...  # only the side-by-side table (with --baseline, --huge)
#   scripts/bench.sh --full           # also the lifted solver at N = 4000 (minutes, ~2 GB)
#   scripts/bench.sh --instructions   # also the law's cost as an instruction count (valgrind, ~3 min)
#   scripts/bench.sh --constrained    # only on_limit = "constrain" at N = 1e5, 1e6 (issue 24; add --n N for one size)
#   scripts/bench.sh --sparse-qp      # only on_limit = "constrain" against clarabel's sparse QP at N = 1e4, 1e5 (~2 min, ~4 GB; --n N for one size)
set -euo pipefail
cd "$(dirname "$0")/.."
command -v /usr/bin/time >/dev/null || { echo "needs /usr/bin/time: apt-get install -y time" >&2; exit 2; }
if [ "${1:-}" = "--sparse-qp" ]; then
  shift
  exec cargo bench --quiet --bench sparse_qp -- "$@"
fi
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --baseline)
      rev="${2:?--baseline needs a revision}"; shift 2
      src="target/baseline/src-$rev"
      if [ ! -d "$src" ]; then
        mkdir -p target/baseline
        git worktree add --detach "$src" "$rev" >/dev/null
      fi
      cargo build --release --quiet --manifest-path "$src/Cargo.toml" --target-dir target/baseline/target
      args+=(--baseline-bin "target/baseline/target/release/milc")
      ;;
    *) args+=("$1"); shift ;;
  esac
done
cargo build --release --quiet
cargo bench --quiet --bench scale -- "${args[@]}"
