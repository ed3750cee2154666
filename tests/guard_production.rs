//! Issue 20, item 1 ("Guard") and its "Must show": the divergence guard on
//! what real data hold besides white noise.
//!
//! 1. [`realistic_axis_with_1_30_hz_disturbance_is_not_refused`]: the
//!    realistic axis with 0.3 um RMS of 1-30 Hz trial-varying disturbance
//!    (`[simulation.noise] table_low_band_hz`), 20 trials on 5 seeds.
//! 2. [`flexible_axis_with_the_cutoff_above_its_mode_is_refused_in_time`]:
//!    `q_cutoff_hz` above the fixture mode: refused before RMS e_z is 2x
//!    its best trial, the mode's band named.
//! 3. [`a_feedforward_played_negated_is_refused_with_the_sign_remedy`].
//! 4. [`slow_growth_is_caught_within_ten_trials`]: a narrow band and a
//!    broadband growth of 3 % per trial, library level.
//! 5. [`trend_false_alarms_are_as_derived`]: the trend test on stationary
//!    (i.i.d.) trials against its exact false-alarm probability.
//!
//! The tuned 300-trial run on the flexible axis (no refusal) is
//! `production::flexible_axis_tuned_runs_300_trials`.

use std::path::Path;

use milc::iteration::guard::{
    evaluate, trend, BandFigure, GuardConfig, GuardInput, GuardReport, Reference, Remedy,
    TrialErrors,
};
use milc::iteration::nonrepeating::{band_mean_squares, mann_kendall_tail, octave_bands};

use crate::common::*;
use crate::production::{milc_ok, run_loop};

const TS: f64 = 2.5e-4;
const PI: f64 = std::f64::consts::PI;

/// `text` with the lines of `[simulation.noise]` extended by `extra`.
fn with_noise(text: &str, extra: &str) -> String {
    let noise = "[simulation.noise]      # standard deviation, mm\nmotor = 2.0e-5\ntable = 5.0e-5";
    assert!(text.contains(noise), "the config's noise lines moved");
    text.replacen(noise, &format!("{noise}\n{extra}"), 1)
}

/// 0.3 um RMS of 1-30 Hz disturbance that changes every trial, on the
/// realistic axis as shipped (`configs/axis_x_realistic.toml`: MILC, its
/// weights, no Q filter, gain 1: what a user runs before `milc tune`), on
/// `milc trajectory`'s default move (1.48 s): 20 trials of `simulate` +
/// `learn` on each of 5 seeds, no refusal. Before this issue the guard
/// took its level from 1-2 kHz only and refused such a loop 6 times in
/// 20 (this config, seed 1: at trial 4, "broadband and slow").
///
/// The disturbance is a real part of the error, so the loop settles near
/// `sqrt(2) x 0.3 um` (gain 1 copies each trial's disturbance into the
/// next feedforward): each seed's mean RMS e_z over trials 5-20 must lie
/// between 0.3 um (the disturbance alone) and 1.5 x 0.3 sqrt 2 = 0.64 um
/// (the realistic axis's own floor of ~0.07 um adds in quadrature),
/// which shows the disturbance was played as asked.
#[test]
fn realistic_axis_with_1_30_hz_disturbance_is_not_refused() {
    let base = std::fs::read_to_string(root().join("configs/axis_x_realistic.toml")).unwrap();
    let text = with_noise(&base, "table_low = 3.0e-4\ntable_low_band_hz = [1.0, 30.0]");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("axis.toml"), &text).unwrap();
    milc_ok(
        d,
        &["trajectory", "--config", "axis.toml", "--out", "ref.csv"],
    );
    for seed in 1..=5 {
        std::fs::write(
            d.join(format!("axis_{seed}.toml")),
            text.replacen("seed = 1 ", &format!("seed = {seed} "), 1),
        )
        .unwrap();
    }
    let runs: Vec<_> = std::thread::scope(|s| {
        let h: Vec<_> = (1..=5)
            .map(|seed| {
                s.spawn(move || {
                    let cfg = format!("axis_{seed}.toml");
                    run_loop(d, &format!("run{seed}"), &cfg, "milc", 20)
                })
            })
            .collect();
        h.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, r) in runs.iter().enumerate() {
        let mean = r.figs.iter().skip(5).map(|f| f.ez).sum::<f64>() / (r.figs.len() - 5) as f64;
        eprintln!(
            "seed {}: refused {:?}, mean RMS e_z(5-20) {mean:.3} um",
            i + 1,
            r.refused.as_ref().map(|x| x.0)
        );
        assert!(r.refused.is_none(), "seed {}: {:?}", i + 1, r.refused);
        assert_eq!(r.figs.len(), 21);
        assert!(
            (0.3..0.64).contains(&mean),
            "seed {}: mean RMS e_z {mean}",
            i + 1
        );
    }
    // Seeds differ (the disturbance is new per seed and per trial).
    assert!(runs[0].figs[10].ez != runs[1].figs[10].ez);
}

