//! The robustness filter Q (issue 10, item 2): the zero-phase low-pass
//! itself (phase, magnitude, symmetry, edges) against closed forms and an
//! independently written naive forward-backward filter; Q in the update
//! (an unchanged feedforward stays unchanged, the sidecar predicts what is
//! written); and the flexible axis of `configs/axis_x_flexible.toml`, which
//! diverges without Q and converges with a cutoff below its extra mode.

use std::f64::consts::PI;
use std::path::Path;

use milc::law::qfilter::QFilter;
use milc::lti::filter::ZeroPhaseLowPass;

use crate::common::*;

const TS: f64 = 2.5e-4; // the shipped axis's 4 kHz

/// Amplitude and phase of the `f_hz` sinusoid in `y[range]` by least
/// squares on sin and cos (an integer number of periods: exact).
fn sine_fit(y: &[f64], f_hz: f64, range: std::ops::Range<usize>) -> (f64, f64) {
    let (mut s, mut c) = (0.0, 0.0);
    for k in range.clone() {
        let w = 2.0 * PI * f_hz * k as f64 * TS;
        s += y[k] * w.sin();
        c += y[k] * w.cos();
    }
    let n = range.len() as f64;
    let (a, b) = (2.0 * s / n, 2.0 * c / n);
    ((a * a + b * b).sqrt(), b.atan2(a))
}

/// A sinusoid passes with zero phase shift and the closed-form magnitude
/// `1 / (1 + (tan(pi f Ts) / K)^8)`, which is `1/sqrt 2` at the cutoff, ~1
/// well below and tiny well above. Measured by a sine fit over the middle
/// of a 1 s record (an integer number of periods of every test frequency,
/// away from the ends): the fit is exact for a pure sinusoid, so the
/// tolerances are rounding (1e-9) plus what leaks from the ends (below
/// 1e-12 by the filter's edge length).
#[test]
fn q_is_zero_phase_with_its_closed_form_magnitude() {
    let fc = 100.0;
    let q = ZeroPhaseLowPass::new(fc, TS).unwrap();
    let n = 4000;
    for f in [5.0, 50.0, 100.0, 140.0, 200.0, 320.0] {
        let x: Vec<f64> = (0..n)
            .map(|k| (2.0 * PI * f * k as f64 * TS).sin())
            .collect();
        let y = q.apply(&x);
        let (amp, phase) = sine_fit(&y, f, 1000..3000);
        let want = q.gain(f);
        assert!(
            (amp - want).abs() < 1e-9,
            "{f} Hz: amplitude {amp}, closed form {want}"
        );
        if amp > 1e-6 {
            assert!(phase.abs() < 1e-6, "{f} Hz: phase {phase} rad");
        }
    }
    // The definition of the cutoff, independent of the closed form.
    assert!((q.gain(fc) - 0.5f64.sqrt()).abs() < 1e-12);
    assert!((q.gain(0.0) - 1.0).abs() < 1e-15);
    // 48 dB per octave: at 3.2 x the cutoff (the flexible axis's mode)
    // below -70 dB.
    assert!(
        q.gain(320.0) < 10f64.powf(-70.0 / 20.0),
        "{}",
        q.gain(320.0)
    );
}

/// Zero phase in the time domain: the response to an impulse in the middle
/// of a record is symmetric about it, sums to the DC gain 1, and peaks at
/// the impulse (no delay).
#[test]
fn q_impulse_response_is_symmetric() {
    let q = ZeroPhaseLowPass::new(150.0, TS).unwrap();
    let n = 2001;
    let c = n / 2;
    let mut x = vec![0.0; n];
    x[c] = 1.0;
    let h = q.apply(&x);
    let peak = h[c];
    for k in 1..c {
        assert!(
            (h[c + k] - h[c - k]).abs() < 1e-12 * peak,
            "asymmetric at lag {k}: {} vs {}",
            h[c + k],
            h[c - k]
        );
        assert!(h[c + k] < peak);
    }
    let sum: f64 = h.iter().sum();
    assert!((sum - 1.0).abs() < 1e-9, "DC gain {sum}");
}

