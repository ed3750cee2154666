//! The LTI core against closed forms: `c2d`, interconnections, lifted
//! matrices, transfer-function round trips, and the two-mass modes.

use nalgebra::{Complex, DMatrix};

use milc::lti::{StateSpace, TransferFunction};
use milc::plant::TwoMassParams;

fn siso(a: f64, b: f64, c: f64, d: f64, ts: Option<f64>) -> StateSpace {
    let m = |v| DMatrix::from_element(1, 1, v);
    StateSpace::new(m(a), m(b), m(c), m(d), ts).unwrap()
}

#[test]
fn c2d_integrator_and_first_order_match_closed_forms() {
    let ts = 1e-3;
    // 1/s: x+ = x + Ts u.
    let i = siso(0.0, 1.0, 1.0, 0.0, None).c2d(ts).unwrap();
    assert!((i.a[(0, 0)] - 1.0).abs() < 1e-15 && (i.b[(0, 0)] - ts).abs() < 1e-18);
    // a/(s+a): Ad = e^{-a Ts}, Bd = (1 - e^{-a Ts}) (with B = a, C = 1).
    for a in [0.1, 10.0, 3000.0] {
        let d = siso(-a, a, 1.0, 0.0, None).c2d(ts).unwrap();
        let e = (-a * ts).exp();
        assert!((d.a[(0, 0)] - e).abs() < 1e-14, "a = {a}");
        assert!((d.b[(0, 0)] - (1.0 - e)).abs() < 1e-14, "a = {a}");
        // The step response at the samples is the continuous one exactly.
        let y = d.forced_response(&[&vec![1.0; 50]]).remove(0);
        for (k, yk) in y.iter().enumerate() {
            let want = 1.0 - (-a * ts * k as f64).exp();
            assert!(
                (yk - want).abs() < 1e-12,
                "a = {a}, k = {k}: {yk} vs {want}"
            );
        }
    }
}

#[test]
fn c2d_two_mass_modes_match_closed_forms() {
    // Undamped: continuous poles 0, 0, +-j w_R; discrete poles exp(s Ts).
    let p = TwoMassParams {
        m_motor: 1e-4,
        m_table: 1.5e-4,
        k_s: 21.32,
        c_s: 0.0,
        c_motor: 0.0,
        c_table: 0.0,
        delay_samples: 0,
    };
    let w_r = (p.k_s * (p.m_motor + p.m_table) / (p.m_motor * p.m_table)).sqrt();
    let w_ar = (p.k_s / p.m_table).sqrt();
    assert!(
        (p.resonance_rad_s() - w_r).abs() < 1e-9 && (p.antiresonance_rad_s() - w_ar).abs() < 1e-9
    );
    let ts = 2.5e-4;
    let d = p.continuous().c2d(ts).unwrap();
    let poles = d.poles();
    let osc: Vec<_> = poles.iter().filter(|z| z.im > 1e-9).collect();
    assert_eq!(osc.len(), 1, "{poles:?}");
    assert!(
        (osc[0].arg() - w_r * ts).abs() < 1e-9,
        "resonance {} vs {}",
        osc[0].arg() / ts,
        w_r
    );
    assert!((osc[0].norm() - 1.0).abs() < 1e-12);
    assert_eq!(
        poles
            .iter()
            .filter(|z| (**z - Complex::new(1.0, 0.0)).norm() < 1e-6)
            .count(),
        2
    );
    // Anti-resonance: the poles of the sampled P_z (zeros of G_m) sit at
    // exp(+-j w_AR Ts) up to the ZOH's zero shift, small at 4 kHz.
    let (_, pz) = p.discrete_blocks(ts).unwrap();
    let ar = pz.poles().into_iter().find(|z| z.im > 1e-9).unwrap();
    let rel = (ar.arg() / ts - w_ar).abs() / w_ar;
    assert!(
        rel < 2e-3,
        "anti-resonance {} vs {} rad/s",
        ar.arg() / ts,
        w_ar
    );
    // And the continuous frequency response has its notch (motor side) and
    // peak where the closed forms put them.
    let c = p.continuous();
    let mag = |w: f64| c.frequency_response(&[w])[0][(0, 0)].norm();
    assert!(mag(w_ar) < 1e-6 * mag(0.5 * w_ar), "no notch at w_AR");
    assert!(
        mag(w_r * (1.0 + 1e-9)) > 1e6 * mag(0.5 * w_r),
        "no peak at w_R"
    );
}

#[test]
fn series_parallel_feedback_match_transfer_function_algebra() {
    let ts = Some(0.01);
    let g1 = TransferFunction::new(vec![0.5, 0.1], vec![1.0, -0.7], ts).unwrap();
    let g2 = TransferFunction::new(vec![1.0, 0.0, 0.2], vec![1.0, -1.1, 0.3], ts).unwrap();
    let (s1, s2) = (g1.to_ss().unwrap(), g2.to_ss().unwrap());
    let ser = s1.series(&s2).unwrap();
    let par = s1.parallel(&s2).unwrap();
    let fb = s1.feedback(&s2, -1.0).unwrap();
    let pfb = s1.feedback(&s2, 1.0).unwrap();
    for w in [0.1, 3.0, 50.0, 250.0] {
        let z = Complex::from_polar(1.0, w * 0.01);
        let (a, b) = (g1.eval(z), g2.eval(z));
        let check = |sys: &StateSpace, want: Complex<f64>, what: &str| {
            let got = sys.freqresp_siso(&[w])[0];
            assert!(
                (got - want).norm() < 1e-12 * (1.0 + want.norm()),
                "{what} at {w}: {got} vs {want}"
            );
        };
        check(&ser, a * b, "series");
        check(&par, a + b, "parallel");
        check(&fb, a / (1.0 + a * b), "negative feedback");
        check(&pfb, a / (1.0 - a * b), "positive feedback");
    }
    // Round trip tf -> ss -> tf keeps the coefficients.
    let back = TransferFunction::from_ss(&s2).unwrap();
    for (x, y) in back.num.iter().zip(&g2.num) {
        assert!((x - y).abs() < 1e-12);
    }
    for (x, y) in back.den.iter().zip(&g2.den) {
        assert!((x - y).abs() < 1e-12);
    }
}