/// The band `lo-hi Hz` after "grew in " in a refusal.
fn named_band(msg: &str) -> Option<(f64, f64)> {
    let rest = &msg[msg.find("grew in ")? + 8..];
    let (lo, rest) = rest.split_once('-')?;
    let hi = rest.split_once(" Hz")?.0;
    Some((lo.trim().parse().ok()?, hi.trim().parse().ok()?))
}

/// `configs/axis_x_flexible.toml` (a fixture mode at 300 Hz held still:
/// 15 % of the table mass on a spring; free, it rings at 300 sqrt(1 +
/// 0.15/0.85) = 325 Hz), as shipped but with `[learning] q_cutoff_hz` at
/// 280 and at 300 Hz, so that Q's pass band holds the mode: refused before
/// the refused trial's RMS e_z is 2x the best trial before it, and the
/// refusal names a band within one octave that holds the free mode
/// (300-350 Hz overlaps it) and asks for a cutoff below it. (At 250 Hz the
/// standard-form law of issue 19 now converges here: 60 trials at RMS e_z
/// 0.07 um were measured, so 250 is not among the cutoffs that diverge.)
#[test]
fn flexible_axis_with_the_cutoff_above_its_mode_is_refused_in_time() {
    let base = std::fs::read_to_string(root().join("configs/axis_x_flexible.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ws = "ws = 20.0               # scalar, or [w_u, w_r]";
    assert!(base.contains(ws), "the flexible config's ws line moved");
    for q in [280, 300] {
        std::fs::write(
            d.join(format!("q{q}.toml")),
            base.replacen(ws, &format!("{ws}\nq_cutoff_hz = {q}.0"), 1),
        )
        .unwrap();
    }
    milc_ok(
        d,
        &["trajectory", "--config", "q280.toml", "--out", "ref.csv"],
    );
    let runs: Vec<_> = std::thread::scope(|s| {
        let h: Vec<_> = [280, 300]
            .into_iter()
            .map(|q| {
                s.spawn(move || {
                    (
                        q,
                        run_loop(d, &format!("run{q}"), &format!("q{q}.toml"), "milc", 40),
                    )
                })
            })
            .collect();
        h.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (q, r) in runs {
        let (j, msg) = r
            .refused
            .clone()
            .unwrap_or_else(|| panic!("q {q}: never refused"));
        let best = r.figs[..j]
            .iter()
            .map(|f| f.ez)
            .fold(f64::INFINITY, f64::min);
        let at = r.figs[j].ez;
        eprintln!("q {q}: refused at trial {j}, RMS e_z {at} um, best {best} um: {msg}");
        assert!(
            at < 2.0 * best,
            "q {q}: refused at RMS e_z {at} um, best {best}"
        );
        let (lo, hi) = named_band(&msg).unwrap_or_else(|| panic!("no band in {msg}"));
        assert!(
            hi <= 2.0 * lo && lo < 350.0 && hi > 300.0,
            "q {q}: band {lo}-{hi} Hz"
        );
        assert!(msg.contains("q_cutoff_hz below"), "{msg}");
        assert!(
            !msg.contains("w_s") && !msg.contains("learning.ws") && !msg.contains("broadband"),
            "{msg}"
        );
    }
}

/// DILC on the shipped axis: trial 0 learned, then `ff_01` played with `u`
/// negated (a sign error in the controller's table) and recorded as the
/// controller logs it (the `u` it was told): the error doubles with its
/// shape unchanged. Refused (exit 2) with the sign remedy, not the weights.
#[test]
fn a_feedforward_played_negated_is_refused_with_the_sign_remedy() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(root().join("configs/axis_x.toml"), d.join("axis.toml")).unwrap();
    milc_ok(
        d,
        &[
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "ref.csv",
            "--steps",
            "1",
            "--step-mm",
            "5",
        ],
    );
    milc_ok(
        d,
        &[
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "ref.csv",
            "--out",
            "run",
            "--method",
            "dilc",
        ],
    );
    milc_ok(
        d,
        &[
            "simulate",
            "-c",
            "axis.toml",
            "--ff",
            "run/ff_00.csv",
            "--out",
            "run/trial_00.csv",
        ],
    );
    milc_ok(
        d,
        &[
            "learn",
            "run/trial_00.csv",
            "-c",
            "axis.toml",
            "--method",
            "dilc",
        ],
    );
    let ff = milc::io::Feedforward::read(&d.join("run/ff_01.csv"), Some(TS)).unwrap();
    let mut neg = ff.clone();
    neg.u.iter_mut().for_each(|v| *v = -*v);
    std::fs::write(d.join("neg.csv"), neg.to_csv()).unwrap();
    milc_ok(
        d,
        &[
            "simulate",
            "-c",
            "axis.toml",
            "--ff",
            "neg.csv",
            "--out",
            "played.csv",
        ],
    );
    let mut t = milc::io::Trial::read(&d.join("played.csv"), Some(TS)).unwrap();
    t.u = ff.u.clone();
    std::fs::write(d.join("run/trial_01.csv"), t.to_csv()).unwrap();
    let o = milc_cmd()
        .current_dir(d)
        .args([
            "learn",
            "run/trial_01.csv",
            "-c",
            "axis.toml",
            "--method",
            "dilc",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("sign or channel error"), "{err}");
    assert!(
        !err.contains("w_s") && !err.contains("learning.gain") && !err.contains("q_cutoff_hz"),
        "{err}"
    );
    assert!(!d.join("run/ff_02.csv").exists());
}

/// A guard input of one channel (DILC-like: e_z) from this trial, the
/// previous one and the reports before.
fn input<'a>(now: &'a [f64], prev: &'a [f64], history: &'a [GuardReport]) -> GuardInput<'a> {
    GuardInput {
        ts: TS,
        q: &[2e12],
        current: TrialErrors { e_c: now, e_z: now },
        repeats: vec![],
        previous: Some(Reference {
            file: Path::new("trial_prev.csv"),
            rms_e_z_um: rms(prev) * 1e3,
            rms_e_c_um: rms(prev) * 1e3,
            trials: 1,
            errors: Some(TrialErrors {
                e_c: prev,
                e_z: prev,
            }),
        }),
        prediction: None,
        band: None,
        residual: None,
        history,
    }
}

/// Trials `0..` of a converged loop whose error starts growing by `g` per
/// trial at trial `onset`; the guard runs on each with the reports of the
/// trials before (as the sidecars hold them). Returns the first refused
/// trial and its report.
fn run_guard(
    n: usize,
    trials: usize,
    make: &dyn Fn(usize) -> Vec<f64>,
) -> Option<(usize, GuardReport)> {
    let cfg = GuardConfig::default();
    let mut history: Vec<GuardReport> = vec![];
    let mut prev = make(0);
    for j in 1..trials {
        let now = make(j);
        assert_eq!(now.len(), n);
        let r = evaluate(&cfg, &input(&now, &prev, &history));
        if r.tripped() {
            return Some((j, r));
        }
        history.insert(0, r);
        prev = now;
    }
    None
}

/// Slow growth, 3 % per trial in RMS from trial 20 on, over a converged
/// error (0.3 um at 4 Hz) and fresh 0.07 um of white noise per trial
/// (the shipped axis's level), 1.5 s trials:
///
/// - narrow: a 330 Hz oscillation (a mode in Q's pass band), 0.15 um RMS
///   at the onset: caught by trial 30 (the trend window is 10 trials),
///   named as 256-512 Hz, remedy a cutoff below 256 Hz;
/// - broadband: the repeating error itself, all of it, growing: caught by
///   trial 30 with the remedy "lower gain".
///
/// Neither is refused before the onset. At 3 % per trial no single
/// trial's growth is beyond `1.2 x` the previous one's: only the trend test
/// catches it.
#[test]
fn slow_growth_is_caught_within_ten_trials() {
    let n = 6000;
    let onset = 20usize;
    let noise = |j: usize| white_noise(n, 0.07e-3, 7000 + j as u64);
    let grow = |j: usize| 1.03f64.powi(j.saturating_sub(onset) as i32);
    // Narrow.
    let narrow = |j: usize| -> Vec<f64> {
        let w = noise(j);
        (0..n)
            .map(|k| {
                let t = k as f64 * TS;
                0.3e-3 * (2.0 * PI * 4.0 * t).sin()
                    + 0.15e-3 * 2f64.sqrt() * grow(j) * (2.0 * PI * 330.0 * t).sin()
                    + w[k]
            })
            .collect()
    };
    let (j, r) = run_guard(n, onset + 20, &narrow).expect("the narrow growth was never refused");
    eprintln!("narrow: refused at trial {j}: {:?} {:?}", r.trend, r.remedy);
    assert!(j > onset && j <= onset + 10, "refused at trial {j}");
    let t = r.trend.as_ref().expect("by the trend test");
    assert_eq!(t.band_hz, [256.0, 512.0]);
    assert!((t.growth_per_trial - 0.03).abs() < 0.015, "{t:?}");
    assert_eq!(r.remedy, Some(Remedy::QFilter { below_hz: 256.0 }));
    let msg = milc::iteration::guard::refusal(
        &r,
        Path::new("trial_25.csv"),
        &milc::law::Weights {
            q: vec![2e12],
            r: vec![1e-4],
            s: vec![20.0],
        },
        Path::new("axis.toml"),
    )
    .to_string();
    assert!(
        msg.contains("256-512 Hz") && msg.contains("q_cutoff_hz below 256"),
        "{msg}"
    );
    // Broadband: a fixed realisation of noise low-passed at 400 Hz.
    let raw = white_noise(n, 1.0, 5);
    let a = (-2.0 * PI * 400.0 * TS).exp();
    let mut shape = vec![0.0; n];
    for k in 1..n {
        shape[k] = a * shape[k - 1] + (1.0 - a) * raw[k];
    }
    let s = rms(&shape);
    let broad = |j: usize| -> Vec<f64> {
        let w = noise(j);
        (0..n)
            .map(|k| 0.3e-3 * grow(j) * shape[k] / s + w[k])
            .collect()
    };
    let (j, r) = run_guard(n, onset + 20, &broad).expect("the broadband growth was never refused");
    eprintln!(
        "broadband: refused at trial {j}: {:?} {:?}",
        r.trend, r.remedy
    );
    assert!(j > onset && j <= onset + 10, "refused at trial {j}");
    assert!(r.trend.is_some());
    assert_eq!(r.remedy, Some(Remedy::LowerGain));
}

/// The trend test's false alarms on stationary trials. Under its `H0`
/// (i.i.d. trials) each band's statistic `S` reaches the threshold `s*`
/// with the exact probability `p = P(S >= s*)` (`mann_kendall_tail`), and
/// a trial's alarm (any of its `B` bands) has a probability of at most `B p`
/// (the union bound; `trend_false_alarm` sets `p = alpha / B`). Measured
/// on 2000 windows of 10 i.i.d. trials of white plus low-passed (30 Hz)
/// noise, 2048 samples each, through `band_mean_squares` and `trend`:
///
/// - with `trend_false_alarm` raised to 0.3 (alarms frequent enough to
///   count) and the growth and share conditions off: the per-band count of
///   `S >= s*` over all bands within 5 standard deviations of `2000 B p`
///   (binomial; 5 rather than 4 for the slight correlation of neighbouring
///   octaves through the Hann window's leakage), and the trial-level
///   alarms of `trend` at most `2000 B p` plus 4 standard deviations and at
///   least the single-band rate;
/// - at the default (1e-3 per trial) with the conditions on: at most 8
///   alarms in the 2000 windows (expected at most 2; P(X >= 9) < 1e-3 for a
///   Poisson count of mean 2).
#[test]
fn trend_false_alarms_are_as_derived() {
    let n = 2048;
    let k = 10;
    let bands = octave_bands(TS);
    let trial = |seed: u64| -> Vec<BandFigure> {
        let w = white_noise(n, 0.07e-3, seed);
        let v = white_noise(n, 0.3e-3, seed + 1_000_000);
        let mut low = vec![0.0; n];
        let a = (-2.0 * PI * 30.0 * TS).exp();
        for i in 1..n {
            low[i] = a * low[i - 1] + (1.0 - a) * v[i];
        }
        let x: Vec<f64> = w.iter().zip(&low).map(|(a, b)| a + b).collect();
        band_mean_squares(&x, TS, &bands)
            .into_iter()
            .zip(&bands)
            .map(|(m, b)| BandFigure {
                signal: "e_z".into(),
                band_hz: *b,
                ms_um2: m * 1e6,
            })
            .collect()
    };
    let report = |f: Vec<BandFigure>| GuardReport {
        bands: f,
        ..GuardReport::default()
    };
    let loose = GuardConfig {
        trend_false_alarm: 0.3,
        trend_min_growth: 0.0,
        trend_min_share: 0.0,
        ..GuardConfig::default()
    };
    let b = bands.len();
    let threshold =
        milc::iteration::nonrepeating::mann_kendall_threshold(k, 0.3 / b as f64).unwrap();
    let p = mann_kendall_tail(k, threshold);
    let windows = 2000usize;
    let (mut band_hits, mut loose_alarms, mut default_alarms) = (0usize, 0usize, 0usize);
    for w in 0..windows {
        let figs: Vec<Vec<BandFigure>> =
            (0..k).map(|i| trial((w * k + i) as u64 * 7 + 3)).collect();
        for bi in 0..b {
            let y: Vec<f64> = figs.iter().map(|f| f[bi].ms_um2).collect();
            if milc::iteration::nonrepeating::mann_kendall_s(&y) >= threshold {
                band_hits += 1;
            }
        }
        // History newest first: trials k-2 .. 0.
        let history: Vec<GuardReport> = figs[..k - 1].iter().rev().cloned().map(report).collect();
        if trend(&loose, &figs[k - 1], &history).is_some() {
            loose_alarms += 1;
        }
        if trend(&GuardConfig::default(), &figs[k - 1], &history).is_some() {
            default_alarms += 1;
        }
    }
    let tests = (windows * b) as f64;
    let (e_band, sd_band) = (tests * p, (tests * p * (1.0 - p)).sqrt());
    let bound = (b as f64 * p).min(1.0);
    let (e_trial, sd_trial) = (
        windows as f64 * bound,
        (windows as f64 * bound * (1.0 - bound)).sqrt(),
    );
    eprintln!(
        "trend false alarms: S >= {threshold} (p = {p:.4} per band): {band_hits} band hits (expected {e_band:.1} +- {sd_band:.1}); \
         {loose_alarms} of {windows} trials (union bound {e_trial:.1}); default settings: {default_alarms}"
    );
    assert!(
        (band_hits as f64 - e_band).abs() < 5.0 * sd_band,
        "{band_hits} vs {e_band}"
    );
    assert!(
        (loose_alarms as f64) < e_trial + 4.0 * sd_trial,
        "{loose_alarms} vs {e_trial}"
    );
    assert!(loose_alarms as f64 >= windows as f64 * p, "{loose_alarms}");
    assert!(default_alarms <= 8, "{default_alarms}");
}
