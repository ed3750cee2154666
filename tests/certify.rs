//! `milc certify` and the FRF file (issue 10, items 3-4).

use milc::certify;
use milc::config::AxisConfig;
use milc::ident::frf::Frf;
use milc::ident::frf_file::MeasuredFrf;
use milc::law::Method;
use milc::plant::{PlantConfig, TwoMassParams};
use nalgebra::Complex;

use crate::common;

/// Lines every `df` Hz from `df` to `f_max`.
fn grid(df: f64, f_max: f64) -> Vec<f64> {
    (1..)
        .map(|k| k as f64 * df)
        .take_while(|&f| f <= f_max)
        .collect()
}

/// A measured FRF that is exactly a two-mass plant, with relative standard
/// deviation `sd` on every line.
fn two_mass_frf(p: &TwoMassParams, ts: f64, f: &[f64], sd: f64) -> MeasuredFrf {
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let (a, b) = milc::ident::fit::two_mass_frf(p, ts, &w).unwrap();
    let frf = |v: Vec<Complex<f64>>| Frf {
        freq_hz: f.to_vec(),
        se: v.iter().map(|x| x.norm() * sd).collect(),
        value: v,
        coherence: vec![1.0; f.len()],
        std_rel: vec![sd; f.len()],
    };
    MeasuredFrf::new(frf(a), frf(b))
}

fn nominal(cfg: &AxisConfig) -> TwoMassParams {
    match &cfg.plant {
        PlantConfig::TwoMass(p) => *p,
        _ => panic!("two-mass config"),
    }
}

fn with_method(mut cfg: AxisConfig, m: Method) -> AxisConfig {
    cfg.learning.method = m;
    cfg
}

/// The shipped axis with a share `alpha` of the table mass on a spring of
/// `f_hz` (fixed-base frequency) and damping ratio `zeta`, the table
/// encoder reading the table body: `P_x = (1 - z^-1)/Ts G_m`,
/// `P_z = G_t / G_m` from the ZOH of the three-mass chain, exact at the lines.
fn flexible_frf(
    p: &TwoMassParams,
    alpha: f64,
    f_mode_hz: f64,
    zeta: f64,
    ts: f64,
    f: &[f64],
) -> MeasuredFrf {
    use nalgebra::DMatrix;
    let (mm, mt, mf) = (p.m_motor, p.m_table * (1.0 - alpha), p.m_table * alpha);
    let wf = 2.0 * std::f64::consts::PI * f_mode_hz;
    let kf = mf * wf * wf;
    let cf = 2.0 * zeta * (kf * mf).sqrt();
    let (k, c) = (p.k_s, p.c_s);
    #[rustfmt::skip]
    let a = DMatrix::from_row_slice(6, 6, &[
        0.0, 0.0, 0.0, 1.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        -k / mm, k / mm, 0.0, -(p.c_motor + c) / mm, c / mm, 0.0,
        k / mt, -(k + kf) / mt, kf / mt, c / mt, -(p.c_table + c + cf) / mt, cf / mt,
        0.0, kf / mf, -kf / mf, 0.0, cf / mf, -cf / mf,
    ]);
    let b = DMatrix::from_column_slice(6, 1, &[0.0, 0.0, 0.0, 1.0 / mm, 0.0, 0.0]);
    let cm = DMatrix::from_row_slice(
        2,
        6,
        &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
    );
    let sys = milc::lti::StateSpace::new(a, b, cm, DMatrix::zeros(2, 1), None)
        .unwrap()
        .c2d(ts)
        .unwrap();
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let resp = sys.frequency_response(&w);
    let (mut px, mut pz) = (Vec::new(), Vec::new());
    for (r, &wk) in resp.iter().zip(&w) {
        let z = Complex::from_polar(1.0, wk * ts);
        px.push(r[(0, 0)] * (Complex::new(1.0, 0.0) - 1.0 / z) / ts);
        pz.push(r[(1, 0)] / r[(0, 0)]);
    }
    let frf = |v: Vec<Complex<f64>>| Frf {
        freq_hz: f.to_vec(),
        se: v.iter().map(|x| x.norm() * 0.01).collect(),
        value: v,
        coherence: vec![1.0; f.len()],
        std_rel: vec![0.01; f.len()],
    };
    MeasuredFrf::new(frf(px), frf(pz))
}

fn lines_hz() -> Vec<f64> {
    grid(2.0, 1000.0)
}

/// The loop formula of `certify` (eq. 27 / App. B in complex scalars),
/// fed with the model's own `P_x`, `P_z`, must give the state-space
/// learning model that `learn` uses (composed with series/feedback): two
/// independent routes to `H(e^{jwTs})`. Tolerance 1e-9 relative: both are
/// double-precision evaluations of the same rational functions.
#[test]
fn certify_loop_formula_equals_state_space_model() {
    let cfg = common::axis_x();
    let b = cfg.blocks().unwrap();
    let f = lines_hz();
    let own = two_mass_frf(&nominal(&cfg), cfg.ts(), &f, 0.0);
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let (cp, cv, gi) = (
        b.cp.freqresp_siso(&w),
        b.cv.freqresp_siso(&w),
        b.gi.freqresp_siso(&w),
    );
    for m in [Method::Milc, Method::Dilc] {
        let model = milc::law::LearningModel::new(m, &b, &cfg.learning).unwrap();
        let hs = model.h.frequency_response(&w);
        for k in 0..f.len() {
            let g =
                certify::loop_response(m, own.px.value[k], own.pz.value[k], cp[k], cv[k], gi[k]);
            let err = (&g - &hs[k]).norm() / hs[k].norm();
            assert!(
                err < 1e-9,
                "{m:?} at {} Hz: relative difference {err:e}",
                f[k]
            );
        }
    }
}

