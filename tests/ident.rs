//! Issue 4, `milc identify`: the FRF estimator on systems with known
//! responses (open and closed loop, with and without noise), the two-mass
//! fit on simulated closed-loop records of three axes, the real bench
//! record, and the command line.

use std::path::Path;

use nalgebra::{Complex, DMatrix};

use milc::config::AxisConfig;
use milc::ident::{self, fit, frf, FrfOptions, IdentOptions, ModelKind, Record};
use milc::lti::{StateSpace, TransferFunction};
use milc::plant::{ControllerSection, PlantConfig, TwoMassParams};

use crate::common::{self, Imperfections};

const TWO_PI: f64 = 2.0 * std::f64::consts::PI;

/// A lightly damped second-order system `K wn^2 / (s^2 + 2 z wn s + wn^2)`
/// discretised by ZOH: strictly proper, so it closes a loop without an
/// algebraic loop.
fn resonant(k: f64, f_hz: f64, zeta: f64, ts: f64) -> StateSpace {
    let wn = TWO_PI * f_hz;
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -wn * wn, -2.0 * zeta * wn]);
    let b = DMatrix::from_column_slice(2, 1, &[0.0, k * wn * wn]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    StateSpace::new(a, b, c, DMatrix::zeros(1, 1), None)
        .unwrap()
        .c2d(ts)
        .unwrap()
}

/// A biproper discrete `P_z`-like block with unit DC gain, poles `0.9 e^{+-j0.4}`.
fn pz_like(ts: f64) -> TransferFunction {
    let den = vec![1.0, -2.0 * 0.9 * 0.4f64.cos(), 0.81];
    let dc: f64 = den.iter().sum();
    TransferFunction::new(vec![0.3, 0.2, dc - 0.5], den, Some(ts)).unwrap()
}

