//! `milc identify REC.csv`: FRFs and a fitted `[plant]` section from an
//! identification record (SPEC "Subcommands"; the numerics are in
//! `milc::ident`).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::ValueEnum;

use milc::config::MachineConfig;
use milc::ident::{self, Averaging, IdentOptions, ModelKind, Reference};
use milc::io::WritePlan;
use milc::plant::PlantConfig;

use super::common::{note, print_out, wrote};
use milc::Error;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Text,
    Json,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Model {
    /// The six physical parameters of eq. (10).
    TwoMass,
    /// Discrete transfer functions of the orders given by --orders.
    Tf,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc identify data/twomass_multisine_a.csv --plot bode.svg --out plant.toml --frf frf.csv\n  milc identify id.csv --period-s 0.5                # the excitation's period, as simulate --period-s wrote it\n(--period-s is in seconds, as in simulate; the old --period N, in samples, is still taken)"
)]
pub struct Args {
    /// Identification record: columns t, tau, y_m, y_t and optionally x (the excitation).
    pub record: PathBuf,
    /// Axis configuration: its sample rate must match the record's; the
    /// nominal plant is printed beside the identified one. With a [trace]
    /// section, the record is the drive's trace export, read through it.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Write the identified [plant] section (TOML) here.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Write the measured P_x and P_z on the excited lines here (CSV: f_hz,
    /// real and imaginary parts, coherence, standard deviation), for `milc certify`.
    #[arg(long)]
    pub frf: Option<PathBuf>,
    /// Write a Bode figure (measured dots, fitted lines, coherence) as SVG here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Output format on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Period of the excitation, s, a whole number of samples (default: detected from x, or tau).
    #[arg(long = "period-s", value_name = "SECONDS", conflicts_with = "period")]
    pub period_s: Option<f64>,
    /// The old spelling: the period in samples.
    #[arg(long, hide = true)]
    pub period: Option<usize>,
    /// Ignore the excitation x and use tau as the reference (the direct
    /// estimate; biased in closed loop, for comparison).
    #[arg(long)]
    pub direct: bool,
    /// Welch averaging with this segment length (samples), even for a periodic excitation.
    #[arg(long)]
    pub welch: Option<usize>,
    /// Parametric model to fit.
    #[arg(long, value_enum, default_value_t = Model::TwoMass)]
    pub model: Model,
    /// Orders for --model tf: "NB_PX/NA_PX,NB_PZ/NA_PZ" (numerator/denominator degrees in z).
    #[arg(long, default_value = "3/4,3/3")]
    pub orders: String,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
    /// Fit no pure delay of P_x (by default one is fitted and reported).
    #[arg(long)]
    pub no_delay: bool,
    /// Print and write the [plant] section even when the fit does not
    /// explain the lines (by default it is then commented out).
    #[arg(long)]
    pub force_plant: bool,
}

/// `(nb, na)` of `P_x` and of `P_z`.
type Orders = ((usize, usize), (usize, usize));

