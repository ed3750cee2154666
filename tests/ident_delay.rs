//! Issue 20, identify's delay: the whole stated range (-2..20 samples),
//! carried by a two-mass `[plant]` (`delay_samples`) into the learning
//! model and the simulator. The truth is the simulated machine's own
//! `[plant] delay_samples` (its force pipeline), not a printed figure.

use std::path::Path;

use milc::config::AxisConfig;
use milc::ident::{self, IdentOptions};
use milc::plant::PlantConfig;

use crate::common;
use crate::ident::{milc_run_sim, sim_record};

/// The shipped axis with a force delay of `d` samples in its `[plant]`,
/// and its cascade slowed by `s = max(1, 1.5 d)` (`kpp / s`, `kvp / s`,
/// `kvi / s^2`: the same loop shape at 1/s of the frequencies, so the
/// delay's phase `w d Ts` at the crossovers stays what one sample costs
/// the shipped gains; with them the loop is unstable from 3 samples on,
/// the simulated axis diverges).
fn delayed_axis(d: usize) -> AxisConfig {
    let mut cfg = common::axis_x();
    let PlantConfig::TwoMass(p) = &mut cfg.plant else {
        panic!("axis_x is two-mass")
    };
    p.delay_samples = d;
    let s = (1.5 * d as f64).max(1.0);
    cfg.controller.kpp /= s;
    cfg.controller.kvp /= s;
    cfg.controller.kvi /= s * s;
    cfg
}

fn simulator(cfg: &AxisConfig) -> milc::sim::Simulator {
    let path = Path::new("delayed.toml");
    let sc = milc::sim::SimulationConfig::from_axis(cfg, path).unwrap();
    milc::sim::Simulator::new(cfg, sc, path).unwrap()
}

/// Each delay of 0..16 samples identified within 0.1 sample (a tenth of a
/// sample turns the 1 kHz top line by 9 degrees, some ten times the
/// phase scatter of these 8-period records there; before the grid start,
/// 3 and 4 samples came back as -2.0 and -1.08), and the `[plant]` carries
/// its whole samples.
#[test]
fn delays_of_0_to_16_samples_within_a_tenth() {
    for d in [0usize, 1, 2, 3, 4, 8, 16] {
        let cfg = delayed_axis(d);
        let rec = sim_record(&simulator(&cfg), 10.0, 1000.0, 7 + d as u64);
        let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
        let got = id.delay_s / rec.ts;
        assert!(
            (got - d as f64).abs() < 0.1,
            "delay {d} samples identified as {got}"
        );
        let PlantConfig::TwoMass(p) = id.plant else {
            panic!("two-mass fit")
        };
        assert_eq!(p.delay_samples, d, "the [plant] carries the whole samples");
    }
}

/// The delayed `[plant]` through the model and the simulator: learning
/// with the identified model (delay 8 samples) on the delayed machine
/// decreases RMS e_z monotonically until it is near the machine's floor,
/// and stays there; the same model without its delay grows away.
///
/// The floor is measured, not assumed: the RMS of the difference of two
/// trials of the same command with other noise seeds, over sqrt 2, is the
/// non-repeating part of e_z (encoder quantisation and noise) that no
/// learning removes. The shipped weights learn fast (`wq` 2e12), so each
/// update also plays back part of the last trial's noise: with the true
/// delayed plant as the model, trials 6-10 measured 1.3-5.8 times the
/// floor. "Near" is within 10x (0.8 um here, against 259 um in trial 0).
#[test]
fn learning_with_the_delayed_plant_converges_on_the_delayed_machine() {
    let d = 8;
    let cfg = delayed_axis(d);
    let sim = simulator(&cfg);
    let rec = sim_record(&sim, 10.0, 1000.0, 3);
    let id = ident::identify(&rec, &IdentOptions::default()).unwrap();
    let mut cfg_id = cfg.clone();
    cfg_id.plant = id.plant.clone();
    let r_d = common::raised_cosine(2000, 1.0);
    let zero = vec![0.0; r_d.len()];
    let a = sim.run(&r_d, &zero, None, 11, &mut |_| {}).unwrap();
    let b = sim.run(&r_d, &zero, None, 12, &mut |_| {}).unwrap();
    let diff: Vec<f64> = a.y_t.iter().zip(&b.y_t).map(|(x, y)| x - y).collect();
    let floor = common::rms(&diff) / std::f64::consts::SQRT_2;
    let e = milc_run_sim(&sim, &cfg_id, &r_d);
    let mut cfg_nodelay = cfg_id.clone();
    if let PlantConfig::TwoMass(p) = &mut cfg_nodelay.plant {
        p.delay_samples = 0;
    }
    let e0 = milc_run_sim(&sim, &cfg_nodelay, &r_d);
    let um = |e: &[f64]| e.iter().map(|v| v * 1e3).collect::<Vec<_>>();
    eprintln!("floor {:.3} um", floor * 1e3);
    eprintln!("RMS e_z um, delayed model {:?}", um(&e));
    eprintln!("RMS e_z um, delay left out {:?}", um(&e0));
    let near = 10.0 * floor;
    let reached = e
        .iter()
        .position(|&v| v < near)
        .unwrap_or_else(|| panic!("never within 10x of the floor {floor}: {e:?}"));
    assert!(
        e[..=reached].windows(2).all(|w| w[1] < w[0]),
        "not monotone before reaching the floor: {e:?}"
    );
    assert!(
        e[reached..].iter().all(|&v| v < near),
        "left the floor: {e:?}"
    );
    assert!(
        e0[10] > 10.0 * near,
        "without its delay the model learned too: {e0:?}"
    );
}
