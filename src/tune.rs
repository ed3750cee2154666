//! `milc tune`: `[learning]` chosen from the machine's own data, for a
//! commissioning engineer who is not an ILC expert.
//!
//! From a measured FRF (`milc identify --frf`) and, optionally, recorded
//! trials, tune picks what the law of `law` needs:
//!
//! - **`q_cutoff_hz`**: the highest cutoff at which the standard-form
//!   iteration is certified on every measured line for the trial budget
//!   ([`crate::certify`]: spectral radius below 1 and no growth within the
//!   budget, for every plant inside the FRF's confidence disc), divided by
//!   [`CUTOFF_MARGIN`] for what changes between identification and
//!   production (temperature, load, wear); and low enough that `Q` removes
//!   at least `1 - Q_UNCERTIFIED` of every line the data cannot certify
//!   (lines at the encoder's floor, the band above the top measured line):
//!   there the model's phase is unknown, and the standard form contracts
//!   wherever `q |mu| < 1`.
//! - **`noise_um`**: the non-repeating error's RMS in `Q`'s pass band, per
//!   encoder (`e_c` from the motor encoder, `e_z` from the table encoder),
//!   from the FRF file's noise spectra (the period-to-period spread of the
//!   identification record) or from two or more trials of one feedforward
//!   (`--trial`, their spread about their mean): the floor the sidecar
//!   reports each trial's pass-band error against, and the prediction's.
//! - **`gain`** 1 (learn at full speed while a repeating error is left;
//!   certified for every smaller gain) and **`averaging_trials`**
//!   [`DEFAULT_AVERAGING_TRIALS`]: the gain then adapts from the run's last
//!   two trials and falls to `1/M` once only noise is left (`law`), so
//!   the feedforward stops taking up each trial's noise.
//!
//! The converged error it predicts (`law`): in the pass band the
//! noise with the averaging's excess `gamma / (2 - gamma)`, above it the
//! noise as it is (learning does not act there) plus, with `--trial`, the
//! repeating error the filter gives up (`(1 - q)` of the trial's error
//! spectrum, less its noise).

use serde::Serialize;

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::ident::frf_file::MeasuredFrf;
use crate::io::Trial;
use crate::law::settings::DEFAULT_AVERAGING_TRIALS;
use crate::law::{QForm, Weight};
use crate::lti::filter::ZeroPhaseLowPass;
use crate::metrics::UM_PER_MM;

/// The certified cutoff is divided by this for production's drift.
pub const CUTOFF_MARGIN: f64 = 1.25;
/// Largest `Q` allowed at a line the data cannot certify.
pub const Q_UNCERTIFIED: f64 = 0.1;
/// Default trial budget of the certificate.
pub const DEFAULT_TRIAL_BUDGET: usize = crate::certify::DEFAULT_TRIAL_BUDGET;
/// Lowest cutoff tune tries, Hz.
pub const MIN_CUTOFF_HZ: f64 = 5.0;

/// Where the noise level came from.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseSource {
    /// The FRF file's `ym_noise_asd` / `yt_noise_asd` columns.
    Frf,
    /// The spread of `n` trials of one feedforward.
    Trials { n: usize },
}

/// The non-repeating part of the two encoder errors, as a function of the band.
#[derive(Debug, Clone)]
pub enum NoiseModel {
    /// Amplitude spectral densities at lines, mm/sqrt(Hz): `(f_hz, asd_c, asd_z)`.
    Spectrum {
        f_hz: Vec<f64>,
        asd_c: Vec<f64>,
        asd_z: Vec<f64>,
        nyquist_hz: f64,
    },
    /// Residuals of each trial about the trials' mean, mm, and the
    /// factor `n / (n - 1)` that makes their mean square unbiased.
    Residuals {
        e_c: Vec<Vec<f64>>,
        e_z: Vec<Vec<f64>>,
        unbias: f64,
        ts: f64,
    },
}