/// `y_m` whose backward difference is `v` exactly: `y_m[k] = y_m[k-1] + Ts v[k]`.
fn integrate(v: &[f64], ts: f64, offset: f64) -> Vec<f64> {
    let mut y = Vec::with_capacity(v.len());
    let mut acc = offset;
    for (k, &vk) in v.iter().enumerate() {
        if k > 0 {
            acc += ts * vk;
        }
        y.push(acc);
    }
    y
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

/// Relative errors `|est - truth| / |truth|` per line.
fn rel_errors(est: &[Complex<f64>], truth: &[Complex<f64>]) -> Vec<f64> {
    est.iter()
        .zip(truth)
        .map(|(e, t)| (e - t).norm() / t.norm())
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    common::rms(v)
}

/// An open-loop record of the known `G` (tau -> v) and `H` (y_m -> y_t)
/// under a periodic multisine; noise on the measured tau and positions.
fn known_open_loop(noise: f64, seed: u64) -> (Record, StateSpace, TransferFunction) {
    let ts = 1e-3;
    // Transient left after the first period: e^{-z wn T} = e^{-30}.
    let g = resonant(2.0, 60.0, 0.08, ts);
    let h = pz_like(ts);
    let x = common::multisine(1000, 9, 2..=300, 1.0);
    let v = common::siso_response(&g, &x);
    // A drifting, offset encoder: milc must remove both.
    let drift: Vec<f64> = (0..x.len()).map(|k| 3e-3 + 1e-8 * k as f64).collect();
    let y_m = integrate(&v, ts, 0.0);
    let y_t = common::siso_response(&h.to_ss().unwrap(), &y_m);
    let rec = Record {
        ts,
        tau: add(&x, &common::white_noise(x.len(), 0.05 * noise, seed)),
        y_m: add(
            &add(&y_m, &drift),
            &common::white_noise(x.len(), 1e-6 * noise, seed + 1),
        ),
        y_t: add(
            &add(&y_t, &drift),
            &common::white_noise(x.len(), 1e-6 * noise, seed + 2),
        ),
        x: Some(x),
    };
    (rec, g, h)
}

#[test]
fn frf_open_loop_noise_free_is_exact() {
    let (rec, g, h) = known_open_loop(0.0, 1);
    let set = frf::estimate(&rec, &FrfOptions::default()).unwrap();
    // Period detected from x, first period dropped.
    assert_eq!(
        set.averaging,
        frf::Averaging::Periodic {
            period: 1000,
            blocks: 8
        }
    );
    assert_eq!(set.px.len(), 299, "lines 2..=300 Hz are the excited ones");
    let w = set.px.omega_rad_s();
    let gx = g.freqresp_siso(&w);
    let hz: Vec<Complex<f64>> = w
        .iter()
        .map(|&om| h.eval(Complex::from_polar(1.0, om * rec.ts)))
        .collect();
    let ex = rel_errors(&set.px.value, &gx);
    let ez = rel_errors(&set.pz.value, &hz);
    let (mx, mz) = (
        ex.iter().cloned().fold(0.0, f64::max),
        ez.iter().cloned().fold(0.0, f64::max),
    );
    // Steady state after the first period (transient e^{-z wn T} ~ e^{-15}):
    // only rounding remains.
    assert!(mx < 1e-7, "P_x max relative error {mx:e}");
    assert!(mz < 1e-7, "P_z max relative error {mz:e}");
    assert!(set.px.coherence.iter().all(|&c| c > 1.0 - 1e-9));
}

#[test]
fn frf_open_loop_with_noise_within_its_own_error_bars() {
    let (rec, g, h) = known_open_loop(1.0, 7);
    let set = frf::estimate(&rec, &FrfOptions::default()).unwrap();
    let w = set.px.omega_rad_s();
    let gx = g.freqresp_siso(&w);
    let hz: Vec<Complex<f64>> = w
        .iter()
        .map(|&om| h.eval(Complex::from_polar(1.0, om * rec.ts)))
        .collect();
    let ex = rel_errors(&set.px.value, &gx);
    let ez = rel_errors(&set.pz.value, &hz);
    eprintln!(
        "open loop noisy: P_x rms {:.4} P_z rms {:.4}",
        rms(&ex),
        rms(&ez)
    );
    // tau's noise (0.05 against 0.082 per line, over 1000-sample periods)
    // leaves about 1.5 % per line after 8 periods; positions are clean.
    assert!(rms(&ex) < 0.05, "P_x RMS relative error {}", rms(&ex));
    assert!(rms(&ez) < 0.05, "P_z RMS relative error {}", rms(&ez));
    // The reported standard deviations are honest: the normalised errors
    // have an RMS of order 1 (not 0.1, not 10).
    let zx: Vec<f64> = ex.iter().zip(&set.px.std_rel).map(|(e, s)| e / s).collect();
    let r = rms(&zx);
    assert!((0.3..3.0).contains(&r), "normalised P_x error RMS {r}");
    // And the coherence saw the noise.
    assert!(set.px.coherence.iter().any(|&c| c < 0.999));
}

/// A closed velocity loop around the known `G`: `tau = x + C_v(-v)`, a
/// white force disturbance `d` at the plant input (non-periodic: what the
/// direct estimate cannot tell from the excitation).
fn known_closed_loop(d_sd: f64, seed: u64) -> (Record, StateSpace) {
    let ts = 1e-3;
    let g = resonant(2.0, 60.0, 0.3, ts);
    // PI: c[k] = kp e + ki Ts sum e; loop gain |C G| of 0.4 .. 0.7 over the band.
    let (kp, ki) = (0.2, 5.0);
    let cv = StateSpace::new(
        DMatrix::from_element(1, 1, 1.0),
        DMatrix::from_element(1, 1, ts),
        DMatrix::from_element(1, 1, ki),
        DMatrix::from_element(1, 1, kp + ki * ts),
        Some(ts),
    )
    .unwrap();
    let lp = cv
        .series(&g)
        .unwrap()
        .feedback(&StateSpace::scalar(1.0, Some(ts)), -1.0)
        .unwrap();
    assert!(lp.is_stable(), "the test loop must be stable");
    // 2 Hz lines from 4 to 200 Hz, 1 + 100 periods: the disturbance's power
    // per line rivals the excitation's (rho = 1 for d_sd = 1.6), so the
    // instrument estimate needs many periods to be precise (its variance
    // falls as 1/B, while the direct estimate's bias does not fall at all).
    let x = common::multisine(500, 101, 2..=100, 1.0);
    let d = common::white_noise(x.len(), d_sd, seed);
    let mut s = nalgebra::DVector::<f64>::zeros(2);
    let (mut tau, mut v) = (Vec::new(), Vec::new());
    let mut integ = 0.0;
    for k in 0..x.len() {
        let vk = (&g.c * &s)[0];
        let e = -vk;
        integ += ts * e;
        let u = x[k] + kp * e + ki * integ;
        tau.push(u);
        v.push(vk);
        s = &g.a * &s + &g.b * (u + d[k]);
    }
    let y_m = integrate(&v, ts, 0.5);
    let rec = Record {
        ts,
        tau,
        y_t: y_m.clone(),
        y_m,
        x: Some(x),
    };
    (rec, g)
}

#[test]
fn frf_closed_loop_instrument_unbiased_direct_biased() {
    let (rec, g) = known_closed_loop(1.6, 11);
    let inst = frf::estimate(&rec, &FrfOptions::default()).unwrap();
    let direct = frf::estimate(
        &rec,
        &FrfOptions {
            direct: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(inst.reference, frf::Reference::Excitation);
    assert_eq!(direct.reference, frf::Reference::Input);
    let w = inst.px.omega_rad_s();
    let gx = g.freqresp_siso(&w);
    let ei = rel_errors(&inst.px.value, &gx);
    let ed = rel_errors(
        &direct.px.value[..],
        &g.freqresp_siso(&direct.px.omega_rad_s()),
    );
    // Bias: the mean of the estimate's error (systematic), over the lowest
    // 50 lines where the loop gain is high.
    let bias = |set: &frf::FrfSet| -> f64 {
        let w = set.px.omega_rad_s();
        let t = g.freqresp_siso(&w);
        let m: Complex<f64> = set.px.value[..50]
            .iter()
            .zip(&t[..50])
            .map(|(e, t)| e / t - 1.0)
            .sum::<Complex<f64>>()
            / 50.0;
        m.norm()
    };
    let (bi, bd) = (bias(&inst), bias(&direct));
    eprintln!(
        "closed loop: instrument rms {:.4} bias {:.4}; direct rms {:.4} bias {:.4}",
        rms(&ei),
        bi,
        rms(&ed),
        bd
    );
    // Per line ~ sqrt((1 + |CG|^2) / (2 B)) ~ 0.08 expected.
    assert!(
        rms(&ei) < 0.15,
        "instrument RMS relative error {}",
        rms(&ei)
    );
    assert!(bi < 0.04, "instrument bias {bi}");
    // The direct estimate is pulled towards -1/C, by (1 - conj(CG) rho) / (1 + |CG|^2 rho):
    // about 36 % off here; at least 25 % asserted.
    assert!(
        bd > 0.25,
        "direct estimate bias only {bd}: the test would not tell the methods apart"
    );
    // Without the disturbance both agree (the bias is the feedback of noise).
    let (rec0, _) = known_closed_loop(0.0, 11);
    let d0 = frf::estimate(
        &rec0,
        &FrfOptions {
            direct: true,
            ..Default::default()
        },
    )
    .unwrap();
    let e0 = rel_errors(&d0.px.value, &g.freqresp_siso(&d0.px.omega_rad_s()));
    assert!(
        rms(&e0) < 1e-6,
        "noise-free direct estimate error {}",
        rms(&e0)
    );
}

#[test]
fn frf_direct_without_x_detects_the_period_from_tau() {
    // No `x` column: the period comes from tau, the estimate is the direct
    // one (exact in open loop without noise).
    let (mut rec, g, _) = known_open_loop(0.0, 1);
    rec.x = None;
    let set = frf::estimate(&rec, &FrfOptions::default()).unwrap();
    assert_eq!(set.reference, frf::Reference::Input);
    assert_eq!(
        set.averaging,
        frf::Averaging::Periodic {
            period: 1000,
            blocks: 8
        }
    );
    let e = rel_errors(&set.px.value, &g.freqresp_siso(&set.px.omega_rad_s()));
    assert!(e.iter().cloned().fold(0.0, f64::max) < 1e-7);
    // A period too short, or leaving fewer than two periods, is a usage error.
    for p in [4, 5000] {
        let r = frf::estimate(
            &rec,
            &FrfOptions {
                period: Some(p),
                ..Default::default()
            },
        );
        assert!(
            matches!(r, Err(milc::Error::Usage(_))),
            "--period {p}: {r:?}"
        );
    }
}

#[test]
fn frf_welch_on_random_excitation() {
    // Non-periodic, strongly coloured excitation (a first-order low-pass of
    // white noise, correlation 0.92 at a lag of 8 samples): no period is
    // detected, Welch with Hann windows.
    let ts = 1e-3;
    let g = resonant(2.0, 60.0, 0.2, ts);
    let mut x = common::white_noise(64_000, 1.0, 5);
    for k in 1..x.len() {
        x[k] += 0.99 * x[k - 1];
    }
    let v = common::siso_response(&g, &x);
    let y_m = integrate(&v, ts, 0.0);
    let rec = Record {
        ts,
        tau: x.clone(),
        y_t: y_m.clone(),
        y_m,
        x: Some(x),
    };
    let set = frf::estimate(&rec, &FrfOptions::default()).unwrap();
    assert!(
        matches!(set.averaging, frf::Averaging::Welch { .. }),
        "{:?}",
        set.averaging
    );
    let w = set.px.omega_rad_s();
    let e = rel_errors(&set.px.value, &g.freqresp_siso(&w));
    eprintln!("welch: rms {:.4}", rms(&e));
    // Hann leakage at a mode with z = 0.2 over a 8192-sample segment is small,
    // the variance after ~15 segments a few %.
    assert!(rms(&e) < 0.05, "Welch RMS relative error {}", rms(&e));
}

// ---------------------------------------------------------------------------
// Two-mass axes in closed loop
// ---------------------------------------------------------------------------

/// The shipped axis and two other two-mass axes (different mass ratio,
/// stiffness and damping), each with a stable cascaded loop.
fn axes() -> Vec<(&'static str, TwoMassParams, ControllerSection)> {
    let x = common::axis_x();
    let PlantConfig::TwoMass(px) = x.plant else {
        panic!("configs/axis_x.toml: two-mass plant expected")
    };
    vec![
        ("axis_x", px, x.controller.clone()),
        (
            "heavy table",
            TwoMassParams {
                m_motor: 2.0e-4,
                m_table: 6.0e-4,
                k_s: 80.0,
                c_s: 6.0e-3,
                c_motor: 3.0e-4,
                c_table: 5.0e-4,
                delay_samples: 0,
            },
            ControllerSection {
                kpp: 150.0,
                kvp: 0.6,
                kvi: 20.0,
            },
        ),
        (
            "stiff light",
            TwoMassParams {
                m_motor: 5.0e-5,
                m_table: 1.0e-4,
                k_s: 90.0,
                c_s: 2.0e-3,
                c_motor: 1.0e-4,
                c_table: 1.0e-4,
                delay_samples: 0,
            },
            ControllerSection {
                kpp: 200.0,
                kvp: 0.12,
                kvi: 5.0,
            },
        ),
    ]
}

fn noisy() -> Imperfections {
    Imperfections {
        q_m: 1e-5,
        q_t: 5e-6,
        n_m: 2e-6,
        n_t: 2e-6,
        d: 0.05,
        seed: 42,
    }
}

fn axis_record(p: &TwoMassParams, ctl: &ControllerSection, imp: Imperfections) -> Record {
    let ts = 1.0 / 4000.0;
    // 1 Hz lines from 2 to 600 Hz, 1 + 8 periods of 1 s.
    let x = common::multisine(4000, 9, 2..=600, 1.0);
    common::two_mass_closed_loop_record(p, ctl, ts, &x, imp)
}

#[test]
fn two_mass_closed_loop_three_axes() {
    for (name, truth, ctl) in axes() {
        // The loop is stable (else the record would be meaningless).
        let blocks = milc::plant::Blocks::new(
            2.5e-4,
            truth.discrete_blocks(2.5e-4).unwrap().0,
            truth.discrete_blocks(2.5e-4).unwrap().1,
            &ctl,
        )
        .unwrap();
        assert!(
            blocks.position_loop().unwrap().is_stable(),
            "{name}: unstable loop"
        );
        let rec = axis_record(&truth, &ctl, noisy());
        let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
        let PlantConfig::TwoMass(p) = id.plant else {
            panic!()
        };
        // Truth from the continuous eq. (10) model's eigenvalues and the
        // closed-form table mode.
        let ev = truth.continuous().a.complex_eigenvalues();
        let lr = ev.iter().find(|l| l.im > 0.0).unwrap();
        let (fr, zr) = (lr.norm() / TWO_PI, -lr.re / lr.norm());
        let wa = (truth.k_s / truth.m_table).sqrt();
        let fa = wa / TWO_PI;
        let za = (truth.c_table + truth.c_s) / (2.0 * (truth.k_s * truth.m_table).sqrt());
        let m = &id.modes;
        let (fr_i, zr_i) = (m.px_resonances[0].freq_hz, m.px_resonances[0].damping);
        let (fa_i, za_i) = (
            m.px_antiresonances[0].freq_hz,
            m.px_antiresonances[0].damping,
        );
        let ratio = (p.k_s / p.m_table) / (truth.k_s / truth.m_table);
        eprintln!(
            "{name}: fr {fr_i:.3}/{fr:.3} zr {zr_i:.4}/{zr:.4} fa {fa_i:.3}/{fa:.3} za {za_i:.4}/{za:.4} ks/mT ratio {ratio:.4} \
             err px {:.3} pz {:.3}",
            id.px_error.rel_rms_coh, id.pz_error.rel_rms_coh
        );
        assert!(
            (fr_i / fr - 1.0).abs() < 0.01,
            "{name}: resonance {fr_i} vs {fr}"
        );
        assert!(
            (fa_i / fa - 1.0).abs() < 0.01,
            "{name}: antiresonance {fa_i} vs {fa}"
        );
        assert!(
            (zr_i / zr - 1.0).abs() < 0.2,
            "{name}: resonance damping {zr_i} vs {zr}"
        );
        assert!(
            (za_i / za - 1.0).abs() < 0.2,
            "{name}: antiresonance damping {za_i} vs {za}"
        );
        assert!((ratio - 1.0).abs() < 0.03, "{name}: k_s/m_T off by {ratio}");
        // P_z's mode is the table mode (same as the antiresonance).
        assert!((m.pz_resonances[0].freq_hz / fa - 1.0).abs() < 0.01);
    }
}

#[test]
fn two_mass_noise_free_recovers_parameters() {
    // Without noise the fit must land on the truth (all six parameters),
    // which checks that the model is evaluated exactly as milc models it.
    let (_, truth, ctl) = axes().remove(0);
    let rec = axis_record(&truth, &ctl, Imperfections::NONE);
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    let PlantConfig::TwoMass(p) = id.plant else {
        panic!()
    };
    let pairs = [
        ("m_motor", p.m_motor, truth.m_motor),
        ("m_table", p.m_table, truth.m_table),
        ("k_s", p.k_s, truth.k_s),
        ("c_s", p.c_s, truth.c_s),
        ("c_motor", p.c_motor, truth.c_motor),
        ("c_table", p.c_table, truth.c_table),
    ];
    for (n, a, b) in pairs {
        assert!((a / b - 1.0).abs() < 1e-3, "{n}: {a} vs {b}");
    }
    assert!(
        id.px_error.rel_rms < 1e-4 && id.pz_error.rel_rms < 1e-4,
        "{:?} {:?}",
        id.px_error,
        id.pz_error
    );
    assert!(id.warnings.is_empty(), "{:?}", id.warnings);
}

#[test]
fn tf_fit_reproduces_two_mass_frfs() {
    // --model tf on a noise-free record: transfer functions of the two-mass
    // orders (P_x 3/4, P_z 3/3) reproduce the measured FRFs and find the modes.
    let (_, truth, ctl) = axes().remove(0);
    let rec = axis_record(&truth, &ctl, Imperfections::NONE);
    let opts = IdentOptions {
        model: ModelKind::TransferFunctions {
            px: (3, 4),
            pz: (3, 3),
        },
        ..Default::default()
    };
    let id = ident::identify(&rec, &opts).unwrap();
    eprintln!("tf fit: {:?} {:?} {:?}", id.px_error, id.pz_error, id.modes);
    assert!(id.px_error.rel_rms < 0.01, "{:?}", id.px_error);
    assert!(id.pz_error.rel_rms < 0.01, "{:?}", id.pz_error);
    let tm = fit::two_mass_modes(&truth);
    assert!((id.modes.px_resonances[0].freq_hz / tm.px_resonances[0].freq_hz - 1.0).abs() < 0.01);
    assert!(
        (id.modes.px_antiresonances[0].freq_hz / tm.px_antiresonances[0].freq_hz - 1.0).abs()
            < 0.01
    );
}

// ---------------------------------------------------------------------------
// The real bench record
// ---------------------------------------------------------------------------

fn real_record_path() -> std::path::PathBuf {
    common::data_dir().join("twomass_multisine_a.csv")
}

/// `|P_x(f)|` on the excited lines computed the plain way: a direct DFT of
/// each period after the first, averaged, `V / X` over `U / X`.
fn naive_px_mag(rec: &Record, period: usize, lines: &[usize]) -> Vec<f64> {
    let n_per = rec.len() / period;
    let v: Vec<f64> = (0..rec.len())
        .map(|k| {
            if k == 0 {
                0.0
            } else {
                (rec.y_m[k] - rec.y_m[k - 1]) / rec.ts
            }
        })
        .collect();
    let x = rec.x.as_ref().unwrap();
    lines
        .iter()
        .map(|&l| {
            let dft = |s: &[f64]| -> Complex<f64> {
                (period..n_per * period)
                    .map(|k| {
                        s[k] * Complex::from_polar(
                            1.0,
                            -TWO_PI * (l * (k % period)) as f64 / period as f64,
                        )
                    })
                    .sum()
            };
            let (xv, xu, xx) = (dft(&v), dft(&rec.tau), dft(x));
            ((xv / xx) / (xu / xx)).norm()
        })
        .collect()
}

#[test]
fn real_record_finds_both_modes() {
    let path = real_record_path();
    let rec = Record::load(&path).unwrap();
    assert!((rec.ts - 4e-4).abs() < 1e-12);
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    assert_eq!(
        id.frfs.averaging,
        frf::Averaging::Periodic {
            period: 2500,
            blocks: 19
        }
    );
    assert_eq!(id.frfs.px.len(), 240, "every 1 Hz line from 11 to 250 Hz");
    let m = &id.modes;
    assert_eq!(m.px_resonances.len(), 1);
    assert_eq!(m.px_antiresonances.len(), 1);
    let (fa, fr) = (m.px_antiresonances[0].freq_hz, m.px_resonances[0].freq_hz);
    // The independent route: the lines where |P_x| f is smallest (below the
    // resonance) and largest, from a plain DFT.
    let lines: Vec<usize> = (11..=250).collect();
    let mag = naive_px_mag(&rec, 2500, &lines);
    let g: Vec<f64> = mag.iter().zip(&lines).map(|(m, &l)| m * l as f64).collect();
    let ir = (0..g.len()).max_by(|&a, &b| g[a].total_cmp(&g[b])).unwrap();
    let ia = (0..ir).min_by(|&a, &b| g[a].total_cmp(&g[b])).unwrap();
    let (la, lr) = (lines[ia] as f64, lines[ir] as f64);
    eprintln!(
        "real: fa {fa:.3} (line {la}) fr {fr:.3} (line {lr}) modes {m:?} errors {:?} {:?}",
        id.px_error, id.pz_error
    );
    // Within one line spacing (1 Hz) of the measured extremes.
    assert!(
        (fa - la).abs() <= 1.0,
        "antiresonance {fa} Hz vs measured minimum at {la} Hz"
    );
    assert!(
        (fr - lr).abs() <= 1.0,
        "resonance {fr} Hz vs measured maximum at {lr} Hz"
    );
    for md in [m.px_resonances[0], m.px_antiresonances[0]] {
        assert!((0.005..0.1).contains(&md.damping), "damping {md:?}");
    }
    // Fit and measurement agree through both modes: within +-10 Hz of each
    // mode, magnitude within 3.5 dB at every line, median phase error
    // below 10 deg, RMS relative error below 25 %.
    let w = id.frfs.px.omega_rad_s();
    let (mx, _) = ident::plant_frf(&id.plant, rec.ts, &w).unwrap();
    let mut worst: f64 = 0.0;
    let mut errs = Vec::new();
    for (k, f) in id.frfs.px.freq_hz.iter().enumerate() {
        if (f - fa).abs() <= 10.0 || (f - fr).abs() <= 10.0 {
            let e = (id.frfs.px.value[k] - mx[k]).norm() / mx[k].norm();
            worst = worst.max(e);
            errs.push(e);
        }
    }
    let (mut db_max, mut ph) = (0.0f64, Vec::new());
    for (k, f) in id.frfs.px.freq_hz.iter().enumerate() {
        if (f - fa).abs() <= 10.0 || (f - fr).abs() <= 10.0 {
            let l = (id.frfs.px.value[k] / mx[k]).ln();
            db_max = db_max.max((20.0 / std::f64::consts::LN_10 * l.re).abs());
            ph.push(l.im.to_degrees().abs());
        }
    }
    ph.sort_by(|a, b| a.total_cmp(b));
    let ph_med = ph[ph.len() / 2];
    eprintln!("real: around the modes worst {worst:.3} rms {:.3}, max {db_max:.2} dB, median {ph_med:.1} deg", rms(&errs));
    // The bench is not exactly two-mass and its antiresonance is sharper
    // than a line spacing: the worst single line there is ~2.7 dB off.
    assert!(db_max < 3.5, "magnitude near the modes off by {db_max} dB");
    assert!(
        ph_med < 10.0,
        "median phase error near the modes {ph_med} deg"
    );
    assert!(rms(&errs) < 0.25, "RMS near the modes {}", rms(&errs));
    assert!(id.px_error.rel_rms_coh < 0.2, "{:?}", id.px_error);
}

// ---------------------------------------------------------------------------
// Command line
// ---------------------------------------------------------------------------

fn milc_cmd() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("milc").unwrap()
}

#[test]
fn cli_identify_real_record_json_and_plant_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plant.toml");
    let svg = dir.path().join("bode.svg");
    let assert = milc_cmd()
        .arg("identify")
        .arg(real_record_path())
        .args(["--format", "json", "--out"])
        .arg(&out)
        .arg("--plot")
        .arg(&svg)
        .assert()
        .success();
    let v: serde_json::Value = serde_json::from_slice(&assert.get_output().stdout).unwrap();
    let fr = v["px"]["resonances_hz"][0].as_f64().unwrap();
    let fa = v["px"]["antiresonances_hz"][0].as_f64().unwrap();
    assert!(
        (70.0..82.0).contains(&fr) && (48.0..60.0).contains(&fa),
        "{v}"
    );
    assert!(v["px"]["damping"][0].as_f64().unwrap() > 0.0);
    // P_z's resonance from P_z's own FRF (issue 11), not copied from P_x:
    // within the table mode's half-power bandwidth (zeta f ~ 1.4 Hz).
    assert!((v["pz"]["resonances_hz"][0].as_f64().unwrap() - fa).abs() < 1.4);
    assert!(v["pz"]["damping"].is_array() && v["fit"]["px"]["rel_rms"].is_number());
    assert_eq!(v["plant"]["kind"], "two_mass");
    // The [plant] file drops into a config that build-model reads as it is.
    let plant = std::fs::read_to_string(&out).unwrap();
    let cfg = axis_with_plant(&plant, 2500.0);
    let PlantConfig::TwoMass(p) = cfg.plant else {
        panic!()
    };
    assert!((p.k_s - v["plant"]["k_s"].as_f64().unwrap()).abs() <= 1e-12 * p.k_s);
    cfg.blocks().unwrap();
    let svg_text = std::fs::read_to_string(&svg).unwrap();
    assert!(svg_text.starts_with("<svg") && svg_text.contains("coherence"));
    // The file is not replaced without --force.
    milc_cmd()
        .arg("identify")
        .arg(real_record_path())
        .arg("--out")
        .arg(&out)
        .assert()
        .code(2);
}

/// The shipped config with its `[plant]` section replaced by `plant`.
fn axis_with_plant(plant: &str, rate_hz: f64) -> AxisConfig {
    let text = std::fs::read_to_string(common::root().join("configs/axis_x.toml")).unwrap();
    let start = text.find("[plant]").unwrap();
    let end = text.find("[learning]").unwrap();
    let new = format!(
        "{}{}\n{}",
        &text[..start].replace(
            "sample_rate_hz = 4000.0",
            &format!("sample_rate_hz = {rate_hz:?}")
        ),
        plant,
        &text[end..]
    );
    AxisConfig::parse(&new, Path::new("pasted.toml")).unwrap_or_else(|e| panic!("{e}\n{new}"))
}

#[test]
fn cli_identify_tf_model_and_config_check() {
    let dir = tempfile::tempdir().unwrap();
    let (_, truth, ctl) = axes().remove(0);
    let rec = axis_record(&truth, &ctl, noisy());
    let path = dir.path().join("ident.csv");
    common::write_record(&path, &rec);
    let out = dir.path().join("plant_tf.toml");
    let assert = milc_cmd()
        .arg("identify")
        .arg(&path)
        .arg("--config")
        .arg(common::root().join("configs/axis_x.toml"))
        .args(["--model", "tf", "--orders", "3/4,3/3", "--out"])
        .arg(&out)
        .assert()
        .success();
    let text = String::from_utf8_lossy(&assert.get_output().stdout).to_string();
    assert!(
        text.contains("resonance") && text.contains("nominal plant"),
        "{text}"
    );
    let cfg = axis_with_plant(&std::fs::read_to_string(&out).unwrap(), 4000.0);
    assert!(matches!(cfg.plant, PlantConfig::TransferFunctions { .. }));
    // The identified transfer functions reproduce the nominal P_x within
    // 5 % in the band (10 % at 10 Hz, where the closed position loop keeps
    // the motor still and the encoder quantisation dominates).
    let blocks = cfg.blocks().unwrap();
    let nominal = common::axis_x().blocks().unwrap();
    let fs = [10.0, 40.0, 150.0, 400.0];
    let w: Vec<f64> = fs.iter().map(|f| TWO_PI * f).collect();
    for ((a, b), f) in blocks
        .px
        .freqresp_siso(&w)
        .iter()
        .zip(nominal.px.freqresp_siso(&w))
        .zip(fs)
    {
        let tol = if f < 20.0 { 0.1 } else { 0.05 };
        assert!((a - b).norm() / b.norm() < tol, "{f} Hz: {a} vs {b}");
    }
    // A config at another sample rate is refused (exit 2), as are bad orders.
    let other = dir.path().join("axis_2k.toml");
    let cfg_text = std::fs::read_to_string(common::root().join("configs/axis_x.toml"))
        .unwrap()
        .replace("sample_rate_hz = 4000.0", "sample_rate_hz = 2000.0");
    std::fs::write(&other, cfg_text).unwrap();
    milc_cmd()
        .arg("identify")
        .arg(&path)
        .arg("--config")
        .arg(&other)
        .assert()
        .code(2);
    milc_cmd()
        .arg("identify")
        .arg(&path)
        .args(["--model", "tf", "--orders", "5/4,3/3"])
        .assert()
        .code(2);
}

#[test]
fn cli_identify_bad_record_names_file_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    std::fs::write(&path, "t,tau,y_m\n0,1,2\n0.001,1,2\n").unwrap();
    let assert = milc_cmd().arg("identify").arg(&path).assert().code(2);
    let err = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
    assert!(err.contains("bad.csv") && err.contains("y_t"), "{err}");
}