/// The measured plant equal to the model: `T_f = X^{-1} R`. For DILC the
/// factor is the closed form `r / (q |H|^2 + r + s)` per line; for MILC the
/// spectral radius is at most Theorem 2's bound `r / (r + s)` (eq. 37 with
/// `lambda_min(X) >= r + s`). No band, every line monotone, and with an
/// exact FRF (no margin) no filter recommended. (With a 1 % margin MILC's
/// weighted error map is so sensitive to `P_z` at high frequency that a
/// plant within the margin grows there: a filter is then recommended.)
#[test]
fn certify_own_model_finds_no_band_and_no_filter() {
    let cfg = common::axis_x();
    let f = lines_hz();
    for m in [Method::Milc, Method::Dilc] {
        let c = with_method(cfg.clone(), m);
        let exact = certify::certify(&c, &two_mass_frf(&nominal(&c), c.ts(), &f, 0.0)).unwrap();
        assert_eq!(exact.recommended_q_cutoff_hz, None, "{m:?}");
        assert!(exact.summary.certified, "{m:?}: {:?}", exact.summary);
        let own = two_mass_frf(&nominal(&c), c.ts(), &f, 0.01);
        let cert = certify::certify(&c, &own).unwrap();
        assert!(
            cert.diverging_bands_hz.is_empty() && cert.growing_bands_hz.is_empty(),
            "{m:?}: {:?} {:?}",
            cert.diverging_bands_hz,
            cert.growing_bands_hz
        );
        assert!(cert
            .lines
            .iter()
            .all(|l| l.verdict == certify::Verdict::Monotone));
        assert!(
            cert.contraction_max < 1e-4,
            "{m:?}: {}",
            cert.contraction_max
        );
        let l = &c.learning;
        let (r, s) = (l.wr.channel(0), l.ws.channel(0));
        if m == Method::Dilc {
            let q = l.wq.channel(1);
            let b = c.blocks().unwrap();
            let h = milc::law::model::dilc_model(&b).unwrap();
            for line in &cert.lines {
                let hw = h.freqresp_siso(&[2.0 * std::f64::consts::PI * line.f_hz])[0];
                let want = r / (q * hw.norm_sqr() + r + s);
                // The FRF here comes from the ident route, which agrees with
                // the model's state space to ~1e-9 relative (test above); the
                // factor moves by about |G - H| / |H| (module doc), hence an
                // absolute 1e-8 beside the relative 1e-6.
                assert!(
                    (line.contraction - want).abs() <= 1e-6 * want + 1e-8,
                    "{} Hz: {} vs closed form {want}",
                    line.f_hz,
                    line.contraction
                );
            }
        } else {
            assert!(cert.spectral_radius_max <= r / (r + s) * (1.0 + 1e-9));
        }
    }
}

/// 5 % less stiffness than the model: MILC's map of `f` in raw units
/// (mm/s and mm mixed) reads far above 1 near the table mode (~55 Hz),
/// while the Q-weighted error map stays well below 1 at every line, and
/// the error of the lifted iteration on that plant indeed shrinks every
/// trial (checked in `certify_predicts_the_lifted_iteration`).
#[test]
fn certify_five_percent_stiffness_error() {
    let cfg = common::axis_x();
    let mut p = nominal(&cfg);
    p.k_s *= 0.95;
    let cert = certify::certify(&cfg, &two_mass_frf(&p, cfg.ts(), &lines_hz(), 0.0)).unwrap();
    let worst_f = cert
        .lines
        .iter()
        .max_by(|a, b| a.f_map_gain.total_cmp(&b.f_map_gain))
        .unwrap();
    assert!(worst_f.f_map_gain > 10.0, "{worst_f:?}");
    assert!((40.0..80.0).contains(&worst_f.f_hz), "{worst_f:?}");
    assert!(cert.contraction_max < 0.5, "{}", cert.contraction_max);
    assert!(cert.diverging_bands_hz.is_empty());
    assert!(cert
        .lines
        .iter()
        .all(|l| l.verdict == certify::Verdict::Monotone));
    assert_eq!(cert.recommended_q_cutoff_hz, None);
}

