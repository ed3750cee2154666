//! Issue 19, "Must show": the learning law of `law` (standard-form Q,
//! noise-aware gain) as `milc tune` sets it up, in production-length runs.
//!
//! 1. [`tuned_shipped_axis_beats_the_shipped_weights`],
//!    [`tuned_realistic_axis_beats_the_shipped_weights`]: identify -> tune
//!    -> 30 trials of MILC on `configs/axis_x.toml` and
//!    `configs/axis_x_realistic.toml`, against the shipped weights and
//!    against noise-free runs (error, and the force command's size and
//!    high-frequency content).
//! 2. [`flexible_axis_tuned_runs_300_trials`]: identify -> tune -> 300
//!    trials of MILC and of DILC on `configs/axis_x_flexible.toml`.
//! 3. [`standard_form_contracts_where_the_increment_form_grows`]: library
//!    level, a plant whose phase is wrong by more than 90 degrees in Q's
//!    stop band, 200 trials of each form.
//! 4. [`noise_aware_gain_averages_the_noise`]: library level, the nominal
//!    plant with white table-encoder noise, 200 trials.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};

use crate::common::*;

const TS: f64 = 2.5e-4; // 4 kHz, every config here

// ---------------------------------------------------------------------------
// Helpers: the CLI workflow
// ---------------------------------------------------------------------------

/// A `milc` command run in `dir`; panics with its stderr when it fails.
pub(crate) fn milc_ok(dir: &Path, args: &[&str]) -> String {
    let o = milc_cmd().current_dir(dir).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "milc {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `text` with `[simulation]` keys set (tables created when absent: a
/// config without `[simulation]` gets the defaults for every other key,
/// `sim::config`).
pub(crate) fn with_sim(text: &str, keys: &[(&str, &str, toml_edit::Item)]) -> String {
    let mut doc: toml_edit::DocumentMut = text.parse().unwrap();
    for (table, key, v) in keys {
        if table.is_empty() {
            doc["simulation"][key] = v.clone();
        } else {
            doc["simulation"][table][key] = v.clone();
        }
    }
    doc.to_string()
}

/// The same axis without measurement noise: `[simulation.noise]` motor =
/// table = 0 and `[simulation.encoder]` motor = table = 0 (no
/// quantisation); mismatch, friction, lead error, delay and modes as they
/// were.
fn noise_free(text: &str) -> String {
    let z = || toml_edit::value(0.0);
    with_sim(
        text,
        &[
            ("noise", "motor", z()),
            ("noise", "table", z()),
            ("encoder", "motor", z()),
            ("encoder", "table", z()),
        ],
    )
}

/// The machine's identification data in `dir` (which holds `axis.toml`):
/// `simulate --excite multisine` -> `identify --frf frf.csv`, and the
/// reference `ref.csv` (`milc trajectory` with `traj`).
fn identification(dir: &Path, traj: &[&str]) {
    milc_ok(
        dir,
        &[
            "simulate",
            "-c",
            "axis.toml",
            "--excite",
            "multisine",
            "--periods",
            "6",
            "--out",
            "id.csv",
        ],
    );
    milc_ok(
        dir,
        &["identify", "id.csv", "-c", "axis.toml", "--frf", "frf.csv"],
    );
    let mut args = vec!["trajectory", "--config", "axis.toml", "--out", "ref.csv"];
    args.extend_from_slice(traj);
    milc_ok(dir, &args);
}

/// `milc tune` of `dir/axis.toml` on `frf.csv` for `method`, writing
/// `out`; returns its JSON report. The noise level comes from the FRF
/// file's periods (its noise columns), as a user without trials has it.
fn tune(dir: &Path, method: &str, out: &str) -> serde_json::Value {
    let mut args = vec![
        "tune",
        "-c",
        "axis.toml",
        "--frf",
        "frf.csv",
        "--method",
        method,
        "--out",
        out,
    ];
    args.extend(["--format", "json"]);
    serde_json::from_str(&milc_ok(dir, &args)).unwrap()
}

/// What one trial of a run showed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fig {
    /// RMS e_z, um.
    pub(crate) ez: f64,
    /// RMS e_c, um.
    pub(crate) ec: f64,
    /// RMS u_c, mm/s.
    uc: f64,
    /// max |tau|, cmd.
    tau_max: f64,
    /// RMS of tau above 200 Hz (`hf_rms`), cmd.
    tau_hf: f64,
}

pub(crate) struct Run {
    pub(crate) figs: Vec<Fig>,
    pub(crate) refused: Option<(usize, String)>,
}

/// `milc init` in `dir/name`, then `trials` rounds of `simulate` + `learn`
/// as `scripts/demo.sh` runs them (`trial_NN.csv` -> `ff_{NN+1}.csv`, NN
/// with three digits so that the names past 99 keep their order and the
/// guard finds each trial's predecessor), stopping at the first refusal.
/// `config` is a file in `dir`; the reference is `dir/ref.csv`.
pub(crate) fn run_loop(dir: &Path, name: &str, config: &str, method: &str, trials: usize) -> Run {
    let run = dir.join(name);
    milc_ok(
        dir,
        &[
            "init",
            "--config",
            config,
            "--reference",
            "ref.csv",
            "--out",
            name,
            "--method",
            method,
        ],
    );
    std::fs::rename(run.join("ff_00.csv"), run.join("ff_000.csv")).unwrap();
    std::fs::rename(run.join("ff_00.json"), run.join("ff_000.json")).unwrap();
    let mut figs = vec![];
    let mut refused = None;
    for j in 0..=trials {
        let ff = format!("{name}/ff_{j:03}.csv");
        let tr = format!("{name}/trial_{j:03}.csv");
        milc_ok(dir, &["simulate", "-c", config, "--ff", &ff, "--out", &tr]);
        let t = Trial::read(&dir.join(&tr), Some(TS)).unwrap();
        let tau = t.tau.as_ref().expect("simulate records tau");
        figs.push(Fig {
            ez: milc::metrics::rms(&t.e_z()) * 1e3,
            ec: milc::metrics::rms(&t.e_c()) * 1e3,
            uc: milc::metrics::rms(t.u_c.as_ref().unwrap()),
            tau_max: max_abs(tau),
            tau_hf: hf_rms(tau, 200.0),
        });
        if j == trials {
            break;
        }
        let o = milc_cmd()
            .current_dir(dir)
            .args(["learn", &tr, "--config", config, "--method", method])
            .output()
            .unwrap();
        if !o.status.success() {
            refused = Some((j, String::from_utf8_lossy(&o.stderr).into_owned()));
            break;
        }
    }
    Run { figs, refused }
}