// ---------------------------------------------------------------------------
// Learning with the identified model
// ---------------------------------------------------------------------------

/// Ten MILC iterations (eq. 29, Riccati solver) on the "true" axis of the
/// test helpers with the learning model of `blocks`; RMS `e_z` per trial, mm.
fn milc_run(
    blocks: &milc::plant::Blocks,
    cfg: &AxisConfig,
    truth: &TwoMassParams,
    r_d: &[f64],
    imp: Imperfections,
) -> Vec<f64> {
    use milc::law::{step::learn_step, LearningModel, Solver};
    use milc::law::{Method, SolverKind};
    let ts = blocks.ts;
    let model = LearningModel::new(Method::Milc, blocks, &cfg.learning).unwrap();
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, r_d.len()).unwrap();
    let reference = milc::io::Reference {
        ts,
        r_d: r_d.to_vec(),
    };
    let mut ff = milc::law::inverse::initial_feedforward(Method::Milc, blocks, &reference).unwrap();
    let mut out = Vec::new();
    for j in 0..=10u64 {
        let (y_m, y_t) = common::two_mass_trial(
            truth,
            &cfg.controller,
            ts,
            &ff.r,
            &ff.u,
            Imperfections {
                seed: imp.seed + 10 * j,
                ..imp
            },
        );
        let e_z: Vec<f64> = r_d.iter().zip(&y_t).map(|(a, b)| a - b).collect();
        out.push(rms(&e_z));
        let trial = milc::io::Trial {
            ts,
            r_d: r_d.to_vec(),
            r: ff.r.clone(),
            u: ff.u.clone(),
            y_m,
            y_t,
            u_c: None,
            tau: None,
        };
        ff = learn_step(&model, SolverKind::Riccati, &solver, &trial)
            .unwrap()
            .ff;
    }
    out
}

