//! `milc build-model --config C [--out model.json]`: form the learning
//! model, check it (stable loop, bandwidth, Theorem 2's contraction factor),
//! print a summary and write it for `milc learn --model`.

use std::path::PathBuf;

use std::fmt::Write as _;

use milc::io::WritePlan;
use milc::law::convergence::{Verdict, SETTLING_PROBE_MAX};
use milc::law::model_file::ModelFile;
use milc::law::riccati::Settling;
use nalgebra::Complex;
use serde_json::json;

use super::common::{load_config, print_out, wrote, FormatArg, MethodArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  milc build-model -c configs/axis_x.toml                 # check the learning model\n  milc build-model -c configs/axis_x.toml --out model.json"
)]
pub struct Args {
    /// Axis configuration (TOML).
    /// Default: the run folder's axis.toml, when the current folder is one.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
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
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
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
    let config = super::common::config_or_run(a.config.as_deref())?;
    // A model is regenerated freely, but never over a recording or a feedforward.
    if let Some(out) = &a.out {
        let name = out.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with("trial_") || name.starts_with("ff_") {
            return Err(milc::Error::Usage(format!(
                "{}: refusing to write a model over a trial, a feedforward or the config; choose another --out (e.g. model.json)",
                out.display()
            ))
            .into());
        }
    }
    // The config is an input (never overwritten, whatever its spelling);
    // an existing --out needs --overwrite. Checked before the work.
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(&config);
    if let Some(out) = &a.out {
        plan.output(out);
    }
    let cfg = load_config(&config, a.method, None)?;
    let method = cfg.learning.method;
    let (blocks, model) = cfg.learning_model(&config, method)?;
    plan.check()?;
    if a.samples < 2 {
        return Err(milc::Error::Usage("--samples must be at least 2".into()).into());
    }
    let bw = blocks.position_bandwidth_hz()?;
    let cl = blocks.closed_loop_poles()?;
    let h = &model.h;
    let est = milc::law::budget::lifted_cost(h.n_inputs(), h.n_outputs(), a.samples);
    let spin = super::common::spinner_for(est, "the contraction factor (dense)");
    let contraction = milc::law::convergence::contraction(&model.h, &model.weights, a.samples)?;
    if let Some(s) = spin {
        s.finish_and_clear();
    }
    // How far from the horizon's end the Riccati gains still change: the
    // O(N) solver stores only these (App. A, NOTES-riccati "What this buys").
    let settling = milc::law::convergence::gain_settling(&model.h, &model.weights)?;
    let settle = match settling {
        Settling::Stationary(l) => Some(l),
        Settling::NotWithin(_) => None,
    };
    let pz_zeros = blocks.pz_tf.try_zeros()?;
    let nmp = pz_zeros.iter().filter(|z| z.norm() > 1.0).count();
    let blocks_poles = [
        ("P_x", blocks.px.try_poles()?),
        ("P_z", blocks.pz_tf.try_poles()?),
        ("P_M", blocks.pm.try_poles()?),
        ("closed position loop", cl.clone()),
        ("learning model H", model.h.try_poles()?),
    ];
    // Theorem 2's factor is that of the plain update `f_{j+1} = L_u f_j +
    // L_e e_j`; what Q, its form and the gain do to it (frequency domain,
    // model = plant): the standard form's map `(1 - g) I + g Q_f T` has
    // norm at most `1 - g + g ||T||` (0 <= Q_f <= 1); the increment form
    // freezes the filtered band (factor -> 1 there).
    let gain = cfg.learning.gain.unwrap_or(1.0);
    let has_q = cfg.learning.q_cutoff_hz.is_some();
    let form = cfg.learning.q_form;
    let bound_with_q = match (has_q, form) {
        (true, milc::law::QForm::Increment) => None,
        _ => Some(1.0 - gain + gain * contraction.factor),
    };
    let q_note = match (has_q, form) {
        (false, _) if gain == 1.0 => "no [learning] q_cutoff_hz and gain 1: this is the iteration as built".to_string(),
        (false, _) => format!(
            "ignores the gain {gain}: with it the map (1 - g) I + g T has norm <= {:.6e}",
            1.0 - gain + gain * contraction.factor
        ),
        (true, milc::law::QForm::Standard) => format!(
            "ignores the filter [learning] q_cutoff_hz and the gain {gain}: in the standard form a zero-phase Q (0 <= Q_f <= 1) keeps the norm <= 1 - g + g x factor = {:.6e} (frequency domain, model = plant); milc certify checks the measured plant line by line",
            1.0 - gain + gain * contraction.factor
        ),
        (true, milc::law::QForm::Increment) => format!(
            "ignores the filter [learning] q_cutoff_hz (increment form, gain {gain}): the filtered band is frozen, its factor tends to 1 there; milc certify checks it line by line"
        ),
    };
    // A plant from the datasheet: the two-mass values it stands for, in
    // the units a `kind = "two_mass"` section takes (issue 22).
    let derived = match &cfg.plant {
        milc::plant::PlantConfig::Physical(ph) => Some(json!({
            "newton_per_cmd": ph.newton_per_cmd(),
            "params": ph.two_mass(),
        })),
        _ => None,
    };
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
        "contraction_factor": contraction.factor,
        "contraction_relative_error": contraction.relative_error,
        "contraction_ceiling": contraction.ceiling,
        "contraction_includes_q": !has_q && gain == 1.0,
        "contraction_bound_with_q_and_gain": bound_with_q,
        "monotone_convergence": contraction.verdict == Verdict::Monotone,
        "contraction_samples": a.samples,
        "riccati_settling_samples": settle,
        "riccati_settling_probe_max": SETTLING_PROBE_MAX,
        "digest": model.digest(),
        "two_mass_derived": derived,
    });
    let mut s = String::new();
    match a.format {
        FormatArg::Json => {
            let _ = writeln!(s, "{}", serde_json::to_string_pretty(&summary)?);
        }
        FormatArg::Text => {
            let _ = writeln!(
                s,
                "axis {} at {} Hz: {:?} learning model, {} states, {} inputs, {} outputs",
                cfg.axis.name,
                cfg.axis.sample_rate_hz,
                method,
                model.h.n_states(),
                model.h.n_inputs(),
                model.h.n_outputs()
            );
            if let milc::plant::PlantConfig::Physical(ph) = &cfg.plant {
                let t = ph.two_mass();
                let _ = writeln!(
                    s,
                    "  [plant] physical: {:.10e} N per cmd at the nut; as kind = \"two_mass\": m_motor = {:.10e}, m_table = {:.10e} (cmd s^2/mm), k_s = {:.10e} (cmd/mm), c_s = {:.10e}, c_motor = {:.10e}, c_table = {:.10e} (cmd s/mm)",
                    ph.newton_per_cmd(),
                    t.m_motor,
                    t.m_table,
                    t.k_s,
                    t.c_s,
                    t.c_motor,
                    t.c_table
                );
            }
            for (k, p) in &blocks_poles {
                let _ = writeln!(s, "  poles of {k}: {}", roots_text(p));
            }
            let _ = writeln!(
                s,
                "  zeros of P_z: {} ({} outside the unit circle: non-minimum phase, hence the noncausal r_0)",
                roots_text(&pz_zeros),
                nmp
            );
            let _ = writeln!(s, "  P_z DC gain: {:.12}", blocks.pz_tf.dcgain());
            let _ = writeln!(
                s,
                "  closed position loop: stable (largest pole magnitude {:.6}), -3 dB bandwidth {:.2} Hz",
                blocks.position_loop()?.spectral_radius(),
                bw
            );
            let c = &contraction;
            let digits = c.true_digits();
            let ceiling = c
                .ceiling
                .map(|v| format!(", ceiling w_r/(w_r+w_s) = {v:.6e}"))
                .unwrap_or_default();
            let verdict = match c.verdict {
                Verdict::Monotone => "< 1: f_j converges monotonically (checked)",
                Verdict::NotGuaranteed => {
                    "= 1 within its error: no contraction guaranteed by Theorem 2 on the model alone (w_s weighs the size of f, not the step: a filter and gain from `milc tune` are the robust knobs); with w_s = 0 ||e_j||_Wq still never increases"
                }
            };
            let _ = writeln!(
                s,
                "  Theorem 2: ||L_u - L_e H||_2 = {:.*e} (relative error <= {:.0e}{ceiling}) for N = {}: {verdict}",
                digits.saturating_sub(1),
                c.factor,
                c.relative_error,
                a.samples
            );
            let _ = writeln!(s, "    (the plain update: {q_note})");
            let _ = match settle {
                Some(l) => writeln!(
                    s,
                    "  Riccati gains stationary (within 1e-12 of the DARE solution's) beyond {l} samples from the trial's end ({:.3} s)",
                    l as f64 * blocks.ts
                ),
                None => writeln!(
                    s,
                    "  Riccati gains not stationary within {SETTLING_PROBE_MAX} samples (probe bound): a trial keeps all its N gain steps ({} bytes per sample)",
                    8 * model.h.n_inputs() * (model.h.n_states() + model.h.n_inputs())
                ),
            };
            let _ = writeln!(s, "  model digest {}", model.digest());
            if let Some(out) = &a.out {
                let _ = writeln!(s, "wrote {}", out.display());
            }
        }
    }
    // Printed before the model is committed: a full stdout writes nothing.
    print_out(&s)?;
    if a.out.is_some() {
        let mf = ModelFile::new(&model, cfg.learning.solver, summary.clone());
        plan.commit(&[&mf.to_json()])?;
        if let Some(out) = &a.out {
            wrote(out, "learning model");
        }
    }
    Ok(())
}