impl NoiseModel {
    /// From the FRF file's noise columns, when it has them.
    pub fn from_frf(frf: &MeasuredFrf, ts: f64) -> Option<Self> {
        let (c, z) = (frf.ym_noise_asd.as_ref()?, frf.yt_noise_asd.as_ref()?);
        if c.iter().chain(z).any(|v| !v.is_finite()) {
            return None;
        }
        Some(NoiseModel::Spectrum {
            f_hz: frf.freq_hz().to_vec(),
            asd_c: c.clone(),
            asd_z: z.clone(),
            nyquist_hz: 0.5 / ts,
        })
    }

    /// From two or more trials that played one feedforward.
    pub fn from_trials(trials: &[Trial]) -> Result<Self> {
        if trials.len() < 2 {
            return Err(Error::Usage(
                "tune: the noise needs two or more trials of one feedforward (--trial A --trial B), \
                 or an FRF file written by `milc identify --frf` with its noise columns"
                    .into(),
            ));
        }
        let n = trials[0].len();
        if let Some(t) = trials.iter().find(|t| t.len() != n) {
            return Err(Error::Usage(format!(
                "tune: the trials differ in length ({n} and {} samples): give trials of one feedforward",
                t.len()
            )));
        }
        let resid = |sig: Vec<Vec<f64>>| -> Vec<Vec<f64>> {
            let k = sig.len() as f64;
            let mean: Vec<f64> = (0..n)
                .map(|i| sig.iter().map(|s| s[i]).sum::<f64>() / k)
                .collect();
            sig.into_iter()
                .map(|s| s.iter().zip(&mean).map(|(a, m)| a - m).collect())
                .collect()
        };
        let k = trials.len() as f64;
        Ok(NoiseModel::Residuals {
            e_c: resid(trials.iter().map(|t| t.e_c()).collect()),
            e_z: resid(trials.iter().map(|t| t.e_z()).collect()),
            unbias: k / (k - 1.0),
            ts: trials[0].ts,
        })
    }

    /// RMS of the non-repeating `[e_c, e_z]`, mm, through the zero-phase
    /// low-pass at `cutoff_hz` (`None`: the whole band), as the law
    /// measures its pass band (`law`).
    pub fn rms_mm(&self, cutoff_hz: Option<f64>) -> Result<[f64; 2]> {
        match self {
            NoiseModel::Spectrum {
                f_hz,
                asd_c,
                asd_z,
                nyquist_hz,
            } => {
                let q = |f: f64| -> Result<f64> {
                    Ok(match cutoff_hz {
                        Some(c) => ZeroPhaseLowPass::new(c, 0.5 / nyquist_hz)?.gain(f),
                        None => 1.0,
                    })
                };
                // Each line stands for the band from the midpoint to its
                // lower neighbour to the midpoint to its upper one; the first
                // reaches down to 0, the last up to Nyquist.
                let n = f_hz.len();
                let mut var = [0.0, 0.0];
                for k in 0..n {
                    let lo = if k == 0 {
                        0.0
                    } else {
                        0.5 * (f_hz[k - 1] + f_hz[k])
                    };
                    let hi = if k + 1 == n {
                        *nyquist_hz
                    } else {
                        0.5 * (f_hz[k] + f_hz[k + 1])
                    };
                    // Q varies over a wide end band: integrate it there on a fine grid.
                    let steps = 64;
                    let mut q2 = 0.0;
                    for s in 0..steps {
                        let f = lo + (hi - lo) * (s as f64 + 0.5) / steps as f64;
                        q2 += q(f)?.powi(2) / steps as f64;
                    }
                    let df = (hi - lo).max(0.0);
                    var[0] += asd_c[k].powi(2) * q2 * df;
                    var[1] += asd_z[k].powi(2) * q2 * df;
                }
                Ok([var[0].sqrt(), var[1].sqrt()])
            }
            NoiseModel::Residuals {
                e_c,
                e_z,
                unbias,
                ts,
            } => {
                let lp = match cutoff_hz {
                    Some(c) => Some(ZeroPhaseLowPass::new(c, *ts)?),
                    None => None,
                };
                let ms = |sig: &[Vec<f64>]| -> f64 {
                    let mut s = 0.0;
                    let mut n = 0usize;
                    for x in sig {
                        let y = match &lp {
                            Some(lp) => lp.apply(x),
                            None => x.clone(),
                        };
                        s += y.iter().map(|v| v * v).sum::<f64>();
                        n += y.len();
                    }
                    unbias * s / n.max(1) as f64
                };
                Ok([ms(e_c).sqrt(), ms(e_z).sqrt()])
            }
        }
    }
}

