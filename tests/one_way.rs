//! A move that ends away from where it starts (issue 14: "init on a
//! reference from 100 to 120 mm, at rest at both ends, with a dwell"): the
//! MILC inverse `r_0 = P_z^-1 r_d` ends at rest on `r_d`'s final value,
//! with a dwell or without one; a reference that ends moving is refused.

use std::path::{Path, PathBuf};

use milc::io::{Feedforward, Reference};

use crate::common::*;
use crate::first_day::{init_refused, reference, run_loop};

/// The first step of `first_day::reference` (0 -> 20 mm, shifted by
/// `origin`) with the rest that follows it, and `keep` samples of that
/// rest (all of it when `None`): a one-way move.
fn one_way(dir: &Path, name: &str, origin: f64, keep: Option<usize>) -> PathBuf {
    let full =
        Reference::read(&reference(dir, &format!("{name}.full"), 20.0, origin), None).unwrap();
    let top = full
        .r_d
        .iter()
        .position(|&v| (v - origin - 20.0).abs() < 1e-12)
        .expect("the step reaches 20 mm");
    let rest = full.r_d[top..]
        .iter()
        .take_while(|&&v| (v - origin - 20.0).abs() < 1e-12)
        .count();
    let end = top + keep.map_or(rest, |k| k.min(rest));
    let r = Reference {
        ts: full.ts,
        r_d: full.r_d[..end].to_vec(),
    };
    let p = dir.join(format!("{name}.csv"));
    std::fs::write(&p, r.to_csv()).unwrap();
    p
}

#[test]
fn one_way_move_at_absolute_coordinates_inits_and_learns_as_from_zero() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    let at100 = one_way(d, "up100", 100.0, None);
    let rms100 = run_loop(&cfg, &at100, &d.join("run100"), 10);
    let ff = Feedforward::read(&d.join("run100/ff_00.csv"), None).unwrap();
    let b = axis_x().blocks().unwrap();
    let p = match axis_x().plant {
        milc::plant::PlantConfig::TwoMass(p) => p,
        _ => unreachable!("the shipped axis is a two-mass plant"),
    };
    // Independent route: the continuous inverse of eq. (12),
    // P_z^-1 = (m_T s^2 + (c_T + c_s) s + k_s) / (c_s s + k_s), gives
    // r_0 - r_d ~= (m_T r_d'' + c_T r_d') / k_s: the spring's deflection
    // that accelerates the table and the guideway's drag. The terms left
    // out (c_s m_T / k_s^2 r_d''' and the sampling's O(w Ts) at the
    // move's few-Hz content) are about 1 % of it on this S-curve; 5 %
    // allows for them.
    let ts = ff.ts;
    let acc = (1..ff.len() - 1)
        .map(|k| ((ff.r_d[k + 1] - 2.0 * ff.r_d[k] + ff.r_d[k - 1]) / (ts * ts)).abs())
        .fold(0.0, f64::max);
    let vel = (1..ff.len())
        .map(|k| ((ff.r_d[k] - ff.r_d[k - 1]) / ts).abs())
        .fold(0.0, f64::max);
    let lag = (p.m_table * acc + p.c_table * vel) / p.k_s;
    let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
    let worst = max_abs(&dev);
    assert!(
        (worst - lag).abs() <= 0.05 * lag,
        "max |r_0 - r_d| = {worst} mm, the continuous inverse says {lag} mm"
    );
    // The end: r_0 has settled on 120 mm (the drive holds it after the
    // trial). The inverse's tail is below 1e-9 of the 20 mm move there;
    // 1e-6 mm leaves room for rounding. Before the fix the last four
    // samples went 20.09, 19.48, 22.92, 3.56 mm (above 100): a burst the
    // weight on ||r|| bought through P_z's non-minimum-phase zero.
    let n = ff.len();
    for (k, d) in dev.iter().enumerate().skip(n - 4) {
        assert!(d.abs() < 1e-6, "r_0({k}) - r_d = {d} mm");
    }
    let acc = milc::law::inverse::InverseAccuracy::of(&b, &ff);
    assert!(acc.passes(), "{acc:?}");
    // 10 iterations converge as the same move from 0 does (the lead error's
    // 10 mm pitch puts 100 mm at the phase of 0; the runs differ by its
    // slope term and by where the encoder steps fall): within 10 %.
    let at0 = one_way(d, "up0", 0.0, None);
    let rms0 = run_loop(&cfg, &at0, &d.join("run0"), 10);
    assert!(rms100[10] < 0.01 * rms100[0], "{rms100:?}");
    assert!(
        (rms100[10] - rms0[10]).abs() <= 0.1 * rms0[10],
        "RMS e_z(10): {} um from 100 mm, {} um from 0",
        rms100[10],
        rms0[10]
    );
}

#[test]
fn a_move_that_ends_in_its_last_sample_is_handled_one_that_ends_moving_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    // 100 -> 120 mm, the reference ends where the S-curve arrives: no rest
    // after the motion. Before the fix init refused it (a 16.4 mm burst in
    // r_0's last four samples, the case).
    let edge = one_way(d, "edge", 100.0, Some(1));
    milc_cmd()
        .args(["init", "-c", cfg.to_str().unwrap(), "--reference"])
        .arg(&edge)
        .arg("--out")
        .arg(d.join("edge"))
        .assert()
        .code(0);
    let ff = Feedforward::read(&d.join("edge/ff_00.csv"), None).unwrap();
    let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
    // The correction stays the spring's deflection (36 um on this move,
    // see the test above): 0.1 mm bounds it with room.
    assert!(
        max_abs(&dev) < 0.1,
        "max |r_0 - r_d| = {} mm",
        max_abs(&dev)
    );
    // At the last sample the acceleration is 0 and what is left of the
    // correction is the damper's jerk term c_s m_T / k_s^2 r_d''' (about
    // 0.35 um at this S-curve's 5e5 mm/s^3) and the inverse's causal tail
    // cut off: 1 um bounds both.
    let last = dev[dev.len() - 1];
    assert!(last.abs() < 1e-3, "r_0(N-1) - r_d(N-1) = {last} mm");
    // Cut in the middle of the motion (at full speed): refused, not played.
    let full = Reference::read(&edge, None).unwrap();
    let mid = full.r_d.iter().position(|&v| v > 110.0).unwrap();
    let cut = Reference {
        ts: full.ts,
        r_d: full.r_d[..mid].to_vec(),
    };
    let p = d.join("mid.csv");
    std::fs::write(&p, cut.to_csv()).unwrap();
    let msg = init_refused(&cfg, &p, &d.join("mid"));
    assert!(
        msg.contains("must end at rest") && msg.contains("--tail"),
        "{msg}"
    );
    assert!(!d.join("mid").join("ff_00.csv").exists());
}
