//! System identification: the models `P_x` and `P_z` of the learning model
//! (SPEC physics; paper Fig. 7, "identified through the analysis of
//! experimental data") from an identification record.
//!
//! [`frf`] estimates the measured frequency responses (periodic averaging
//! or Welch; the excitation `x` as instrument in closed loop); [`fit`]
//! fits the physical two-mass parameters of eq. (10) or discrete transfer
//! functions; [`plot`] draws the Bode figure. [`identify`] runs the chain
//! and returns what `milc identify` prints and writes: the `[plant]`
//! section (a [`PlantConfig`], which `build-model` reads as it is), the
//! modes, the fit errors and warnings.

mod summary;
pub use summary::*;

pub mod drift;
pub mod fit;
pub mod floor;
pub mod frf;
pub mod frf_file;
pub mod noise;
pub mod plot;
pub mod unmodelled;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::lti::TransferFunction;
use crate::plant::{PlantConfig, TfConfig, TwoMassParams};

pub use fit::{FitError, Mode, Modes};
pub use frf::{Averaging, Frf, FrfOptions, FrfSet, Record, Reference};
pub use noise::{Evidence, SignalLevels};
pub use unmodelled::UnmodelledMode;

/// The record as `milc identify` reads it: with a configuration that has
/// `[trace]`, through that mapping at the configuration's rate (a drive's
/// own trace export); else milc's CSV, whose sample rate must be the
/// configuration's (`cfg`: the configuration and its file, for messages).
pub fn read_record(
    path: &std::path::Path,
    cfg: Option<(&crate::config::MachineConfig, &std::path::Path)>,
) -> Result<Record> {
    match cfg {
        Some((c, _)) if c.trace.is_some() => {
            Record::load_trace(path, c.trace.as_ref().expect("some"), c.ts())
        }
        Some((c, cp)) => {
            let rec = Record::load(path)?;
            let rel = (c.ts() - rec.ts).abs() / c.ts();
            if rel > 1e-6 {
                return Err(Error::Usage(format!(
                    "{}: sample rate {} Hz, but {} is sampled at {} Hz",
                    cp.display(),
                    c.axis.sample_rate_hz,
                    path.display(),
                    1.0 / rec.ts
                )));
            }
            Ok(rec)
        }
        None => Record::load(path),
    }
}

/// The units a record's signals are in, as `identify` names them. A
/// record says nothing of its units; only a configuration maps them to
/// milc's cmd and mm (SPEC "Files"). Without one, the FRFs and the
/// two-mass parameters are in whatever the record holds (the bench record
/// `data/twomass_multisine_a.csv` is in A and rad: `P_x` in (rad/s)/A,
/// masses in A s^2/rad), and are named so.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordUnits {
    /// A configuration reads the record: cmd and mm.
    Machine,
    /// No configuration maps them: as recorded, `tau -> y_m`.
    AsRecorded,
}

impl RecordUnits {
    /// `P_x`'s unit, for the Bode axis.
    pub fn px(self) -> &'static str {
        match self {
            RecordUnits::Machine => "(mm/s)/cmd",
            RecordUnits::AsRecorded => "(y_m/s)/tau, as recorded",
        }
    }

    /// `P_z`'s unit, for the Bode axis.
    pub fn pz(self) -> &'static str {
        match self {
            RecordUnits::Machine => "mm/mm",
            RecordUnits::AsRecorded => "y_t/y_m, as recorded",
        }
    }

    /// One line for the text report.
    pub fn describe(self) -> &'static str {
        match self {
            RecordUnits::Machine => "cmd and mm (the configuration's): P_x in (mm/s)/cmd, masses in cmd s^2/mm",
            RecordUnits::AsRecorded => "as recorded: tau -> y_m (no configuration maps them to cmd and mm): P_x in (y_m unit/s)/(tau unit), e.g. (rad/s)/A; masses in tau s^2/y_m, e.g. A s^2/rad",
        }
    }

    /// The comment above the written `[plant]` section.
    pub fn plant_header(self, record: &str) -> String {
        match self {
            RecordUnits::Machine => {
                format!("# identified by `milc identify {record}`; paste into an axis config")
            }
            RecordUnits::AsRecorded => format!(
                "# identified by `milc identify {record}`; units as recorded (tau -> y_m, e.g. A -> rad), not cmd and mm: an axis config needs the record in its units (identify -c with a [trace] mapping)"
            ),
        }
    }
}

