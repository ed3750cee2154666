//! `milc certify` and the FRF file (issue 10, items 3-4).

use milc::certify::{self, Certificate};
use milc::ident::frf::Frf;
use milc::ident::frf_file::MeasuredFrf;
use milc::io::config::{Method, PlantConfig, TwoMassParams};
use milc::io::AxisConfig;
use nalgebra::Complex;

use crate::common;

/// Lines every `df` Hz from `df` to `f_max`.
fn grid(df: f64, f_max: f64) -> Vec<f64> {
    (1..).map(|k| k as f64 * df).take_while(|&f| f <= f_max).collect()
}

/// A measured FRF that is exactly a two-mass plant, with relative standard
/// deviation `sd` on every line.
fn two_mass_frf(p: &TwoMassParams, ts: f64, f: &[f64], sd: f64) -> MeasuredFrf {
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let (a, b) = milc::ident::fit::two_mass_frf(p, ts, &w).unwrap();
    let frf = |v: Vec<Complex<f64>>| Frf {
        freq_hz: f.to_vec(),
        value: v,
        coherence: vec![1.0; f.len()],
        std_rel: vec![sd; f.len()],
    };
    MeasuredFrf { px: frf(a), pz: frf(b) }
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

fn show(c: &Certificate) {
    let mut worst: Vec<_> = c.lines.iter().collect();
    worst.sort_by(|a, b| b.contraction.total_cmp(&a.contraction));
    eprintln!(
        "max {} at {} Hz, rho {}, bands {:?}, rec {:?}",
        c.contraction_max, c.contraction_max_hz, c.spectral_radius_max, c.diverging_bands_hz,
        c.recommended_q_cutoff_hz
    );
    for l in worst.iter().take(5) {
        eprintln!("  {:?}", l);
    }
    let fm = c.lines.iter().map(|l| (l.f_map_gain, l.f_hz)).fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    eprintln!("  f-map gain max {:?}", fm);
}

#[test]
fn explore() {
    let cfg = common::axis_x();
    let ts = cfg.ts();
    let f = grid(1.0, 1000.0);
    for m in [Method::Milc, Method::Dilc] {
        let c = with_method(cfg.clone(), m);
        let own = two_mass_frf(&nominal(&c), ts, &f, 0.01);
        show(&certify::certify(&c, &own).unwrap());
        let mut p = nominal(&c);
        p.k_s *= 0.95;
        show(&certify::certify(&c, &two_mass_frf(&p, ts, &f, 0.01)).unwrap());
        let mut p = nominal(&c);
        p.k_s *= 1.05;
        show(&certify::certify(&c, &two_mass_frf(&p, ts, &f, 0.01)).unwrap());
    }
}
