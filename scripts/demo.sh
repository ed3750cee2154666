#!/usr/bin/env bash
# The README's main command: the whole learning loop on the simulated X axis,
# DILC and MILC side by side, as a user would run it on a machine.
#
#   scripts/demo.sh [OUT]        (OUT defaults to demo-out/)
#
# Environment (for studies; the demo itself uses none):
#   CONFIG=file.toml             another axis / [simulation] section (default configs/axis_x.toml)
#   TRAJECTORY_ARGS="--a-max 2000 ..."   options for `milc trajectory`
#   MILC=path/to/milc            a built milc (no build)
#   TABLE_ONLY=1                 steps 2-5 only, no figures, claims or second
#                                scenario: OUT/report.txt's Table 1 and the
#                                shipped and tuned MILC runs are what
#                                scripts/doc_figures.sh quotes
#
# 1. builds milc (release);
# 2. writes the reference OUT/ref.csv (S-curve steps out and back, Fig. 8);
# 3. tunes [learning] from the machine's own data, as a commissioning
#    engineer does before the first part: `simulate --excite multisine`
#    (the identification record) -> `identify --frf` -> `tune` per method
#    (OUT/tuned_milc.toml, OUT/tuned_dilc.toml), and prints what it changed;
# 4. for DILC and for MILC, with the tuned config: `milc init`, then 10 iterations of the shell loop
#    a user writes on a real machine:
#        milc simulate --ff ff_NN.csv --out trial_NN.csv   # the machine plays ff_NN, records trial_NN
#        milc learn trial_NN.csv                           # -> ff_{NN+1}.csv for the next trial
#    (`simulate` stands in for the machine: configs/axis_x.toml has no
#    [simulation] section, so the simulated axis runs with its default
#    realism: parameter mismatch, friction, lead error, encoder quantisation,
#    noise; see src/sim/config.rs);
#    and MILC once more with the shipped settings, to show what tuning bought;
# 5. `milc report` of both runs: per-iteration figures in OUT/report.txt,
#    the Table-1 comparison printed beside the paper's Table 1, the figures
#    (Figs. 8-11) in OUT/figures/;
# 6. checks the claims of issue 3 and of tuning on our numbers and exits 1 if one fails;
# 7. the second scenario, scripts/demo_flexible.sh: the flexible axis
#    (configs/axis_x_flexible.toml) refused without Q, then excite ->
#    identify --frf -> certify -> 30 trials with the recommended cutoff.
set -euo pipefail

cd "$(dirname "$0")/.."
OUT=${1:-demo-out}
CONFIG=${CONFIG:-configs/axis_x.toml}
ITERATIONS=10

if [ -z "${MILC:-}" ]; then
    echo "building milc (release)..." >&2
    cargo build --release --quiet
    MILC=target/release/milc
fi
RUNS="dilc milc shipped"
start=$(date +%s.%N)

# Only ever replace a folder an earlier demo made (it has ref.csv and dilc/).
if [ -e "$OUT" ] && [ -n "$(ls -A "$OUT" 2>/dev/null)" ] && ! { [ -f "$OUT/ref.csv" ] && [ -d "$OUT/dilc" ]; }; then
    echo "demo.sh: $OUT exists and is not an earlier demo's output; name another folder" >&2
    exit 2
fi
rm -rf "$OUT"
mkdir -p "$OUT"
# shellcheck disable=SC2086
"$MILC" trajectory --config "$CONFIG" --out "$OUT/ref.csv" ${TRAJECTORY_ARGS:-} 2>/dev/null

# Tuning from the machine's own data (the simulated axis stands in for it).
"$MILC" simulate --config "$CONFIG" --excite multisine --out "$OUT/id.csv" >/dev/null 2>&1
"$MILC" identify "$OUT/id.csv" --config "$CONFIG" --frf "$OUT/frf.csv" >"$OUT/identify.txt" 2>&1
for method in milc dilc; do
    "$MILC" tune --config "$CONFIG" --frf "$OUT/frf.csv" --method "$method" \
        --out "$OUT/tuned_$method.toml" >"$OUT/tune_$method.txt" 2>/dev/null
done
if [ -z "${TABLE_ONLY:-}" ]; then
    echo "milc tune (MILC), from the identification record's FRF:"
    sed 's/^/  /' "$OUT/tune_milc.txt"
    echo
fi

progress() { # on a terminal only: one line, rewritten
    if [ -t 2 ]; then printf '\r%-60s' "$1" >&2; fi
}

for run in $RUNS; do
    case $run in
        shipped) method=milc; cfg=$CONFIG ;;
        *) method=$run; cfg="$OUT/tuned_$run.toml" ;;
    esac
    dir="$OUT/$run"
    mkdir -p "$dir"
    "$MILC" init --config "$cfg" --reference "$OUT/ref.csv" --out "$dir" --method "$method" >/dev/null 2>&1
    for ((j = 0; j <= ITERATIONS; j++)); do
        nn=$(printf '%02d' "$j")
        progress "$run: trial $j of $ITERATIONS"
        # Their summaries and "milc: wrote" lines are left out; warnings and errors shown.
        "$MILC" simulate --config "$cfg" --ff "$dir/ff_$nn.csv" --out "$dir/trial_$nn.csv" \
            >/dev/null 2> >(grep -v -e '^milc: wrote ' -e '^milc: using the run' -e "^milc: the run's method" >&2)
        if ((j < ITERATIONS)); then
            "$MILC" learn "$dir/trial_$nn.csv" --method "$method" >/dev/null 2> >(grep -v -e '^milc: wrote ' -e '^milc: using the run' -e "^milc: the run's method" >&2)
        fi
    done