/// A plain forward-backward Butterworth of the same design, written here
/// independently of milc (analogue prototype, bilinear transform with
/// prewarping, cascaded direct-form-I sections), started from rest with no
/// edge handling: the naive filter of the issue.
fn naive_filtfilt(x: &[f64], cutoff_hz: f64) -> Vec<f64> {
    let order = 4;
    let k = (PI * cutoff_hz * TS).tan() / (2f64.sqrt() - 1.0).powf(1.0 / (2 * order) as f64);
    let pass = |v: &mut Vec<f64>| {
        for i in 0..order / 2 {
            let zeta = (PI * (2 * i + 1) as f64 / (2 * order) as f64).sin();
            let a0 = 1.0 + 2.0 * zeta * k + k * k;
            let b = [k * k / a0, 2.0 * k * k / a0, k * k / a0];
            let a = [
                2.0 * (k * k - 1.0) / a0,
                (1.0 - 2.0 * zeta * k + k * k) / a0,
            ];
            let (mut x1, mut x2, mut y1, mut y2) = (0.0, 0.0, 0.0, 0.0);
            for s in v.iter_mut() {
                let y = b[0] * *s + b[1] * x1 + b[2] * x2 - a[0] * y1 - a[1] * y2;
                x2 = x1;
                x1 = *s;
                y2 = y1;
                y1 = y;
                *s = y;
            }
        }
    };
    let mut v = x.to_vec();
    pass(&mut v);
    v.reverse();
    pass(&mut v);
    v.reverse();
    v
}

/// The edges. An increment that is a slow signal (far below the cutoff,
/// where `Q` is 1 to 1e-10) but does not start or end at 0 must pass
/// unchanged at the ends too. The odd extension continues the end value and
/// slope; what it cannot continue is the curvature (its sign flips), so
/// the error left at an end is of the order `2 |x''| tau^2` with the
/// filter's time scale `tau = 1 / (2 pi f_c)`: 1.8e-3 for this 3 Hz sine
/// of amplitude 1 at a 100 Hz cutoff. milc's filter stays within that in
/// the first and last 40 ms; the naive forward-backward filter (started at
/// rest) makes a transient there of a good share of the signal (> 1e-2;
/// the 3-10 um burst). In the
/// middle the two agree to 1e-9, which checks milc's design and recursion
/// against the independent one. A constant and a ramp pass exactly (odd
/// extension continues them; zero phase has no lag); a record at rest near
/// its ends stays at rest there.
#[test]
fn q_has_no_edge_transient() {
    let fc = 100.0;
    let q = ZeroPhaseLowPass::new(fc, TS).unwrap();
    let n = 6000;
    let edge = (0.04 / TS) as usize; // 40 ms
    let x: Vec<f64> = (0..n)
        .map(|k| 0.3 + (2.0 * PI * 3.0 * k as f64 * TS + 0.4).sin())
        .collect();
    let y = q.apply(&x);
    let naive = naive_filtfilt(&x, fc);
    let worst =
        |a: &[f64], r: std::ops::Range<usize>| r.map(|k| (a[k] - x[k]).abs()).fold(0.0, f64::max);
    for r in [0..edge, n - edge..n] {
        let ours = worst(&y, r.clone());
        let theirs = worst(&naive, r.clone());
        let tau = 1.0 / (2.0 * PI * fc);
        let bound = 2.0 * (2.0 * PI * 3.0f64).powi(2) * tau * tau;
        assert!(
            ours < bound,
            "edge {r:?}: milc's filter off by {ours:e} (bound {bound:e})"
        );
        assert!(
            theirs > 1e-2,
            "edge {r:?}: the naive filter is off by only {theirs:e}"
        );
    }
    let mid = 2000..4000;
    let d = mid.map(|k| (y[k] - naive[k]).abs()).fold(0.0, f64::max);
    assert!(d < 1e-9, "interior: milc vs the independent filter {d:e}");

    let c = vec![-2.5; 500];
    assert!(max_abs(&q.apply(&c).iter().map(|v| v + 2.5).collect::<Vec<_>>()) < 1e-12);
    let ramp: Vec<f64> = (0..500).map(|k| 1e-3 * k as f64 - 0.1).collect();
    let d = rel_diff(&q.apply(&ramp), &ramp);
    assert!(d < 1e-10, "ramp: {d:e}");
    // At rest at both ends (a bump in the middle): still at rest there.
    let bump: Vec<f64> = (0..n)
        .map(|k| (-((k as f64 - 3000.0) / 200.0).powi(2)).exp())
        .collect();
    let yb = q.apply(&bump);
    assert!(max_abs(&yb[..edge]) < 1e-12 && max_abs(&yb[n - edge..]) < 1e-12);
}