/// One cutoff tried.
#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    pub q_cutoff_hz: f64,
    /// Certified on every measured line for the trial budget.
    pub certified: bool,
    /// Largest spectral radius over the measured lines (worst plant in the margin).
    pub spectral_radius_max: f64,
    /// Largest `max_{k <= K} ||T^k||` over the measured lines.
    pub growth_max: f64,
    /// `Q` at the lowest line the data cannot certify.
    pub q_at_uncertified: f64,
}

/// What `milc tune` found and chose.
#[derive(Debug, Clone, Serialize)]
pub struct Tuned {
    pub q_cutoff_hz: f64,
    pub q_form: QForm,
    pub gain: f64,
    pub averaging_trials: f64,
    /// `[e_c, e_z]` non-repeating RMS in Q's pass band, um.
    pub noise_um: [f64; 2],
    /// `[e_c, e_z]` non-repeating RMS over the whole band, um: the floor
    /// no feedforward can go below.
    pub floor_um: [f64; 2],
    pub floor_rms_e_z_um: f64,
    /// The converged RMS e_z the tuned law should reach.
    pub predicted_rms_e_z_um: f64,
    /// Whether the prediction includes the repeating error above the
    /// cutoff (it does with `--trial`).
    pub predicted_includes_stop_band: bool,
    /// The number of trials the certificate covers.
    pub trial_budget: usize,
    /// Highest certified cutoff before the margin, Hz (`None`: none certified).
    pub certified_max_cutoff_hz: Option<f64>,
    /// Lowest line the data cannot certify, Hz, and why
    /// (`NotMeasured`, `Noisy`, `EncoderFloor`).
    pub uncertified_from_hz: Option<f64>,
    pub uncertified_reason: Option<String>,
    pub noise_source: NoiseSource,
    pub candidates: Vec<Candidate>,
    /// What the config had before, for the "what changed" lines.
    pub previous: Vec<(String, String)>,
    pub warnings: Vec<String>,
}