/// Below this coherence a line is called noisy in the warnings.
pub const LOW_COHERENCE: f64 = 0.8;
/// Lines below this coherence are left out of the parametric fit (and of
/// its error figures): their scatter is heavy-tailed in the log domain and,
/// outside the band where the plant responds, they can outnumber the good
/// lines (a PRBS excites far above the modes).
pub const FIT_COHERENCE: f64 = 0.5;
/// At least this many lines per FRF are kept for the fit (the most coherent).
pub const MIN_FIT_LINES: usize = 12;
/// A coherence-weighted relative fit error above this is called poor.
pub const POOR_FIT: f64 = 0.15;

/// Which parametric model to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// The six physical parameters of eq. (10).
    TwoMass,
    /// Discrete transfer functions, orders `(nb, na)` for `P_x` and `P_z`.
    TransferFunctions {
        px: (usize, usize),
        pz: (usize, usize),
    },
}

/// Options of [`identify`].
#[derive(Debug, Clone)]
pub struct IdentOptions {
    pub frf: FrfOptions,
    pub model: ModelKind,
    /// Fit a pure delay of `P_x` (`identify --no-delay` turns it off).
    pub fit_delay: bool,
}

impl Default for IdentOptions {
    fn default() -> Self {
        IdentOptions {
            frf: FrfOptions::default(),
            model: ModelKind::TwoMass,
            fit_delay: true,
        }
    }
}

/// Everything `milc identify` reports.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The record as analysed: each signal's drift over the periods used
    /// taken out ([`drift::remove`]; as read for Welch averaging).
    pub record: Record,
    pub frfs: FrfSet,
    /// The fitted plant, as the config's `[plant]` section.
    pub plant: PlantConfig,
    /// For a two-mass fit, the optimiser's start (read off the FRFs).
    pub start: Option<TwoMassParams>,
    pub modes: Modes,
    /// Lines of `P_x` and `P_z` the fit used (coherence >= [`FIT_COHERENCE`]).
    pub fit_lines: (usize, usize),
    /// Fit errors over the lines the fit used.
    pub px_error: FitError,
    pub pz_error: FitError,
    /// The fitted pure delay of `P_x`, s (0 when not fitted): for the
    /// two-mass fit, its whole samples are the `[plant]`'s `delay_samples`
    /// and the rest is applied on top ([`delay_on_top`]).
    pub delay_s: f64,
    /// For a transfer-function fit: the whole-sample delay that is part of
    /// `P_x`'s transfer function, s.
    pub tf_delay_s: f64,
    /// Noise and nonlinear distortion from the periods (`None`: Welch, or
    /// fewer than [`frf::MIN_BLOCKS_FOR_SPREAD`] periods).
    pub evidence: Option<Evidence>,
    /// Resonances the measured FRFs show and the model does not.
    pub unmodelled: Vec<UnmodelledMode>,
    /// `P_z`'s resonance fitted from the `P_z` FRF alone (a 2/2 discrete
    /// transfer function), to check against `P_x`'s antiresonance.
    pub pz_own: Vec<Mode>,
    /// Two-mass parameters at the optimiser's box, with what it means.
    pub at_bound: Vec<(&'static str, fit::Bound, &'static str)>,
    /// For a transfer-function fit: whether `P_x`'s and `P_z`'s SK
    /// iterations converged.
    pub tf_converged: Option<(bool, bool)>,
    /// Human-readable warnings (low coherence, poor fit, biased estimate).
    pub warnings: Vec<String>,
    /// The `[plant]` is fit for pasting: no poor fit, no mass, stiffness
    /// or coupling damping at the optimiser's box. When false, `identify`
    /// writes the section commented out (unless `--force-plant`), so that
    /// nobody learns with a wrong model by copy-paste.
    pub plant_offered: bool,
    /// Why not (empty when offered).
    pub not_offered: Vec<String>,
    /// The peaks and dips the measured lines show (what is reported when
    /// no `[plant]` is offered).
    pub grid: fit::LineGrid,
}