/// The increment's edges (`ZeroPhaseLowPass::apply_increment`): zero
/// before the record, its last value held after. An increment that is 0 at
/// the start and settles to a level `c` before the end (a static correction
/// at the trial's final rest) passes that level exactly in the last 40 ms
/// (the held extension continues it; 1e-12 is the filter's edge length),
/// and stays 0 over the first 40 ms. The zero-extended end, obtained here
/// independently as the same filter on the record followed by a long run of
/// zeros, pulls the last sample to about `c / 2` (a zero-phase low-pass of
/// a step is half-way at the step): that taper is what stopped learning at
/// the end of the flexible axis's trials. A one-sample spike at the start
/// is filtered as inside the record (its area spread over the filter's
/// width), not carried into a level.
#[test]
fn q_increment_holds_its_end_level_and_starts_from_rest() {
    let fc = 86.0;
    let q = ZeroPhaseLowPass::new(fc, TS).unwrap();
    let n = 4000;
    let edge = (0.04 / TS) as usize;
    let c = 0.37;
    // A smooth rise centred at 0.5 s, 20 ms wide: 0 and c to 1e-20 at the ends.
    let x: Vec<f64> = (0..n)
        .map(|k| c * 0.5 * (1.0 + ((k as f64 * TS - 0.5) / 0.02).tanh()))
        .collect();
    let y = q.apply_increment(&x);
    assert!(
        max_abs(&y[..edge]) < 1e-12,
        "start: {:e}",
        max_abs(&y[..edge])
    );
    let end_err = y[n - edge..]
        .iter()
        .map(|v| (v - c).abs())
        .fold(0.0, f64::max);
    assert!(end_err < 1e-12, "end level off by {end_err:e}");
    let mut padded = x.clone();
    padded.extend(std::iter::repeat(0.0).take(20 * q.edge_samples()));
    let zero_end = q.apply_increment(&padded);
    let last = zero_end[n - 1] / c;
    assert!(
        (last - 0.5).abs() < 0.05,
        "a zero-extended end keeps {last:.3} of the level at the last sample"
    );
    let mut spike = vec![0.0; n];
    spike[0] = 1.0;
    let ys = q.apply_increment(&spike);
    // The filter's peak gain for an impulse is about its bandwidth in
    // samples: 2 f_c Ts ~ 0.043 (a sinc of that height); far below 1.
    assert!(
        max_abs(&ys) < 0.1,
        "a start spike passes as {:e}",
        max_abs(&ys)
    );
}

/// An update that changes nothing (a trial without error, `ws = 0`, so
/// the norm-optimal increment is exactly 0):
///
/// - with Q on the increment (`q_form = "increment"`) it writes the
///   feedforward it played, bit for bit, whatever that holds;
/// - in the standard form (the default) Q acts on what was learned,
///   `f - f_b` (`f_b` = `milc init`'s feedforward: `u = 0`, `r = P_z^{-1}
///   r_d`): the nominal `r` comes out bit for bit (nothing learned in it),
///   while a step learned in `u` comes out as `Q` of it, the same numbers
///   as the zero-phase filter alone gives (the standard form's fixed point
///   forgets the stop band: `law`).
#[test]
fn unchanged_feedforward_comes_out_unchanged() {
    for form in ["increment", "standard"] {
        unchanged_in_form(form);
    }
}