/// Tune `[learning]` of `cfg` from the FRF and trials (module doc).
pub fn tune(cfg: &AxisConfig, frf: &MeasuredFrf, trials: &[Trial], budget: usize) -> Result<Tuned> {
    let ts = cfg.ts();
    let nyq = 0.5 / ts;
    let mut warnings = Vec::new();
    let (noise, source) = match NoiseModel::from_frf(frf, ts) {
        Some(n) if trials.len() < 2 => (n, NoiseSource::Frf),
        _ if trials.len() >= 2 => (
            NoiseModel::from_trials(trials)?,
            NoiseSource::Trials { n: trials.len() },
        ),
        _ => {
            return Err(Error::Usage(
                "tune: no noise level: the FRF file has no noise columns (write it again with \
                 `milc identify REC --frf FRF.csv`), and fewer than two trials were given with --trial"
                    .into(),
            ))
        }
    };
    // From the top down on a coarse grid (10 % steps) to the first
    // certified cutoff, then up from it in 1 % steps to the last one that
    // still is: the highest certified cutoff to 1 %.
    let first = frf.freq_hz().first().copied().unwrap_or(0.0);
    let mut candidates = Vec::new();
    let mut unc_from = None;
    let mut unc_reason = None;
    let top = nyq * 0.9;
    // Everything of the certificate but the cutoff is the same for every
    // candidate (the form and gain are fixed): prepared once, at the
    // first candidate (issue 21: each candidate rebuilt it, 5.6 s).
    let mut base = cfg.learning.clone();
    base.q_cutoff_hz = Some(Weight::Scalar(top));
    base.q_form = QForm::Standard;
    base.gain = Some(1.0);
    let mut prepared: Option<crate::certify::Prepared> = None;
    let mut judge = |fc: f64, candidates: &mut Vec<Candidate>| -> Result<bool> {
        if prepared.is_none() {
            prepared = Some(crate::certify::prepare(cfg, frf, &base, budget)?);
        }
        let p = prepared.as_ref().expect("prepared above");
        let n = match base.method {
            crate::law::Method::Milc => 2,
            crate::law::Method::Dilc => 1,
        };
        let v = &p.summary(Some(&[fc, fc][..n]), QForm::Standard, 1.0)?;
        // The lowest band the data cannot certify above the first
        // measured line (below it, down to DC, the model holds: P_z has
        // DC gain 1 and the loop is the model's there).
        let band = v
            .uncertified_bands
            .iter()
            .filter(|b| b.hi_hz > first)
            .min_by(|a, b| a.lo_hz.total_cmp(&b.lo_hz));
        let fu = band.map(|b| b.lo_hz.max(first));
        let q_unc = match fu {
            Some(fu) => ZeroPhaseLowPass::new(fc, ts)?.gain(fu),
            None => 0.0,
        };
        unc_from = fu;
        unc_reason = band.map(|b| format!("{:?}", b.reason));
        candidates.push(Candidate {
            q_cutoff_hz: fc,
            certified: v.certified,
            spectral_radius_max: v.worst_rho,
            growth_max: v.worst_growth,
            q_at_uncertified: q_unc,
        });
        Ok(v.certified && q_unc <= Q_UNCERTIFIED)
    };
    let mut best: Option<f64> = None;
    let mut fc = top;
    while fc >= MIN_CUTOFF_HZ {
        if judge(fc, &mut candidates)? {
            best = Some(fc);
            break;
        }
        fc /= 1.1;
    }
    if let Some(b) = best {
        let mut f = b * 1.01;
        while f < (b * 1.1).min(top) && judge(f, &mut candidates)? {
            best = Some(f);
            f *= 1.01;
        }
    }
    candidates.sort_by(|a, b| a.q_cutoff_hz.total_cmp(&b.q_cutoff_hz));
    let fc = match best {
        Some(b) => (b / CUTOFF_MARGIN).max(MIN_CUTOFF_HZ),
        None => {
            return Err(Error::Usage(format!(
                "tune: no cutoff from {MIN_CUTOFF_HZ} Hz up is certified on this FRF for {budget} trials: \
                 the model is far from the machine at low frequency; identify the plant again \
                 (`milc identify REC --frf FRF.csv`, paste its [plant]) and tune again"
            )))
        }
    };
    // Round to 3 significant digits: a number a person reads and types.
    let fc = round_sig(fc, 3);
    let noise_pb = noise.rms_mm(Some(fc))?;
    let floor = noise.rms_mm(None)?;
    let m = DEFAULT_AVERAGING_TRIALS;
    let g = 1.0 / m;
    let excess = g / (2.0 - g);
    // The repeating error Q gives up: (1 - q) of the first trial's error,
    // less the noise above the cutoff that is in it.
    let stop = match trials.first() {
        Some(t) => {
            let e = t.e_z();
            let hp = stop_band_ms(&e, fc, ts)?;
            let noise_hp = (floor[1].powi(2) - noise_pb[1].powi(2)).max(0.0);
            Some((hp - noise_hp).max(0.0))
        }
        None => None,
    };
    let pred = (floor[1].powi(2) + excess * noise_pb[1].powi(2) + stop.unwrap_or(0.0)).sqrt();
    if let Some(prev) = cfg.learning.q_cutoff_hz {
        if (prev.channel(0) - fc).abs() > 0.5 {
            warnings.push(format!(
                "the config's q_cutoff_hz {} Hz is replaced by {fc} Hz",
                prev.channel(0)
            ));
        }
    }
    let l = &cfg.learning;
    let show = |o: Option<String>| o.unwrap_or_else(|| "absent".into());
    let previous = vec![
        (
            "q_cutoff_hz".into(),
            show(l.q_cutoff_hz.map(|w| format!("{}", w.channel(0)))),
        ),
        ("q_form".into(), format!("{:?}", l.q_form).to_lowercase()),
        ("gain".into(), show(l.gain.map(|g| g.to_string()))),
        (
            "noise_um".into(),
            show(
                l.noise_um
                    .map(|w| format!("[{}, {}]", w.channel(0), w.channel(1))),
            ),
        ),
        (
            "averaging_trials".into(),
            show(l.averaging_trials.map(|m| m.to_string())),
        ),
    ];
    Ok(Tuned {
        q_cutoff_hz: fc,
        q_form: QForm::Standard,
        gain: 1.0,
        averaging_trials: m,
        noise_um: [noise_pb[0] * UM_PER_MM, noise_pb[1] * UM_PER_MM],
        floor_um: [floor[0] * UM_PER_MM, floor[1] * UM_PER_MM],
        floor_rms_e_z_um: floor[1] * UM_PER_MM,
        predicted_rms_e_z_um: pred * UM_PER_MM,
        predicted_includes_stop_band: stop.is_some(),
        trial_budget: budget,
        certified_max_cutoff_hz: best,
        uncertified_from_hz: unc_from,
        uncertified_reason: unc_reason,
        noise_source: source,
        candidates,
        previous,
        warnings,
    })
}

