//! `milc tune --config C --frf FRF.csv [--trial T.csv ...] --out TUNED.toml`:
//! `[learning]` chosen from the machine's own data (the numerics are in
//! `milc::tune`).

use std::fmt::Write as _;
use std::path::PathBuf;

use milc::ident::frf_file::read_frf_csv;
use milc::io::read::read_text;
use milc::io::{write_atomic, Overwrite, Trial};
use milc::tune::{self, Tuned, DEFAULT_TRIAL_BUDGET};

use super::common::{load_config, wrote, FormatArg, MethodArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example (excite -> identify --frf -> tune -> init -> learn):\n  milc simulate -c axis.toml --excite multisine --out id.csv\n  milc identify id.csv -c axis.toml --frf frf.csv\n  milc tune -c axis.toml --frf frf.csv --out tuned.toml\n  milc init -c tuned.toml --reference ref.csv --out run/"
)]
pub struct Args {
    /// Axis configuration (TOML) to tune; it is not changed.
    /// Default: the run folder's axis.toml, when the current folder is one.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Measured FRF, as written by `milc identify REC --frf FRF.csv`.
    #[arg(long)]
    pub frf: PathBuf,
    /// Recorded trials of one feedforward: two or more give the noise level
    /// (instead of the FRF file's); the first also gives the error the
    /// filter will leave.
    #[arg(long = "trial")]
    pub trials: Vec<PathBuf>,
    /// Where to write the tuned copy of the config.
    #[arg(long)]
    pub out: PathBuf,
    /// Trials the certificate must cover.
    #[arg(long, default_value_t = DEFAULT_TRIAL_BUDGET)]
    pub trials_budget: usize,
    /// Override the config's [learning] method.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Output format on stdout.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let config = super::common::config_or_run(a.config.as_deref())?;
    // The output must not be one of the inputs, whatever --overwrite says.
    let same = |p: &PathBuf| match (a.out.canonicalize(), p.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    };
    if let Some(p) = std::iter::once(&config)
        .chain([&a.frf])
        .chain(&a.trials)
        .find(|p| same(p))
    {
        return Err(milc::Error::Usage(format!(
            "--out {} is one of tune's inputs ({}): name a new file, e.g. tuned.toml",
            a.out.display(),
            p.display()
        ))
        .into());
    }
    let cfg = load_config(&config, a.method, None)?;
    let text = read_text(&config)?;
    let frf = read_frf_csv(&a.frf)?;
    let trials = a
        .trials
        .iter()
        .map(|p| Trial::read(p, Some(cfg.ts())))
        .collect::<milc::Result<Vec<_>>>()?;
    let t = tune::tune(&cfg, &frf, &trials, a.trials_budget)?;
    let toml = tune::tuned_toml(&text, &t)?;
    let ow = if a.overwrite.get() {
        Overwrite::Allow
    } else {
        Overwrite::Refuse
    };
    write_atomic(&a.out, toml.as_bytes(), ow)?;
    wrote(&a.out, "tuned config");
    let out = match a.format {
        FormatArg::Json => serde_json::to_string_pretty(&t)? + "\n",
        FormatArg::Text => text_report(&a, &config, &t),
    };
    use std::io::Write;
    std::io::stdout().write_all(out.as_bytes())?;
    for w in &t.warnings {
        eprintln!("milc: warning: {w}");
    }
    Ok(())
}

fn text_report(a: &Args, config: &std::path::Path, t: &Tuned) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "tune        {} with {}",
        config.display(),
        a.frf.display()
    );
    if let Some(c) = t.certified_max_cutoff_hz {
        let _ = writeln!(
            s,
            "certified   standard form, any gain <= 1, up to {c:.1} Hz for {} trials",
            t.trial_budget
        );
    }
    if let Some(u) = t.uncertified_from_hz {
        let why = match t.uncertified_reason.as_deref() {
            Some("EncoderFloor") => "the response is at the encoder's floor",
            Some("Noisy") => "too noisy",
            _ => "not measured",
        };
        let _ = writeln!(
            s,
            "uncertified from {u:.1} Hz ({why}): Q passes at most {:.0} % there",
            tune::Q_UNCERTIFIED * 100.0
        );
    }
    let _ = writeln!(s, "[learning]  (written to {})", a.out.display());
    let _ = writeln!(
        s,
        "  q_cutoff_hz      = {}   (was {})",
        t.q_cutoff_hz,
        was(t, "q_cutoff_hz")
    );
    let _ = writeln!(
        s,
        "  q_form           = \"standard\"   (was {})",
        was(t, "q_form")
    );
    let _ = writeln!(
        s,
        "  gain             = {}   (was {})",
        t.gain,
        was(t, "gain")
    );
    let _ = writeln!(
        s,
        "  noise_um         = [{:.4}, {:.4}]   (was {})",
        t.noise_um[0],
        t.noise_um[1],
        was(t, "noise_um")
    );
    let _ = writeln!(
        s,
        "  averaging_trials = {}   (was {})",
        t.averaging_trials,
        was(t, "averaging_trials")
    );
    let _ = writeln!(
        s,
        "floor       RMS e_z {:.4} um, e_c {:.4} um (the non-repeating error as measured; from an identification record, \
         taken while the axis moves all the time, an upper bound: at rest the encoder's quantisation repeats)",
        t.floor_um[1], t.floor_um[0]
    );
    let _ = writeln!(
        s,
        "expect      RMS e_z {:.4} um once converged{}",
        t.predicted_rms_e_z_um,
        if t.predicted_includes_stop_band {
            " (with the error above the cutoff from the first --trial)"
        } else {
            " plus the repeating error above the cutoff (give --trial to include it)"
        }
    );
    s
}

fn was<'a>(t: &'a Tuned, key: &str) -> &'a str {
    t.previous
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .unwrap_or("absent")
}