/// RMS of `x` above `f_lo` Hz, computed independently of milc's filters:
/// the least-squares line removed (a trial that ends elsewhere than it
/// starts would otherwise put its step's 1/f spectrum into every bin),
/// then the DFT (realfft) with every bin below `f_lo` zeroed, by Parseval.
fn hf_rms(x: &[f64], f_lo: f64) -> f64 {
    use realfft::RealFftPlanner;
    let n = x.len();
    let nf = n as f64;
    let tm = (nf - 1.0) / 2.0;
    let xm = x.iter().sum::<f64>() / nf;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        sxy += (k as f64 - tm) * (v - xm);
        sxx += (k as f64 - tm).powi(2);
    }
    let b = sxy / sxx;
    let mut d: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(k, v)| v - xm - b * (k as f64 - tm))
        .collect();
    let plan = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut spec = plan.make_output_vec();
    plan.process(&mut d, &mut spec).unwrap();
    let df = 1.0 / (nf * TS);
    let mut e = 0.0;
    for (k, c) in spec.iter().enumerate() {
        if (k as f64) * df < f_lo {
            continue;
        }
        // One-sided: every bin but DC and (even n) Nyquist stands for two.
        let w = if k == 0 || (n % 2 == 0 && k == n / 2) {
            1.0
        } else {
            2.0
        };
        e += w * c.norm_sqr();
    }
    (e / (nf * nf)).sqrt()
}

#[test]
fn hf_rms_is_right_on_known_signals() {
    // A 300 Hz sine of amplitude 2 (RMS sqrt 2) on a ramp plus a 50 Hz
    // sine: only the 300 Hz one is above 200 Hz. 4000 samples: whole periods.
    let x: Vec<f64> = (0..4000)
        .map(|k| {
            let t = k as f64 * TS;
            3.0 + 5.0 * t + (2.0 * PI * 50.0 * t).sin() + 2.0 * (2.0 * PI * 300.0 * t).cos()
        })
        .collect();
    let v = hf_rms(&x, 200.0);
    // The detrend removes a sliver of the 300 Hz line's projection on the
    // line (of order 1/(f T) ~ 1e-3 relative).
    assert!((v - 2f64.sqrt()).abs() < 1e-2, "{v}");
    assert!(hf_rms(&x, 400.0) < 1e-2);
}

// ---------------------------------------------------------------------------
// 1. The shipped and the realistic axis: tuned against the shipped weights
// ---------------------------------------------------------------------------