#[test]
fn lifted_matrix_reproduces_forced_response_for_mimo() {
    // A 2-input 2-output system from stacking; lifted * u == forced response.
    let ts = Some(0.001);
    let a = TransferFunction::new(vec![0.2, 0.1], vec![1.0, -0.9], ts)
        .unwrap()
        .to_ss()
        .unwrap();
    let b = TransferFunction::new(vec![1.0, -0.5, 0.1], vec![1.0, -0.2, 0.05], ts)
        .unwrap()
        .to_ss()
        .unwrap();
    let sys = a
        .hstack(&b)
        .unwrap()
        .vstack(&b.hstack(&a).unwrap())
        .unwrap();
    let n = 60;
    let u1: Vec<f64> = (0..n).map(|k| ((k * 7 % 11) as f64 - 5.0) / 3.0).collect();
    let u2: Vec<f64> = (0..n).map(|k| (k as f64 * 0.3).sin()).collect();
    let y = sys.forced_response(&[&u1, &u2]);
    let l = sys.lifted(n);
    let uv = nalgebra::DVector::from_iterator(2 * n, u1.iter().chain(&u2).copied());
    let yl = &l * uv;
    for i in 0..2 {
        for k in 0..n {
            assert!(
                (yl[i * n + k] - y[i][k]).abs() < 1e-12,
                "output {i}, sample {k}"
            );
        }
    }
    // Lower triangular: no output depends on a future input.
    for r in 0..2 * n {
        for c in 0..2 * n {
            if c % n > r % n {
                assert_eq!(l[(r, c)], 0.0);
            }
        }
    }
}

#[test]
fn append_and_channel_select_the_right_blocks() {
    let ts = Some(0.1);
    let a = siso(0.5, 1.0, 2.0, 0.1, ts);
    let b = siso(-0.3, 1.0, 1.0, 0.7, ts);
    let ab = a.append(&b).unwrap();
    let y = ab.forced_response(&[&[1.0, 0.0, 0.0], &[0.0, 1.0, 0.0]]);
    let ya = a.forced_response(&[&[1.0, 0.0, 0.0]]).remove(0);
    let yb = b.forced_response(&[&[0.0, 1.0, 0.0]]).remove(0);
    assert_eq!(y[0], ya);
    assert_eq!(y[1], yb);
    let c = ab.channel(1, 1);
    assert_eq!(c.forced_response(&[&[0.0, 1.0, 0.0]]).remove(0), yb);
    // Off-diagonal channels of a block-diagonal system are zero.
    assert!(ab
        .channel(0, 1)
        .forced_response(&[&[1.0, 2.0, -1.0]])
        .remove(0)
        .iter()
        .all(|v| *v == 0.0));
}

/// Item 7 of issue 12: eq. (10)'s continuous matrices against the two-mass
/// transfer functions written from Newton's law, independent of
/// `TwoMassParams::continuous()` (which the simulator, the model and the
/// record generators all share). With `M(s) = m_M s^2 + (c_M + c_s) s + k_s`,
/// `T(s) = m_T s^2 + (c_T + c_s) s + k_s` (the corrected eq. 12
/// denominator), `K(s) = c_s s + k_s` and `Delta = M T - K^2`:
/// `G_m = T / Delta`, `G_t = K / Delta`, and `P_z` (continuous) `= K / T`.
/// Relative 1e-10 at 0.1 Hz-2 kHz: one complex 4x4 solve, well conditioned
/// away from the rigid-body pole at 0 (`|G|` spans ~12 decades; each
/// frequency is compared relative to itself).
#[test]
fn two_mass_continuous_model_equals_newtons_law() {
    let p = TwoMassParams {
        m_motor: 1.0e-4,
        m_table: 1.5e-4,
        k_s: 21.32,
        c_s: 2.146e-3,
        c_motor: 2.0e-4,
        c_table: 3.0e-4,
        delay_samples: 0,
    };
    let sys = p.continuous();
    assert_eq!((sys.n_inputs(), sys.n_outputs()), (1, 2));
    let mut checked = 0;
    for k in 0..60 {
        let f = 0.1 * 10f64.powf(k as f64 * 4.3 / 59.0);
        let w = 2.0 * std::f64::consts::PI * f;
        let s = Complex::new(0.0, w);
        let m = s * s * p.m_motor + s * (p.c_motor + p.c_s) + p.k_s;
        let t = s * s * p.m_table + s * (p.c_table + p.c_s) + p.k_s;
        let kk = s * p.c_s + p.k_s;
        let delta = m * t - kk * kk;
        let g = &sys.frequency_response(&[w])[0];
        let (gm, gt) = (t / delta, kk / delta);
        let dm = (g[(0, 0)] - gm).norm() / gm.norm();
        let dt = (g[(1, 0)] - gt).norm() / gt.norm();
        let dz = (g[(1, 0)] / g[(0, 0)] - kk / t).norm() / (kk / t).norm();
        assert!(
            dm < 1e-10 && dt < 1e-10 && dz < 1e-10,
            "{f:.3} Hz: G_m {dm:.1e}, G_t {dt:.1e}, P_z {dz:.1e}"
        );
        checked += 1;
    }
    assert_eq!(checked, 60);
}