/// Unmodelled modes well away from the two-mass modes (above 1.5 times the
/// resonance or below the antiresonance over 1.5) with the half-width of
/// the lines they spoil, Hz: five half-power half-widths `zeta f`, at
/// least 2 % of the frequency (a resonance of damping 0.01 misfits a
/// model by over 10 % out to about five half-widths).
fn far_modes(unmodelled: &[UnmodelledMode], modes: &Modes) -> Vec<(f64, f64)> {
    let fa = modes.px_antiresonances.first().map(|m| m.freq_hz);
    let fr = modes.px_resonances.first().map(|m| m.freq_hz);
    let (Some(fa), Some(fr)) = (fa, fr) else {
        return vec![];
    };
    unmodelled
        .iter()
        .filter(|u| u.mode.freq_hz > 1.5 * fr || u.mode.freq_hz < fa / 1.5)
        .map(|u| {
            let f = u.mode.freq_hz;
            (f, (5.0 * u.mode.damping.abs() * f).max(0.02 * f))
        })
        .collect()
}

/// The fit error over the lines farther than the half-widths from the
/// modes `away`, with the number of lines left out (`e` as it is when
/// none is).
fn error_away_from(
    sel: &Frf,
    model: &[nalgebra::Complex<f64>],
    away: &[(f64, f64)],
    e: &FitError,
) -> (FitError, usize) {
    let keep: Vec<bool> = sel
        .freq_hz
        .iter()
        .map(|f| away.iter().all(|(m, h)| (f - m).abs() > *h))
        .collect();
    let left_out = keep.iter().filter(|k| !**k).count();
    if left_out == 0 || left_out == keep.len() {
        return (*e, 0);
    }
    let kept = sel.select(|k| keep[k]);
    let m: Vec<_> = model
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(v, _)| *v)
        .collect();
    (FitError::new(&kept, &m), left_out)
}

/// The whole samples of a fitted delay a two-mass `[plant]` carries
/// (`delay_samples`): the nearest whole sample, 0 for an advance (the
/// model cannot run ahead of its input). The fraction is reported with
/// the delay and, for the fit error and the figure, applied on top
/// ([`delay_on_top`]).
pub fn whole_delay_samples(samples: f64) -> usize {
    if samples.is_finite() && samples > 0.5 {
        samples.round() as usize
    } else {
        0
    }
}

/// The part of the fitted delay `delay_s` that the `[plant]` does not
/// carry itself, s.
pub fn delay_on_top(plant: &PlantConfig, delay_s: f64, ts: f64) -> f64 {
    match plant {
        PlantConfig::TwoMass(p) => delay_s - p.delay_samples as f64 * ts,
        _ => delay_s,
    }
}

/// How a fit error compares with what the data can show: the RMS
/// relative standard deviation of the lines (noise) and the output's
/// nonlinear distortion (relative amplitude).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Judgement {
    pub fit_rel_rms: f64,
    pub noise_rel: Option<f64>,
    pub distortion_rel: Option<f64>,
    /// The fit error is within [`EXPLAINED`] times what noise and
    /// distortion explain (`None`: neither was estimated).
    pub explained: Option<bool>,
}

/// A fit error up to this multiple of `sqrt(noise^2 + distortion^2)` is
/// what the data allow: with noise alone the expected RMS relative error
/// equals the RMS relative standard deviation (the few fitted parameters
/// take a share `p / 2N`, negligible for N >= 12 lines), and its sampling
/// spread over `N` lines is about `1 / sqrt(2N)` of it, so twice the noise
/// is many standard deviations away.
pub const EXPLAINED: f64 = 2.0;