/// A sinusoid through the long-N Riccati update on a plant whose true
/// `G` is known (5 % stiffness error, MILC): the phasors of `f_1` in the
/// middle of the trial, divided by those of `f_0`, are the columns of the
/// frequency-domain `T_f` of `certify`; and over several trials the
/// Q-weighted error at that line shrinks by at most the certified factor
/// per trial. N = 8000 (2 s at 4 kHz): the noncausal gains settle within
/// ~0.1 s of the ends, so a window 0.75 s away from both is stationary to
/// well below the 1e-3 tolerance.
#[test]
fn certify_predicts_the_lifted_iteration() {
    use milc::law::{Solver, Weights};
    let cfg = common::axis_x();
    let ts = cfg.ts();
    let mut p = nominal(&cfg);
    p.k_s *= 0.95;
    let b_model = cfg.blocks().unwrap();
    let (px, pz) = p.discrete_blocks(ts).unwrap();
    let b_true = milc::plant::Blocks::new(ts, px, pz, &cfg.controller).unwrap();
    let h = milc::law::model::milc_model(&b_model).unwrap();
    let g = milc::law::model::milc_model(&b_true).unwrap();
    let w = Weights::for_method(Method::Milc, &cfg.learning);
    let n = 8000;
    let solver = Solver::new(milc::law::SolverKind::Riccati, &h, &w, n).unwrap();
    let f_hz = 50.0; // 80 samples per period: whole periods in the window
    let om = 2.0 * std::f64::consts::PI * f_hz;
    let (lo, hi) = (3000, 5000);
    let phasor = |v: &[f64]| -> Complex<f64> {
        let s: Complex<f64> = (lo..hi)
            .map(|k| v[k] * Complex::from_polar(1.0, -om * k as f64 * ts))
            .sum();
        s * (2.0 / (hi - lo) as f64)
    };
    let wk = [om];
    let hw = h.frequency_response(&wk)[0].clone();
    let gw = g.frequency_response(&wk)[0].clone();
    let tf = certify::f_map(&hw, &gw, &w).unwrap();
    let sine: Vec<f64> = (0..n).map(|k| (om * k as f64 * ts).cos()).collect();
    let zero = vec![0.0; n];
    for col in 0..2 {
        let f0: [&[f64]; 2] = if col == 0 {
            [&sine, &zero]
        } else {
            [&zero, &sine]
        };
        let y = g.forced_response(&f0);
        let e0: Vec<Vec<f64>> = y.iter().map(|c| c.iter().map(|v| -v).collect()).collect();
        let sol = solver.solve(&f0, &[&e0[0], &e0[1]]).unwrap();
        for row in 0..2 {
            let got = phasor(&sol.f_next[row]);
            let want = tf[(row, col)];
            let scale = tf.column(col).norm().max(1e-12);
            assert!(
                (got - want).norm() <= 1e-3 * scale,
                "T_f[{row},{col}] at {f_hz} Hz: lifted {got}, frequency domain {want}"
            );
        }
    }
    // Several trials from f_0 = [sine; sine]: the Q-weighted error phasor
    // shrinks by no more than the certified factor each trial.
    let cert = certify::certify(&cfg, &two_mass_frf(&p, ts, &[f_hz], 0.0)).unwrap();
    let factor = cert.lines[0].contraction;
    let qn = |e: &[Vec<f64>]| -> f64 {
        (w.q[0] * phasor(&e[0]).norm_sqr() + w.q[1] * phasor(&e[1]).norm_sqr()).sqrt()
    };
    let mut f = vec![sine.clone(), sine.clone()];
    let mut prev = f64::NAN;
    for j in 0..4 {
        let y = g.forced_response(&[&f[0], &f[1]]);
        let e: Vec<Vec<f64>> = y.iter().map(|c| c.iter().map(|v| -v).collect()).collect();
        let now = qn(&e);
        if j > 0 {
            assert!(
                now <= factor * prev * (1.0 + 1e-3) + 1e-12,
                "trial {j}: {now} after {prev}, factor {factor}"
            );
            assert!(now < prev, "the error must shrink: {now} after {prev}");
        }
        prev = now;
        let sol = solver.solve(&[&f[0], &f[1]], &[&e[0], &e[1]]).unwrap();
        f = sol.f_next;
    }
}

/// An extra mode the model lacks (15 % of the table mass on a 300 Hz
/// spring, damping 0.03, as a fixture): both methods find a band that
/// contains the coupled mode, recommend a cutoff below the band, and with
/// that cutoff the factor is below 1 at every measured line.
#[test]
fn certify_flexible_axis_band_contains_the_mode() {
    let cfg = common::axis_x();
    let f = lines_hz();
    for m in [Method::Milc, Method::Dilc] {
        let c = with_method(cfg.clone(), m);
        let fl = flexible_frf(&nominal(&c), 0.15, 300.0, 0.03, c.ts(), &f);
        // The coupled mode: where the flexible P_x departs most from the
        // two-mass one above the two-mass modes (~54 and 76 Hz, which the
        // moved mass shifts a little), independent of the certificate.
        let rigid = two_mass_frf(&nominal(&c), c.ts(), &f, 0.0);
        let dev = |k: usize| (fl.px.value[k] / rigid.px.value[k]).norm();
        let k_mode = (0..f.len())
            .filter(|&k| f[k] > 150.0)
            .max_by(|&a, &b| dev(a).total_cmp(&dev(b)))
            .unwrap();
        let cert = certify::certify(&c, &fl).unwrap();
        assert!(
            cert.diverging_bands_hz
                .iter()
                .any(|[lo, hi]| *lo <= f[k_mode] && f[k_mode] <= *hi),
            "{m:?}: mode at {} Hz, bands {:?}",
            f[k_mode],
            cert.diverging_bands_hz
        );
        let fc = cert.recommended_q_cutoff_hz.expect("a filter is needed");
        let band_lo = cert
            .diverging_bands_hz
            .iter()
            .map(|b| b[0])
            .fold(f64::INFINITY, f64::min);
        assert!(
            fc < band_lo,
            "{m:?}: cutoff {fc} Hz not below the band at {band_lo} Hz"
        );
        assert!(
            fc > 50.0,
            "{m:?}: cutoff {fc} Hz would stop learning where the reference lives"
        );
        for l in &cert.lines {
            let v = l.growth_with_recommended_q.unwrap();
            assert!(
                v <= certify::GROWTH_ALLOWANCE,
                "{m:?} at {} Hz: growth {v} with the recommended cutoff",
                l.f_hz
            );
        }
    }
}

