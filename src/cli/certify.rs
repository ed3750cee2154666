//! `milc certify --config C --frf FRF.csv`: the learning iteration's
//! convergence factor per measured line, with the measured plant in place
//! of the model (the numerics are in `milc::certify`).

use std::fmt::Write as _;
use std::path::PathBuf;

use milc::certify::{self, Certificate};
use milc::ident::frf_file::read_frf_csv;
use milc::io::{write_atomic, Overwrite};

use super::common::{load_config, wrote, FormatArg, MethodArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example (excite -> identify --frf -> certify -> learn):\n  milc simulate -c axis.toml --excite multisine --out id.csv\n  milc identify id.csv -c axis.toml --frf frf.csv\n  milc certify -c axis.toml --frf frf.csv --format json   # recommended_q_cutoff_hz"
)]
pub struct Args {
    /// Axis configuration (TOML): the loop, the model, the weights and the filter to certify.
    #[arg(long, short)]
    pub config: PathBuf,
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
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = load_config(&a.config, a.method, None)?;
    let frf = read_frf_csv(&a.frf)?;
    let cert = certify::certify(&cfg, &frf)?;
    if let Some(p) = &a.plot {
        let svg = certify::plot::certificate_svg(&cert)?;
        write_atomic(p, svg.as_bytes(), Overwrite::Allow)?;
        wrote(p, "figure");
    }
    let out = match a.format {
        FormatArg::Json => serde_json::to_string_pretty(&cert)? + "\n",
        FormatArg::Text => text(&a, &cert),
    };
    use std::io::Write;
    std::io::stdout().write_all(out.as_bytes())?;
    for w in &cert.warnings {
        eprintln!("milc: warning: {w}");
    }
    Ok(())
}

fn bands(b: &[[f64; 2]]) -> String {
    if b.is_empty() {
        return "none".into();
    }
    b.iter()
        .map(|[lo, hi]| format!("{lo:.1}-{hi:.1} Hz"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn text(a: &Args, c: &Certificate) -> String {
    let mut s = String::new();
    let f = &c.lines;
    let _ = writeln!(
        s,
        "certify     {} with {} ({:?}; {} lines, {:.2} .. {:.2} Hz)",
        a.config.display(),
        a.frf.display(),
        c.method,
        f.len(),
        f[0].f_hz,
        f[f.len() - 1].f_hz
    );
    let _ = writeln!(
        s,
        "factor      largest singular value of the Q-weighted error map per trial (< 1: the error shrinks)"
    );
    let _ = writeln!(
        s,
        "  no filter          {:.4} at {:.1} Hz   (spectral radius of the f-map {:.4})",
        c.contraction_max, c.contraction_max_hz, c.spectral_radius_max
    );
    match (&c.q_cutoff_hz, c.contraction_max_with_q) {
        (Some(q), Some(v)) => {
            let _ = writeln!(s, "  config's filter    {v:.4}   (q_cutoff_hz = {q:?})");
        }
        _ => {
            let _ = writeln!(s, "  config's filter    none (no [learning] q_cutoff_hz)");
        }
    }
    let _ = writeln!(s, "diverging   {}", bands(&c.diverging_bands_hz));
    match c.recommended_q_cutoff_hz {
        Some(fc) => {
            let with = f
                .iter()
                .filter_map(|l| l.contraction_with_recommended_q)
                .fold(0.0, f64::max);
            let _ = writeln!(
                s,
                "recommend   [learning] q_cutoff_hz = {fc}   (factor {with:.4} on the measured plant; below 1 within {} standard deviations of the FRF)",
                c.margin_sigmas
            );
        }
        None => {
            let _ = writeln!(s, "recommend   no filter needed");
        }
    }
    s
}