#[test]
fn learning_with_identified_model_within_1_5x_of_nominal() {
    // The true axis differs from the shipped config's nominal plant (the
    // mismatch of the simulator's defaults); the identified model comes
    // from a noisy closed-loop record of that true axis.
    let cfg = common::axis_x();
    let PlantConfig::TwoMass(nom) = cfg.plant else {
        panic!()
    };
    let truth = TwoMassParams {
        m_motor: 1.03 * nom.m_motor,
        m_table: 0.96 * nom.m_table,
        k_s: 1.05 * nom.k_s,
        c_s: 1.3 * nom.c_s,
        c_motor: 1.2 * nom.c_motor,
        c_table: 1.2 * nom.c_table,
        delay_samples: 0,
    };
    let rec = axis_record(&truth, &cfg.controller, noisy());
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    let mut cfg_id = cfg.clone();
    cfg_id.plant = id.plant.clone();
    let b_nom = cfg.blocks().unwrap();
    let b_id = cfg_id.blocks().unwrap();
    // A 1 mm raised-cosine move out and back over 0.5 s.
    let r_d = common::raised_cosine(2000, 1.0);
    // Trials with encoder quantisation and noise, a small force disturbance.
    let imp = Imperfections {
        d: 0.002,
        seed: 100,
        ..noisy()
    };
    let e_nom = milc_run(&b_nom, &cfg, &truth, &r_d, imp);
    let e_id = milc_run(&b_id, &cfg_id, &truth, &r_d, imp);
    assert_nominal_learns(&e_nom, &e_id);
    // The check can fail: a model with k_s 30 % low (the table mode 16 %
    // low) does not stay within 1.5x (it diverges slowly on this axis).
    {
        let mut cfg_bad = cfg.clone();
        let mut pb = nom;
        pb.k_s *= 0.7;
        cfg_bad.plant = PlantConfig::TwoMass(pb);
        let b_bad = cfg_bad.blocks().unwrap();
        let e_bad = milc_run(&b_bad, &cfg_bad, &truth, &r_d, imp);
        eprintln!(
            "RMS e_z um bad   {:?}",
            e_bad.iter().map(|v| v * 1e3).collect::<Vec<_>>()
        );
        assert!(
            e_bad[10] > 1.5 * e_nom[10],
            "a wrong model passed: {e_bad:?}"
        );
    }
    assert_identified_within_1_5x(&e_nom, &e_id);
}

