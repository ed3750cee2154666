//! `milc certify --config C --frf FRF.csv`: the learning iteration's
//! convergence factor per measured line, with the measured plant in place
//! of the model (the numerics are in `milc::certify`).

use std::fmt::Write as _;

use anyhow::Context as _;
use std::path::PathBuf;

use milc::certify::{self, Certificate, MarginKind, Uncertified, Verdict};
use milc::ident::frf_file::read_frf_csv;
use milc::io::WritePlan;
use milc::law::QForm;

use super::common::{load_config, note, print_out, wrote, FormatArg, MethodArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example (excite -> identify --frf -> certify -> learn):\n  milc simulate -c axis.toml --excite multisine --out id.csv\n  milc identify id.csv -c axis.toml --frf frf.csv\n  milc certify -c axis.toml --frf frf.csv --format json   # recommended_q_cutoff_hz"
)]
pub struct Args {
    /// Axis configuration (TOML): the loop, the model, the weights and the filter to certify.
    /// Default: the run folder's axis.toml, when the current folder is one.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Measured FRF, as written by `milc identify REC --frf FRF.csv`.
    #[arg(long)]
    pub frf: PathBuf,
    /// Override the config's [learning] method.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Output format on stdout.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
    /// Write the factor against frequency as SVG here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Trial budget K: the growth of the error is counted over K trials.
    #[arg(long, default_value_t = certify::DEFAULT_TRIAL_BUDGET)]
    pub trials: usize,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let config = super::common::config_or_run(a.config.as_deref())?;
    // The figure is one write plan, checked before the computation (issue
    // 23): never over the config or the FRF (by path or identity), an
    // existing file only with --overwrite, the folder locked.
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(&config).input(&a.frf);
    if let Some(p) = &a.plot {
        milc::io::naming::check_plot_path(p, false)?;
        plan.output(p);
        plan.check()?;
    }
    let cfg = load_config(&config, a.method, None)?;
    let frf = read_frf_csv(&a.frf)?;
    let cert = certify::certify_band(&cfg, &frf, &cfg.learning, a.trials)
        .with_context(|| format!("certifying with {}", a.frf.display()))?;
    let svg = match &a.plot {
        Some(_) => Some(certify::plot::certificate_svg(&cert)?),
        None => None,
    };
    let out = match a.format {
        FormatArg::Json => serde_json::to_string_pretty(&cert)? + "\n",
        FormatArg::Text => text(&a, &config, &cert),
    };
    // Printed before the commit: a full stdout writes nothing.
    print_out(&out)?;
    if let (Some(p), Some(svg)) = (&a.plot, svg) {
        plan.commit(&[svg.as_bytes()])?;
        wrote(p, "figure");
    }
    for w in &cert.warnings {
        note!("milc: warning: {w}");
    }
    Ok(())
}