fn parse_orders(s: &str) -> Result<Orders, Error> {
    let bad = || {
        Error::Usage(format!(
            "--orders {s:?}: expected NB/NA,NB/NA, e.g. 3/4,3/3"
        ))
    };
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(bad());
    }
    let one = |p: &str| -> Result<(usize, usize), Error> {
        let (a, b) = p.split_once('/').ok_or_else(bad)?;
        let nb = a.trim().parse().map_err(|_| bad())?;
        let na = b.trim().parse().map_err(|_| bad())?;
        if na == 0 || nb > na {
            return Err(Error::Usage(format!(
                "--orders {s:?}: need 1 <= NA and NB <= NA (a proper transfer function)"
            )));
        }
        // The bound every config check applies (build-model refused the
        // [plant] `--orders 33/33,3/3` wrote, issue 23).
        if na >= milc::plant::MAX_TF_LEN {
            return Err(Error::Usage(format!(
                "--orders {s:?}: NA = {na}; a [plant] transfer function has at most {} coefficients (degree {}), the bound build-model, init and learn apply: fit NA <= {} (fewer with a fitted delay, one coefficient per sample of delay; or --no-delay)",
                milc::plant::MAX_TF_LEN,
                milc::plant::MAX_TF_LEN - 1,
                milc::plant::MAX_TF_LEN - 1
            )));
        }
        Ok((nb, na))
    };
    Ok((one(parts[0])?, one(parts[1])?))
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let model = match a.model {
        Model::TwoMass => ModelKind::TwoMass,
        Model::Tf => {
            let (px, pz) = parse_orders(&a.orders)?;
            ModelKind::TransferFunctions { px, pz }
        }
    };
    // Every output is planned and checked before any work: the plot and
    // the [plant] file are written both or neither, never over an input.
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(&a.record);
    if let Some(c) = &a.config {
        plan.input(c);
    }
    if let Some(p) = &a.plot {
        milc::io::naming::check_plot_path(p, false)?;
    }
    for p in [&a.plot, &a.frf, &a.out].into_iter().flatten() {
        plan.output(p);
    }
    let cfg = a.config.as_deref().map(MachineConfig::load).transpose()?;
    // Through the config's [trace] when it has one.
    let rec = ident::read_record(&a.record, cfg.as_ref().zip(a.config.as_deref()))?;
    // After the inputs' checks, before the work.
    plan.check()?;
    let opts = IdentOptions {
        frf: ident::FrfOptions {
            period: match a.period_s {
                Some(p) => {
                    // Named as given (issue 23: 1e300 s was reported as
                    // "--period 18446744073709551615").
                    if p / rec.ts > rec.tau.len() as f64 {
                        return Err(milc::Error::Usage(format!(
                            "--period-s {p:?}: {:.6e} samples, longer than the record ({} samples, {:.3} s); give the excitation's period",
                            p / rec.ts,
                            rec.tau.len(),
                            rec.tau.len() as f64 * rec.ts
                        ))
                        .into());
                    }
                    Some(ident::frf::period_samples(p, rec.ts)?)
                }
                None => a.period,
            },
            direct: a.direct,
            welch_segment: a.welch,
        },
        model,
        fit_delay: !a.no_delay,
    };
    let id = ident::identify(&rec, &opts)
        .with_context(|| format!("identifying {}", a.record.display()))?;
    if a.out.is_some() {
        ident::check_fitted_pz(&id.plant, rec.ts)?;
    }
    let units = if cfg.is_some() {
        ident::RecordUnits::Machine
    } else {
        ident::RecordUnits::AsRecorded
    };
    // In the config's form: physical when it gives its plant so (issue 22).
    let plant = cfg
        .as_ref()
        .map_or(id.plant.clone(), |c| id.plant.in_form_of(&c.plant));
    if let Some(out) = &a.out {
        // What is written must load: the same check build-model applies
        // (a fitted delay adds coefficients beyond NA).
        plant.check(out, rec.ts).map_err(|e| {
            milc::Error::Usage(match a.model {
                Model::Tf => format!(
                    "--orders {:?}: the fitted [plant] would be refused when loaded ({e}); fit lower orders",
                    a.orders
                ),
                Model::TwoMass => format!(
                    "the fitted [plant] would be refused when loaded ({e}); nothing was written: check the record's units"
                ),
            })
        })?;
    }
    let mut section = ident::plant_toml(&plant)?;
    if !section.ends_with('\n') {
        section.push('\n');
    }
    let header = units.plant_header(&a.record.display().to_string());
    let toml_text = if id.plant_offered {
        format!("{header}\n{section}")
    } else if a.force_plant {
        format!(
            "{header}\n# written with --force-plant although the fit does not explain the lines: {}\n{section}",
            id.not_offered.join("; ")
        )
    } else {
        // Commented out: nobody learns with a wrong model by copy-paste.
        let commented: String = section.lines().map(|l| format!("# {l}\n")).collect();
        format!(
            "# NOT offered for pasting: the fit does not explain the lines ({}); `milc identify --force-plant` writes it\n{commented}",
            id.not_offered.join("; ")
        )
    };
    let svg = match &a.plot {
        Some(_) => Some(ident::plot::bode_svg(&id, units)?),
        None => None,
    };
    let frf = match &a.frf {
        Some(_) => Some(ident::frf_file::frf_csv(
            &ident::frf_file::MeasuredFrf::from_record_with_config(
                &id.record,
                &id.frfs,
                cfg.as_ref().zip(a.config.as_deref()),
            )?,
        )),
        None => None,
    };
    let out = match a.format {
        Format::Json => serde_json::to_string_pretty(&id.summary())? + "\n",
        Format::Text => text_report(&a, &id, cfg.as_ref(), units, &toml_text),
    };
    for w in &id.warnings {
        note!("milc: warning: {w}");
    }
    // Printed before the files are committed: a full stdout writes nothing.
    print_out(&out)?;
    let mut contents: Vec<&[u8]> = vec![];
    if let Some(svg) = &svg {
        contents.push(svg.as_bytes());
    }
    if let Some(f) = &frf {
        contents.push(f);
    }
    if a.out.is_some() {
        contents.push(toml_text.as_bytes());
    }
    plan.commit(&contents)?;
    for (p, what) in [
        (&a.plot, "Bode figure"),
        (&a.frf, "measured FRF"),
        (&a.out, "[plant] section"),
    ] {
        if let Some(p) = p {
            wrote(p, what);
        }
    }
    Ok(())
}

