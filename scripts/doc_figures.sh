#!/usr/bin/env bash
# Regenerates the figures the manual quotes (README.md, docs/*.md): every
# number tagged <!--n:KEY--> there is read from the JSON files this script
# writes, by tests/docs.rs (the KEY -> file and JSON pointer table is
# there), which runs it on every `cargo test`: a stale number fails CI.
#
#   scripts/doc_figures.sh OUT      (in a copy of the repository, with milc on PATH)
#
# OUT/loop_report.json      milc report of the README's five-trial MILC loop
# OUT/build_model.json      milc build-model of configs/axis_x.toml
# OUT/bench_identify.json   milc identify of data/twomass_multisine_a.csv
# OUT/table1.txt            the demo's Table 1 (scripts/demo.sh with TABLE_ONLY=1,
#                           into demo-out/ as the demo writes it), quoted whole
#                           by a ```text generated=table1.txt block
# OUT/demo_report.json      milc report of those two runs (figures the prose quotes)
# OUT/tuning_report.json    milc report of the demo's MILC run with the shipped settings
#                           and with the tuned ones (what tuning bought)
set -euo pipefail
OUT=${1:?usage: scripts/doc_figures.sh OUT}
mkdir -p "$OUT"
C=configs/axis_x.toml
D=$OUT/loop
milc trajectory --config $C --out "$OUT/ref.csv" 2>/dev/null
milc init --config $C --reference "$OUT/ref.csv" --out "$D" >/dev/null 2>&1
for j in 00 01 02 03 04 05; do
    milc simulate --ff "$D/ff_$j.csv" --out "$D/trial_$j.csv" >/dev/null 2>&1
    [ $j = 05 ] || milc learn "$D/trial_$j.csv" >/dev/null 2>&1
done
milc report "$D" --format json >"$OUT/loop_report.json" 2>/dev/null
milc build-model --config $C --format json >"$OUT/build_model.json"
milc identify data/twomass_multisine_a.csv --format json >"$OUT/bench_identify.json" 2>/dev/null
MILC=$(command -v milc) TABLE_ONLY=1 scripts/demo.sh demo-out >/dev/null
sed -n '/^Table 1 form/,$p' demo-out/report.txt | tail -n +2 >"$OUT/table1.txt"
milc report demo-out/dilc demo-out/milc --format json >"$OUT/demo_report.json" 2>/dev/null
milc report demo-out/shipped demo-out/milc --format json >"$OUT/tuning_report.json" 2>/dev/null