/// Mean square of `(1 - Q) e`, mm^2: what the standard form's fixed point
/// leaves of the error `e` where the model is right (`law`).
fn stop_band_ms(e: &[f64], fc: f64, ts: f64) -> Result<f64> {
    let lp = ZeroPhaseLowPass::new(fc, ts)?;
    let low = lp.apply_increment(e);
    Ok(e.iter()
        .zip(&low)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / e.len().max(1) as f64)
}

fn round_sig(x: f64, digits: i32) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let p = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * p).round() / p
}

/// The config's text with `[learning]` set to the tuned values, each with
/// a comment saying why; everything else (comments included) as it was.
pub fn tuned_toml(text: &str, t: &Tuned) -> Result<String> {
    use toml_edit::{value, Array, DocumentMut, Item};
    let mut doc: DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| {
        Error::Usage(format!("tune: the config does not parse: {e}"))
    })?;
    let learning = doc
        .get_mut("learning")
        .and_then(Item::as_table_mut)
        .ok_or_else(|| Error::Usage("tune: the config has no [learning] table".into()))?;
    let budget = t.trial_budget;
    let set = |tbl: &mut toml_edit::Table, key: &str, v: Item, why: String| {
        tbl.insert(key, v);
        if let Some(mut k) = tbl.key_mut(key) {
            k.leaf_decor_mut().set_prefix(format!("# {why}\n"));
        }
    };
    let cert = match t.certified_max_cutoff_hz {
        Some(c) => format!(
            "certified up to {:.0} Hz for {budget} trials on the measured FRF; {CUTOFF_MARGIN} x below that for drift",
            c
        ),
        None => String::new(),
    };
    set(
        learning,
        "q_cutoff_hz",
        value(t.q_cutoff_hz),
        format!("milc tune: {cert}"),
    );
    set(
        learning,
        "q_form",
        value("standard"),
        "milc tune: Q on the learned signal, so the stop band contracts whatever the model's phase"
            .into(),
    );
    set(
        learning,
        "gain",
        value(t.gain),
        "milc tune: full steps while the error is above the noise floor (certified for any smaller gain)".into(),
    );
    let mut arr = Array::new();
    arr.push(round_sig(t.noise_um[0], 3));
    arr.push(round_sig(t.noise_um[1], 3));
    set(
        learning,
        "noise_um",
        value(arr),
        format!(
            "milc tune: non-repeating [e_c, e_z] RMS below the cutoff, um (from {}); learn reports each trial's pass-band error beside it",
            match t.noise_source {
                NoiseSource::Frf => "the FRF file's periods".to_string(),
                NoiseSource::Trials { n } => format!("the spread of {n} trials"),
            }
        ),
    );
    set(
        learning,
        "averaging_trials",
        value(t.averaging_trials),
        format!(
            "milc tune: the gain adapts from the last two trials, down to 1/{} once only noise is left: pass-band error {:.3} x its floor",
            t.averaging_trials,
            (1.0 + 1.0 / (2.0 * t.averaging_trials - 1.0)).sqrt()
        ),
    );
    Ok(doc.to_string())
}