fn unchanged_in_form(form: &str) {
    use milc::law::step::learn_step;
    use milc::law::Solver;
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml"))
        .unwrap()
        .replace(
            "ws = 20.0",
            &format!("ws = 0.0\nq_cutoff_hz = 100.0\nq_form = \"{form}\""),
        );
    let cfg_path = Path::new("axis.toml");
    let cfg = milc::config::AxisConfig::parse(&text, cfg_path).unwrap();
    let blocks = cfg.blocks().unwrap();
    let reference = short_reference(&cfg, 600);
    for method in [
        milc::law::settings::Method::Milc,
        milc::law::settings::Method::Dilc,
    ] {
        let (_, model) = cfg.learning_model(cfg_path, method).unwrap();
        assert!(model.q.is_some());
        let mut ff = milc::law::inverse::initial_feedforward(method, &blocks, &reference).unwrap();
        // Something in u that a low-pass would change (a step at the middle).
        for (k, v) in ff.u.iter_mut().enumerate() {
            *v = if k > 300 { 0.7 } else { 0.0 };
        }
        // A trial without error: y_m = r, y_t = r_d.
        let trial = milc::io::Trial {
            ts: ff.ts,
            r_d: ff.r_d.clone(),
            r: if method == milc::law::settings::Method::Milc {
                ff.r.clone()
            } else {
                ff.r_d.clone()
            },
            u: ff.u.clone(),
            y_m: if method == milc::law::settings::Method::Milc {
                ff.r.clone()
            } else {
                ff.r_d.clone()
            },
            y_t: ff.r_d.clone(),
            u_c: None,
            tau: None,
        };
        let kind = milc::law::settings::Solver::Riccati;
        let solver = Solver::new(kind, &model.h, &model.weights, trial.len()).unwrap();
        let step = learn_step(&model, kind, &solver, &trial).unwrap();
        assert_eq!(step.ff.r, trial.r, "{form} {method:?}: r changed");
        if form == "increment" {
            assert_eq!(step.ff.u, trial.u, "{form} {method:?}: u changed");
        } else {
            let want = ZeroPhaseLowPass::new(100.0, TS)
                .unwrap()
                .apply_increment(&trial.u);
            assert!(
                rel_diff(&step.ff.u, &want) < 1e-12,
                "{method:?}: u is not Q u: {}",
                rel_diff(&step.ff.u, &want)
            );
            assert!(
                rel_diff(&step.ff.u, &trial.u) > 1e-3,
                "the step passed unfiltered"
            );
        }
    }
    // And the filter of a zero increment is exactly zero.
    let qf = QFilter::new(&[100.0], 2, TS).unwrap();
    assert_eq!(
        qf.apply(&[vec![0.0; 300], vec![0.0; 300]]),
        vec![vec![0.0; 300]; 2]
    );
}

/// The sidecar predicts what is written: `e_{j+1} = e_j - H_M (f_{j+1} -
/// f_j)` recomputed here from the written `ff_01.csv` (the model's own
/// response to the two feedforwards, `common::play_linear`), equals the
/// sidecar's RMS to 1e-9 relative; and it is not the unfiltered prediction
/// (learned with Q off), which would be wrong for what is written.
#[test]
fn sidecar_predicts_the_filtered_feedforward() {
    let dir = fixture("q_cutoff_hz = [60.0, 80.0]\n");
    let plain = fixture("");
    learn_in(dir.path(), &["trial_00.csv", "--config", "axis.toml"]).success();
    learn_in(plain.path(), &["trial_00.csv", "--config", "axis.toml"]).success();
    let cfg = milc::config::AxisConfig::load(&dir.path().join("axis.toml")).unwrap();
    let ts = Some(cfg.ts());
    let t0 = milc::io::Trial::read(&dir.path().join("trial_00.csv"), ts).unwrap();
    let ff1 = milc::io::Feedforward::read(&dir.path().join("ff_01.csv"), ts).unwrap();
    // The nominal axis is the model: the next trial is the prediction.
    let t1 = play_linear(&cfg, &ff1);
    let want = milc::metrics::rms(&t1.e_z()) * 1e3;
    let want_c = milc::metrics::rms(&t1.e_c()) * 1e3;
    let side = |d: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("ff_01.json")).unwrap()).unwrap()
    };
    let s = side(dir.path());
    let got = s["predicted"]["rms_e_z_um"].as_f64().unwrap();
    let got_c = s["predicted"]["rms_e_c_um"].as_f64().unwrap();
    assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}");
    assert!(
        (got_c - want_c).abs() <= 1e-9 * want_c,
        "{got_c} vs {want_c}"
    );
    let unfiltered = side(plain.path())["predicted"]["rms_e_z_um"]
        .as_f64()
        .unwrap();
    assert!(
        (unfiltered - want).abs() > 1e-3 * want,
        "Q changed nothing here ({unfiltered} vs {want}): the test would not see a wrong prediction"
    );
    // The filter did act on what was written: ff_01 differs from the unfiltered one.
    let ff1_plain = milc::io::Feedforward::read(&plain.path().join("ff_01.csv"), ts).unwrap();
    assert!(rel_diff(&ff1.u, &ff1_plain.u) > 1e-3);
    let _ = t0;
}