/// The FRFs of a `[plant]` section at angular frequencies, `(P_x, P_z)`,
/// as milc models them (see [`fit::two_mass_frf`]).
pub fn plant_frf(plant: &PlantConfig, ts: f64, omega_rad_s: &[f64]) -> Result<fit::FrfPair> {
    match plant {
        PlantConfig::TwoMass(p) => fit::two_mass_frf(p, ts, omega_rad_s),
        PlantConfig::Physical(p) => fit::two_mass_frf(&p.two_mass(), ts, omega_rad_s),
        PlantConfig::TransferFunctions { px, pz } => {
            let a = TransferFunction::new(px.num.clone(), px.den.clone(), Some(ts))?;
            let b = TransferFunction::new(pz.num.clone(), pz.den.clone(), Some(ts))?;
            Ok((
                fit::tf_frf(&a, ts, omega_rad_s),
                fit::tf_frf(&b, ts, omega_rad_s),
            ))
        }
    }
}

fn coherence_warning(name: &str, f: &Frf) -> Option<String> {
    let low: Vec<usize> = (0..f.len())
        .filter(|&k| f.coherence[k] < LOW_COHERENCE)
        .collect();
    if low.len() * 10 <= f.len() {
        return None;
    }
    let lo = f.freq_hz[low[0]];
    let hi = f.freq_hz[*low.last().unwrap()];
    Some(format!(
        "{name}: low coherence (< {LOW_COHERENCE}) on {} of {} lines, between {lo:.1} and {hi:.1} Hz: \
         more periods or a larger excitation would help there",
        low.len(),
        f.len()
    ))
}

/// The lines of a measured FRF the fit uses: coherence at least
/// [`FIT_COHERENCE`], or the [`MIN_FIT_LINES`] most coherent ones.
pub fn fit_lines(f: &Frf) -> Frf {
    if f.coherence.iter().any(|c| c.is_nan()) {
        // Too few periods to tell good lines from bad: all are used.
        return f.clone();
    }
    let good = f.coherence.iter().filter(|&&c| c >= FIT_COHERENCE).count();
    if good >= MIN_FIT_LINES.min(f.len()) {
        return f.select(|k| f.coherence[k] >= FIT_COHERENCE);
    }
    let mut c = f.coherence.clone();
    c.sort_by(|a, b| b.total_cmp(a));
    let cut = c[MIN_FIT_LINES.min(c.len()) - 1];
    f.select(|k| f.coherence[k] >= cut)
}

/// The non-excited lines of `P_x` and `P_z` by class, over the fitted
/// model's magnitude there ([`unmodelled::QuietLines`]); none without
/// the evidence of a design that leaves lines out.
fn quiet_lines(
    plant: &PlantConfig,
    ts: f64,
    ev: Option<&Evidence>,
) -> Result<(Vec<unmodelled::QuietLines>, Vec<unmodelled::QuietLines>)> {
    let Some(ev) = ev else {
        return Ok((vec![], vec![]));
    };
    let over_model = |lines: &[(f64, f64)], px: bool| -> Result<unmodelled::QuietLines> {
        let omega: Vec<f64> = lines
            .iter()
            .map(|(f, _)| 2.0 * std::f64::consts::PI * f)
            .collect();
        let (a, b) = plant_frf(plant, ts, &omega)?;
        let m = if px { a } else { b };
        Ok(lines
            .iter()
            .zip(&m)
            .filter(|(_, g)| g.norm() > 0.0 && g.norm().is_finite())
            .map(|(&(f, v), g)| (f, v / g.norm()))
            .collect())
    };
    Ok((
        vec![
            over_model(&ev.px_odd, true)?,
            over_model(&ev.px_even, true)?,
        ],
        vec![
            over_model(&ev.pz_odd, false)?,
            over_model(&ev.pz_even, false)?,
        ],
    ))
}

