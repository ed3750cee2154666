//! The bandwidth search with skipping ([`super::Blocks::position_bandwidth_hz`])
//! against the full scan it replaced, on the shipped axes and on variations
//! of them whose `|T|` dips below -3 dB and comes back (a lightly damped
//! anti-resonance inside the position loop's band).

use super::*;

/// The search as it was before issue 21's skipping: every grid point
/// evaluated up to the first below -3 dB, then the same bisection
/// ([`bisect_edge`]: the grid is what changed).
fn full_scan(b: &Blocks) -> Result<f64> {
    let t = b.position_loop()?;
    let nyq = 0.5 / b.ts;
    let mut resp = t.siso_response_fn();
    let mut mag = |f: f64| resp(2.0 * std::f64::consts::PI * f).norm();
    let lim = 10f64.powf(-3.0 / 20.0);
    let mut lo = 1e-3_f64;
    if mag(lo) < lim {
        return Err(Error::Model("below at 1 mHz".into()));
    }
    let steps = 4000;
    let ratio = (nyq / lo).powf(1.0 / steps as f64);
    let mut hi = None;
    for _ in 0..steps {
        let f = lo * ratio;
        if mag(f) < lim {
            hi = Some(f);
            break;
        }
        lo = f;
    }
    let hi = hi.ok_or_else(|| Error::Model("never below".into()))?;
    Ok(bisect_edge(mag, lim, lo, hi))
}

/// Whether `|T|` is back above -3 dB somewhere between `f` and Nyquist (on
/// a fine grid): the band edge found is a notch, not the roll-off.
fn comes_back_above(b: &Blocks, f: f64) -> bool {
    let t = b.position_loop().unwrap();
    let mut resp = t.siso_response_fn();
    let lim = 10f64.powf(-3.0 / 20.0);
    let nyq = 0.5 / b.ts;
    (1..=20_000).any(|k| {
        let g = f * (nyq / f).powf(k as f64 / 20_000.0);
        resp(2.0 * std::f64::consts::PI * g).norm() > lim
    })
}

#[test]
fn bandwidth_search_equals_the_full_scan_bit_for_bit() {
    let mut cases = 0;
    let mut notches = 0;
    for name in [
        "axis_x",
        "axis_x_flexible",
        "axis_x_ideal",
        "axis_x_realistic",
    ] {
        let path = format!("configs/{name}.toml");
        let cfg = crate::config::AxisConfig::load(std::path::Path::new(&path)).unwrap();
        let ts = cfg.ts();
        let Some(p0) = cfg.two_mass() else {
            let b = cfg.blocks().unwrap();
            let got = b.position_bandwidth_hz().unwrap();
            assert_eq!(got.to_bits(), full_scan(&b).unwrap().to_bits(), "{name}");
            cases += 1;
            continue;
        };
        // The anti-resonance sqrt(k_s / m_T) moved down into the band (k_s
        // 1/400 .. 1), lightly damped (c_s 1/10 .. 1), the loop gain 1/4 ..
        // 2x, with and without a force delay: bandwidths from a few Hz to
        // beyond the shipped 42 Hz, some of them notches.
        for ks in [1.0, 0.1, 0.02, 0.0025] {
            for cs in [1.0, 0.1] {
                for kpp in [0.25, 1.0, 2.0] {
                    for delay in [0, 3] {
                        let mut p = p0.clone();
                        p.k_s *= ks;
                        p.c_s *= cs;
                        p.delay_samples = delay;
                        let mut ctl = cfg.controller.clone();
                        ctl.kpp *= kpp;
                        let Ok(b) = Blocks::from_sections(&PlantConfig::TwoMass(p), &ctl, ts)
                        else {
                            continue;
                        };
                        let label = format!("{name} k_s x{ks} c_s x{cs} kpp x{kpp} delay {delay}");
                        match (b.position_bandwidth_hz(), full_scan(&b)) {
                            (Ok(got), Ok(want)) => {
                                assert_eq!(
                                    got.to_bits(),
                                    want.to_bits(),
                                    "{label}: {got} vs {want}"
                                );
                                cases += 1;
                                if comes_back_above(&b, got * 1.0001) {
                                    notches += 1;
                                }
                            }
                            (Err(_), Err(_)) => {}
                            (got, want) => panic!("{label}: {got:?} vs {want:?}"),
                        }
                    }
                }
            }
        }
    }
    // The family must hold both kinds, or it shows nothing about skipping
    // past a notch.
    assert!(cases > 100, "{cases} cases");
    assert!(notches > 0, "no case whose |T| comes back above -3 dB");
    eprintln!("{cases} cases, {notches} of them notches");
}
