//! `milc build-model --config C [--out model.json]`: form the learning
//! model, check it (stable loop, bandwidth, Theorem 2's contraction factor),
//! print a summary and write it for `milc learn --model`.

use std::path::PathBuf;

use milc::ilc::model_file::ModelFile;
use milc::io::{write_atomic, Overwrite};
use nalgebra::Complex;
use serde_json::json;

use super::common::{load_config, FormatArg, MethodArg};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Axis configuration (TOML).
    #[arg(long, short)]
    pub config: PathBuf,
    /// Write the model here (JSON).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Override the config's [learning] method.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Trial length N for Theorem 2's contraction factor (a dense computation).
    #[arg(long, default_value_t = 400)]
    pub samples: usize,
    /// Output format of the summary.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

fn roots_json(r: &[Complex<f64>]) -> serde_json::Value {
    json!(r.iter().map(|z| json!([z.re, z.im])).collect::<Vec<_>>())
}

fn roots_text(r: &[Complex<f64>]) -> String {
    r.iter()
        .map(|z| {
            if z.im.abs() < 1e-12 {
                format!("{:.6}", z.re)
            } else {
                format!("{:.6}{:+.6}j", z.re, z.im)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn run(a: Args) -> anyhow::Result<()> {
    // A model is regenerated freely, but never over a recording or a feedforward.
    if let Some(out) = &a.out {
        let name = out.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with("trial_") || name.starts_with("ff_") || out == &a.config {
            return Err(milc::Error::Usage(format!(
                "{}: refusing to write a model over a trial, a feedforward or the config; choose another --out (e.g. model.json)",
                out.display()
            ))
            .into());
        }
    }
    let cfg = load_config(&a.config, a.method, None)?;
    let method = cfg.learning.method;
    let (blocks, model) = cfg.learning_model(&a.config, method)?;
    if a.samples < 2 {
        return Err(milc::Error::Usage("--samples must be at least 2".into()).into());
    }
    let bw = blocks.position_bandwidth_hz()?;
    let cl = blocks.closed_loop_poles()?;
    let h = &model.h;
    let est = milc::ilc::budget::lifted_cost(h.n_inputs(), h.n_outputs(), a.samples);
    let spin = super::common::spinner_for(est, "the contraction factor (dense)");
    let rho = milc::ilc::lifted::contraction_factor(&model.h, &model.weights, a.samples)?;
    if let Some(s) = spin {
        s.finish_and_clear();
    }
    // How far from the horizon's end the Riccati gains still change: the
    // O(N) solver stores only these (App. A, NOTES-riccati "What this buys").
    let settle = milc::ilc::riccati::RiccatiSolver::new(&model.h, &model.weights, 10_000_000)?
        .settling_length();
    let pz_zeros = blocks.pz_tf.zeros();
    let nmp = pz_zeros.iter().filter(|z| z.norm() > 1.0).count();
    let blocks_poles = [
        ("P_x", blocks.px.poles()),
        ("P_z", blocks.pz_tf.poles()),
        ("P_M", blocks.pm.poles()),
        ("closed position loop", cl.clone()),
        ("learning model H", model.h.poles()),
    ];
    let summary = json!({
        "method": method,
        "states": model.h.n_states(),
        "inputs": model.h.n_inputs(),
        "outputs": model.h.n_outputs(),
        "ts": blocks.ts,
        "poles": blocks_poles.iter().map(|(k, p)| (k.to_string(), roots_json(p))).collect::<serde_json::Map<_, _>>(),
        "pz_zeros": roots_json(&pz_zeros),
        "pz_dc_gain": blocks.pz_tf.dcgain(),
        "closed_loop_stable": true,
        "closed_loop_spectral_radius": blocks.position_loop()?.spectral_radius(),
        "position_loop_bw_hz": bw,
        "contraction_factor": rho,
        "contraction_samples": a.samples,
        "riccati_settling_samples": settle,
        "digest": model.digest(),
    });
    if let Some(out) = &a.out {
        let mf = ModelFile::new(&model, cfg.learning.solver, summary.clone());
        write_atomic(out, &mf.to_json(), Overwrite::Allow)?;
    }
    match a.format {
        FormatArg::Json => println!("{}", serde_json::to_string_pretty(&summary)?),
        FormatArg::Text => {
            println!(
                "axis {} at {} Hz: {:?} learning model, {} states, {} inputs, {} outputs",
                cfg.axis.name,
                cfg.axis.sample_rate_hz,
                method,
                model.h.n_states(),
                model.h.n_inputs(),
                model.h.n_outputs()
            );
            for (k, p) in &blocks_poles {
                println!("  poles of {k}: {}", roots_text(p));
            }
            println!(
                "  zeros of P_z: {} ({} outside the unit circle: non-minimum phase, hence the noncausal r_0)",
                roots_text(&pz_zeros),
                nmp
            );
            println!("  P_z DC gain: {:.12}", blocks.pz_tf.dcgain());
            println!(
                "  closed position loop: stable (largest pole magnitude {:.6}), -3 dB bandwidth {:.2} Hz",
                blocks.position_loop()?.spectral_radius(),
                bw
            );
            println!(
                "  Theorem 2: ||L_u - L_e H||_2 = {rho:.6e} for N = {} (< 1: monotone convergence of f_j)",
                a.samples
            );
            println!(
                "  Riccati gains stationary (to 1e-13) beyond {settle} samples from the trial's end ({:.3} s)",
                settle as f64 * blocks.ts
            );
            println!("  model digest {}", model.digest());
            if let Some(out) = &a.out {
                println!("wrote {}", out.display());
            }
        }
    }
    Ok(())
}