/// Identify -> tune -> 30 trials of MILC on `config`, with the shipped
/// weights and tuned, each with and without noise (module doc; the
/// assertions are in [`tuned_shipped_axis_beats_the_shipped_weights`]).
fn tuned_against_shipped(config: &str) {
    let t0 = std::time::Instant::now();
    let text = std::fs::read_to_string(root().join(config)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("axis.toml"), &text).unwrap();
    std::fs::write(d.join("axis_nf.toml"), noise_free(&text)).unwrap();
    identification(d, &[]);
    let report = tune(d, "milc", "tuned.toml");
    let tuned = std::fs::read_to_string(d.join("tuned.toml")).unwrap();
    std::fs::write(d.join("tuned_nf.toml"), noise_free(&tuned)).unwrap();
    let trials = 30;
    let runs: Vec<Run> = ["axis.toml", "tuned.toml", "axis_nf.toml", "tuned_nf.toml"]
        .iter()
        .enumerate()
        .map(|(i, c)| run_loop(d, &format!("run{i}"), c, "milc", trials))
        .collect();
    let names = ["shipped", "tuned", "shipped noise-free", "tuned noise-free"];
    for (n, r) in names.iter().zip(&runs) {
        assert!(r.refused.is_none(), "{config} {n}: refused {:?}", r.refused);
        assert_eq!(r.figs.len(), trials + 1);
    }
    let last = |i: usize| runs[i].figs[trials];
    let (shipped, tuned_f, nf, tuned_nf) = (last(0), last(1), last(2), last(3));
    let tuned0 = runs[1].figs[0];
    eprintln!(
        "{config}: tune q_cutoff_hz {} noise_um {} floor_um {} predicted {}\n  shipped {shipped:?}\n  tuned {tuned_f:?} (trial 0 {tuned0:?})\n  \
         noise-free shipped {nf:?}\n  noise-free tuned {tuned_nf:?}\n  \
         RMS e_z per trial: shipped {:?}\n  tuned {:?}\n  tuned noise-free {:?}\n  ({:.0} s)",
        report["q_cutoff_hz"],
        report["noise_um"],
        report["floor_um"],
        report["predicted_rms_e_z_um"],
        runs[0].figs.iter().map(|f| f.ez).collect::<Vec<_>>(),
        runs[1].figs.iter().map(|f| f.ez).collect::<Vec<_>>(),
        runs[3].figs.iter().map(|f| f.ez).collect::<Vec<_>>(),
        t0.elapsed().as_secs_f64()
    );
    // Every must-show checked, then all failures reported together.
    let mut failed = vec![];
    // certify with the tuned settings: no line grows or diverges within
    // its 1000-trial budget (tune chose the cutoff 1.25x below the highest
    // one certified, so this holds with margin on the same FRF).
    let cert: serde_json::Value = serde_json::from_str(&milc_ok(
        d,
        &[
            "certify",
            "-c",
            "tuned.toml",
            "--frf",
            "frf.csv",
            "--format",
            "json",
        ],
    ))
    .unwrap();
    for key in ["growing_bands_hz", "diverging_bands_hz"] {
        let bands = cert[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key}: {cert}"));
        if !bands.is_empty() {
            failed.push(format!("certify with the tuned settings: {key} {bands:?}"));
        }
    }
    let mut check = |ok: bool, msg: String| {
        if !ok {
            failed.push(msg);
        }
    };
    // Less error than the shipped weights reach.
    check(
        tuned_f.ez <= 0.8 * shipped.ez,
        format!(
            "RMS e_z(30) tuned {} um vs shipped {} um (needs <= 0.8x)",
            tuned_f.ez, shipped.ez
        ),
    );
    // The force command: no bigger than the noise-free learning's, and
    // its high band no more than twice the noise-free run's.
    check(
        tuned_f.tau_max <= 1.3 * nf.tau_max,
        format!(
            "max|tau|(30) tuned {} vs noise-free {} cmd (needs <= 1.3x)",
            tuned_f.tau_max, nf.tau_max
        ),
    );
    check(
        tuned_f.tau_hf <= 2.0 * nf.tau_hf,
        format!(
            "RMS tau > 200 Hz (30) tuned {} vs noise-free {} cmd (needs <= 2x)",
            tuned_f.tau_hf, nf.tau_hf
        ),
    );
    // What learning added above 200 Hz on top of (in power) trial 0's
    // feedback noise, against what the same law needs without noise:
    // printed, not asserted (the criteria are the two above; on
    // this axis the tuned cutoff, 288 Hz, lets the pass band's tail learn
    // some noise: about 2x the noise-free run's content).
    let learned = (tuned_f.tau_hf.powi(2) - tuned0.tau_hf.powi(2))
        .max(0.0)
        .sqrt();
    eprintln!(
        "{config}: tau > 200 Hz learned on top of trial 0's: {learned} cmd, noise-free law's {} cmd ({:.2}x)",
        tuned_nf.tau_hf,
        learned / tuned_nf.tau_hf
    );
    assert!(failed.is_empty(), "{config}:\n  {}", failed.join("\n  "));
}

/// On `configs/axis_x.toml` (no `[simulation]`: the simulator's default
/// realism, noise and quantisation included), from its own simulated
/// identification record (`simulate --excite multisine` -> `identify
/// --frf`) and three trials of `ff_00` for the noise level, `milc tune`,
/// then 30 trials of MILC with no refusal, and:
///
/// - RMS e_z(30) at least 20 % below what the shipped weights (the config
///   unchanged, no Q, gain 1) reach on the same axis and noise seeds. At
///   gain 1 each update copies the trial's noise into the next
///   feedforward: the pass-band error variance is `sigma^2 (1 + 1)`; the
///   tuned law's gain falls to `1/20` at the floor, `sigma^2 (1 +
///   0.026)` (`law`). Where the noise lies in the pass band that is
///   sqrt(2 / 1.026) = 1.40x, a 28 % reduction; 20 % leaves room for the
///   repeating error Q gives up above its cutoff.
/// - max |tau|(30) at most 1.3x, and RMS tau above 200 Hz at most 2x, a
///   noise-free run's: the same axis with `[simulation.noise]` and
///   `[simulation.encoder]` motor = table = 0, learning with the SHIPPED
///   weights. Not the tuned noise-free run: the noisy loop's feedback
///   alone puts about 0.046 cmd of encoder noise into tau above 200 Hz
///   (trial 0, before any learning), against 0.042 cmd in the shipped
///   noise-free run at trial 30 and far less in the tuned noise-free one
///   (0.003 cmd in the measurement, 0.022 cmd here at the tuned
///   288 Hz cutoff), so the tuned noise-free run is no reference a noisy
///   axis can meet.
///   1.3x on the peak: the peak is the move's acceleration, which the
///   noise only dithers; 2x on the high band: trial 0's feedback noise
///   (about the noise-free run's content) adds in power to what learning
///   puts there, sqrt(1 + 1) plus room.
/// - Printed, not asserted: what learning adds above 200 Hz on top of
///   trial 0's feedback noise, against the tuned noise-free run's
///   content (about 2x on these axes: the pass band's tail, 200-288 Hz,
///   learns some noise at the gains the law keeps there).
///
/// The >200 Hz RMS is computed here by a route independent of milc's
/// filters ([`hf_rms`]: linear trend removed, DFT, bins below 200 Hz zeroed).
///
/// (Under the first adaptive gain, which floored at 1/20 by trial 9 with
/// 0.030 um of pass-band error left, this test failed at 0.863x.)
#[test]
fn tuned_shipped_axis_beats_the_shipped_weights() {
    tuned_against_shipped("configs/axis_x.toml");
}

/// [`tuned_shipped_axis_beats_the_shipped_weights`] on
/// `configs/axis_x_realistic.toml` (the simulator's defaults written out).
#[test]
fn tuned_realistic_axis_beats_the_shipped_weights() {
    tuned_against_shipped("configs/axis_x_realistic.toml");
}

// ---------------------------------------------------------------------------
// 2. The flexible axis, 300 trials
// ---------------------------------------------------------------------------

