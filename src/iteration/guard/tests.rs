use super::*;

const TS: f64 = 2.5e-4;

/// A trend's remedy follows its located span's width, not only where it
/// starts: the span from 0 Hz to 1 kHz (the flexible axis's tuned DILC
/// loop's octaves) was called "a narrow band" and told to average.
/// The limit's formula is printed beside the limit, before a clause
/// that qualifies the verdict (issue 22: it was attached to "the
/// previous trial"); and the formula is the limit's value.
#[test]
fn guard_line_keeps_the_formula_beside_the_limit() {
    let (reference, allowance, factor) = (0.30_f64, 0.40_f64, 1.2);
    let limit = factor * (reference * reference + allowance * allowance).sqrt();
    let check = GuardCheck {
        signal: "e_z".into(),
        against: "prediction".into(),
        band: "full".into(),
        file: "ff_02.json".into(),
        reference_rms_um: reference,
        allowance_um: allowance,
        limit_um: limit,
        measured_rms_um: 1.1 * limit,
        ratio: 1.1 * limit / reference,
        tripped: false,
    };
    let report = GuardReport {
        factor,
        checks: vec![check],
        ..Default::default()
    };
    let line = &report.lines()[0];
    let expected = format!(
        "over the limit {} = 1.2 x sqrt(0.3000^2 + 0.4000^2) um, but it fell since the previous trial",
        short(limit)
    );
    assert!(line.ends_with(&expected), "{line}");
    assert_eq!(short(limit), "0.6000");
}

#[test]
fn trend_remedy_follows_the_span() {
    assert_eq!(trend_remedy([0.0, 1024.0]), Remedy::LowerGain);
    assert_eq!(trend_remedy([2.0, 256.0]), Remedy::LowerGain);
    assert_eq!(
        trend_remedy([0.0, 2.0]),
        Remedy::LowBand {
            band_hz: [0.0, 2.0]
        }
    );
    assert_eq!(
        trend_remedy([2.0, 4.0]),
        Remedy::LowBand {
            band_hz: [2.0, 4.0]
        }
    );
    assert_eq!(
        trend_remedy([256.0, 512.0]),
        Remedy::QFilter { below_hz: 256.0 }
    );
}

/// A smooth repeating error (two low-frequency sines, nothing above
/// 10 Hz) of RMS `rms_um`, plus white noise of `noise_um` (seeded), mm.
fn signal(n: usize, rms_um: f64, noise_um: f64, seed: u64) -> Vec<f64> {
    let mut g = crate::sim::rng::Gaussian::new(seed);
    let base: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * TS;
            (2.0 * std::f64::consts::PI * 3.0 * t).sin()
                + 0.5 * (2.0 * std::f64::consts::PI * 7.0 * t).cos()
        })
        .collect();
    let r = crate::metrics::rms(&base);
    base.iter()
        .map(|b| (b / r * rms_um + noise_um * g.normal()) * 1e-3)
        .collect()
}

fn errors(e: &[f64]) -> TrialErrors<'_> {
    TrialErrors { e_c: e, e_z: e }
}

/// DILC-like input (e_z only) from signals; a prediction by its figure.
fn check(now: &[f64], prev: Option<&[f64]>, pred_um: Option<f64>) -> GuardReport {
    let pf = Path::new("ff_03.json");
    let tf = Path::new("trial_02.csv");
    let rms = |v: &[f64]| crate::metrics::rms(v) * 1e3;
    let input = GuardInput {
        residual: None,
        history: &[],
        band: None,
        ts: TS,
        q: &[1.0],
        current: errors(now),
        repeats: vec![],
        previous: prev.map(|p| Reference {
            file: tf,
            rms_e_z_um: rms(p),
            rms_e_c_um: rms(p),
            trials: 1,
            errors: Some(errors(p)),
        }),
        prediction: pred_um.map(|v| Reference {
            file: pf,
            rms_e_z_um: v,
            rms_e_c_um: v,
            trials: 1,
            errors: None,
        }),
    };
    evaluate(&GuardConfig::default(), &input)
}

#[test]
fn trips_on_growth_not_on_noise() {
    let n = 4000;
    let s = |rms, noise, seed| signal(n, rms, noise, seed);
    // Growth over the previous trial (no noise: the allowance is ~0).
    let r = check(&s(5.0, 0.0, 1), Some(&s(1.0, 0.0, 2)), None);
    assert!(r.tripped() && r.verdict == Verdict::Refused, "{r:?}");
    assert!(!check(&s(1.1, 0.0, 1), Some(&s(1.0, 0.0, 2)), None).tripped());
    // Noise is not growth: 0.5 um of white noise over a 0.1 um
    // repeating error measures ~0.51 um where the model predicted 0.1.
    let r = check(&s(0.1, 0.5, 1), Some(&s(0.1, 0.5, 2)), Some(0.1));
    assert!(!r.tripped(), "{:?}", r.lines());
    assert_eq!(r.verdict, Verdict::Ok);
    // A missed prediction while improving on the previous trial is healthy...
    assert!(!check(&s(1.4, 0.0, 1), Some(&s(300.0, 0.0, 2)), Some(0.07)).tripped());
    // ...while missing it and growing is not.
    assert!(check(&s(9.2, 0.0, 1), Some(&s(8.4, 0.0, 2)), Some(0.02)).tripped());
    // Without a previous trial the prediction decides.
    assert!(check(&s(3.0, 0.0, 1), None, Some(2.0)).tripped());
    assert!(!check(&s(2.3, 0.0, 1), None, Some(2.0)).tripped());
}

#[test]
fn the_issues_noisy_loop_passes() {
    // Issue 10: table-encoder noise 0.6 um, RMS e_z 0.6982 -> 0.7064 um
    // while the prediction said 0.49: a converged noisy loop. Repeating
    // part sqrt(0.70^2 - 0.6^2) = 0.36 um, N = 5922 (the demo's trial).
    let n = 5922;
    let prev = signal(n, 0.36, 0.6, 11);
    let now = signal(n, 0.36, 0.6, 12);
    let r = check(&now, Some(&prev), Some(0.49));
    assert!(!r.tripped(), "{:?}", r.lines());
    assert!(r.lines().iter().all(|l| l.starts_with("guard ok:")));
    // The level it found is the noise's (the floor of the difference,
    // ~ 740 bins: a few per cent).
    let s = r.nonrepeating[0].sigma_um;
    assert!((s - 0.6).abs() < 0.1 * 0.6, "{s}");
    assert_eq!(r.nonrepeating[0].source, LevelSource::ConsecutiveTrials);
}

#[test]
fn an_unmet_prediction_at_convergence_is_not_divergence() {
    // A converged clean loop (0.05 um noise) whose error settles at
    // 0.40 um of repeating error the model does not describe (friction)
    // while it keeps predicting ~0: the error wanders up by 1 %. That
    // is no growth beyond the noise, so the missed prediction is no
    // refusal (a plain "grew" would refuse it: limit ~0.12 um).
    let n = 5922;
    let prev = signal(n, 0.400, 0.05, 21);
    let now = signal(n, 0.404, 0.05, 22);
    let r = check(&now, Some(&prev), Some(1e-4));
    assert!(!r.tripped(), "{:?}", r.lines());
    // The same trial after an error that was 5x smaller is refused.
    let small = signal(n, 0.08, 0.05, 23);
    assert!(check(&now, Some(&small), Some(1e-4)).tripped());
}