/// The FRF file reads back what identify estimated (ryu: shortest
/// round-trip digits, so values are bit-equal); with fewer than 3 averaged
/// blocks, coherence and standard deviation are empty cells, read as
/// "not estimated" (NaN), never 1 and 0.
#[test]
fn frf_file_round_trip_and_empty_cells() {
    use milc::ident::frf::{Averaging, FrfSet, Reference};
    use milc::ident::frf_file::{frf_csv, read_frf_csv};
    let cfg = common::axis_x();
    let f = grid(4.0, 400.0);
    let m = two_mass_frf(&nominal(&cfg), cfg.ts(), &f, 0.0);
    let mut px = m.px.clone();
    px.coherence = f.iter().map(|v| 0.9 - v / 1e4).collect();
    px.std_rel = f.iter().map(|v| 1e-3 + v / 1e6).collect();
    let dir = tempfile::tempdir().unwrap();
    for blocks in [5, 1] {
        let mut px = px.clone();
        if blocks < 3 {
            // As the estimator gives them with too few blocks.
            px.coherence.iter_mut().for_each(|c| *c = f64::NAN);
            px.std_rel.iter_mut().for_each(|c| *c = f64::NAN);
            px.se.iter_mut().for_each(|c| *c = f64::NAN);
        }
        let set = FrfSet {
            ts: cfg.ts(),
            px: px.clone(),
            pz: m.pz.clone(),
            averaging: Averaging::Periodic {
                period: 4000,
                blocks,
            },
            reference: Reference::Excitation,
        };
        let path = dir.path().join(format!("frf_{blocks}.csv"));
        std::fs::write(&path, frf_csv(&MeasuredFrf::from(&set))).unwrap();
        let back = read_frf_csv(&path).unwrap();
        assert_eq!(back.px.freq_hz, f);
        assert_eq!(back.px.value, px.value);
        assert_eq!(back.pz.value, m.pz.value);
        if blocks >= 3 {
            assert_eq!(back.px.coherence, px.coherence);
            for (a, b) in back.px.std_rel.iter().zip(&px.std_rel) {
                assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
            }
        } else {
            assert!(back.px.coherence.iter().all(|c| c.is_nan()));
            assert!(back.px.std_rel.iter().all(|c| c.is_nan()));
            let text = std::fs::read_to_string(&path).unwrap();
            let row = text.lines().nth(1).unwrap();
            assert_eq!(row.split(',').nth(3), Some(""), "{row}");
        }
    }
}

/// A bad FRF file is refused at its file, line and column.
#[test]
fn frf_file_bad_cells_name_line_and_column() {
    use milc::ident::frf_file::read_frf_csv;
    let dir = tempfile::tempdir().unwrap();
    let head = "f_hz,px_re,px_im,px_coherence,px_std,pz_re,pz_im,pz_coherence,pz_std\n";
    let ok = "10,1,1,0.9,0.01,1,0,0.9,0.01\n";
    for (body, want) in [
        (format!("{ok}20,1,1,1.5,0.01,1,0,0.9,0.01\n"), "frf.csv:3:4"),
        (format!("{ok}5,1,1,0.9,0.01,1,0,0.9,0.01\n"), "frf.csv:3:1"),
        (format!("{ok}20,1,x,0.9,0.01,1,0,0.9,0.01\n"), "frf.csv:3:3"),
        (format!("{ok}20,1,1,0.9,-1,1,0,0.9,0.01\n"), "frf.csv:3:5"),
    ] {
        let p = dir.path().join("frf.csv");
        std::fs::write(&p, format!("{head}{body}")).unwrap();
        let e = read_frf_csv(&p).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains(want), "{e} should point at {want}");
    }
}

/// The workflow on the command line: an identification record of the
/// ideal shipped axis (`milc simulate --excite`), `identify --frf`, then
/// `certify --format json`: no band, no filter, the JSON keys of the SPEC.
#[test]
fn cli_identify_frf_then_certify() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::root().join("configs/axis_x_ideal.toml");
    let d = dir.path();
    common::milc_cmd()
        .current_dir(d)
        .args(["simulate", "--config"])
        .arg(&cfg)
        .args([
            "--excite",
            "multisine",
            "--periods",
            "4",
            "--out",
            "rec.csv",
        ])
        .assert()
        .success();
    common::milc_cmd()
        .current_dir(d)
        .args(["identify", "rec.csv", "--frf", "frf.csv", "--config"])
        .arg(&cfg)
        .assert()
        .success();
    // A second run refuses to replace the FRF file.
    common::milc_cmd()
        .current_dir(d)
        .args(["identify", "rec.csv", "--frf", "frf.csv"])
        .assert()
        .code(2);
    let out = common::milc_cmd()
        .current_dir(d)
        .args([
            "certify", "--frf", "frf.csv", "--plot", "cert.svg", "--format", "json", "--config",
        ])
        .arg(&cfg)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    for key in [
        "contraction_max",
        "contraction_max_with_q",
        "diverging_bands_hz",
        "recommended_q_cutoff_hz",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert!(v["contraction_max"].as_f64().unwrap() < 1.0, "{v}");
    assert_eq!(v["diverging_bands_hz"], serde_json::json!([]));
    assert!(v["recommended_q_cutoff_hz"].is_null());
    assert!(v["contraction_max_with_q"].is_null());
    assert!(std::fs::read_to_string(d.join("cert.svg"))
        .unwrap()
        .contains("<svg"));
}

// ---- issue 19, item 5: a certificate that means what it says ----

