//! The divergence guard tells noise from divergence (issue 10, item 5):
//! the statistics of the non-repeating level against their sampling
//! distributions, the guard's two outcomes on synthetic trials whose growth
//! is known (a narrow band, a broadband slow growth), and 30 trials of a
//! noisy simulated loop of each method through the real `milc`.

use std::path::Path;

use milc::iteration::guard::{
    evaluate, refusal, GuardConfig, GuardInput, GuardReport, LevelSource, Reference, Remedy,
    TrialErrors, Verdict,
};
use milc::iteration::nonrepeating::{hf_floor_sigma, spread_sigma};
use milc::law::Weights;

use crate::common::*;

const TS: f64 = 2.5e-4;
const PI: f64 = std::f64::consts::PI;

/// Relative standard deviation of the floor estimate of sigma from `m`
/// Hann-windowed periodogram bins: the sample median of a unit
/// exponential has variance 1/(4 m f(ln 2)^2) = 1/m (f = 1/2 there), so
/// sigma^2's relative error is 1/(ln 2 sqrt(m)) and sigma's half that; the
/// window correlates neighbours, taken as halving the independent bins.
fn floor_rel_sd(m: usize) -> f64 {
    0.5 / std::f64::consts::LN_2 / ((m as f64) / 2.0).sqrt()
}

#[test]
fn the_high_frequency_floor_estimates_white_noise_sigma() {
    let (n, sigma) = (8192, 0.6e-3);
    let m = n / 4; // bins in [fs/4, fs/2)
    let tol = floor_rel_sd(m);
    let mut sum = 0.0;
    let seeds = 20;
    for seed in 0..seeds {
        let x = white_noise(n, sigma, 100 + seed);
        let s = hf_floor_sigma(&x).unwrap();
        // One estimate: within 5 of its standard deviations.
        assert!(((s - sigma) / sigma).abs() < 5.0 * tol, "seed {seed}: {s}");
        sum += s;
    }
    // Their mean: within 4 standard deviations of the mean (a missing
    // ln 2 would bias it by 20 %).
    let mean = sum / seeds as f64;
    assert!(
        ((mean - sigma) / sigma).abs() < 4.0 * tol / (seeds as f64).sqrt() + 0.01,
        "mean {mean}"
    );
}

#[test]
fn the_floor_ignores_the_servo_error_and_a_resonance_line() {
    // A 300 um low-frequency error (the first trial's size), a 20 um line
    // at 1500 Hz (a resonance inside the floor's band) and 0.1 um of
    // noise: the median of the upper quarter is the noise's (the Hann
    // window's sidelobes fall as 1/f^3, and one line takes a few bins).
    let n = 8192;
    let noise = white_noise(n, 1e-4, 7);
    let x: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * TS;
            0.3 * (2.0 * PI * 2.0 * t).sin() + 0.02 * (2.0 * PI * 1500.0 * t).sin() + noise[k]
        })
        .collect();
    let s = hf_floor_sigma(&x).unwrap();
    assert!(((s - 1e-4) / 1e-4).abs() < 5.0 * floor_rel_sd(n / 4), "{s}");
}

#[test]
fn the_spread_of_repeated_trials_estimates_sigma() {
    // Three repeats of one error plus independent noise: the unbiased
    // spread has (n - 1) N = 8000 degrees of freedom, relative sd of sigma
    // 1 / sqrt(2 * 8000) = 0.8 %.
    let (n, sigma) = (4000, 0.3e-3);
    let base = raised_cosine(n, 0.01);
    let reps: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            let w = white_noise(n, sigma, 40 + i);
            base.iter().zip(&w).map(|(b, w)| b + w).collect()
        })
        .collect();
    let refs: Vec<&[f64]> = reps.iter().map(|r| r.as_slice()).collect();
    let s = spread_sigma(&refs).unwrap();
    let sd = 1.0 / (2.0 * 8000.0f64).sqrt();
    assert!(((s - sigma) / sigma).abs() < 5.0 * sd, "{s}");
    assert_eq!(spread_sigma(&refs[..1]), None);
}

/// A DILC-like guard input (one channel) from two trials' e_z and a
/// prediction figure.
fn guard_of(now: &[f64], prev: &[f64], pred_um: Option<f64>) -> GuardReport {
    let rms_um = |v: &[f64]| rms(v) * 1e3;
    let input = GuardInput {
        residual: None,
        history: &[],
        band: None,
        ts: TS,
        q: &[2e12],
        current: TrialErrors { e_c: now, e_z: now },
        repeats: vec![],
        previous: Some(Reference {
            file: Path::new("trial_02.csv"),
            rms_e_z_um: rms_um(prev),
            rms_e_c_um: rms_um(prev),
            trials: 1,
            errors: Some(TrialErrors {
                e_c: prev,
                e_z: prev,
            }),
        }),
        prediction: pred_um.map(|v| Reference {
            file: Path::new("ff_03.json"),
            rms_e_z_um: v,
            rms_e_c_um: v,
            trials: 1,
            errors: None,
        }),
    };
    evaluate(&GuardConfig::default(), &input)
}

