//! `milc trajectory --config C --out ref.csv`: a jerk-limited S-curve
//! reference, forward then backward (Figure 8), at the config's sample rate.

use std::path::PathBuf;

use milc::config::AxisConfig;
use milc::io::{Reference, WritePlan};
use milc::trajectory::SCurveOptions;

use super::common::wrote;

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  milc trajectory -c configs/axis_x.toml --out ref.csv --step-mm 5 --steps 1 --dwell 0.02"
)]
pub struct Args {
    /// Axis configuration (TOML): gives the sample rate.
    #[arg(long, short)]
    pub config: PathBuf,
    /// Where to write the reference (t, r_d).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Length of one step, mm (negative: the first steps go backward).
    #[arg(long, default_value_t = SCurveOptions::default().step_mm, allow_negative_numbers = true)]
    pub step_mm: f64,
    /// Number of steps forward; as many follow backward.
    #[arg(long, default_value_t = SCurveOptions::default().steps)]
    pub steps: usize,
    /// Velocity limit, mm/s.
    #[arg(long, default_value_t = SCurveOptions::default().v_max)]
    pub v_max: f64,
    /// Acceleration limit, mm/s^2.
    #[arg(long, default_value_t = SCurveOptions::default().a_max)]
    pub a_max: f64,
    /// Jerk limit, mm/s^3.
    #[arg(long, default_value_t = SCurveOptions::default().jerk)]
    pub jerk: f64,
    /// Rest between two steps, s.
    #[arg(long, default_value_t = SCurveOptions::default().dwell_s)]
    pub dwell: f64,
    /// Rest before the first step, s.
    #[arg(long, default_value_t = SCurveOptions::default().lead_in_s)]
    pub lead_in: f64,
    /// Rest after the last step, s (the axis settles within the trial).
    #[arg(long, default_value_t = SCurveOptions::default().tail_s)]
    pub tail: f64,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(&a.config).output(&a.out);
    let cfg = AxisConfig::load(&a.config)?;
    let opts = SCurveOptions {
        step_mm: a.step_mm,
        steps: a.steps,
        v_max: a.v_max,
        a_max: a.a_max,
        jerk: a.jerk,
        dwell_s: a.dwell,
        lead_in_s: a.lead_in,
        tail_s: a.tail,
    };
    let reference = Reference {
        ts: cfg.ts(),
        r_d: opts.sample(cfg.ts())?,
    };
    let bytes = reference.checked_csv(&a.out)?;
    plan.check()?;
    plan.commit(&[&bytes])?;
    wrote(
        &a.out,
        &format!(
            "reference, {} samples, {:.3} s at {} Hz",
            reference.r_d.len(),
            (reference.r_d.len() - 1) as f64 * reference.ts,
            cfg.axis.sample_rate_hz
        ),
    );
    Ok(())
}
