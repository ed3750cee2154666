//! What several subcommands share: loading the config with overrides,
//! choosing the output path, printing figures.

use std::path::Path;

use clap::ValueEnum;
use milc::config::AxisConfig;
use milc::law::{Method, SolverKind as Solver};

/// `--method` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Multivariable ILC: learns [u; r] from [e_c; e_z] (eq. 27).
    Milc,
    /// Direct ILC: learns u from e_z only (App. B).
    Dilc,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Milc => Method::Milc,
            MethodArg::Dilc => Method::Dilc,
        }
    }
}

/// `--solver` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// O(N) finite-horizon LQ (the default).
    Riccati,
    /// Dense lifted matrices, O(N^3): small N and checking only.
    Lifted,
}

impl From<SolverArg> for Solver {
    fn from(s: SolverArg) -> Self {
        match s {
            SolverArg::Riccati => Solver::Riccati,
            SolverArg::Lifted => Solver::Lifted,
        }
    }
}

/// `--format` values for commands that print a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum FormatArg {
    #[default]
    Text,
    Json,
}

/// The config with the command line's overrides applied.
pub fn load_config(
    path: &Path,
    method: Option<MethodArg>,
    solver: Option<SolverArg>,
) -> milc::Result<AxisConfig> {
    let mut cfg = AxisConfig::load(path)?;
    if let Some(m) = method {
        cfg.learning.method = m.into();
    }
    if let Some(s) = solver {
        cfg.learning.solver = s.into();
    }
    Ok(cfg)
}

/// A spinner on stderr for a computation estimated to take more than a few
/// seconds (indicatif hides it when stderr is not a terminal), with the
/// estimate said once in words either way.
pub fn spinner_for(
    cost: milc::law::budget::DenseCost,
    what: &str,
) -> Option<indicatif::ProgressBar> {
    use milc::law::budget::{available_memory, MEMORY_SHARE};
    // Beyond the memory budget the library refuses before any work.
    if cost.seconds < 3.0 || cost.bytes > MEMORY_SHARE * available_memory() {
        return None;
    }
    let seconds = cost.seconds;
    note!(
        "milc: {what}: about {} (dense O(N^3) work)",
        milc::law::budget::human_seconds(seconds)
    );
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_message(what.to_string());
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    Some(bar)
}

/// Print a command's result on stdout, before its files are committed, so
/// that a full device (`>/dev/full`) fails with nothing written and a retry
/// is not refused for files that exist (issue 15). A closed pipe
/// (`| head`) is not a failure: the files are still written.
pub fn print_out(text: &str) -> milc::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(milc::Error::io(
            Path::new("<stdout>"),
            std::io::Error::new(
                e.kind(),
                format!("cannot print the result ({e}); nothing was written"),
            ),
        )),
    }
}

/// `eprintln!` that never panics: a note or warning that cannot be printed
/// (stderr closed or full) must not turn a result or a refusal into a crash.
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}
pub(crate) use note;

/// Every command names each file it wrote, one line per file on stderr
/// (stdout carries the result, which may be piped), after the files are
/// committed (so the line is true): `milc: wrote PATH (what)`.
pub fn wrote(path: &Path, what: &str) {
    note!("milc: wrote {} ({what})", path.display());
}

/// The spinner of a lifted update of `n` samples (none for the O(N) solver).
pub fn update_spinner(
    settings: &milc::iteration::Settings,
    n: usize,
) -> Option<indicatif::ProgressBar> {
    if settings.solver != milc::law::SolverKind::Lifted {
        return None;
    }
    let h = &settings.model.h;
    let est = milc::law::budget::lifted_cost(h.n_inputs(), h.n_outputs(), n);
    spinner_for(est, "the lifted update")
}

/// `--overwrite` (and its old name `--force`): replace existing outputs,
/// and nothing else (issue 22: one flag, one meaning). Never an input, never
/// a recorded trial. `--force` once also silenced the divergence guard and
/// accepted a changed model: those are `learn --override-guard` and
/// `learn --accept-changed-model` now, so that redoing a step never
/// silences a safety check by the way.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct Overwrite {
    /// Replace existing output files (never an input or a recorded trial).
    #[arg(long)]
    overwrite: bool,
    /// Old name of --overwrite (replaces existing outputs only).
    #[arg(long, hide = true)]
    force: bool,
}

impl Overwrite {
    /// Whether existing outputs may be replaced; `--force` says once per
    /// command that it is `--overwrite` now and nothing more.
    pub fn get(&self) -> bool {
        static NOTED: std::sync::Once = std::sync::Once::new();
        if self.force {
            NOTED.call_once(|| {
                note!(
                    "milc: note: --force is --overwrite now: it replaces existing outputs and nothing else \
                     (learn: --override-guard learns through a guard refusal, --accept-changed-model across a model change)"
                )
            });
        }
        self.overwrite || self.force
    }
}

/// `--config`, else the run folder's `axis.toml` when the current folder is
/// a run folder (`build-model`, `certify` and `tune` in a run use its axis,
/// as `learn` does), said on stderr; else a usage error.
pub fn config_or_run(given: Option<&Path>) -> milc::Result<std::path::PathBuf> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let p = Path::new(milc::run::RUN_CONFIG);
    if p.is_file() {
        note!("milc: using the run's configuration {}", p.display());
        return Ok(p.to_path_buf());
    }
    Err(milc::Error::Usage(format!(
        "no --config given and no {} in the current folder (a run folder has one): pass --config axis.toml",
        milc::run::RUN_CONFIG
    )))
}