/// Estimate the FRFs, fit the model, collect the modes and warnings.
pub fn identify(rec: &Record, opts: &IdentOptions) -> Result<Identification> {
    // Drift and slow transients out first (a periodic record), so that the
    // FRF, the noise and the floor all see the same signals.
    let mut frf_opts = opts.frf.clone();
    let cleaned = match frf::resolve_period(rec, &opts.frf)? {
        Some(p)
            if rec.len() >= 2 * p && rec.y_m.len() == rec.len() && rec.y_t.len() == rec.len() =>
        {
            frf_opts.period = Some(p);
            drift::remove(rec, p, rec.len() / p - 1)
        }
        _ => rec.clone(),
    };
    let rec = &cleaned;
    let frfs = frf::estimate(rec, &frf_opts)?;
    let ts = frfs.ts;
    let mut warnings = Vec::new();
    if frfs.reference == Reference::Input {
        warnings.push(if rec.x.is_some() {
            "direct estimate (tau as reference) requested: biased if the record is closed loop".to_string()
        } else {
            "no excitation column `x`: direct estimate (tau as reference), biased if the record is closed loop"
                .to_string()
        });
    }
    if let Averaging::Welch { blocks, .. } = frfs.averaging {
        warnings.push(format!(
            "no periodic excitation found: Welch averaging over {blocks} Hann segments (leakage limits the accuracy at lightly damped modes; give --period if the excitation is periodic)"
        ));
    }
    let blocks = match frfs.averaging {
        Averaging::Periodic { blocks, .. } | Averaging::Welch { blocks, .. } => blocks,
    };
    if blocks < frf::MIN_BLOCKS_FOR_SPREAD {
        warnings.push(format!(
            "only {blocks} usable period(s) (the first is dropped): no coherence, standard deviation or noise level can be estimated; record at least {} periods",
            frf::MIN_BLOCKS_FOR_SPREAD + 1
        ));
    }
    warnings.extend(coherence_warning("P_x", &frfs.px));
    warnings.extend(coherence_warning("P_z", &frfs.pz));
    let evidence = noise::evidence(rec, &frfs)?;
    let fit_px = fit_lines(&frfs.px);
    let fit_pz = fit_lines(&frfs.pz);
    let mut at_bound = Vec::new();
    let mut tf_converged = None;
    let mut tf_delay_s = 0.0;
    let (plant, start, modes, delay_s) = match opts.model {
        ModelKind::TwoMass => {
            let f = fit::fit_two_mass_delay(&fit_px, &fit_pz, ts, opts.fit_delay)?;
            for &(name, b) in &f.at_bound {
                let meaning = fit::bound_meaning(name, b);
                at_bound.push((name, b, meaning));
                warnings.push(format!(
                    "{name} at its {} bound: {meaning}",
                    match b {
                        fit::Bound::Lower => "lower",
                        fit::Bound::Upper => "upper",
                    }
                ));
            }
            let mut params = f.params;
            params.delay_samples = whole_delay_samples(f.delay_s / ts);
            (
                PlantConfig::TwoMass(params),
                Some(f.start),
                fit::two_mass_modes(&f.params),
                f.delay_s,
            )
        }
        ModelKind::TransferFunctions { px, pz } => {
            let fa = fit::fit_tf_delay(&fit_px, ts, px.0, px.1, opts.fit_delay)?;
            let fb = fit::fit_tf_report(&fit_pz, ts, pz.0, pz.1, 20)?;
            tf_converged = Some((fa.converged, fb.converged));
            for (name, f) in [("P_x", &fa), ("P_z", &fb)] {
                if !f.converged {
                    warnings.push(format!(
                        "{name}: the transfer-function fit did not converge in {} iterations (the denominator still moved by more than {:e}): the fit is the last iterate, try other orders",
                        f.iterations,
                        fit::SK_TOLERANCE
                    ));
                }
            }
            let (a, b) = (fa.tf, fb.tf);
            let modes = fit::tf_modes(&a, &b, ts);
            for (name, tf) in [("P_x", &a), ("P_z", &b)] {
                if tf.poles().iter().any(|p| p.norm() >= 1.0) {
                    warnings.push(format!("{name}: the fitted transfer function has a pole on or outside the unit circle"));
                }
            }
            let plant = PlantConfig::TransferFunctions {
                px: TfConfig {
                    num: a.num.clone(),
                    den: a.den.clone(),
                },
                pz: TfConfig {
                    num: b.num.clone(),
                    den: b.den.clone(),
                },
            };
            // The whole-sample delay is inside P_x's transfer function
            // (`fit_tf_delay`): reported, not applied a second time.
            tf_delay_s = fa.delay_s;
            (plant, None, modes, 0.0)
        }
    };
    let (mut a, _) = plant_frf(&plant, ts, &fit_px.omega_rad_s())?;
    fit::delayed(
        &mut a,
        &fit_px.omega_rad_s(),
        delay_on_top(&plant, delay_s, ts),
    );
    let (_, b) = plant_frf(&plant, ts, &fit_pz.omega_rad_s())?;
    if a.iter()
        .chain(&b)
        .any(|v| !v.re.is_finite() || !v.im.is_finite())
    {
        return Err(Error::Numeric(
            "the fitted model's frequency response is not finite".into(),
        ));
    }
    let px_error = FitError::new(&fit_px, &a);
    let pz_error = FitError::new(&fit_pz, &b);
    // Modes beyond the model, in the residual of each FRF.
    let known: Vec<Mode> = modes
        .px_resonances
        .iter()
        .chain(&modes.px_antiresonances)
        .chain(&modes.pz_resonances)
        .copied()
        .collect();
    let fl = floor::floor(rec, &frfs)?;
    let on_lines = |all: Option<&Vec<f64>>, sel: &Frf| {
        all.map(|v| floor::at_lines(&frfs.px.freq_hz, v, &sel.freq_hz))
    };
    let (fl_px, fl_pz) = (
        on_lines(fl.as_ref().map(|f| &f.px_rel), &fit_px),
        on_lines(fl.as_ref().map(|f| &f.pz_rel), &fit_pz),
    );
    let (q_px, q_pz) = quiet_lines(&plant, ts, evidence.as_ref())?;
    let mut um = unmodelled::find("P_x", &fit_px, &a, fl_px.as_deref(), &known, &q_px);
    um.extend(unmodelled::find(
        "P_z",
        &fit_pz,
        &b,
        fl_pz.as_deref(),
        &known,
        &q_pz,
    ));
    let unmodelled = unmodelled::merge(um);
    for m in &unmodelled {
        warnings.push(format!(
            "unmodelled mode at {:.1} Hz (damping {:.3}, seen in {}): the fitted model does not describe it; \
             learning with this model may diverge near that frequency; run `milc certify` on the measured FRF (identify --frf) before learning",
            m.mode.freq_hz, m.mode.damping, m.frf
        ));
    }
    // P_z's own resonance, against P_x's antiresonance.
    let pz_own = fit::fit_tf_report(&fit_pz, ts, 2, 2, 20)
        .map(|f| fit::discrete_modes(&f.tf.poles(), ts))
        .unwrap_or_default();
    // The fit's verdict: poor where the model misses what the lines show.
    // The lines next to an unmodelled mode well away from the two-mass
    // modes carry that mode's misfit, which is reported as the mode
    // itself (the bench record's 230 Hz mode against 54 / 76 Hz): they do
    // not make the two-mass fit poor.
    let away = far_modes(&unmodelled, &modes);
    let mut poor = Vec::new();
    for (name, sel, model, e) in [
        ("P_x", &fit_px, &a, &px_error),
        ("P_z", &fit_pz, &b, &pz_error),
    ] {
        let (e_kept, left_out) = error_away_from(sel, model, &away, e);
        if e_kept.poor() {
            let (v, what) = if e_kept.rel_rms_coh.is_nan() {
                (e_kept.rel_rms, "relative RMS error")
            } else {
                (e_kept.rel_rms_coh, "SNR-weighted relative error")
            };
            let note = if left_out > 0 {
                format!(
                    " on the lines away from the unmodelled mode(s) ({left_out} lines left out)"
                )
            } else {
                String::new()
            };
            let w = format!(
                "{name}: poor fit, {what} {:.1} % (> {:.0} %){note}",
                100.0 * v,
                100.0 * POOR_FIT
            );
            warnings.push(w.clone());
            poor.push(w);
        }
    }
    let grid = fit::line_grid(&fit_px, &fit_pz);
    let mut not_offered: Vec<String> = poor;
    for (name, b, meaning) in &at_bound {
        let structural = matches!(*name, "m_motor" | "m_table" | "k_s")
            || (*name == "c_s" && *b == fit::Bound::Upper);
        if structural {
            not_offered.push(format!("{name} at its bound ({meaning})"));
        }
    }
    let plant_offered = not_offered.is_empty();
    if !plant_offered {
        warnings.push(format!(
            "no [plant] offered for pasting (the fit does not explain the lines: {}); what the lines show: {}; P_z's own fit {}; `identify --force-plant` writes the section anyway",
            not_offered.join("; "),
            grid.describe(),
            fit::hz_list(&pz_own.iter().map(|m| m.freq_hz).collect::<Vec<_>>()),
        ));
    }
    if let (Some(o), Some(x)) = (pz_own.first(), modes.px_antiresonances.first()) {
        // The two are one physical mode: apart by more than its half-power
        // bandwidth (zeta f), the two FRFs disagree on it.
        let bw = (o.damping.abs() * o.freq_hz).max(x.damping.abs() * x.freq_hz);
        if (o.freq_hz - x.freq_hz).abs() > bw {
            warnings.push(format!(
                "P_z's own resonance {:.2} Hz differs from P_x's antiresonance {:.2} Hz by more than its bandwidth ({bw:.2} Hz): the two FRFs do not agree on the table mode (sensor placement, a mode between the encoders?)",
                o.freq_hz, x.freq_hz
            ));
        }
    }
    if let Some(ev) = &evidence {
        for (name, s) in [("tau", &ev.tau), ("y_m", &ev.y_m), ("y_t", &ev.y_t)] {
            for (cls, l) in [("odd", &s.odd), ("even", &s.even)] {
                if let Some(l) = l.filter(|l| l.above_noise) {
                    warnings.push(format!(
                        "{name}: nonlinear distortion on the non-excited {cls} lines, {:.1} dB below the excited ones and {:.1} dB above the noise: the model is the best linear approximation at this excitation level",
                        -l.db,
                        l.db - l.noise_db
                    ));
                }
            }
        }
    }
    Ok(Identification {
        plant_offered,
        not_offered,
        grid,
        record: cleaned,
        fit_lines: (fit_px.len(), fit_pz.len()),
        frfs,
        plant,
        start,
        modes,
        px_error,
        pz_error,
        delay_s,
        tf_delay_s,
        evidence,
        unmodelled,
        pz_own,
        at_bound,
        tf_converged,
        warnings,
    })
}