/// The weighted error map of the iteration as built, formed by the test
/// from the update law itself (not from `certify::iteration_map`): one
/// step of `F = f_base + Q (l + D*)`, `f+ = f + gamma (F - f)` (standard)
/// or `f+ = f + gamma Q D*` (increment) with `D* = L_u f + L_e e - f`,
/// `e = e_d - G f`, applied to the unit vectors with `f_base = e_d = 0`.
fn map_from_the_law(
    h: &nalgebra::DMatrix<Complex<f64>>,
    g: &nalgebra::DMatrix<Complex<f64>>,
    w: &milc::law::Weights,
    qf: &[f64],
    form: milc::law::QForm,
    gamma: f64,
) -> nalgebra::DMatrix<Complex<f64>> {
    use nalgebra::DMatrix;
    let n = h.ncols();
    let c = |v: f64| Complex::new(v, 0.0);
    let d =
        |v: &[f64]| DMatrix::from_fn(v.len(), v.len(), |i, j| c(if i == j { v[i] } else { 0.0 }));
    let (q, r, s) = (d(&w.q), d(&w.r), d(&w.s));
    let x = h.adjoint() * &q * h + &r + &s;
    let xi = x.try_inverse().unwrap();
    let lu = &xi * (h.adjoint() * &q * h + &r);
    let le = &xi * h.adjoint() * &q;
    let qd = d(qf);
    let mut t = DMatrix::zeros(n, n);
    for col in 0..n {
        let mut f = DMatrix::zeros(n, 1);
        f[(col, 0)] = c(1.0);
        let e = -(g * &f);
        let dstar = &lu * &f + &le * &e - &f;
        let next = match form {
            milc::law::QForm::Standard => {
                let big_f = &qd * (&f + &dstar);
                &f + (big_f - &f) * c(gamma)
            }
            milc::law::QForm::Increment => &f + &qd * &dstar * c(gamma),
        };
        t.set_column(col, &next.column(0));
    }
    let sq: Vec<f64> = w.q.iter().map(|v| v.sqrt()).collect();
    let isq: Vec<f64> = w.q.iter().map(|v| 1.0 / v.sqrt()).collect();
    d(&sq) * g * t * g.clone().try_inverse().unwrap() * d(&isq)
}

/// (a) Per line, `rho` and `G_K` of the certificate against an independent
/// route: the map formed from the update law (above), its powers
/// multiplied out one by one and their norms from nalgebra's SVD, its
/// eigenvalues from nalgebra's Schur form. Both forms, a gain 0.6 and 1,
/// on the flexible fixture with a 200 Hz filter (lines every 20 Hz; K =
/// 300). Tolerance: 1e-9 relative for rho and G_K (double-precision
/// products of a few hundred 2x2 matrices; the closed forms lose at most
/// a few ulps per product).
#[test]
fn certify_rho_and_growth_match_naive_powers() {
    use milc::law::QForm;
    let cfg = common::axis_x();
    let f = grid(20.0, 1000.0);
    let fl = flexible_frf(&nominal(&cfg), 0.15, 300.0, 0.03, cfg.ts(), &f);
    let fl = MeasuredFrf::new(
        Frf {
            se: vec![0.0; f.len()],
            ..fl.px
        },
        Frf {
            se: vec![0.0; f.len()],
            ..fl.pz
        },
    );
    let b = cfg.blocks().unwrap();
    let w_rad: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let (cp, cv, gi) = (
        b.cp.freqresp_siso(&w_rad),
        b.cv.freqresp_siso(&w_rad),
        b.gi.freqresp_siso(&w_rad),
    );
    let budget = 300;
    let mut seen_growth = false;
    for form in [QForm::Standard, QForm::Increment] {
        for gamma in [1.0, 0.6] {
            let mut l = cfg.learning.clone();
            l.q_cutoff_hz = Some(milc::law::Weight::Scalar(200.0));
            l.q_form = form;
            l.gain = Some(gamma);
            let cert = certify::certify_with(&cfg, &fl, &l, budget).unwrap();
            let model = milc::law::LearningModel::new(Method::Milc, &b, &l).unwrap();
            let hs = model.h.frequency_response(&w_rad);
            for k in 0..f.len() {
                let g = certify::loop_response(
                    Method::Milc,
                    fl.px.value[k],
                    fl.pz.value[k],
                    cp[k],
                    cv[k],
                    gi[k],
                );
                let qv = certify::q_filter_gain(f[k], 200.0, cfg.ts()).unwrap();
                let m = map_from_the_law(&hs[k], &g, &model.weights, &[qv, qv], form, gamma);
                let rho = m
                    .clone()
                    .schur()
                    .eigenvalues()
                    .unwrap()
                    .iter()
                    .map(|z| z.norm())
                    .fold(0.0, f64::max);
                let mut p = m.clone();
                let mut gk = 0.0f64;
                for _ in 0..budget {
                    gk = gk.max(p.singular_values()[0]);
                    p = &p * &m;
                }
                let line = &cert.lines[k];
                assert!(
                    (line.rho - rho).abs() <= 1e-9 * rho + 1e-12,
                    "{form:?} gain {gamma} at {} Hz: rho {} vs naive {rho}",
                    f[k],
                    line.rho
                );
                // Absolute 1e-12 beside: where Q_f ~ 0 the law's route forms
                // M ~ 1e-7 by cancelling terms of order 1.
                assert!(
                    (line.growth - gk).abs() <= 1e-9 * gk + 1e-12,
                    "{form:?} gain {gamma} at {} Hz: G_K {} vs naive {gk}",
                    f[k],
                    line.growth
                );
                seen_growth |= gk > line.one_step * 1.5;
            }
        }
    }
    // The case is not trivial: somewhere G_K is well above the one-step factor.
    assert!(seen_growth);
}