/// A cutoff at or beyond Nyquist, or not positive, is a config error at
/// its line (exit 2); a pair is one per channel of f.
#[test]
fn q_cutoff_is_checked_at_its_line() {
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    let path = Path::new("axis.toml");
    for bad in ["2000.0", "0.0", "-5.0", "[100.0, 2500.0]"] {
        let t = format!("{text}q_cutoff_hz = {bad}\n");
        let e = milc::config::AxisConfig::parse(&t, path).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let msg = e.to_string();
        let line = t.lines().count();
        assert!(
            msg.contains("learning.q_cutoff_hz") && msg.contains(&format!("axis.toml:{line}:")),
            "{bad}: {msg}"
        );
    }
    let t = format!("{text}q_cutoff_hz = [100.0, 150.0]\n");
    let cfg = milc::config::AxisConfig::parse(&t, path).unwrap();
    let (_, m) = cfg
        .learning_model(path, milc::law::settings::Method::Milc)
        .unwrap();
    assert_eq!(m.q.as_ref().unwrap().cutoffs_hz(), vec![100.0, 150.0]);
    let (_, m) = cfg
        .learning_model(path, milc::law::settings::Method::Dilc)
        .unwrap();
    assert_eq!(m.q.as_ref().unwrap().cutoffs_hz(), vec![100.0]);
    // The model file keeps Q (learn --model filters as --config does).
    let (_, m) = cfg
        .learning_model(path, milc::law::settings::Method::Milc)
        .unwrap();
    let d = tempfile::tempdir().unwrap();
    let mf = d.path().join("model.json");
    let file = milc::law::model_file::ModelFile::new(
        &m,
        milc::law::settings::Solver::Riccati,
        serde_json::Value::Null,
    );
    std::fs::write(&mf, file.to_json()).unwrap();
    let (back, _) = milc::law::model_file::ModelFile::load(&mf).unwrap();
    assert_eq!(back, m);
}

// ---------------------------------------------------------------------------
// The flexible axis, through the CLI as a user runs it.
// ---------------------------------------------------------------------------

/// What one learning run on the simulated axis did.
struct Run {
    /// Per played trial: RMS e_z, e_c (um), RMS u_c (mm/s).
    figures: Vec<(f64, f64, f64)>,
    /// The trial whose `learn` was refused, with its message.
    refused: Option<(usize, String)>,
    dir: tempfile::TempDir,
}

/// `milc init`, then up to `trials` rounds of `simulate` + `learn` in a
/// fresh folder, stopping at the first refusal.
fn run_loop(config_text: &str, method: &str, trials: usize) -> Run {
    run_loop_on(config_text, method, trials, &[])
}

