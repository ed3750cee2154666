//! `milc certify` and the FRF file (issue 10, items 3-4).

use milc::certify;
use milc::config::AxisConfig;
use milc::ident::frf::Frf;
use milc::ident::frf_file::MeasuredFrf;
use milc::ilc::Method;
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
        let model = milc::ilc::LearningModel::new(m, &b, &cfg.learning).unwrap();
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
            let h = milc::ilc::model::dilc_model(&b).unwrap();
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
    use milc::ilc::{Solver, Weights};
    let cfg = common::axis_x();
    let ts = cfg.ts();
    let mut p = nominal(&cfg);
    p.k_s *= 0.95;
    let b_model = cfg.blocks().unwrap();
    let (px, pz) = p.discrete_blocks(ts).unwrap();
    let b_true = milc::plant::Blocks::new(ts, px, pz, &cfg.controller).unwrap();
    let h = milc::ilc::model::milc_model(&b_model).unwrap();
    let g = milc::ilc::model::milc_model(&b_true).unwrap();
    let w = Weights::for_method(Method::Milc, &cfg.learning);
    let n = 8000;
    let solver = Solver::new(milc::ilc::SolverKind::Riccati, &h, &w, n).unwrap();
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