/// Both runs printed (um); the nominal model learns (e_z(10) < 5 % of e_z(0)).
fn assert_nominal_learns(e_nom: &[f64], e_id: &[f64]) {
    let um = |e: &[f64]| e.iter().map(|v| v * 1e3).collect::<Vec<_>>();
    eprintln!("RMS e_z um nominal {:?}", um(e_nom));
    eprintln!("RMS e_z um ident   {:?}", um(e_id));
    assert!(
        e_nom[10] < 0.05 * e_nom[0],
        "nominal model did not learn: {e_nom:?}"
    );
}

/// Issue 4: the identified model's RMS e_z(10) within 1.5x of the nominal's.
fn assert_identified_within_1_5x(e_nom: &[f64], e_id: &[f64]) {
    assert!(
        e_id[10] < 1.5 * e_nom[10],
        "identified {} um vs nominal {} um",
        e_id[10] * 1e3,
        e_nom[10] * 1e3
    );
}

// ---------------------------------------------------------------------------
// Records of milc's simulator (`milc simulate --excite`, src/sim)
// ---------------------------------------------------------------------------

/// The shipped config with another plant and controller.
fn config_with(p: &TwoMassParams, ctl: &ControllerSection) -> AxisConfig {
    let mut cfg = common::axis_x();
    cfg.plant = PlantConfig::TwoMass(*p);
    cfg.controller = ctl.clone();
    cfg
}

