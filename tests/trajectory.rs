//! `milc::trajectory`: the sampled S-curve respects its limits (finite
//! differences of the samples, 1 %), and reaches them.

use milc::trajectory::SCurveOptions;

fn diff(v: &[f64], ts: f64) -> Vec<f64> {
    v.windows(2).map(|w| (w[1] - w[0]) / ts).collect()
}

fn peak(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn check_limits(o: &SCurveOptions, ts: f64, must_reach: bool) {
    let r = o.sample(ts).unwrap();
    let v = diff(&r, ts);
    let a = diff(&v, ts);
    let j = diff(&a, ts);
    let (pv, pa, pj) = (peak(&v), peak(&a), peak(&j));
    assert!(pv <= o.v_max * 1.01, "max |v| {pv} > v_max {}", o.v_max);
    assert!(pa <= o.a_max * 1.01, "max |a| {pa} > a_max {}", o.a_max);
    assert!(pj <= o.jerk * 1.01, "max |jerk| {pj} > jerk {}", o.jerk);
    if must_reach {
        assert!(
            pv >= o.v_max * 0.99,
            "max |v| {pv} does not reach v_max {}",
            o.v_max
        );
        assert!(
            pa >= o.a_max * 0.99,
            "max |a| {pa} does not reach a_max {}",
            o.a_max
        );
        assert!(
            pj >= o.jerk * 0.99,
            "max |jerk| {pj} does not reach jerk {}",
            o.jerk
        );
    }
    // Forward steps end at steps * step, backward at 0, with exact rests.
    let top = r.iter().fold(f64::MIN, |m, &x| m.max(x));
    assert!((top - o.step_mm * o.steps as f64).abs() < 1e-9 * top.abs().max(1.0));
    assert!(r.last().unwrap().abs() < 1e-9);
}

#[test]
fn default_trajectory_respects_and_reaches_limits() {
    check_limits(&SCurveOptions::default(), 1.0 / 4000.0, true);
}

#[test]
fn other_limits_and_sample_rates() {
    let o = SCurveOptions {
        step_mm: 25.0,
        steps: 2,
        v_max: 250.0,
        a_max: 12_000.0,
        jerk: 2.0e6,
        dwell_s: 0.02,
        ..SCurveOptions::default()
    };
    check_limits(&o, 1.0 / 4000.0, true);
    check_limits(&o, 1.0 / 10_000.0, true);
}

/// A step too short for v_max: the peak velocity is lowered, the limits hold,
/// and the peak velocity is the closed-form one.
#[test]
fn short_step_lowers_peak_velocity() {
    let o = SCurveOptions {
        step_mm: 2.0,
        steps: 1,
        v_max: 200.0,
        a_max: 5000.0,
        jerk: 5.0e5,
        ..SCurveOptions::default()
    };
    check_limits(&o, 1.0 / 4000.0, false);
    let r = o.sample(1.0 / 4000.0).unwrap();
    let v = diff(&r, 2.5e-4);
    let pv = peak(&v);
    // Closed form: with a = a_max for T and jerk phases tj = a/j, d = v (v/a + tj)
    // -> v^2/a + v tj - d = 0.
    let (a, tj) = (5000.0f64, 0.01f64);
    let v_exp = (-tj + (tj * tj + 4.0 * 2.0 / a).sqrt()) / (2.0 / a);
    assert!(
        (pv - v_exp).abs() < 0.01 * v_exp,
        "peak {pv}, closed form {v_exp}"
    );
}

/// `milc trajectory` writes the library's samples at the config's rate and
/// does not replace a file without `--force`.
#[test]
fn trajectory_cli_writes_the_reference() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ref.csv");
    let cfg = crate::common::root().join("configs/axis_x.toml");
    let run = || {
        assert_cmd::Command::cargo_bin("milc")
            .unwrap()
            .args([
                "trajectory",
                "--config",
                cfg.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .args(["--step-mm", "8", "--steps", "2", "--v-max", "150"])
            .assert()
    };
    run().success();
    let r = milc::io::Reference::read(&out, Some(1.0 / 4000.0)).unwrap();
    let o = SCurveOptions {
        step_mm: 8.0,
        steps: 2,
        v_max: 150.0,
        ..SCurveOptions::default()
    };
    assert_eq!(r.r_d, o.sample(1.0 / 4000.0).unwrap());
    run().code(2);
}

/// A velocity limit the step never reaches gives the same trajectory
/// however large it is (issue 23 item 17: `--v-max 1e300` was "a
/// trajectory of inf s"): 1e4 mm/s is already above the sqrt(a_max d) =
/// 224 mm/s the default 10 mm step can reach at 5000 mm/s^2. The
/// bisection's 200 halvings end at the same double from either bound.
#[test]
fn an_unreachable_velocity_limit_does_not_change_the_trajectory() {
    let ts = 1.0 / 4000.0;
    let at = |v_max: f64| {
        SCurveOptions {
            v_max,
            ..SCurveOptions::default()
        }
        .sample(ts)
        .unwrap()
    };
    let (a, b) = (at(1e4), at(1e300));
    assert_eq!(a.len(), b.len());
    let d = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(d <= 1e-12, "{d:e} mm");
    check_limits(
        &SCurveOptions {
            v_max: 1e300,
            ..SCurveOptions::default()
        },
        ts,
        false,
    );
}