done
progress ""
if [ -t 2 ]; then printf '\r' >&2; fi

if [ -n "${TABLE_ONLY:-}" ]; then
    "$MILC" report "$OUT/dilc" "$OUT/milc" >"$OUT/report.txt" 2>/dev/null
    exit 0
fi
"$MILC" report "$OUT/dilc" "$OUT/milc" --plot "$OUT/figures" >"$OUT/report.txt" 2>/dev/null
"$MILC" report "$OUT/dilc" "$OUT/milc" --format csv >"$OUT/report.csv"
"$MILC" report "$OUT/dilc" "$OUT/milc" --format markdown >"$OUT/report.md"
"$MILC" report "$OUT/shipped" "$OUT/milc" --format csv >"$OUT/report_tuning.csv"
end=$(date +%s.%N)

echo
echo "Table 1, ours (simulated X axis, realism on, tuned settings; um, u_c in mm/s; * best):"
sed -n '/^Table 1 form/,$p' "$OUT/report.txt" | tail -n +2
echo
echo "Table 1 of the paper (measured on the Tongtai stage; um):"
printf '%-13s  %13s  %13s  %13s  %13s  %13s\n' "run" "RMS e_z(0) um" "RMS e_c(0) um" "RMS e_z(J) um" "RMS e_c(J) um" "MAX e_z(J) um"
printf '%-13s  %13s  %13s  %13s  %13s  %13s\n' "-------------" "-------------" "-------------" "-------------" "-------------" "-------------"
printf '%-13s  %13s  %13s  %13s  %13s  %13s\n' "DILC (J = 10)" "201.00" "204.21" "0.55" "5.39" "3.57"
printf '%-13s  %13s  %13s  %13s  %13s  %13s\n' "MILC (J = 10)" "196.46 *" "199.81 *" "0.46 *" "0.40 *" "2.06 *"
echo

# The claims, on the CSV report (dir,iteration,rms_e_z_um,max_e_z_um,rms_e_c_um,max_e_c_um,rms_u_c,...).
awk -F, -v dilc="$OUT/dilc" -v milc="$OUT/milc" -v J="$ITERATIONS" '
    NR > 1 { key = $1 SUBSEP $2; ez[key] = $3; mz[key] = $4; ec[key] = $5; uc[key] = $7 }
    function check(ok, what) { printf "  [%s] %s\n", ok ? "ok" : "FAILED", what; if (!ok) bad = 1 }
    END {
        m0 = milc SUBSEP 0; mJ = milc SUBSEP J; dJ = dilc SUBSEP J
        print "Claims after " J " iterations:"
        check(ez[mJ] <= ez[m0] / 100, sprintf("MILC RMS e_z(J) = %.3f um <= RMS e_z(0) / 100 = %.3f um", ez[mJ], ez[m0] / 100))
        check(ec[mJ] <= 0.2 * ec[dJ], sprintf("MILC RMS e_c(J) = %.3f um <= 0.2 x DILC %.3f um = %.3f um", ec[mJ], ec[dJ], 0.2 * ec[dJ]))
        check(uc[mJ] <= 0.2 * uc[dJ], sprintf("MILC RMS u_c(J) = %.4f mm/s <= 0.2 x DILC %.4f mm/s = %.4f mm/s", uc[mJ], uc[dJ], 0.2 * uc[dJ]))
        check(mz[mJ] <= mz[dJ], sprintf("MILC MAX e_z(J) = %.3f um <= DILC MAX e_z(J) = %.3f um", mz[mJ], mz[dJ]))
        exit bad
    }' "$OUT/report.csv" && claims=0 || claims=1


# What tuning changed, MILC trial J: the shipped settings against the tuned ones.
echo
awk -F, -v J="$ITERATIONS" -v shipped="$OUT/shipped" -v tuned="$OUT/milc" '
    NR == 1 { for (i = 1; i <= NF; i++) col[$i] = i; next }
    $2 == J { ez[$1] = $col["rms_e_z_um"]; mt[$1] = $col["max_tau"]; th[$1] = $col["tau_rms_above_200hz"]; uh[$1] = $col["u_rms_above_bw"] }
    function check(ok, what) { printf "  [%s] %s\n", ok ? "ok" : "FAILED", what; if (!ok) bad = 1 }
    END {
        printf "MILC trial %d, shipped settings -> tuned:  RMS e_z %.4f -> %.4f um,  max|tau| %.2f -> %.2f cmd,  tau above 200 Hz %.3f -> %.3f cmd,  u above the loop bandwidth %.2f -> %.2f mm/s\n", J, ez[shipped], ez[tuned], mt[shipped], mt[tuned], th[shipped], th[tuned], uh[shipped], uh[tuned]
        check(ez[tuned] <= 0.8 * ez[shipped], sprintf("tuned RMS e_z(J) %.4f um <= 0.8 x shipped %.4f um", ez[tuned], ez[shipped]))
        check(th[tuned] <= 0.5 * th[shipped], sprintf("tuned tau above 200 Hz %.3f cmd <= 0.5 x shipped %.3f cmd", th[tuned], th[shipped]))
        exit bad
    }' "$OUT/report_tuning.csv" || claims=1

echo
# The second scenario: a machine the model does not describe (issue 10).
scripts/demo_flexible.sh "$MILC" "$OUT/flexible" || claims=1

echo
echo "Per-iteration figures: $OUT/report.txt (also .md, .csv); figures: $OUT/figures/ (fig08_reference.svg, fig09_rms.svg, fig10_e_z.svg, fig11_u_c.svg)"
awk -v s="$start" -v e="$end" 'BEGIN { printf "Loop and report took %.1f s after the build.\n", e - s }'
exit "$claims"