/// An identification record of the simulated axis: a multisine of `amp`
/// cmd peak on every 1 Hz line from 2 Hz to `f_max` Hz added to the force
/// command, 1 + 8 periods of 1 s, the axis holding position 0.
pub(crate) fn sim_record(sim: &milc::sim::Simulator, amp: f64, f_max: f64, seed: u64) -> Record {
    use milc::sim::excite::{ExcitationKind, ExcitationSpec};
    let fs = 1.0 / sim.ts();
    let x = ExcitationSpec {
        kind: ExcitationKind::Multisine,
        amplitude: amp,
        f_min_hz: 2.0,
        f_max_hz: f_max,
        period_s: 1.0,
        periods: 9,
    }
    .generate(fs)
    .unwrap();
    let zero = vec![0.0; x.len()];
    let r = sim.run(&zero, &zero, Some(&x), seed, &mut |_| {}).unwrap();
    Record {
        ts: sim.ts(),
        tau: r.tau,
        y_m: r.y_m,
        y_t: r.y_t,
        x: Some(x),
    }
}

/// Resonance and antiresonance (Hz, damping) and `k_s/m_T` of eq. (10)'s
/// continuous model, computed from the eigenvalues and the closed form.
fn truth_modes(p: &TwoMassParams) -> ((f64, f64), (f64, f64), f64) {
    let ev = p.continuous().a.complex_eigenvalues();
    let l = ev.iter().find(|l| l.im > 0.0).unwrap();
    let za = (p.c_table + p.c_s) / (2.0 * (p.k_s * p.m_table).sqrt());
    (
        (l.norm() / TWO_PI, -l.re / l.norm()),
        ((p.k_s / p.m_table).sqrt() / TWO_PI, za),
        p.k_s / p.m_table,
    )
}