fn text_report(
    a: &Args,
    id: &ident::Identification,
    cfg: Option<&MachineConfig>,
    units: ident::RecordUnits,
    toml_text: &str,
) -> String {
    let mut s = String::new();
    let f = &id.frfs;
    let (kind, len, blocks) = match f.averaging {
        Averaging::Periodic { period, blocks } => {
            ("periodic, first period dropped", period, blocks)
        }
        Averaging::Welch { segment, blocks } => ("Welch, Hann, 50 % overlap", segment, blocks),
    };
    let reference = match f.reference {
        Reference::Excitation => "x (instrument: S_xy / S_xu)",
        Reference::Input => "tau (direct: S_uy / S_uu)",
    };
    let fl = &f.px.freq_hz;
    let _ = writeln!(
        s,
        "record      {}  ({:.1} Hz)",
        a.record.display(),
        1.0 / f.ts
    );
    let _ = writeln!(s, "averaging   {kind}: {blocks} blocks of {len} samples");
    let _ = writeln!(s, "reference   {reference}");
    let _ = writeln!(s, "units       {}", units.describe());
    let _ = writeln!(
        s,
        "lines       {} excited, {:.2} .. {:.2} Hz",
        fl.len(),
        fl[0],
        fl.last().unwrap()
    );
    let med = |v: &[f64]| {
        let mut w = v.to_vec();
        w.sort_by(|a, b| a.total_cmp(b));
        (w[0], w[w.len() / 2])
    };
    if f.px.coherence.iter().any(|c| c.is_nan()) {
        let _ = writeln!(
            s,
            "coherence   not estimated (fewer than {} usable periods)",
            ident::frf::MIN_BLOCKS_FOR_SPREAD
        );
    } else {
        let (cxm, cxd) = med(&f.px.coherence);
        let (czm, czd) = med(&f.pz.coherence);
        let _ = writeln!(
            s,
            "coherence   P_x min {cxm:.3} median {cxd:.3};  P_z min {czm:.3} median {czd:.3}"
        );
    }
    match &id.evidence {
        None => {
            let _ = writeln!(
                s,
                "noise       not estimated (needs a periodic excitation and at least {} periods)",
                ident::frf::MIN_BLOCKS_FOR_SPREAD
            );
        }
        Some(ev) => {
            let _ = writeln!(
                s,
                "noise       of the averaged spectrum, relative to the excited lines: tau {:.1} dB, y_m {:.1} dB, y_t {:.1} dB",
                ev.tau.noise_db, ev.y_m.noise_db, ev.y_t.noise_db
            );
            if ev.design == ident::noise::Design::Full {
                let _ = writeln!(s, "distortion  not measurable: every line of the band is excited (an odd-odd or random-odd multisine leaves lines out)");
            }
            for (name, l) in [("tau", &ev.tau), ("y_m", &ev.y_m), ("y_t", &ev.y_t)] {
                for (cls, v) in [("odd", &l.odd), ("even", &l.even)] {
                    if let Some(v) = v {
                        let _ = writeln!(
                            s,
                            "distortion  {name:<3} non-excited {cls:<4} lines {:6.1} dB (noise there {:6.1} dB): {}",
                            v.db,
                            v.noise_db,
                            if v.above_noise { "above the noise" } else { "at the noise" }
                        );
                    }
                }
            }
        }
    }
    let _ = writeln!(s);
    let m = &id.modes;
    let line = |s: &mut String, what: &str, v: &[ident::Mode]| {
        if v.is_empty() {
            let _ = writeln!(s, "  {what:<22} none found");
        }
        for md in v {
            let _ = writeln!(
                s,
                "  {what:<22} {:9.3} Hz   damping {:.4}",
                md.freq_hz, md.damping
            );
        }
    };
    let _ = writeln!(s, "P_x (tau -> motor velocity)");
    line(&mut s, "resonance", &m.px_resonances);
    line(&mut s, "antiresonance", &m.px_antiresonances);
    let _ = writeln!(s, "P_z (y_m -> y_t)");
    line(&mut s, "resonance (own fit)", &id.pz_own);
    line(&mut s, "resonance (model)", &m.pz_resonances);
    if let (Some(o), Some(x)) = (id.pz_own.first(), m.px_antiresonances.first()) {
        let _ = writeln!(
            s,
            "  model check            P_z's own resonance - P_x's antiresonance = {:+.3} Hz (0 for a two-mass plant)",
            o.freq_hz - x.freq_hz
        );
    }
    let _ = writeln!(
        s,
        "delay       {:.3e} s = {:.3} samples (P_x){}",
        id.delay_s + id.tf_delay_s,
        (id.delay_s + id.tf_delay_s) / f.ts,
        if a.no_delay {
            ", not fitted (--no-delay)"
        } else {
            ""
        }
    );
    let _ = writeln!(
        s,
        "line grid   {} (|P_x| w and |P_z| on the lines, most prominent first)",
        id.grid.describe()
    );
    if id.unmodelled.is_empty() {
        let _ = writeln!(s, "unmodelled  none found in the residuals");
    }
    for u in &id.unmodelled {
        let _ = writeln!(
            s,
            "unmodelled  mode {:9.3} Hz   damping {:.4}   (in {}'s residual, F = {:.1} > {:.1})",
            u.mode.freq_hz, u.mode.damping, u.frf, u.f_stat, u.f_crit
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "fit error   relative RMS |G - G_model| / |G_model|; SNR-weighted relative RMS; RMS dB; RMS deg"
    );
    for (name, e) in [("P_x", &id.px_error), ("P_z", &id.pz_error)] {
        let coh = if e.rel_rms_coh.is_nan() {
            "     n/a ".to_string()
        } else {
            format!("{:6.2} %", 100.0 * e.rel_rms_coh)
        };
        let _ = writeln!(
            s,
            "  {name}       {:6.2} %   {coh}   {:5.2} dB   {:5.2} deg",
            100.0 * e.rel_rms,
            e.mag_rms_db,
            e.phase_rms_deg
        );
    }
    let (jx, jz) = id.judgement();
    for (name, j) in [("P_x", jx), ("P_z", jz)] {
        let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.2} %", 100.0 * v));
        let verdict = match j.explained {
            None => "cannot be judged (no noise estimate)",
            Some(true) => "explained by noise and distortion",
            Some(false) => "larger than noise and distortion explain: the model misses dynamics",
        };
        let _ = writeln!(
            s,
            "  {name} relative RMS {:.2} % against noise {} and distortion {}: {verdict}",
            100.0 * j.fit_rel_rms,
            pct(j.noise_rel),
            pct(j.distortion_rel)
        );
    }
    let _ = writeln!(
        s,
        "  fitted on {} of {} P_x lines and {} of {} P_z lines (coherence >= {})",
        id.fit_lines.0,
        f.px.len(),
        id.fit_lines.1,
        f.pz.len(),
        ident::FIT_COHERENCE
    );
    if let PlantConfig::TwoMass(p) = &id.plant {
        let _ = writeln!(s, "  k_s / m_T   {:.6e} 1/s^2", p.k_s / p.m_table);
    }
    if let Some(c) = cfg {
        if let Some(n) = c.plant.two_mass() {
            let nm = ident::fit::two_mass_modes(&n);
            let _ = writeln!(s);
            let _ = writeln!(s, "nominal plant of the config:");
            line(&mut s, "P_x resonance", &nm.px_resonances);
            line(&mut s, "P_x antiresonance", &nm.px_antiresonances);
            let _ = writeln!(s, "  k_s / m_T   {:.6e} 1/s^2", n.k_s / n.m_table);
        }
    }
    let _ = writeln!(s);
    s.push_str(toml_text);
    s
}