/// The F(2, m) quantile's closed form against the printed tables
/// (F_{0.95}(2, 6) = 5.14, (2, 10) = 4.10, (2, 20) = 3.49; Abramowitz &
/// Stegun Table 26.9) and its limit ln(1/alpha).
#[test]
fn certify_f_quantile_closed_form() {
    for (m, want) in [(6.0, 5.14), (10.0, 4.10), (20.0, 3.49)] {
        let v = certify::f_quantile_2(m, 0.05);
        assert!((v - want).abs() < 0.006, "F(2, {m}): {v} vs {want}");
    }
    let v = certify::f_quantile_2(1e7, 0.05);
    assert!((v - 20f64.ln()).abs() < 1e-5, "{v}");
}

/// The true FRF of the simulated two-mass axis (no fixture, no delay) from
/// its own state space, discretised by zero-order hold: `P_x = (1 -
/// z^-1)/Ts G_m`, `P_z = G_t / G_m` (a route of its own, not ident's).
fn true_two_mass(p: &TwoMassParams, ts: f64, f: &[f64]) -> (Vec<Complex<f64>>, Vec<Complex<f64>>) {
    use nalgebra::DMatrix;
    let (mm, mt, k, c) = (p.m_motor, p.m_table, p.k_s, p.c_s);
    #[rustfmt::skip]
    let a = DMatrix::from_row_slice(4, 4, &[
        0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, 1.0,
        -k / mm, k / mm, -(p.c_motor + c) / mm, c / mm,
        k / mt, -k / mt, c / mt, -(p.c_table + c) / mt,
    ]);
    let b = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, 1.0 / mm, 0.0]);
    let cm = DMatrix::from_row_slice(2, 4, &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    let sys = milc::lti::StateSpace::new(a, b, cm, DMatrix::zeros(2, 1), None)
        .unwrap()
        .c2d(ts)
        .unwrap();
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let resp = sys.frequency_response(&w);
    let (mut px, mut pz) = (Vec::new(), Vec::new());
    for (r, &wk) in resp.iter().zip(&w) {
        let z = Complex::from_polar(1.0, wk * ts);
        px.push(r[(0, 0)] * (Complex::new(1.0, 0.0) - 1.0 / z) / ts);
        pz.push(r[(1, 0)] / r[(0, 0)]);
    }
    (px, pz)
}

/// An identification record of the shipped axis's simulator with only the
/// mismatch and the measurement noise on (a linear machine, so that it has
/// a true FRF): a 2..1000 Hz multisine, 5 periods of 1 s.
fn noisy_record(cfg: &AxisConfig, seed: u64) -> milc::ident::Record {
    use milc::sim::config::{Encoder, Friction, LeadError, SimulationConfig};
    use milc::sim::excite::{ExcitationKind, ExcitationSpec};
    let sim_cfg = SimulationConfig {
        friction: Friction {
            coulomb_motor: 0.0,
            coulomb_table: 0.0,
            feedforward: 0.0,
            ..Friction::default()
        },
        lead_error: LeadError {
            amplitude: 0.0,
            slope: 0.0,
            ..LeadError::default()
        },
        encoder: Encoder {
            motor: 0.0,
            table: 0.0,
        },
        ..SimulationConfig::default()
    };
    let sim = milc::sim::Simulator::new(cfg, sim_cfg, std::path::Path::new("axis_x.toml")).unwrap();
    let x = ExcitationSpec {
        kind: ExcitationKind::Multisine,
        amplitude: 10.0,
        f_min_hz: 2.0,
        f_max_hz: 1000.0,
        period_s: 1.0,
        periods: 5,
    }
    .generate(cfg.axis.sample_rate_hz)
    .unwrap();
    let z = vec![0.0; x.len()];
    let r = sim.run(&z, &z, Some(&x), seed, &mut |_| {}).unwrap();
    milc::ident::Record {
        ts: cfg.ts(),
        tau: r.tau,
        y_m: r.y_m,
        y_t: r.y_t,
        x: Some(x),
    }
}

/// (b) Over 30 noise seeds, certify's margin (the disc each measured FRF is
/// moved within) holds the true FRF on at least 90 % of the certified lines
/// for both P_x and P_z (it is a 95 % disc per line: with ~600 lines x 30
/// seeds the observed share has a standard deviation of ~0.2 %, so 90 % is
/// far below what a correct disc gives and far above the old margin's
/// P_z share). The F-quantile disc alone (without the floor's widening)
/// must reach 90 % too.
#[test]
fn certify_margin_covers_the_true_frf() {
    let cfg = common::axis_x();
    let truth = milc::sim::config::Mismatch::default().apply(&nominal(&cfg));
    let (mut n, mut in_x, mut in_z, mut f_x, mut f_z, mut old_z) = (0usize, 0, 0, 0, 0, 0);
    for seed in 0..30u64 {
        let rec = noisy_record(&cfg, 1000 + seed);
        let set = milc::ident::frf::estimate(&rec, &Default::default()).unwrap();
        let m = MeasuredFrf::from_record(&rec, &set, None).unwrap();
        assert_eq!(m.blocks, Some(4));
        let cert = certify::certify(&cfg, &m).unwrap();
        let (tx, tz) = true_two_mass(&truth, cfg.ts(), m.freq_hz());
        let fq = certify::f_quantile_2(6.0, 0.05).sqrt();
        for (k, l) in cert.lines.iter().enumerate() {
            if !l.verdict.is_certified() {
                continue;
            }
            n += 1;
            let (dx, dz) = (
                (m.px.value[k] - tx[k]).norm(),
                (m.pz.value[k] - tz[k]).norm(),
            );
            in_x += (dx <= l.px_radius) as usize;
            in_z += (dz <= l.pz_radius) as usize;
            f_x += (dx <= fq * m.px.se[k]) as usize;
            f_z += (dz <= fq * m.pz.se[k]) as usize;
            old_z += (dz <= 2.0 * m.pz.std_rel[k] * m.pz.value[k].norm()) as usize;
        }
    }
    let share = |v: usize| v as f64 / n as f64;
    println!(
        "certified lines {n}: margin P_x {:.4} P_z {:.4}; F disc P_x {:.4} P_z {:.4}; old 2-sigma P_z {:.4}",
        share(in_x),
        share(in_z),
        share(f_x),
        share(f_z),
        share(old_z)
    );
    assert!(n > 30 * 300, "too few certified lines: {n}");
    for (name, v) in [("P_x", in_x), ("P_z", in_z), ("F P_x", f_x), ("F P_z", f_z)] {
        assert!(share(v) >= 0.9, "{name}: {:.4} of {n}", share(v));
    }
}