/// On `configs/axis_x_flexible.toml` (a 300 Hz fixture mode, one sample of
/// delay, the lead error growing 2 % per trial): identify -> tune (for
/// MILC, and with `--method dilc` for DILC), then 300 trials of each with
/// no refusal; MILC's RMS e_z(300) within 1.2x its best trial (no slow
/// growth over the 300 trials, in which the lead error grows to 7x trial
/// 0's: the gain rises again as the repeating error moves), and MILC's RMS
/// e_c(300), RMS u_c(300) at most 0.2x DILC's (the paper's point, as in
/// `robust_q`). The two runs in two threads, on `milc trajectory`'s
/// default reference (as `scripts/demo.sh` plays it).
#[test]
fn flexible_axis_tuned_runs_300_trials() {
    let t0 = std::time::Instant::now();
    let text = std::fs::read_to_string(root().join("configs/axis_x_flexible.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("axis.toml"), &text).unwrap();
    identification(d, &[]);
    let jm = tune(d, "milc", "tuned_milc.toml");
    let jd = tune(d, "dilc", "tuned_dilc.toml");
    let trials = 300;
    let (milc, dilc) = std::thread::scope(|s| {
        let a = s.spawn(|| run_loop(d, "milc", "tuned_milc.toml", "milc", trials));
        let b = s.spawn(|| run_loop(d, "dilc", "tuned_dilc.toml", "dilc", trials));
        (a.join().unwrap(), b.join().unwrap())
    });
    for (m, r) in [("milc", &milc), ("dilc", &dilc)] {
        assert!(r.refused.is_none(), "{m}: refused {:?}", r.refused);
        assert_eq!(r.figs.len(), trials + 1);
    }
    let best = milc.figs.iter().map(|f| f.ez).fold(f64::INFINITY, f64::min);
    let (m, dl) = (milc.figs[trials], dilc.figs[trials]);
    eprintln!(
        "flexible: tune milc q {} dilc q {}; MILC(300) {m:?} best e_z {best}; DILC(300) {dl:?}; \
         MILC e_z every 50: {:?} ({:.0} s)",
        jm["q_cutoff_hz"],
        jd["q_cutoff_hz"],
        milc.figs
            .iter()
            .step_by(50)
            .map(|f| f.ez)
            .collect::<Vec<_>>(),
        t0.elapsed().as_secs_f64()
    );
    assert!(
        m.ez <= 1.2 * best,
        "MILC RMS e_z(300) {} um vs best {best} um",
        m.ez
    );
    assert!(
        m.ec <= 0.2 * dl.ec,
        "e_c(300): MILC {} vs DILC {}",
        m.ec,
        dl.ec
    );
    assert!(
        m.uc <= 0.2 * dl.uc,
        "u_c(300): MILC {} vs DILC {}",
        m.uc,
        dl.uc
    );
    // The force command after 300 trials as quiet as before learning (trial
    // 0: the move's acceleration and the loop's own feedback noise only).
    for (name, r) in [("MILC", &milc), ("DILC", &dilc)] {
        let (last, first) = (r.figs[trials], r.figs[0]);
        assert!(
            last.tau_max <= 1.3 * first.tau_max && last.tau_hf <= 2.0 * first.tau_hf,
            "{name}: max|tau| {} (trial 0 {}), tau > 200 Hz {} (trial 0 {})",
            last.tau_max,
            first.tau_max,
            last.tau_hf,
            first.tau_hf
        );
    }
}

/// Machines the tuning was not written for: two variants of the flexible
/// axis that no setting of milc was chosen on (a lower, heavier fixture
/// mode at 220 Hz with 20 % of the table mass and a lead error growing
/// 3 % per trial; a fixture at 450 Hz with 10 % and three times the
/// encoder noise), each through `identify --frf` -> `tune` -> 200 trials
/// of MILC: no refusal, RMS e_z(200) within 1.2x of the best trial (no
/// slow growth), and the force command's peak within 1.3x of trial 0's
/// (the move's own acceleration: learning adds no high-frequency burst).
#[test]
fn unseen_variants_run_200_trials() {
    let base = std::fs::read_to_string(root().join("configs/axis_x_flexible.toml")).unwrap();
    let edit = |pairs: &[(&str, &str)]| {
        let mut t = base.clone();
        for (a, b) in pairs {
            assert!(t.contains(a), "the flexible config's line {a:?} moved");
            t = t.replacen(a, b, 1);
        }
        t
    };
    let variants = [
        edit(&[
            ("share = 0.15", "share = 0.20"),
            ("frequency_hz = 300.0", "frequency_hz = 220.0"),
            ("growth_per_trial = 0.02", "growth_per_trial = 0.03"),
        ]),
        edit(&[
            ("share = 0.15", "share = 0.10"),
            ("frequency_hz = 300.0", "frequency_hz = 450.0"),
            (
                "motor = 2.0e-5\ntable = 5.0e-5",
                "motor = 6.0e-5\ntable = 1.5e-4",
            ),
        ]),
    ];
    let trials = 200;
    let runs: Vec<(serde_json::Value, Run)> = std::thread::scope(|s| {
        let handles: Vec<_> = variants
            .iter()
            .map(|text| {
                s.spawn(move || {
                    let dir = tempfile::tempdir().unwrap();
                    let d = dir.path();
                    std::fs::write(d.join("axis.toml"), text).unwrap();
                    identification(d, &[]);
                    let j = tune(d, "milc", "tuned.toml");
                    let r = run_loop(d, "milc", "tuned.toml", "milc", trials);
                    drop(dir);
                    (j, r)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (k, (j, r)) in runs.iter().enumerate() {
        assert!(r.refused.is_none(), "variant {k}: refused {:?}", r.refused);
        assert_eq!(r.figs.len(), trials + 1);
        let best = r.figs.iter().map(|f| f.ez).fold(f64::INFINITY, f64::min);
        let last = r.figs[trials];
        eprintln!(
            "variant {k}: q_cutoff_hz {} best e_z {best} um, e_z(200) {} um, max|tau| {} (trial 0 {})",
            j["q_cutoff_hz"], last.ez, last.tau_max, r.figs[0].tau_max
        );
        assert!(
            last.ez <= 1.2 * best,
            "variant {k}: e_z(200) {} vs best {best}",
            last.ez
        );
        assert!(
            last.tau_max <= 1.3 * r.figs[0].tau_max,
            "variant {k}: max|tau|(200) {} vs trial 0 {}",
            last.tau_max,
            r.figs[0].tau_max
        );
    }
}

/// A low-frequency disturbance that changes from trial to trial (0.3 um
/// RMS below a 10 Hz corner in the table's measured position: floor
/// vibration, thermal drift; `[simulation.noise] table_low`) on the
/// flexible axis, through `identify --frf` -> `tune` -> 200 trials of MILC:
///
/// - no refusal (the guard must not take a stationary loop for a diverging
///   one; at a fixed gain of 1 this loop is refused at trial 3, issue 20);
/// - the disturbance lies wholly in Q's pass band, so at gain 1 each update
///   would copy it into the next feedforward, sqrt 2 of its RMS: with the
///   rest of the flexible axis's floor (0.073 um at trial 300 of
///   `flexible_axis_tuned_runs_300_trials`) that is
///   `sqrt(2 0.3^2 + 0.073^2) = 0.43` um. The adaptive gain averages it
///   (`law`: variance `1 + g/(2 - g)`, g -> 1/20): the mean RMS e_z
///   over trials 101-200 must stay within 1.2x of the floor
///   `sqrt(0.3^2 + 0.073^2) = 0.309` um (0.37 um: gain 1 lies above it);
/// - no slow growth: that mean within 1.1x of the mean over trials 21-100
///   (single trials scatter by tens of per cent with a disturbance this
///   slow, so means, not the best trial);
/// - the force command stays as quiet as before learning: max |tau|(200)
///   within 1.3x of trial 0's, RMS tau above 200 Hz within 2x of trial 0's
///   (trial 0 carries only the loop's own feedback noise).
#[test]
fn low_frequency_disturbance_is_averaged_not_learned() {
    let base = std::fs::read_to_string(root().join("configs/axis_x_flexible.toml")).unwrap();
    let noise = "[simulation.noise]      # standard deviation, mm\nmotor = 2.0e-5\ntable = 5.0e-5";
    assert!(
        base.contains(noise),
        "the flexible config's noise lines moved"
    );
    let (sigma_low_um, rest_um) = (0.3f64, 0.073f64);
    let text = base.replacen(
        noise,
        &format!(
            "{noise}\ntable_low = {}\ntable_low_hz = 10.0",
            sigma_low_um * 1e-3
        ),
        1,
    );
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("axis.toml"), &text).unwrap();
    identification(d, &[]);
    tune(d, "milc", "tuned.toml");
    let trials = 200;
    let r = run_loop(d, "run", "tuned.toml", "milc", trials);
    assert!(r.refused.is_none(), "refused {:?}", r.refused);
    assert_eq!(r.figs.len(), trials + 1);
    let mean =
        |a: usize, b: usize| r.figs[a..=b].iter().map(|f| f.ez).sum::<f64>() / (b - a + 1) as f64;
    let (late, mid) = (mean(101, 200), mean(21, 100));
    let floor = (sigma_low_um.powi(2) + rest_um.powi(2)).sqrt();
    let (last, first) = (r.figs[trials], r.figs[0]);
    eprintln!(
        "low-frequency disturbance: mean RMS e_z(101-200) {late} um ({:.3}x the floor {floor}), \
         21-100 {mid} um; max|tau| {} (trial 0 {}), tau > 200 Hz {} (trial 0 {})",
        late / floor,
        last.tau_max,
        first.tau_max,
        last.tau_hf,
        first.tau_hf
    );
    assert!(
        late <= 1.2 * floor,
        "mean RMS e_z {late} um vs floor {floor} um"
    );
    assert!(late <= 1.1 * mid, "grows: {mid} -> {late} um");
    assert!(
        last.tau_max <= 1.3 * first.tau_max,
        "max|tau|(200) {} vs trial 0 {}",
        last.tau_max,
        first.tau_max
    );
    assert!(
        last.tau_hf <= 2.0 * first.tau_hf,
        "tau above 200 Hz (200) {} vs trial 0 {}",
        last.tau_hf,
        first.tau_hf
    );
}

// ---------------------------------------------------------------------------
// Helpers: the library-level loop
// ---------------------------------------------------------------------------

/// `axis_x.toml` with `extra` appended to its last table, `[learning]`.
fn axis_with(extra: &str) -> (AxisConfig, PathBuf) {
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap() + extra;
    let p = PathBuf::from("axis.toml");
    (AxisConfig::parse(&text, &p).unwrap(), p)
}

/// A smooth reference of `n` samples: at rest, a raised-cosine move of 2 mm
/// out and back in the middle 60 %, at rest again.
fn reference(n: usize) -> milc::io::Reference {
    let (a, b) = (n / 5, n - n / 5);
    let r_d = (0..n)
        .map(|k| {
            if k < a || k >= b {
                0.0
            } else {
                1.0 - (2.0 * PI * (k - a) as f64 / (b - a) as f64).cos()
            }
        })
        .collect();
    milc::io::Reference { ts: TS, r_d }
}

/// `v` delayed by `d` samples (zeros before).
fn delayed(v: &[f64], d: usize) -> Vec<f64> {
    let mut o = vec![0.0; v.len()];
    o[d..].copy_from_slice(&v[..v.len() - d]);
    o
}

// ---------------------------------------------------------------------------
// 3. The standard form against the increment form, a phase > 90 deg off
// ---------------------------------------------------------------------------

/// DILC on the learning model of `configs/axis_x.toml`, played on a "true"
/// plant that is that model followed by a pure delay of `D = 8` samples
/// (2 ms: the trial's measured `y_m`, `y_t` are the model's, 8 samples
/// late), noise-free, 200 trials of `learn_step` in each form at the same
/// cutoff `f_c = 97 Hz`.
///
/// The delay turns the phase by `theta(f) = 2 pi f D Ts`: 69.8 degrees at
/// the cutoff (below 90 everywhere below it) and 90 degrees at
/// `1/(4 D Ts) = 125 Hz`, in Q's stop band (`q(125 Hz) < 0.5`), beyond
/// which it exceeds 90 up to Nyquist (asserted). Per frequency the update
/// maps the feedforward by `mu = (wq |H|^2 + wr - wq conj(H) G) / (wq
/// |H|^2 + wr + ws)` with `G = H e^{-j theta}` (`law`), so
///
/// - the increment form's per-trial factor `|1 - q (1 - mu)|` exceeds 1
///   for any `q > 0` where `Re(1 - mu) < 0`, i.e. where the phase is
///   beyond 90 degrees; its largest value `rho_inc` on the record's DFT
///   lines is computed here (about 1.03 near 1.4 f_c, where q is still
///   ~0.1 and the phase ~100 degrees), and the error's content in a band
///   around that line must grow over the 200 trials by at least the square
///   root of `min_band rho_inc^200` (half the predicted exponent: the
///   record's ends and the finite-horizon Riccati gain make the per-line
///   factor approximate; the predicted growth is many orders of magnitude);
/// - the standard form's factor `q |mu|` is below 1 on every line
///   (asserted, largest ~0.9 just below the cutoff): it contracts, so its
///   RMS e_z(200) is within 1.05x its smallest over the trials, its
///   feedforward stops moving (RMS change of u between trials 199 and 200
///   below 1e-6 of RMS u: the contraction leaves `0.9^199 ~ 1e-9`) and
///   stays bounded (max |u| at 200 at most 1.05x its value at trial 100).
#[test]
fn standard_form_contracts_where_the_increment_form_grows() {
    use milc::law::settings::{Method, Solver as Kind};
    use milc::law::step::learn_step;
    use milc::law::Solver;
    use nalgebra::Complex;
    let t0 = std::time::Instant::now();
    let d = 8usize;
    let fc = 97.0;
    let n = 4000;
    let trials = 200;
    let df = 1.0 / (n as f64 * TS);
    // The phase condition.
    let theta = |f: f64| 2.0 * PI * f * d as f64 * TS;
    let lp = milc::lti::filter::ZeroPhaseLowPass::new(fc, TS).unwrap();
    let f90 = 1.0 / (4.0 * d as f64 * TS);
    assert!(theta(fc) < PI / 2.0 && f90 > fc && lp.gain(f90) < 0.5);
    assert!(theta(0.5 / TS) > PI / 2.0);

    let run = |form: &str| -> (Vec<Trial>, Vec<Feedforward>) {
        let (cfg, p) = axis_with(&format!("q_cutoff_hz = {fc}\nq_form = \"{form}\"\n"));
        let (blocks, model) = cfg.learning_model(&p, Method::Dilc).unwrap();
        let h = milc::law::model::milc_model(&blocks).unwrap();
        let kind = Kind::Riccati;
        let solver = Solver::new(kind, &model.h, &model.weights, n).unwrap();
        let r = reference(n);
        let mut ff = milc::law::inverse::initial_feedforward(Method::Dilc, &blocks, &r).unwrap();
        let (mut ts, mut fs) = (vec![], vec![]);
        for _ in 0..=trials {
            // The true plant: the model, then D samples of delay.
            let y = h.forced_response(&[&ff.u, &ff.r]);
            // y[0] is y_m - r: the delayed plant's motor position is the
            // model's, delayed.
            let ym: Vec<f64> = y[0].iter().zip(&ff.r).map(|(e, r)| e + r).collect();
            let y_m = delayed(&ym, d);
            let t = Trial {
                ts: TS,
                r_d: ff.r_d.clone(),
                r: ff.r.clone(),
                u: ff.u.clone(),
                y_m,
                y_t: delayed(&y[1], d),
                u_c: None,
                tau: None,
            };
            let next = learn_step(&model, kind, &solver, &t).unwrap().ff;
            ts.push(t);
            fs.push(ff);
            ff = next;
        }
        (ts, fs)
    };

    // The predicted per-line factors, from the model's frequency response.
    let (cfg, p) = axis_with(&format!("q_cutoff_hz = {fc}\n"));
    let (_, model) = cfg.learning_model(&p, Method::Dilc).unwrap();
    let w = &model.weights;
    let (wq, wr, ws) = (w.q[0], w.r[0], w.s[0]);
    let lines: Vec<f64> = (1..n / 2).map(|k| k as f64 * df).collect();
    let omega: Vec<f64> = lines.iter().map(|f| 2.0 * PI * f).collect();
    let hf = model.h.freqresp_siso(&omega);
    let mut rho_inc = vec![];
    let mut rho_std_max = 0.0f64;
    for (k, &f) in lines.iter().enumerate() {
        let hk = hf[k];
        let g = hk * Complex::from_polar(1.0, -theta(f));
        let den = wq * hk.norm_sqr() + wr + ws;
        let mu = (Complex::new(wq * hk.norm_sqr() + wr, 0.0) - hk.conj() * g * wq) / den;
        let q = lp.gain(f);
        rho_inc.push((Complex::new(1.0, 0.0) - (Complex::new(1.0, 0.0) - mu) * q).norm());
        rho_std_max = rho_std_max.max(q * mu.norm());
    }
    let (kw, rho_w) = rho_inc
        .iter()
        .enumerate()
        .fold((0, 0.0), |a, (k, &r)| if r > a.1 { (k, r) } else { a });
    let fw = lines[kw];
    assert!(
        rho_std_max < 1.0,
        "standard form predicted to grow: {rho_std_max}"
    );
    assert!(
        rho_w > 1.0 && fw > fc,
        "increment's worst line {fw} Hz: {rho_w}"
    );
    // The band: +-10 % around the worst line.
    let band = (0.9 * fw, 1.1 * fw);
    let rho_band_min = lines
        .iter()
        .zip(&rho_inc)
        .filter(|(f, _)| (band.0..=band.1).contains(*f))
        .map(|(_, r)| *r)
        .fold(f64::INFINITY, f64::min);
    let predicted = rho_band_min.powi(trials as i32);

    let (inc, _) = run("increment");
    let (std_t, std_f) = run("standard");
    let band_rms = |t: &Trial| band_rms(&t.e_z(), band.0, band.1);
    let growth = band_rms(&inc[trials]) / band_rms(&inc[0]);
    let ez = |t: &Trial| milc::metrics::rms(&t.e_z()) * 1e3;
    let inc_ez: Vec<f64> = inc.iter().map(ez).collect();
    let std_ez: Vec<f64> = std_t.iter().map(ez).collect();
    let std_min = std_ez.iter().cloned().fold(f64::INFINITY, f64::min);
    let u = |k: usize| &std_f[k].u;
    let du: Vec<f64> = u(trials)
        .iter()
        .zip(u(trials - 1))
        .map(|(a, b)| a - b)
        .collect();
    eprintln!(
        "phase: worst increment line {fw:.1} Hz rho {rho_w:.5}, band min {rho_band_min:.5}, predicted \
         band growth >= {predicted:.3e}, measured {growth:.3e}; standard max q|mu| {rho_std_max:.4}; \
         increment RMS e_z every 25: {:?}; standard: {:?} (min {std_min}); RMS du/u {:.3e} ({:.1} s)",
        inc_ez.iter().step_by(25).collect::<Vec<_>>(),
        std_ez.iter().step_by(25).collect::<Vec<_>>(),
        milc::metrics::rms(&du) / milc::metrics::rms(u(trials)),
        t0.elapsed().as_secs_f64()
    );
    assert!(
        growth >= predicted.sqrt() && growth > 2.0,
        "increment form: stop-band content around {fw:.0} Hz grew {growth:.3e}x in {trials} trials, \
         predicted >= {predicted:.3e}"
    );
    assert!(
        std_ez[trials] <= 1.05 * std_min,
        "standard form: RMS e_z(200) {} vs min {std_min}",
        std_ez[trials]
    );
    assert!(milc::metrics::rms(&du) <= 1e-6 * milc::metrics::rms(u(trials)));
    assert!(max_abs(u(trials)) <= 1.05 * max_abs(u(100)));
    // And the standard form's stop-band content did not grow.
    let g_std = band_rms(&std_t[trials]) / band_rms(&std_t[0]);
    assert!(g_std <= 1.0, "standard form's band content grew {g_std}x");
}

/// RMS of `e` between `lo` and `hi` Hz (mean removed), by the DFT.
fn band_rms(e: &[f64], lo: f64, hi: f64) -> f64 {
    use realfft::RealFftPlanner;
    let n = e.len();
    let m = e.iter().sum::<f64>() / n as f64;
    let mut x: Vec<f64> = e.iter().map(|v| v - m).collect();
    let plan = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut spec = plan.make_output_vec();
    plan.process(&mut x, &mut spec).unwrap();
    let df = 1.0 / (n as f64 * TS);
    let s: f64 = spec
        .iter()
        .enumerate()
        .filter(|(k, _)| (lo..=hi).contains(&(*k as f64 * df)))
        .map(|(_, c)| 2.0 * c.norm_sqr())
        .sum();
    (s / (n as f64).powi(2)).sqrt()
}

// ---------------------------------------------------------------------------
// 4. The noise-aware gain
// ---------------------------------------------------------------------------

/// DILC on the nominal linear axis of `configs/axis_x.toml` (the model is
/// the plant, `common::play_linear`), Q at `f_c = 400 Hz`, white noise of
/// standard deviation `sigma = 1 um` added to `y_t` in each trial (seeded
/// by the trial index: both runs see the same noise), 200 trials.
///
/// Per frequency, with the update's share `kappa = wq |H|^2 / (wq |H|^2 +
/// wr + ws)` of the error it takes and the gain `gamma`, the learned
/// feedforward's noise part is an exponential average of `gamma q kappa
/// n_j` (`law`), whose variance is `gamma q^2 kappa^2 sigma^2 / (2 -
/// gamma)`; it adds to the trial's own noise, so the converged error's
/// variance is `r^2 + sigma^2 (1 + s gamma / (2 - gamma))` with `s` the
/// mean of `q^2 kappa^2` over the band (computed here from the model's
/// frequency response; about the pass-band share `f_c / f_Nyquist` of the
/// white noise) and `r` the repeating error the law leaves (measured by
/// the same run without noise).
///
/// - With `averaging_trials = M = 20` the gain adapts from the run's last
///   two trials (`law`) and falls to `1/M` once only noise is left: the converged RMS e_z (mean of
///   the last 50 trials) is within 10 % of `sigma_eff = sqrt(r^2 +
///   sigma^2 (1 + s gamma / (2 - gamma)))`, `gamma = 1/M`.
/// - With gain 1 and no `noise_um` (`gamma = 1`, excess `s`), the error is
///   about `sqrt(1 + s)` higher; the noise-aware run must be lower by at
///   least half the predicted margin `R - 1`, `R = sigma_eff(1) /
///   sigma_eff(1/M)` (the mean over 50 trials of N = 8000 samples, same
///   noise in both runs, has a statistical spread of a few 0.1 %).
/// - The feedforward's RMS change between the last two trials is at least
///   3x smaller with the noise-aware gain (predicted: `gamma sqrt(2 / (2 -
///   gamma))` of the gain-1 run's `sqrt 2` copies, about 1/20).
#[test]
fn noise_aware_gain_averages_the_noise() {
    use milc::law::settings::{Method, Solver as Kind};
    use milc::law::step::learn_step_after;
    use milc::law::Solver;
    let t0 = std::time::Instant::now();
    let n = 8000;
    let trials = 200;
    let sigma = 1e-3; // mm
    let fc = 400.0;
    let m = 20.0;
    let lp = milc::lti::filter::ZeroPhaseLowPass::new(fc, TS).unwrap();
    let df = 1.0 / (n as f64 * TS);
    let lines: Vec<f64> = (1..n / 2).map(|k| k as f64 * df).collect();
    let q2_mean = lines.iter().map(|&f| lp.gain(f).powi(2)).sum::<f64>() / lines.len() as f64;
    let noise_pb_um = sigma * q2_mean.sqrt() * 1e3;

    // (RMS e_z per trial um, RMS du between the last two trials)
    let run = |extra: &str, sd: f64| -> (Vec<f64>, f64) {
        let (cfg, p) = axis_with(&format!("q_cutoff_hz = {fc}\n{extra}"));
        let (blocks, model) = cfg.learning_model(&p, Method::Dilc).unwrap();
        let kind = Kind::Riccati;
        let solver = Solver::new(kind, &model.h, &model.weights, n).unwrap();
        let r = reference(n);
        let mut ff = milc::law::inverse::initial_feedforward(Method::Dilc, &blocks, &r).unwrap();
        let mut ez = vec![];
        let mut du = 0.0;
        // The run's memory, as `learn` reads it from the run folder: the
        // previous trial.
        let mut prev: Option<milc::io::Trial> = None;
        for j in 0..=trials {
            let mut t = play_linear(&cfg, &ff);
            if sd > 0.0 {
                for (y, v) in t.y_t.iter_mut().zip(white_noise(n, sd, 1000 + j as u64)) {
                    *y += v;
                }
            }
            ez.push(milc::metrics::rms(&t.e_z()) * 1e3);
            if j == trials {
                break;
            }
            let step = learn_step_after(&model, kind, &solver, &t, prev.as_ref()).unwrap();
            prev = Some(t);
            let next = step.ff;
            if j == trials - 1 {
                let d: Vec<f64> = next.u.iter().zip(&ff.u).map(|(a, b)| a - b).collect();
                du = milc::metrics::rms(&d);
            }
            ff = next;
        }
        (ez, du)
    };
    let aware = format!("noise_um = {noise_pb_um}\naveraging_trials = {m}\n");
    let (ez_a, du_a) = run(&aware, sigma);
    let (ez_1, du_1) = run("", sigma);
    let (ez_0, _) = run("", 0.0);
    let tail = |v: &[f64]| v[v.len() - 50..].iter().sum::<f64>() / 50.0;
    let (conv_a, conv_1) = (tail(&ez_a), tail(&ez_1));
    let r_rep = ez_0[trials];

    // The prediction.
    let (cfg, p) = axis_with(&format!("q_cutoff_hz = {fc}\n"));
    let (_, model) = cfg.learning_model(&p, Method::Dilc).unwrap();
    let w = &model.weights;
    let omega: Vec<f64> = lines.iter().map(|f| 2.0 * PI * f).collect();
    let h = model.h.freqresp_siso(&omega);
    let s = lines
        .iter()
        .zip(&h)
        .map(|(&f, hk)| {
            let a = w.q[0] * hk.norm_sqr();
            (lp.gain(f) * a / (a + w.r[0] + w.s[0])).powi(2)
        })
        .sum::<f64>()
        / lines.len() as f64;
    let s_um = sigma * 1e3;
    let eff = |g: f64| (r_rep.powi(2) + s_um.powi(2) * (1.0 + s * g / (2.0 - g))).sqrt();
    let (eff_a, eff_1) = (eff(1.0 / m), eff(1.0));
    let big_r = eff_1 / eff_a;
    eprintln!(
        "noise: pass-band share mean q^2 {q2_mean:.4}, s = mean q^2 kappa^2 {s:.4}, noise_um {noise_pb_um:.4}, \
         noise-free e_z(200) {r_rep:.5} um; aware {conv_a:.5} (predicted {eff_a:.5}), gain 1 {conv_1:.5} \
         (predicted {eff_1:.5}), ratio {:.4} (predicted {big_r:.4}); du aware {du_a:.3e} gain 1 {du_1:.3e} \
         ({:.1} s)",
        conv_1 / conv_a,
        t0.elapsed().as_secs_f64()
    );
    assert!(
        (conv_a / eff_a - 1.0).abs() <= 0.10,
        "noise-aware converged RMS e_z {conv_a} um vs sigma_eff {eff_a} um"
    );
    assert!(
        conv_1 / conv_a >= 1.0 + 0.5 * (big_r - 1.0),
        "gain 1 {conv_1} um vs noise-aware {conv_a} um: ratio {} < 1 + (R - 1)/2 = {}",
        conv_1 / conv_a,
        1.0 + 0.5 * (big_r - 1.0)
    );
    assert!(
        du_a * 3.0 <= du_1,
        "RMS feedforward change: noise-aware {du_a:e} vs gain 1 {du_1:e}"
    );
}
