//! `milc simulate --config C --ff ff_NN.csv --out trial_NN.csv`: play a
//! feedforward on the simulated axis (`milc::sim`) and record the trial as a
//! machine would; or, with `--excite`, record an identification run.

use std::path::PathBuf;

use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use milc::config::AxisConfig;
use milc::io::naming::{ff_index, trial_index};
use milc::io::table::{check_writable, format_csv, time_column};
use milc::io::{Feedforward, Trial, WritePlan};
use milc::sim::excite::{ExcitationKind, ExcitationSpec};
use milc::sim::{trial_seed, SimulationConfig, Simulator};
use milc::Error;

use super::common::{note, print_out, wrote};

/// `--excite` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExciteArg {
    /// Schroeder-phase multisine on every line of the band.
    Multisine,
    /// Maximum-length pseudo-random binary sequence.
    Prbs,
    /// Logarithmic sweep over the band.
    Chirp,
    /// Random-phase odd-odd multisine (lines k = 1 mod 4): non-excited lines show nonlinear distortion.
    OddOdd,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc simulate --ff runs/x/ff_03.csv --out runs/x/trial_03.csv   # the run folder's axis.toml\n  milc simulate -c axis.toml --excite multisine --periods 6 --out id.csv\n(--period-s is in seconds, as in identify; --periods a count; the old --period, s, is still taken)"
)]
pub struct Args {
    /// Axis configuration (TOML) with kind = "two_mass"; its [simulation] section sets the realism.
    /// Default: the run folder's axis.toml (the folder of --ff, else of --out).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// The feedforward to play (t, r_d, r, u). Optional with --excite (then the axis holds 0).
    #[arg(long, required_unless_present = "excite")]
    pub ff: Option<PathBuf>,
    /// Where to write the trial (or the identification record with --excite).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Noise seed (default: the config's seed mixed with the NN of trial_NN.csv).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Trial index j of a learning run (the lead error's drift, [simulation.lead_error]
    /// growth_per_trial); default: the NN of --ff ff_NN.csv, else of --out trial_NN.csv, else 0.
    #[arg(long)]
    pub trial: Option<u32>,
    /// Ignore [simulation]: the ideal linear axis of the nominal model.
    #[arg(long)]
    pub ideal: bool,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
    /// Simulate although the run's [plant], [controller], [axis] or method changed since its last step.
    #[arg(long)]
    pub accept_changed_model: bool,
    /// Record an identification run: this excitation is added to the force command; writes t, tau, y_m, y_t, x.
    #[arg(long, value_enum)]
    pub excite: Option<ExciteArg>,
    /// Peak of the excitation, cmd (force-command units; a 0.5 g move of the shipped axis takes about 1.25).
    /// The default is large enough that Coulomb friction (a damper of F_c/v_s at small velocity) does not dominate the record.
    #[arg(long, default_value_t = 10.0)]
    pub amplitude: f64,
    /// Lower edge of the excitation band, Hz.
    #[arg(long, default_value_t = 2.0)]
    pub f_min: f64,
    /// Upper edge of the excitation band, Hz.
    #[arg(long, default_value_t = 1000.0)]
    pub f_max: f64,
    /// Period of the excitation, s.
    #[arg(
        long = "period-s",
        alias = "period",
        value_name = "SECONDS",
        default_value_t = 1.0
    )]
    pub period: f64,
    /// Number of periods (without --ff; with --ff the feedforward's length is used).
    #[arg(long, default_value_t = 5)]
    pub periods: usize,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    // The recorder is the one command that writes a trial_* file; never
    // over its inputs, over an existing record only with --overwrite. The
    // folder is locked, and a torn pair beside the feedforward repaired,
    // before the first input is read (issue 23: a torn ff_03.csv was once
    // played, then removed by this run's own repair, its trial kept).
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.recording(&a.out);
    if let Some(f) = &a.ff {
        plan.input(f);
    }
    plan.lock()?;
    let folder = milc::run::folder_of(a.ff.as_ref().unwrap_or(&a.out));
    let rc = milc::run::resolve(a.config.as_deref(), folder, a.accept_changed_model)?;
    if rc.source == milc::run::ConfigSource::RunFolder {
        note!("milc: using the run's configuration {}", rc.path.display());
    }
    let (cfg, config_path): (AxisConfig, PathBuf) = (rc.config, rc.path);
    plan.input(&config_path);
    let sim_cfg = if a.ideal {
        SimulationConfig::ideal()
    } else {
        SimulationConfig::from_axis(&cfg, &config_path)?
    };
    let seed = a
        .seed
        .unwrap_or_else(|| trial_seed(sim_cfg.seed, trial_index(&a.out).map(|(nn, _)| nn)));
    let trial = a
        .trial
        .or_else(|| a.ff.as_deref().and_then(ff_index))
        .or_else(|| trial_index(&a.out).map(|(nn, _)| nn))
        .unwrap_or(0);
    let ts = cfg.ts();
    let fs = cfg.axis.sample_rate_hz;
    let ff = match &a.ff {
        Some(p) => Some(Feedforward::read(p, Some(ts)).map_err(|e| {
            // A reference (t, r_d) is what `init` turns into ff_00.csv.
            if milc::io::Reference::read(p, Some(ts)).is_ok() {
                e.with_context(format!(
                    "{} is a reference (t, r_d), not a feedforward: start a run with `milc init --config C --reference {} --out DIR` and play DIR/ff_00.csv",
                    p.display(),
                    p.display()
                ))
            } else {
                e
            }
        })?),
        None => None,
    };
    // The axis stands at rest at r_d(0) before the trial (the model's zero state).
    let mut sim = Simulator::new(&cfg, sim_cfg, &config_path)?.at_trial(trial);
    if let Some(p0) = ff.as_ref().and_then(|f| f.r_d.first()) {
        sim = sim.starting_at(*p0);
    }
    let excitation = match a.excite {
        None => None,
        Some(kind) => {
            let mut spec = ExcitationSpec {
                kind: match kind {
                    ExciteArg::Multisine => ExcitationKind::Multisine,
                    ExciteArg::Prbs => ExcitationKind::Prbs,
                    ExciteArg::Chirp => ExcitationKind::Chirp,
                    ExciteArg::OddOdd => ExcitationKind::OddOdd,
                },
                amplitude: a.amplitude,
                f_min_hz: a.f_min,
                f_max_hz: a.f_max,
                period_s: a.period,
                periods: a.periods,
            };
            let mut x = match &ff {
                Some(f) => {
                    spec.periods = f.len().div_ceil(spec.period_samples(fs).max(1));
                    spec.generate(fs)?
                }
                None => spec.generate(fs)?,
            };
            if let Some(f) = &ff {
                x.truncate(f.len());
            }
            Some(x)
        }
    };
    let n = ff
        .as_ref()
        .map(|f| f.len())
        .or(excitation.as_ref().map(|x| x.len()))
        .ok_or_else(|| Error::Usage("nothing to play: pass --ff or --excite".into()))?;
    let zeros = vec![0.0; n];
    let (r, u) = match &ff {
        Some(f) => (f.r.as_slice(), f.u.as_slice()),
        None => (zeros.as_slice(), zeros.as_slice()),
    };
    plan.check()?;
    let bar = progress_bar(n);
    let rec = sim.run(r, u, excitation.as_deref(), seed, &mut |k| {
        bar.set_position(k as u64)
    })?;
    bar.finish_and_clear();
    let (bytes, summary) = match (&excitation, ff) {
        (Some(x), _) => {
            let t = time_column(n, ts);
            let cols: [(&str, &[f64]); 5] = [
                ("t", &t),
                ("tau", &rec.tau),
                ("y_m", &rec.y_m),
                ("y_t", &rec.y_t),
                ("x", x),
            ];
            check_writable(&a.out, &cols)?;
            let line = milc::sim::summary::record_summary(&a.out, ts, &rec.tau);
            (format_csv(&cols), line)
        }
        (None, Some(f)) => {
            let t = Trial {
                ts,
                r_d: f.r_d,
                r: f.r,
                u: f.u,
                y_m: rec.y_m,
                y_t: rec.y_t,
                u_c: Some(rec.u_c),
                tau: Some(rec.tau),
            };
            (
                t.checked_csv(&a.out)?,
                milc::sim::summary::trial_summary(&a.out, &t),
            )
        }
        (None, None) => unreachable!("n was found"),
    };
    // Printed before the commit: a full stdout writes nothing.
    print_out(&format!("{summary}\n"))?;
    plan.commit(&[&bytes])?;
    wrote(
        &a.out,
        if excitation.is_some() {
            "identification record"
        } else {
            "trial"
        },
    );
    Ok(())
}

/// A bar on stderr for long runs; indicatif hides it when stderr is not a terminal.
fn progress_bar(n: usize) -> ProgressBar {
    if n < 200_000 {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(n as u64), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("simulating {bar:40} {pos}/{len} samples ({eta})")
    {
        bar.set_style(style);
    }
    bar
}