/// The noise ASD's scaling: a record whose `y_t` carries white noise of
/// standard deviation sigma, every line 1 .. N/2 - 1 excited, N = 1000,
/// 6 periods (5 averaged): the sum of `yt_noise_asd^2 df` over the lines
/// (the integral from 0 to Nyquist, less the DC and Nyquist lines: a share
/// 1 - 2/N) is sigma^2 within 4 standard deviations of the estimate,
/// `1 / sqrt(499 x 4) = 2.2 %` relative (each line's spread has 2 (P - 1)
/// degrees of freedom). `y_m` carries none: its ASD is zero to rounding.
#[test]
fn frf_file_noise_asd_integrates_to_the_variance() {
    use rand::{Rng, SeedableRng};
    let (n, periods, ts) = (1000usize, 6usize, 2.5e-4);
    let sigma = 3e-4;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let phases: Vec<f64> = (0..n / 2)
        .map(|_| rng.random::<f64>() * 2.0 * std::f64::consts::PI)
        .collect();
    let one: Vec<f64> = (0..n)
        .map(|t| {
            (1..n / 2)
                .map(|k| (2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64 + phases[k]).cos())
                .sum::<f64>()
                * 0.05
        })
        .collect();
    let x: Vec<f64> = (0..n * periods).map(|t| one[t % n]).collect();
    let y_m: Vec<f64> = x.iter().map(|v| 1e-3 * v).collect();
    let mut gauss = || {
        // Box-Muller.
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let y_t: Vec<f64> = y_m.iter().map(|v| 0.5 * v + sigma * gauss()).collect();
    let rec = milc::ident::Record {
        ts,
        tau: x.clone(),
        y_m,
        y_t,
        x: Some(x),
    };
    let opts = milc::ident::FrfOptions {
        period: Some(n),
        ..Default::default()
    };
    let set = milc::ident::frf::estimate(&rec, &opts).unwrap();
    assert_eq!(set.px.len(), n / 2 - 1, "every line excited");
    let m = MeasuredFrf::from_record(&rec, &set, None).unwrap();
    let df = 1.0 / (n as f64 * ts);
    let asd = m.yt_noise_asd.as_ref().unwrap();
    let var: f64 = asd.iter().map(|a| a * a * df).sum();
    let want = sigma * sigma * (1.0 - 2.0 / n as f64);
    let sd = 1.0 / ((n as f64 / 2.0 - 1.0) * (periods as f64 - 2.0)).sqrt();
    assert!(
        (var / want - 1.0).abs() < 4.0 * sd,
        "integral {var:e} vs sigma^2 {want:e} (tolerance {:.3})",
        4.0 * sd
    );
    let ym = m.ym_noise_asd.as_ref().unwrap();
    assert!(ym.iter().all(|a| *a < 1e-12 * sigma), "{:?}", &ym[..3]);
    // Through the file and back, bit-equal (ryu).
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("frf.csv");
    std::fs::write(&p, milc::ident::frf_file::frf_csv(&m)).unwrap();
    let back = milc::ident::frf_file::read_frf_csv(&p).unwrap();
    assert_eq!(back.yt_noise_asd.as_ref(), Some(asd));
    assert_eq!(back.blocks, Some(periods - 1));
    assert_eq!(back.pz.se, m.pz.se);
}

/// Record -> identify --frf -> certify --format json on the command line.
fn cli_certify(
    config: &std::path::Path,
    periods: &str,
    configs: &[(&str, String)],
) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    common::milc_cmd()
        .current_dir(d)
        .args(["simulate", "--config"])
        .arg(config)
        .args([
            "--excite",
            "multisine",
            "--periods",
            periods,
            "--out",
            "rec.csv",
        ])
        .assert()
        .success();
    common::milc_cmd()
        .current_dir(d)
        .args(["identify", "rec.csv", "--frf", "frf.csv", "--config"])
        .arg(config)
        .assert()
        .success();
    let base = std::fs::read_to_string(config).unwrap();
    configs
        .iter()
        .map(|(extra, trials)| {
            let text = base.replacen("\n[learning]\n", &format!("\n[learning]\n{extra}\n"), 1);
            std::fs::write(d.join("axis.toml"), text).unwrap();
            let out = common::milc_cmd()
                .current_dir(d)
                .args([
                    "certify",
                    "--frf",
                    "frf.csv",
                    "--format",
                    "json",
                    "--config",
                    "axis.toml",
                    "--trials",
                ])
                .arg(trials)
                .assert()
                .success()
                .get_output()
                .stdout
                .clone();
            serde_json::from_slice(&out).unwrap()
        })
        .collect()
}

