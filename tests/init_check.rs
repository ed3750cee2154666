//! `milc init` checks its own result (SPEC: RMS(P_z r_0 - r_d) <= 1e-6 of
//! the reference's span) and refuses, exit 2 and nothing written, when the
//! inverse it computed does not reproduce `r_d`.

use milc::config::AxisConfig;
use milc::io::{Feedforward, Reference};
use milc::lti::TransferFunction;
use milc::plant::{PlantConfig, TfConfig};
use milc::trajectory::SCurveOptions;

use crate::common::*;

fn move_5mm() -> SCurveOptions {
    SCurveOptions {
        step_mm: 5.0,
        steps: 1,
        dwell_s: 0.02,
        lead_in_s: 0.01,
        tail_s: 0.03,
        ..SCurveOptions::default()
    }
}

/// The shipped axis with `P_z` as a transfer function, delayed by `delay`
/// samples (a table encoder with latency).
fn axis_with_delayed_pz(delay: usize) -> AxisConfig {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let px = TransferFunction::from_ss(&b.px).unwrap();
    let mut den = b.pz_tf.den.clone();
    den.extend(std::iter::repeat_n(0.0, delay)); // times z^-delay
    let mut out = cfg.clone();
    out.plant = PlantConfig::TransferFunctions {
        px: TfConfig {
            num: px.num.clone(),
            den: px.den.clone(),
        },
        pz: TfConfig {
            num: b.pz_tf.num.clone(),
            den,
        },
    };
    out
}

fn init_in(dir: &std::path::Path, cfg: &AxisConfig, r_d: Vec<f64>) -> assert_cmd::assert::Assert {
    let reference = Reference { ts: cfg.ts(), r_d };
    std::fs::write(dir.join("ref.csv"), reference.to_csv()).unwrap();
    std::fs::write(dir.join("axis.toml"), toml::to_string(cfg).unwrap()).unwrap();
    milc_cmd().current_dir(dir).args(init_args("run")).assert()
}

/// The SPEC's figure, from the written file and the model's `P_z` in
/// deviation from the rest position (computed here, not read from init).
fn relative_miss(cfg: &AxisConfig, ff: &Feedforward) -> f64 {
    let b = cfg.blocks().unwrap();
    let p0 = ff.r_d[0];
    let dev: Vec<f64> = ff.r.iter().map(|v| v - p0).collect();
    let back = b.pz.forced_response(&[&dev]).remove(0);
    let err: Vec<f64> = back.iter().zip(&ff.r_d).map(|(a, d)| a + p0 - d).collect();
    let span = ff.r_d.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - ff.r_d.iter().cloned().fold(f64::INFINITY, f64::min);
    rms(&err) / span
}

/// Whatever init does with a table encoder's latency of 0-20 samples on
/// `P_z` (the reference's 10 ms lead-in at rest leaves room for it), it
/// either writes an `r_0` that meets the SPEC or refuses with the figure.
/// (From a delay of 9 the Riccati pass of today's inverse declares its
/// gains stationary before they started, issue 12 item 1: `r_0` reaches
/// 5e14 mm and the excursion check refuses it.)
#[test]
fn init_writes_a_spec_accurate_inverse_or_refuses() {
    for delay in [0, 5, 10, 20] {
        let cfg = axis_with_delayed_pz(delay);
        let dir = tempfile::tempdir().unwrap();
        let r_d: Vec<f64> = move_5mm()
            .sample(cfg.ts())
            .unwrap()
            .iter()
            .map(|v| v + 100.0)
            .collect();
        let a = init_in(dir.path(), &cfg, r_d);
        let out = a.get_output().clone();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        match out.status.code() {
            Some(0) => {
                let ff = Feedforward::read(&dir.path().join("run/ff_00.csv"), None).unwrap();
                // The regularised inverse (eps = 1e-14 against |P_z|^2 = 1
                // at DC) leaves ~eps of the reference: far below 1e-6.
                let miss = relative_miss(&cfg, &ff);
                assert!(
                    miss <= 1e-6,
                    "delay {delay}: init wrote an r_0 that misses by {miss:e} of the span"
                );
            }
            Some(2) => {
                // This check or the one on r_0's excursion (a garbage
                // inverse departs from r_d by far more than the move).
                assert!(err.contains("ref.csv"), "delay {delay}: {err}");
                assert!(
                    !dir.path().join("run/ff_00.csv").exists(),
                    "nothing written"
                );
            }
            c => panic!("delay {delay}: exit {c:?}: {err}"),
        }
    }
}

/// The library check on an `r_0` known to miss: DILC's `r_0 = r_d` played
/// through `P_z` lags the table behind the motor (the shaft's compliance),
/// microns on a 5 mm move, far above 1e-6 of it; the exact inverse passes.
#[test]
fn the_accuracy_check_refuses_an_r0_that_misses() {
    use milc::law::inverse::{check_inverse_accuracy, initial_feedforward};
    use milc::law::Method;
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let reference = Reference {
        ts: cfg.ts(),
        r_d: move_5mm().sample(cfg.ts()).unwrap(),
    };
    let path = std::path::Path::new("ref.csv");
    let good = initial_feedforward(Method::Milc, &b, &reference).unwrap();
    let acc = check_inverse_accuracy(&b, &good, path).unwrap();
    assert!(
        (acc.relative() - relative_miss(&cfg, &good)).abs()
            <= 1e-3 * relative_miss(&cfg, &good) + 1e-18
    );
    let plain = initial_feedforward(Method::Dilc, &b, &reference).unwrap();
    let miss = relative_miss(&cfg, &plain);
    assert!(
        miss > 1e-6,
        "the test's premise: r_d itself misses by {miss:e}"
    );
    let e = check_inverse_accuracy(&b, &plain, path).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    let text = e.to_string();
    assert!(text.contains("ref.csv") && text.contains("um is"), "{text}");
}