/// A fitted `[plant]` whose `P_z` is unstable is refused before it is
/// written (issue 23: `--orders 5/6,5/6` once wrote a pole at -8, which
/// build-model then hung on): a table that follows the motor through a
/// spring is stable, so the fit is over-parameterised.
pub fn check_fitted_pz(plant: &PlantConfig, ts: f64) -> Result<()> {
    if let PlantConfig::TransferFunctions { pz, .. } = plant {
        let tf = TransferFunction::new(pz.num.clone(), pz.den.clone(), Some(ts))?;
        let radius = tf.to_ss()?.spectral_radius();
        if !(radius < 1.0) {
            return Err(Error::Usage(format!(
                "--orders: the fitted P_z (motor -> table) is unstable, its largest pole has |p| = {radius:.6} (>= 1); \
                 no axis has such a table path and build-model, init and learn refuse it: fit lower orders for P_z \
                 (e.g. --orders 2/2,2/2) or --model two-mass"
            )));
        }
    }
    Ok(())
}

/// The `[plant]` section as TOML text, ready to paste into an axis config.
pub fn plant_toml(plant: &PlantConfig) -> Result<String> {
    #[derive(Serialize)]
    struct File<'a> {
        plant: &'a PlantConfig,
    }
    toml::to_string(&File { plant })
        .map_err(|e| Error::Numeric(format!("cannot write the [plant] section: {e}")))
}