/// (c), (e) The shipped axis (its default realism: quantised encoders,
/// noise, friction, mismatch) on a full 2..1000 Hz multisine: no line is
/// called diverging (rho < 1 on every certified line), the table's lines
/// at the 0.25 um scale's floor are uncertified, not diverging, and the
/// band above the top line is named; the JSON carries per line rho,
/// growth, verdict and the trial budget.
#[test]
fn certify_shipped_axis_full_multisine_no_divergence() {
    let cfg = common::root().join("configs/axis_x.toml");
    let v = &cli_certify(&cfg, "5", &[("", "1000".into()), ("", "50".into())]);
    let c = &v[0];
    assert_eq!(
        c["diverging_bands_hz"],
        serde_json::json!([]),
        "{}",
        c["diverging_bands_hz"]
    );
    assert_eq!(c["trial_budget"], 1000);
    assert_eq!(v[1]["trial_budget"], 50);
    let lines = c["lines"].as_array().unwrap();
    let mut floor_hi = 0;
    for l in lines {
        for key in ["rho", "growth", "verdict", "growth_worst", "px_radius"] {
            assert!(l.get(key).is_some(), "missing {key}: {l}");
        }
        let verdict = l["verdict"].as_str().unwrap();
        assert_ne!(verdict, "diverging", "{l}");
        if verdict != "uncertified_floor" && verdict != "uncertified_noisy" {
            assert!(l["rho"].as_f64().unwrap() < 1.0, "{l}");
        }
        if l["f_hz"].as_f64().unwrap() > 700.0 && verdict == "uncertified_floor" {
            floor_hi += 1;
        }
    }
    // Above 700 Hz |P_z| ~ 0.01: the table moves less than the scale resolves.
    assert!(
        floor_hi > 250,
        "only {floor_hi} lines above 700 Hz at the floor"
    );
    let unc = c["summary"]["uncertified_bands"].as_array().unwrap();
    let last = unc.last().unwrap();
    assert_eq!(last["reason"], "not_measured");
    assert_eq!(last["hi_hz"].as_f64().unwrap(), 2000.0);
}

/// (d) The flexible axis (fixture mode near 315-330 Hz, one-sample delay)
/// with a 200 Hz filter: on the increment the filtered lines near the mode
/// keep a spectral radius above 1 (`|1 - Q_f (1 - lambda)|` with
/// `Re lambda > 1`): diverging there; in the standard form (`Q_f T_f`, `Q_f < 1`)
/// the same cutoff leaves rho < 1 on every line: nothing diverges.
#[test]
fn certify_flexible_axis_increment_diverges_standard_does_not() {
    let cfg = common::root().join("configs/axis_x_flexible.toml");
    let v = cli_certify(
        &cfg,
        "6",
        &[
            ("q_cutoff_hz = 200\nq_form = \"increment\"", "1000".into()),
            ("q_cutoff_hz = 200\nq_form = \"standard\"", "1000".into()),
        ],
    );
    let lines = |c: &serde_json::Value| c["lines"].as_array().unwrap().clone();
    let near = |l: &serde_json::Value| (305.0..=325.0).contains(&l["f_hz"].as_f64().unwrap());
    let inc = lines(&v[0]);
    let div: Vec<&serde_json::Value> = inc
        .iter()
        .filter(|l| near(l) && l["verdict"] == "diverging")
        .collect();
    assert!(
        div.len() >= 5,
        "increment: {} diverging lines near 315 Hz",
        div.len()
    );
    assert!(div.iter().all(|l| l["rho"].as_f64().unwrap() > 1.0));
    assert!(v[0]["diverging_bands_hz"]
        .as_array()
        .unwrap()
        .iter()
        .any(|b| b[0].as_f64().unwrap() <= 315.0 && b[1].as_f64().unwrap() >= 315.0));
    assert_eq!(v[0]["summary"]["certified"], false);
    let std_lines = lines(&v[1]);
    assert_eq!(v[1]["diverging_bands_hz"], serde_json::json!([]));
    for l in std_lines
        .iter()
        .filter(|l| !l["verdict"].as_str().unwrap().starts_with("uncertified"))
    {
        assert!(l["rho"].as_f64().unwrap() < 1.0, "standard: {l}");
    }
}

/// An FRF file of the old 9 columns is read and certified; the margin
/// falls back to the coherence formula's std, and the output says so.
#[test]
fn certify_reads_an_old_frf_file() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::axis_x();
    let f = grid(4.0, 400.0);
    let m = two_mass_frf(&nominal(&cfg), cfg.ts(), &f, 0.01);
    let mut text =
        String::from("f_hz,px_re,px_im,px_coherence,px_std,pz_re,pz_im,pz_coherence,pz_std\n");
    for (k, fk) in f.iter().enumerate() {
        let (a, b) = (m.px.value[k], m.pz.value[k]);
        text += &format!(
            "{},{},{},0.99,{},{},{},0.99,{}\n",
            fk,
            a.re,
            a.im,
            0.01 * a.norm(),
            b.re,
            b.im,
            0.01 * b.norm()
        );
    }
    let p = dir.path().join("old.csv");
    std::fs::write(&p, text).unwrap();
    let back = milc::ident::frf_file::read_frf_csv(&p).unwrap();
    assert!(back.blocks.is_none() && back.yt_noise_asd.is_none() && !back.has_complex_std());
    let cert = certify::certify(&cfg, &back).unwrap();
    assert_eq!(cert.margin, certify::MarginKind::CoherenceStd);
    assert!(
        cert.warnings.iter().any(|w| w.contains("px_se")),
        "{:?}",
        cert.warnings
    );
    assert!(
        cert.warnings.iter().any(|w| w.contains("encoder levels")),
        "{:?}",
        cert.warnings
    );
}