/// Trial `j` of a synthetic run: a converged 0.3 um low-frequency error,
/// fresh 0.07 um noise (the shipped axis's level), and `growth(j)`.
fn synthetic_trial(n: usize, j: u64, growth: &dyn Fn(f64) -> f64) -> Vec<f64> {
    let noise = white_noise(n, 0.07e-3, 1000 + j);
    (0..n)
        .map(|k| {
            let t = k as f64 * TS;
            0.3e-3 * (2.0 * PI * 4.0 * t).sin() + noise[k] + growth(t)
        })
        .collect()
}

fn weights() -> Weights {
    Weights {
        q: vec![2e12],
        r: vec![1e-4],
        s: vec![20.0],
    }
}

#[test]
fn a_narrow_band_growth_is_refused_and_located() {
    // A lightly damped mode the model lacks: a 450 Hz oscillation in the
    // move at t = 0.40..0.55 s, growing 1.8x per trial from 0.05 um.
    let n = 6000;
    let burst = |j: u64| {
        move |t: f64| {
            let a = 0.05e-3 * 1.8f64.powi(j as i32);
            if (0.40..0.55).contains(&t) {
                a * (2.0 * PI * 450.0 * t).sin() * (PI * (t - 0.40) / 0.15).sin()
            } else {
                0.0
            }
        }
    };
    let mut refused = None;
    for j in 1..10u64 {
        let prev = synthetic_trial(n, j - 1, &burst(j - 1));
        let now = synthetic_trial(n, j, &burst(j));
        let r = guard_of(&now, &prev, None);
        if r.tripped() {
            refused = Some((j, r));
            break;
        }
    }
    let (j, r) = refused.expect("the guard never refused a growing mode");
    assert!(j < 10);
    assert_eq!(r.verdict, Verdict::Refused);
    let g = r.growth.as_ref().expect("located");
    // The band holds the mode and is narrow; the peak is at the mode within
    // the Hann window's main lobe and the smoothing (9 bins of 0.67 Hz).
    assert!(g.band_hz[0] < 450.0 && 450.0 < g.band_hz[1], "{g:?}");
    assert!(g.narrow && g.band_hz[1] - g.band_hz[0] < 100.0, "{g:?}");
    assert!((g.peak_hz - 450.0).abs() < 10.0, "{g:?}");
    // The time span is the burst's (70 % of its energy sits in its middle).
    assert!(g.time_s[0] >= 0.38 && g.time_s[1] <= 0.57, "{g:?}");
    match r.remedy {
        Some(Remedy::QFilter { below_hz }) => assert!(below_hz < 450.0),
        ref other => panic!("{other:?}"),
    }
    let msg = refusal(
        &r,
        Path::new("trial_05.csv"),
        &weights(),
        Path::new("axis.toml"),
    )
    .to_string();
    assert!(
        msg.contains("refused") && msg.contains("q_cutoff_hz"),
        "{msg}"
    );
    assert!(msg.contains("milc certify"), "{msg}");
    assert!(!msg.contains("learning.ws"), "{msg}");
}

#[test]
fn a_broadband_slow_growth_asks_for_a_lower_gain() {
    // A repeating broadband error (a fixed realisation of noise low-passed
    // at ~400 Hz, i.e. the learning band and beyond) growing 1.5x per trial.
    let n = 6000;
    let raw = white_noise(n, 1.0, 5);
    let mut shape = vec![0.0; n];
    let a = (-2.0 * PI * 400.0 * TS).exp();
    for k in 1..n {
        shape[k] = a * shape[k - 1] + (1.0 - a) * raw[k];
    }
    let s = rms(&shape);
    let grow = |j: u64| {
        let shape = &shape;
        move |t: f64| {
            let k = ((t / TS).round() as usize).min(n - 1);
            0.1e-3 * 1.5f64.powi(j as i32) * shape[k] / s
        }
    };
    let mut refused = None;
    for j in 1..12u64 {
        let prev = synthetic_trial(n, j - 1, &grow(j - 1));
        let now = synthetic_trial(n, j, &grow(j));
        let r = guard_of(&now, &prev, None);
        if r.tripped() {
            refused = Some(r);
            break;
        }
    }
    let r = refused.expect("the guard never refused a broadband growth");
    let g = r.growth.as_ref().expect("located");
    assert!(!g.narrow, "{g:?}");
    assert_eq!(r.remedy, Some(Remedy::LowerGain));
    let msg = refusal(
        &r,
        Path::new("trial_05.csv"),
        &weights(),
        Path::new("axis.toml"),
    )
    .to_string();
    assert!(
        msg.contains("learning.gain") && msg.contains("broadband") && !msg.contains("w_s"),
        "{msg}"
    );
}