fn bands(b: &[[f64; 2]]) -> String {
    if b.is_empty() {
        return "none".into();
    }
    b.iter()
        .map(|[lo, hi]| span(*lo, *hi))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A factor: 4 decimals, or 3 significant digits in e-notation when large.
fn num(v: f64) -> String {
    if v.abs() >= 1e4 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

fn span(lo: f64, hi: f64) -> String {
    if lo == hi {
        format!("{lo:.1} Hz")
    } else {
        format!("{lo:.1}-{hi:.1} Hz")
    }
}

/// Rows of the verdict table before it is cut short.
const VERDICT_ROWS: usize = 16;

/// Runs of lines with the same verdict.
fn verdict_runs(c: &Certificate) -> Vec<(Verdict, f64, f64)> {
    let mut out: Vec<(Verdict, f64, f64)> = Vec::new();
    for l in &c.lines {
        match out.last_mut() {
            Some(r) if r.0 == l.verdict => r.2 = l.f_hz,
            _ => out.push((l.verdict, l.f_hz, l.f_hz)),
        }
    }
    out
}

fn text(a: &Args, config: &std::path::Path, c: &Certificate) -> String {
    let mut s = String::new();
    let f = &c.lines;
    let margin = match c.margin {
        MarginKind::FQuantile => format!(
            "{} periods, {:.0} % discs (F quantile)",
            c.blocks.unwrap_or(0),
            100.0 * c.margin_confidence
        ),
        MarginKind::Gaussian => format!("{:.0} % Gaussian discs", 100.0 * c.margin_confidence),
        MarginKind::CoherenceStd => format!(
            "old FRF file: margin {} x the coherence formula's std",
            certify::MARGIN_SIGMAS
        ),
        MarginKind::None => "no margin (no standard deviation)".into(),
    };
    let _ = writeln!(
        s,
        "certify     {} with {} ({:?}; {} lines, {:.2} .. {:.2} Hz; {margin})",
        config.display(),
        a.frf.display(),
        c.method,
        f.len(),
        f[0].f_hz,
        f[f.len() - 1].f_hz
    );
    let filter = match &c.q_cutoff_hz {
        Some(q) => format!("q_cutoff_hz = {q:?}"),
        None => "no filter".into(),
    };
    let form = match c.q_form {
        QForm::Standard => "standard form",
        QForm::Increment => "increment form",
    };
    let _ = writeln!(
        s,
        "iteration   {form}, gain {}, {filter}; over K = {} trials, growth allowance {}",
        c.gain, c.trial_budget, c.growth_allowance
    );
    let _ = writeln!(
        s,
        "  plain update (no filter, gain 1): one-step factor of the Q-weighted error up to {} at {:.1} Hz, spectral radius up to {}",
        num(c.contraction_max),
        c.contraction_max_hz,
        num(c.spectral_radius_max)
    );
    let m = &c.summary;
    let _ = writeln!(
        s,
        "certified   {} up to {} trials: worst spectral radius {} at {:.1} Hz, worst growth G_K {} at {:.1} Hz ({} the allowance {}; within the margin, certified lines)",
        if m.certified { "yes" } else { "no" },
        c.trial_budget,
        num(m.worst_rho),
        m.worst_rho_hz,
        num(m.worst_growth),
        m.worst_growth_hz,
        if m.worst_growth <= c.growth_allowance { "within" } else { "above" },
        c.growth_allowance
    );
    let _ = writeln!(s, "verdicts    (as built, measured plant)");
    let runs = verdict_runs(c);
    for (v, lo, hi) in runs.iter().take(VERDICT_ROWS) {
        let _ = writeln!(s, "  {:>20}  {}", span(*lo, *hi), v.words());
    }
    if runs.len() > VERDICT_ROWS {
        let _ = writeln!(
            s,
            "  ... {} more runs up to {:.1} Hz (--format json has every line)",
            runs.len() - VERDICT_ROWS,
            f[f.len() - 1].f_hz
        );
    }
    let _ = writeln!(s, "diverging   {}", bands(&c.diverging_bands_hz));
    let _ = writeln!(s, "growing     {}", bands(&c.growing_bands_hz));
    let unc: Vec<String> = m
        .uncertified_bands
        .iter()
        .map(|b| {
            format!(
                "{} ({})",
                span(b.lo_hz, b.hi_hz),
                match b.reason {
                    Uncertified::NotMeasured => "not measured",
                    Uncertified::Noisy => "too noisy",
                    Uncertified::EncoderFloor => "at the encoder floor",
                }
            )
        })
        .collect();
    let _ = writeln!(s, "uncertified {}", unc.join(", "));
    match (c.recommended_q_cutoff_hz, c.recommended_growth_worst) {
        (Some(fc), Some(g)) => {
            let with = f
                .iter()
                .filter(|l| l.verdict.is_certified())
                .filter_map(|l| l.growth_with_recommended_q)
                .fold(0.0, f64::max);
            let _ = writeln!(
                s,
                "recommend   [learning] q_cutoff_hz = {fc}   ({form}, gain {}: growth over {} trials {} on the measured plant, {} within the margin, {} the allowance {}; certified lines only)",
                c.gain,
                c.trial_budget,
                num(with),
                num(g),
                if g <= c.growth_allowance { "within" } else { "above" },
                c.growth_allowance
            );
        }
        _ => {
            let _ = writeln!(
                s,
                "recommend   no filter needed on the certified lines (the uncertified bands above are not covered)"
            );
        }
    }
    s
}
