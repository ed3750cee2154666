#!/usr/bin/env bash
# Regenerates trials/: the README's worked example, a short MILC loop on the
# simulated X axis (a 0.25 s move out and back, 1000 samples at 4 kHz, three
# trials), made by the tool itself:
#
#   trials/ref.csv                       milc trajectory (the desired r_d)
#   trials/ff_00.csv + ff_00.json        milc init       (r_0 = P_z^-1 r_d, u_0 = 0)
#   trials/axis.toml                     milc init       (the run's copy of the axis config)
#   trials/trial_NN.csv                  milc simulate   (stands in for the machine)
#   trials/ff_NN.csv + ff_NN.json        milc learn      (the next feedforward and its sidecar)
#   trials/report.txt                    milc report
#
#   scripts/make-trials.sh               (rebuilds milc in release mode first;
#                                         MILC=path/to/milc to use another build)
set -euo pipefail

cd "$(dirname "$0")/.."
CONFIG=configs/axis_x.toml
TRIALS=3

MILC=${MILC:-}
if [ -z "$MILC" ]; then
    cargo build --release --quiet
    MILC=target/release/milc
fi

rm -rf trials
mkdir -p trials
"$MILC" trajectory --config "$CONFIG" --out trials/ref.csv \
    --step-mm 5 --steps 1 --dwell 0.02 --lead-in 0.01 --tail 0.06
"$MILC" init --config "$CONFIG" --reference trials/ref.csv --out trials --method milc
for ((j = 0; j < TRIALS; j++)); do
    nn=$(printf '%02d' "$j")
    "$MILC" simulate --config "$CONFIG" --ff "trials/ff_$nn.csv" --out "trials/trial_$nn.csv" >/dev/null
    "$MILC" learn "trials/trial_$nn.csv" --method milc >/dev/null
done
"$MILC" report trials --config "$CONFIG" >trials/report.txt
cat trials/report.txt