#[test]
fn the_consecutive_trials_level_is_the_noise_not_the_learning() {
    // Two trials of a loop that is still learning (the low-frequency error
    // halves) with 0.6 um of fresh noise each: the floor of their
    // difference is the noise's, the learned change (2-7 Hz) is not in it.
    let n = 6000;
    let mk = |amp: f64, seed: u64| -> Vec<f64> {
        let w = white_noise(n, 0.6e-3, seed);
        (0..n)
            .map(|k| amp * (2.0 * PI * 2.0 * k as f64 * TS).sin() + w[k])
            .collect()
    };
    let prev = mk(2e-3, 1);
    let now = mk(1e-3, 2);
    let r = guard_of(&now, &prev, Some(0.49));
    assert!(!r.tripped());
    let lvl = &r.nonrepeating[0];
    assert_eq!(lvl.source, LevelSource::ConsecutiveTrials);
    // The difference has n/4 floor bins (1500).
    assert!(
        ((lvl.sigma_um - 0.6) / 0.6).abs() < 5.0 * floor_rel_sd(n / 4),
        "{lvl:?}"
    );
}

/// 30 trials of `method` on the simulated shipped axis with 0.6 um of
/// table-encoder noise, through `milc simulate` and `milc learn`: no
/// refusal, and every guard line says "ok".
fn noisy_loop(method: &str) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap()
        + "\n[simulation.noise]\ntable = 6.0e-4\n";
    std::fs::write(d.join("noisy.toml"), text).unwrap();
    let run = |args: &[&str]| {
        let out = milc_cmd().current_dir(d).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    // One 5 mm step out and back (0.36 s, 1441 samples): short enough for
    // 30 iterations in a few seconds, long enough for the floor (360 bins).
    // The old guard (fixed 0.5 um floor) refused this loop at trial 4
    // (MILC) and 6 (DILC): "RMS e_z = 0.6871 um is 1.3972x the previous
    // update's prediction (0.4917 um)".
    run(&[
        "trajectory",
        "--config",
        "noisy.toml",
        "--out",
        "ref.csv",
        "--steps",
        "1",
        "--step-mm",
        "5",
        "--dwell",
        "0.05",
        "--tail",
        "0.1",
    ]);
    run(&[
        "init",
        "--config",
        "noisy.toml",
        "--reference",
        "ref.csv",
        "--out",
        "run",
        "--method",
        method,
    ]);
    let mut last = 0.0;
    for j in 0..30 {
        let (ff, trial) = (
            format!("run/ff_{j:02}.csv"),
            format!("run/trial_{j:02}.csv"),
        );
        run(&[
            "simulate",
            "--config",
            "noisy.toml",
            "--ff",
            &ff,
            "--out",
            &trial,
        ]);
        let out = run(&[
            "learn",
            &trial,
            "--config",
            "noisy.toml",
            "--method",
            method,
        ]);
        let guard: Vec<&str> = out.lines().filter(|l| l.starts_with("guard")).collect();
        if j > 0 {
            assert!(!guard.is_empty(), "{out}");
        }
        assert!(guard.iter().all(|l| l.starts_with("guard ok:")), "{out}");
        let t = milc::io::Trial::read(&d.join(&trial), None).unwrap();
        last = rms(&t.e_z()) * 1e3;
    }
    // It did converge onto the noise (0.6 um; learning the noise back
    // adds at most as much again, so below 2 x 0.6 um).
    assert!(last < 1.2, "{method}: RMS e_z(29) = {last} um");
}

#[test]
fn a_noisy_converged_milc_loop_is_never_refused() {
    noisy_loop("milc");
}

#[test]
fn a_noisy_converged_dilc_loop_is_never_refused() {
    noisy_loop("dilc");
}

/// The played feedforward's sidecar is read once for the guard's
/// prediction, the warm start and the trend (`guard::read_played_sidecar`):
/// a `limits.constrained` record that is not the one `milc learn` writes
/// does not stop the update (the constrained solve would start cold) but
/// is named once, with its file; the prediction of the same sidecar is
/// still checked (its `predicted` figures are in the sidecar learned with).
#[test]
fn a_malformed_constrain_record_is_named_once_with_its_sidecar() {
    let dir = fixture("");
    let d = dir.path();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    milc_cmd()
        .current_dir(d)
        .args([
            "simulate",
            "-c",
            "axis.toml",
            "--ff",
            "ff_01.csv",
            "--out",
            "trial_01.csv",
        ])
        .assert()
        .success();
    let side = d.join("ff_01.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&side).unwrap()).unwrap();
    v["limits"]["constrained"] = serde_json::json!({"iterations": "three"});
    std::fs::write(&side, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let a = learn_in(d, &["trial_01.csv", "--config", "axis.toml"]).success();
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned() + &stderr_of(&a);
    let named: Vec<&str> = out
        .lines()
        .filter(|l| l.contains("limits.constrained"))
        .collect();
    assert_eq!(named.len(), 1, "{out}");
    assert!(named[0].contains("ff_01.json"), "{}", named[0]);
    // The guard still compared the trial with that sidecar's prediction.
    let next: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("ff_02.json")).unwrap()).unwrap();
    let checks = next["guard"]["checks"].as_array().unwrap();
    assert!(
        checks
            .iter()
            .any(|c| c["against"] == "prediction"
                && c["file"].as_str().unwrap().ends_with("ff_01.json")),
        "{checks:?}"
    );
}