#[test]
fn simulator_records_three_axes_within_tolerances() {
    // milc's simulated machine with its default realism (parameter
    // mismatch, lead error, 83 nm / 0.25 um encoders, noise) but Coulomb
    // friction off: friction at small velocity is a viscous damper of
    // F_c / v_s (250 times c_motor on the shipped axis), so with it the
    // linear axis a small excitation sees is not eq. (10)'s (see the next test).
    for (name, nominal, ctl) in axes() {
        let cfg = config_with(&nominal, &ctl);
        let mut sc = milc::sim::SimulationConfig::default();
        sc.friction.coulomb_motor = 0.0;
        sc.friction.coulomb_table = 0.0;
        let sim = milc::sim::Simulator::new(&cfg, sc, Path::new("test.toml")).unwrap();
        let truth = *sim.truth();
        assert_ne!(
            truth, nominal,
            "the simulated axis must differ from the nominal one"
        );
        let rec = sim_record(&sim, 2.0, 1000.0, 3);
        let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
        let PlantConfig::TwoMass(p) = id.plant else {
            panic!()
        };
        let ((fr, zr), (fa, za), ratio) = truth_modes(&truth);
        let m = &id.modes;
        let (fr_i, zr_i) = (m.px_resonances[0].freq_hz, m.px_resonances[0].damping);
        let (fa_i, za_i) = (
            m.px_antiresonances[0].freq_hz,
            m.px_antiresonances[0].damping,
        );
        let ratio_i = p.k_s / p.m_table;
        eprintln!(
            "sim {name}: fr {fr_i:.3}/{fr:.3} zr {zr_i:.4}/{zr:.4} fa {fa_i:.3}/{fa:.3} za {za_i:.4}/{za:.4} ks/mT {:.5}",
            ratio_i / ratio
        );
        assert!(
            (fr_i / fr - 1.0).abs() < 0.01,
            "{name}: resonance {fr_i} vs {fr}"
        );
        assert!(
            (fa_i / fa - 1.0).abs() < 0.01,
            "{name}: antiresonance {fa_i} vs {fa}"
        );
        assert!(
            (zr_i / zr - 1.0).abs() < 0.2,
            "{name}: resonance damping {zr_i} vs {zr}"
        );
        assert!(
            (za_i / za - 1.0).abs() < 0.2,
            "{name}: antiresonance damping {za_i} vs {za}"
        );
        assert!(
            (ratio_i / ratio - 1.0).abs() < 0.03,
            "{name}: k_s/m_T {ratio_i} vs {ratio}"
        );
    }
}