/// [`run_loop`] on the reference `milc trajectory` writes with `traj`.
fn run_loop_on(config_text: &str, method: &str, trials: usize, traj: &[&str]) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("axis.toml"), config_text).unwrap();
    let ok = |args: &[&str]| {
        let o = milc_cmd().current_dir(d).args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let mut args = vec!["trajectory", "--config", "axis.toml", "--out", "ref.csv"];
    args.extend_from_slice(traj);
    let (c, e) = ok(&args);
    assert_eq!(c, Some(0), "{e}");
    let (c, e) = ok(&[
        "init",
        "--config",
        "axis.toml",
        "--reference",
        "ref.csv",
        "--out",
        "run",
        "--method",
        method,
    ]);
    assert_eq!(c, Some(0), "{e}");
    let cfg = milc::config::AxisConfig::parse(config_text, Path::new("axis.toml")).unwrap();
    let mut figures = vec![];
    let mut refused = None;
    for j in 0..=trials {
        let ff = format!("run/ff_{j:02}.csv");
        let tr = format!("run/trial_{j:02}.csv");
        let (c, e) = ok(&[
            "simulate",
            "--config",
            "axis.toml",
            "--ff",
            &ff,
            "--out",
            &tr,
        ]);
        assert_eq!(c, Some(0), "{e}");
        let t = milc::io::Trial::read(&d.join(&tr), Some(cfg.ts())).unwrap();
        figures.push((
            milc::metrics::rms(&t.e_z()) * 1e3,
            milc::metrics::rms(&t.e_c()) * 1e3,
            milc::metrics::rms(t.u_c.as_ref().unwrap()),
        ));
        if j == trials {
            break;
        }
        let (c, e) = ok(&["learn", &tr, "--config", "axis.toml", "--method", method]);
        if c != Some(0) {
            assert_eq!(c, Some(2), "a refusal exits 2: {e}");
            refused = Some((j, e));
            break;
        }
    }
    Run {
        figures,
        refused,
        dir,
    }
}

fn flexible_text() -> String {
    std::fs::read_to_string(root().join("configs/axis_x_flexible.toml")).unwrap()
}

/// `text` (a config with the shipped `[learning]` lines) with `q_cutoff_hz = fc`.
fn with_cutoff(text: &str, fc: f64) -> String {
    let ws = "ws = 20.0               # scalar, or [w_u, w_r]";
    assert!(text.contains(ws), "the config's ws line moved");
    text.replace(ws, &format!("{ws}\nq_cutoff_hz = {fc}"))
}

/// Both loops ran `trials` trials without a refusal; MILC's RMS e_z(J)
/// within 1.2x of its best trial (no slow growth), and MILC's RMS e_c(J),
/// RMS u_c(J) at most 0.2x DILC's (the paper's point: MILC learns the motor
/// side too). Returns MILC's RMS e_z(J).
fn assert_milc_holds(milc: &Run, dilc: &Run, trials: usize) -> f64 {
    for (m, r) in [("milc", milc), ("dilc", dilc)] {
        assert!(r.refused.is_none(), "{m}: {:?}", r.refused);
        assert_eq!(r.figures.len(), trials + 1);
    }
    let best = milc
        .figures
        .iter()
        .map(|f| f.0)
        .fold(f64::INFINITY, f64::min);
    let (ez, ec, uc) = milc.figures[trials];
    let (_, ec_d, uc_d) = dilc.figures[trials];
    assert!(
        ez <= 1.2 * best,
        "MILC e_z({trials}) {ez} vs best {best}: {:?}",
        milc.figures
    );
    assert!(ec <= 0.2 * ec_d, "e_c({trials}): MILC {ec} vs DILC {ec_d}");
    assert!(uc <= 0.2 * uc_d, "u_c({trials}): MILC {uc} vs DILC {uc_d}");
    ez
}

/// The share of `e`'s energy (mean removed) between `lo` and `hi` Hz.
fn band_share(e: &[f64], lo: f64, hi: f64) -> f64 {
    use realfft::RealFftPlanner;
    let n = e.len();
    let m = e.iter().sum::<f64>() / n as f64;
    let mut x: Vec<f64> = e.iter().map(|v| v - m).collect();
    let plan = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut spec = plan.make_output_vec();
    plan.process(&mut x, &mut spec).unwrap();
    let df = 1.0 / (n as f64 * TS);
    let (mut inside, mut all) = (0.0, 0.0);
    for (k, c) in spec.iter().enumerate().skip(1) {
        let p = c.norm_sqr();
        all += p;
        if (lo..=hi).contains(&(k as f64 * df)) {
            inside += p;
        }
    }
    inside / all
}

