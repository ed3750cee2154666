#!/usr/bin/env bash
# The demo's second scenario (issue 10): a machine the model does not
# describe. configs/axis_x_flexible.toml is the shipped axis with a fixture
# mode (15 % of the table mass at 300 Hz), a one-sample delay and a drifting
# lead error; the learning model is still the two-mass one.
#
#   1. without a Q filter: the guard refuses within 10 trials, naming the band;
#   2. the workflow: simulate --excite -> identify --frf -> tune, which
#      writes [learning] per method from the measured FRF (the standard-form
#      cutoff certified for 1000 trials, the adaptive gain);
#   3. with those settings: 30 trials of MILC and of DILC without a refusal.
#
#   scripts/demo_flexible.sh MILC OUT     (demo.sh calls it with its build)
set -euo pipefail
MILC=${1:?path to milc}
OUT=${2:?output folder}
CONFIG=configs/axis_x_flexible.toml
mkdir -p "$OUT"
"$MILC" trajectory -c "$CONFIG" --out "$OUT/ref.csv" --step-mm 5 --steps 1 \
    --dwell 0.02 --lead-in 0.01 --tail 0.06 2>/dev/null

# run_loop CONFIG METHOD DIR TRIALS: prints "refused J" or "ran TRIALS"
run_loop() {
    local cfg=$1 method=$2 dir=$3 trials=$4 j nn
    "$MILC" init -c "$cfg" --reference "$OUT/ref.csv" --out "$dir" --method "$method" >/dev/null 2>&1
    for ((j = 0; j <= trials; j++)); do
        nn=$(printf '%02d' "$j")
        "$MILC" simulate --ff "$dir/ff_$nn.csv" --out "$dir/trial_$nn.csv" >/dev/null 2>&1
        if ((j < trials)); then
            if ! "$MILC" learn "$dir/trial_$nn.csv" --method "$method" >/dev/null 2>"$dir/refusal.txt"; then
                echo "refused $j"
                return
            fi
        fi
    done
    echo "ran $trials"
}

bad=0
echo "Flexible axis ($CONFIG), without Q:"
for method in milc dilc; do
    r=$(run_loop "$CONFIG" "$method" "$OUT/noq_$method" 10)
    band=$(grep -o 'grew in [0-9.]*-[0-9.]* Hz' "$OUT/noq_$method/refusal.txt" 2>/dev/null || true)
    printf '  %s: %s (%s)\n' "$method" "$r" "${band:-no band}"
    [[ $r == refused* ]] || bad=1
done

"$MILC" simulate -c "$CONFIG" --excite multisine --periods 6 --out "$OUT/id.csv" >/dev/null 2>&1
"$MILC" identify "$OUT/id.csv" -c "$CONFIG" --frf "$OUT/frf.csv" >"$OUT/identify.txt" 2>&1
echo "With the settings milc tune writes from the measured FRF:"
for method in milc dilc; do
    "$MILC" tune -c "$CONFIG" --frf "$OUT/frf.csv" --method "$method" --format json \
        --out "$OUT/axis_q_$method.toml" >"$OUT/tune_$method.json" 2>/dev/null
    q=$(grep -o '"q_cutoff_hz": *[0-9.e+-]*' "$OUT/tune_$method.json" | head -1 | grep -o '[0-9.e+-]*$')
    r=$(run_loop "$OUT/axis_q_$method.toml" "$method" "$OUT/q_$method" 30)
    printf '  %s: q_cutoff_hz = %s Hz: %s\n' "$method" "$q" "$r"
    [[ $r == "ran 30" ]] || bad=1
done
"$MILC" report "$OUT/q_dilc" "$OUT/q_milc" >"$OUT/report.txt" 2>/dev/null
sed -n '/^Table 1 form/,$p' "$OUT/report.txt" | tail -n +2
exit "$bad"
