//! What a tripped guard says: the comparison that tripped, the band, and
//! the remedy that fits the cause.

use super::*;

/// The refusal for a tripped guard: which figure grew, by how much, where
/// (band, time span), and the remedy that fits. `config` names the file
/// holding the weights (the config or the model file).
pub fn refusal(report: &GuardReport, trial: &Path, weights: &Weights, config: &Path) -> Error {
    let what: Vec<String> = report
        .checks
        .iter()
        .filter(|c| c.tripped)
        .map(|c| {
            let band = match c.band.as_str() {
                "full" => String::new(),
                "pass" => " in Q's pass band (below twice its cutoff)".to_string(),
                "above" => " above Q's pass band (twice its cutoff)".to_string(),
                b => format!(" in {b}"),
            };
            match c.against.as_str() {
                "trend" => {
                    let t = report.trend.as_ref();
                    format!(
                        "RMS {}{band} rose over the last {} trials, {} -> {} um ({:.1} % per trial; Mann-Kendall S = {} >= {}, which a stationary loop reaches with probability {:.1e} per band)",
                        c.signal,
                        t.map_or(0, |t| t.trials),
                        short(c.reference_rms_um),
                        short(c.measured_rms_um),
                        100.0 * t.map_or(0.0, |t| t.growth_per_trial),
                        t.map_or(0, |t| t.s),
                        t.map_or(0, |t| t.threshold),
                        t.map_or(0.0, |t| t.false_alarm_per_band),
                    )
                }
                "sign" => format!(
                    "RMS {}{band} = {} um is {:.2}x the previous trial's {} um with the same shape (correlation {:.3}) ({})",
                    c.signal,
                    short(c.measured_rms_um),
                    c.measured_rms_um / c.reference_rms_um.max(f64::MIN_POSITIVE),
                    short(c.reference_rms_um),
                    c.ratio,
                    c.file
                ),
                _ => format!(
                    "RMS {}{band} = {} um is over {} x sqrt(({} um {})^2 + ({} um that noise can explain)^2) = {} um ({})",
                    c.signal,
                    short(c.measured_rms_um),
                    report.factor,
                    short(c.reference_rms_um),
                    if c.against == "prediction" {
                        "predicted by the previous update"
                    } else {
                        "of the previous trial"
                    },
                    short(c.allowance_um),
                    short(c.limit_um),
                    c.file,
                ),
            }
        })
        .collect();
    // Not "raise w_s": in eq. (5) w_s weighs the size of f_{j+1}, so it
    // pulls r towards the start and u towards 0 (the update's own
    // prediction gets worse); a smaller gain takes a smaller share of the
    // same update and converges wherever gain 1 does (`law`).
    let _ = weights;
    let lower = "lower [learning] gain (e.g. 0.5: each trial then takes that share of the update; \
         any gain in (0, 1] converges where gain 1 does) or set [learning] averaging_trials, or measure the FRF \
         (`milc identify RECORD --frf FRF.csv`) and run `milc tune --config C --frf FRF.csv --out TUNED.toml` \
         for a certified filter and gain"
        .to_string();
    let where_ = match (&report.growth, &report.growth_signal, &report.trend) {
        (_, Some(sig), Some(t)) => {
            format!(" {sig} grew in {:.0}-{:.0} Hz.", t.band_hz[0], t.band_hz[1])
        }
        (Some(g), Some(sig), None) => format!(
            " {sig} grew in {:.1}-{:.1} Hz (most at {:.1} Hz), between t = {:.3} and {:.3} s.",
            g.band_hz[0], g.band_hz[1], g.peak_hz, g.time_s[0], g.time_s[1]
        ),
        _ => String::new(),
    };
    let (key, advice) = match &report.remedy {
        Some(Remedy::SignFlip { correlation, ratio }) => {
            return Error::Usage(format!(
                "{}: refused: {}; nothing was written. The error is {ratio:.2}x the previous trial's with its shape \
                 unchanged (correlation {correlation:.3}): the feedforward was played with a sign or channel error \
                 (u or r negated, the channels swapped, or scaled): check how the controller plays ff_NN.csv \
                 (the sign of the velocity-command offset u and of r, their units) before learning again; \
                 no setting of [learning] cures this. Pass --override-guard to learn anyway",
                trial.display(),
                what.join("; "),
            ));
        }
        Some(Remedy::QFilter { below_hz }) => (
            "learning",
            format!(
                "That is a narrow band: the model is wrong there (a mode or a delay it lacks), and where its phase \
                 is off by more than 90 degrees no weight makes the update contract. Do not learn there: set \
                 [learning] q_cutoff_hz below {:.0} Hz (e.g. {:.0}), or measure the FRF (`milc identify RECORD --frf FRF.csv`) \
                 and run `milc certify --config C --frf FRF.csv` for the cutoff it supports; a smaller gain only slows the growth there",
                below_hz,
                0.7 * below_hz
            ),
        ),
        Some(Remedy::LowBand { band_hz }) => (
            "learning.gain",
            format!(
                "That is a narrow band at {:.1}-{:.1} Hz, where no Q cutoff can lie below it: a slow disturbance that changes from trial to \
                 trial (thermal drift, an offset, floor vibration) being learned: average it instead: {lower}",
                band_hz[0], band_hz[1]
            ),
        ),
        Some(Remedy::CheckModel) => (
            "learning",
            "The growth is broadband and fast: the model is far off (its gain, the units of a signal, a delay); \
             check the recording (units and signs of y_m, y_t, u against the config) and re-identify \
             the model (`milc identify`); do not learn until then"
                .to_string(),
        ),
        Some(Remedy::NotLocated) => (
            "learning.gain",
            format!(
                "Without the previous trial's file the growth is not located: if it grows in a narrow band, \
                 filter the update below it ([learning] q_cutoff_hz, see `milc certify`); if broadband, {lower}"
            ),
        ),
        Some(Remedy::LowerGain) | None => (
            "learning.gain",
            format!("The growth is broadband and slow: {lower}"),
        ),
    };
    Error::config(
        config,
        key,
        format!(
            "{}: refused: the loop is diverging: {}; nothing was written.{where_} {advice}; \
             then re-learn from the last good trial. Pass --override-guard to learn anyway (the sidecar records it)",
            trial.display(),
            what.join("; "),
        ),
    )
}

/// A figure for a message: 4 decimals, or e-notation when that would hide it.
pub(crate) fn short(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}