#[test]
fn simulator_with_friction_frequencies_hold_damping_grows() {
    // Full default realism, friction on, a large excitation (20 cmd peak,
    // 2..500 Hz): the frequencies and k_s/m_T are still within 1 % and 3 %;
    // the damping is the friction-linearised one, larger than eq. (10)'s.
    let cfg = common::axis_x();
    let sim = milc::sim::Simulator::new(
        &cfg,
        milc::sim::SimulationConfig::default(),
        Path::new("configs/axis_x.toml"),
    )
    .unwrap();
    let truth = *sim.truth();
    let rec = sim_record(&sim, 20.0, 500.0, 4);
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    let PlantConfig::TwoMass(p) = id.plant else {
        panic!()
    };
    let ((fr, zr), (fa, za), ratio) = truth_modes(&truth);
    let m = &id.modes;
    eprintln!("sim friction: {m:?} truth fr {fr} zr {zr} fa {fa} za {za}");
    assert!((m.px_resonances[0].freq_hz / fr - 1.0).abs() < 0.01);
    assert!((m.px_antiresonances[0].freq_hz / fa - 1.0).abs() < 0.01);
    assert!((p.k_s / p.m_table / ratio - 1.0).abs() < 0.03);
    assert!(m.px_resonances[0].damping > zr && m.px_resonances[0].damping < 2.0 * zr);
    assert!(m.px_antiresonances[0].damping > 0.9 * za && m.px_antiresonances[0].damping < 2.0 * za);
}

/// Ten MILC iterations on the simulated machine `sim` with the learning
/// model of `cfg`'s plant; RMS `e_z` per trial, mm.
pub(crate) fn milc_run_sim(sim: &milc::sim::Simulator, cfg: &AxisConfig, r_d: &[f64]) -> Vec<f64> {
    use milc::law::{step::learn_step, LearningModel, Solver};
    use milc::law::{Method, SolverKind};
    let blocks = cfg.blocks().unwrap();
    let ts = blocks.ts;
    let model = LearningModel::new(Method::Milc, &blocks, &cfg.learning).unwrap();
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, r_d.len()).unwrap();
    let reference = milc::io::Reference {
        ts,
        r_d: r_d.to_vec(),
    };
    let mut ff =
        milc::law::inverse::initial_feedforward(Method::Milc, &blocks, &reference).unwrap();
    let mut out = Vec::new();
    for j in 0..=10u64 {
        let rec = sim.run(&ff.r, &ff.u, None, 1000 + j, &mut |_| {}).unwrap();
        let e_z: Vec<f64> = r_d.iter().zip(&rec.y_t).map(|(a, b)| a - b).collect();
        out.push(rms(&e_z));
        let trial = milc::io::Trial {
            ts,
            r_d: r_d.to_vec(),
            r: ff.r.clone(),
            u: ff.u.clone(),
            y_m: rec.y_m,
            y_t: rec.y_t,
            u_c: Some(rec.u_c),
            tau: Some(rec.tau),
        };
        ff = learn_step(&model, SolverKind::Riccati, &solver, &trial)
            .unwrap()
            .ff;
    }
    out
}

#[test]
fn learning_on_the_simulator_with_the_identified_model() {
    // Issue 4: MILC on the simulated axis (default realism, friction on)
    // with the model identified from a record of that axis reaches an RMS
    // e_z(10) within 1.5x of what the nominal model reaches.
    let cfg = common::axis_x();
    let sim = milc::sim::Simulator::new(
        &cfg,
        milc::sim::SimulationConfig::default(),
        Path::new("configs/axis_x.toml"),
    )
    .unwrap();
    let rec = sim_record(&sim, 20.0, 500.0, 5);
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    let mut cfg_id = cfg.clone();
    cfg_id.plant = id.plant.clone();
    let r_d = common::raised_cosine(2000, 1.0);
    let e_nom = milc_run_sim(&sim, &cfg, &r_d);
    let e_id = milc_run_sim(&sim, &cfg_id, &r_d);
    assert_nominal_learns(&e_nom, &e_id);
    assert_identified_within_1_5x(&e_nom, &e_id);
}