/// Without Q the flexible axis diverges, for both methods, and the guard
/// refuses within the first 10 trials; the error that grew sits at the
/// extra mode (most of the refused trial's error change lies within +-25 %
/// of the coupled mode's frequency, `Simulator::modes_hz`), not broadband.
#[test]
fn flexible_axis_diverges_without_q() {
    let p = root().join("configs/axis_x_flexible.toml");
    let cfg = milc::config::AxisConfig::load(&p).unwrap();
    let sim_cfg = milc::sim::SimulationConfig::from_axis(&cfg, &p).unwrap();
    let mode = milc::sim::Simulator::new(&cfg, sim_cfg, &p)
        .unwrap()
        .modes_hz()[1];
    let text = flexible_text();
    let runs: Vec<(&str, Run)> = std::thread::scope(|s| {
        let h: Vec<_> = ["milc", "dilc"]
            .into_iter()
            .map(|m| {
                let text = &text;
                s.spawn(move || (m, run_loop(text, m, 10)))
            })
            .collect();
        h.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (method, run) in runs {
        let (j, msg) = run
            .refused
            .as_ref()
            .unwrap_or_else(|| panic!("{method}: 10 trials without a refusal: {:?}", run.figures));
        assert!(msg.contains("diverg"), "{method}: {msg}");
        assert!(*j >= 2, "{method}: refused already at trial {j}");
        // The change of the error from the best trial to the refused one.
        let ts = Some(cfg.ts());
        // The guard checks e_z and (MILC) e_c: the signal it refused on
        // must have grown near the mode.
        let read = |k: usize| {
            let t =
                milc::io::Trial::read(&run.dir.path().join(format!("run/trial_{k:02}.csv")), ts)
                    .unwrap();
            (t.e_z(), t.e_c())
        };
        let (last, before) = (read(*j), read(j - 1));
        let share_of = |a: &[f64], b: &[f64]| {
            let growth: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
            band_share(&growth, 0.75 * mode, 1.25 * mode)
        };
        // (In e_c, MILC's motor-side error, the fixture's mode shows where
        // the closed position loop holds the motor: up to 1.4x the free
        // coupled mode, which the window allows; e_z keeps +-25 %.)
        let share = if msg.contains("RMS e_c") && !msg.contains("RMS e_z") {
            let growth: Vec<f64> = last.1.iter().zip(&before.1).map(|(x, y)| x - y).collect();
            band_share(&growth, 0.75 * mode, 1.4 * mode)
        } else {
            share_of(&last.0, &before.0)
        };
        assert!(
            share > 0.5,
            "{method}: only {share:.2} of the growth near the {mode:.0} Hz mode"
        );
    }
}

/// With Q below the mode, 30 trials of MILC and of DILC with no refusal;
/// MILC's RMS e_z(30) within 1.2x of its best trial (no slow growth), and
/// MILC's RMS e_c(30), RMS u_c(30) at most 0.2x DILC's (the paper's point:
/// MILC learns the motor side too). No edge burst: in the first and last
/// 40 ms of trial 30 (at rest) the table error stays within two steps of
/// the 0.25 um table encoder.
///
/// The cutoff is chosen from physics, not from `certify`: 100 Hz is a
/// third of the coupled fixture mode (327 Hz); there the fixture's
/// dynamic amplification `1 / (1 - (f / 300 Hz)^2)` is 1.13 (the model is
/// right to ~13 % in magnitude, a few degrees in phase, plus 9 degrees of
/// the one-sample delay), and Q's attenuation at the mode is below -70 dB.
/// It is above the position loop's bandwidth, so the learning still
/// covers everything the feedback leaves.
#[test]
fn flexible_axis_converges_with_q_below_the_mode() {
    let text = with_cutoff(&flexible_text(), 100.0);
    let trials = 30;
    let (milc, dilc) = std::thread::scope(|s| {
        let a = s.spawn(|| run_loop(&text, "milc", trials));
        let b = s.spawn(|| run_loop(&text, "dilc", trials));
        (a.join().unwrap(), b.join().unwrap())
    });
    let ez = assert_milc_holds(&milc, &dilc, trials);
    // Converged, from ~335 um in trial 0.
    assert!(
        ez < 0.2 && dilc.figures[trials].0 < 0.2,
        "{ez}, {:?}",
        dilc.figures[trials]
    );
    for (m, r) in [("milc", &milc), ("dilc", &dilc)] {
        let t = milc::io::Trial::read(&r.dir.path().join("run/trial_30.csv"), Some(TS)).unwrap();
        let e = t.e_z();
        let edge = (0.04 / TS) as usize;
        let n = e.len();
        let worst = max_abs(&e[..edge]).max(max_abs(&e[n - edge..])) * 1e3;
        assert!(worst <= 0.5 + 1e-9, "{m}: {worst} um at the trial's ends");
    }
}

/// The demo's workflow on the flexible axis (issue 10, "what it must
/// show"): `simulate --excite` -> `identify --frf` -> `certify` gives each
/// method's recommended cutoff; with it, on the demo's short move (5 mm
/// and back, 60 ms of rest after it: `scripts/demo_flexible.sh`), 30
/// trials of MILC and of DILC with no refusal; MILC's RMS e_z(30) within
/// 1.2x of its best trial and its RMS e_c(30), u_c(30) at most 0.2x DILC's;
/// and no growth at the trial's end: in its last 40 ms trial 30's table
/// error stays within two steps of the 0.25 um table encoder. (With the
/// increment's end extended by zeros this run reached 1.5x its best and
/// 1.25 um in the last samples.)
#[test]
fn flexible_axis_with_the_certified_cutoff_runs_30_trials() {
    // Certify the form `learn` applies (`law::qfilter`: Q on the increment).
    let text = flexible_text().replacen(
        "\n[learning]\n",
        "\n[learning]\nq_form = \"increment\"\n",
        1,
    );
    assert!(
        text.contains("q_form"),
        "the config's [learning] header moved"
    );
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("axis.toml"), &text).unwrap();
    let milc_in = || {
        let mut c = milc_cmd();
        c.current_dir(d.path());
        c
    };
    milc_in()
        .args(["simulate", "-c", "axis.toml", "--excite", "multisine"])
        .args(["--periods", "6", "--out", "id.csv"])
        .assert()
        .success();
    milc_in()
        .args(["identify", "id.csv", "-c", "axis.toml", "--frf", "frf.csv"])
        .assert()
        .success();
    let cutoff = |method: &str| {
        let v = json_of(
            milc_in()
                .args(["certify", "-c", "axis.toml", "--frf", "frf.csv"])
                .args(["--method", method, "--format", "json"]),
        );
        v["recommended_q_cutoff_hz"]
            .as_f64()
            .unwrap_or_else(|| panic!("{method}: {v}"))
    };
    let traj = [
        "--step-mm",
        "5",
        "--steps",
        "1",
        "--dwell",
        "0.02",
        "--lead-in",
        "0.01",
        "--tail",
        "0.06",
    ];
    let (tm, td) = (
        with_cutoff(&text, cutoff("milc")),
        with_cutoff(&text, cutoff("dilc")),
    );
    let trials = 30;
    let (milc, dilc) = std::thread::scope(|s| {
        let a = s.spawn(|| run_loop_on(&tm, "milc", trials, &traj));
        let b = s.spawn(|| run_loop_on(&td, "dilc", trials, &traj));
        (a.join().unwrap(), b.join().unwrap())
    });
    assert_milc_holds(&milc, &dilc, trials);
    for (m, r) in [("milc", &milc), ("dilc", &dilc)] {
        let t = milc::io::Trial::read(&r.dir.path().join("run/trial_30.csv"), Some(TS)).unwrap();
        let e = t.e_z();
        let edge = (0.04 / TS) as usize;
        let worst = max_abs(&e[e.len() - edge..]) * 1e3;
        assert!(worst <= 0.5 + 1e-9, "{m}: {worst} um in the last 40 ms");
    }
}
