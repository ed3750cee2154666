//! The measured FRFs as a file: what `milc identify --frf FRF.csv` writes
//! and `milc certify --frf FRF.csv` reads (and `milc tune`, for the noise).
//!
//! One row per excited line, the columns
//!
//! | column | meaning |
//! | --- | --- |
//! | `f_hz` | line frequency, Hz |
//! | `px_re`, `px_im` | `P_x(e^{j w Ts})`, force command -> motor velocity, (mm/s)/cmd |
//! | `px_coherence` | coherence `g^2` of the `P_x` estimate, 0..1 |
//! | `px_std` | `|P_x| sqrt((1 - g^2) / (2 B g^2))`: the coherence formula (Bendat & Piersol), the fit's weight; it sees the magnitude's spread only and underestimates the complex one |
//! | `pz_re`, `pz_im`, `pz_coherence`, `pz_std` | the same for `P_z` (`y_m -> y_t`, mm/mm) |
//! | `blocks` | `P`, the periods averaged (the same on every row; empty for Welch averaging) |
//! | `px_se`, `pz_se` | complex standard deviation of the estimate, `sqrt(E |P_est - P|^2)`, in `P`'s unit: the sample covariance over the `P` periods (`ident::frf`, `complex_std`), `s^2 / P` with `s^2 = sum_p |P_p - mean|^2 / (P - 1)` for the per-period estimates `P_p` |
//! | `ym_amp`, `yt_amp` | amplitude of the period-averaged `y_m`, `y_t` at the line, mm |
//! | `ym_floor`, `yt_floor` | RMS amplitude the floor leaves there, mm, same scale: the non-excited lines nearest (or the encoder step as white quantisation error, `2 q / sqrt(12 N)`, when every line is excited); empty: unknown ([`super::floor::SignalLines`]) |
//! | `ym_noise_asd`, `yt_noise_asd` | non-repeating noise of `y_m`, `y_t` during the record, one-sided amplitude spectral density, mm/sqrt(Hz) |
//!
//! # The confidence disc of `px_se`, `pz_se`
//!
//! For circular complex Gaussian noise, `P |mean - P_true|^2 / s^2` is
//! `F(2, 2 (P - 1))`, whose `1 - alpha` quantile is `(m / 2) (alpha^(-2/m)
//! - 1)` with `m = 2 (P - 1)`: the true response lies within the radius
//! `se sqrt(F_{1-alpha})` of the estimate with probability `1 - alpha`
//! (certify uses 95 %). The quantile falls from 5.1 (`P = 4`) towards
//! `ln(1 / alpha) = 3.0` (many periods).
//!
//! # The scaling of the noise ASD
//!
//! Per period of `N` samples (sample period `Ts`), line `k` of the DFT
//! `X_{p,k} = sum_n x[n] e^{-j 2 pi k n / N}` of the detrended position,
//! `s_k^2 = sum_p |X_{p,k} - X̄_k|^2 / (P - 1)` is the non-repeating part's
//! power at the line, and
//!
//! ```text
//! asd_k = sqrt(2 Ts s_k^2 / N)      [mm / sqrt(Hz)]
//! ```
//!
//! is its one-sided density: for a non-repeating part `n[t]` (any
//! spectrum), `sum_k asd_k^2 df` over all lines `k = 1 .. N/2` (`df = 1 /
//! (N Ts)`) is `var(n)` (Parseval), i.e. the integral of `asd^2` from 0 to
//! Nyquist is the time-domain variance; white noise of standard deviation
//! `sigma` has `asd = sigma sqrt(2 Ts)` on every line. The file holds the
//! excited lines only: the integral over the rows (trapezoid) is the
//! variance in the band they span.
//!
//! # Empty cells and old files
//!
//! Coherence and standard deviations come from the spread between averaged
//! blocks. With fewer than [`MIN_BLOCKS_FOR_SPREAD`] blocks that spread
//! says nothing (one block always gives coherence 1 and deviation 0, two
//! give a coherence biased far towards 1: its expected value is 1/2 for
//! pure noise; Bendat & Piersol, *Random Data*, 4th ed., Sect. 9.2.3), so
//! the cells are left empty rather than claiming perfect data. milc reads
//! an empty cell back as "not estimated".
//!
//! A file written before `blocks` .. `yt_noise_asd` existed is read as
//! before; the missing columns are `None` ([`MeasuredFrf`]) and `certify`
//! says which fallback it used (the coherence formula's `std` for the
//! margin, no floor check).
//!
//! The standard deviation is written in absolute units (a control engineer
//! compares it with `|P|` directly); in memory `px_std` is relative
//! ([`Frf::std_rel`]), the form the fit uses, and `px_se` absolute
//! ([`Frf::se`]).

use std::path::Path;

use nalgebra::Complex;

use super::floor::{encoder_lines, SignalLines};
use super::frf::{Averaging, Frf, FrfSet, Record, MIN_BLOCKS_FOR_SPREAD};
use crate::error::{Error, Result};
use crate::io::table::{format_csv, read_csv_with_gaps};

/// The columns every FRF file has, in order.
pub const COLUMNS: [&str; 9] = [
    "f_hz",
    "px_re",
    "px_im",
    "px_coherence",
    "px_std",
    "pz_re",
    "pz_im",
    "pz_coherence",
    "pz_std",
];

/// The columns written since issue 19, after [`COLUMNS`]; optional on read.
pub const EXTRA_COLUMNS: [&str; 9] = [
    "blocks",
    "px_se",
    "pz_se",
    "ym_amp",
    "yt_amp",
    "ym_floor",
    "yt_floor",
    "ym_noise_asd",
    "yt_noise_asd",
];

/// Measured `P_x` and `P_z` on common lines, as read from an FRF file.
#[derive(Debug, Clone)]
pub struct MeasuredFrf {
    /// Force command -> motor velocity.
    pub px: Frf,
    /// Motor position -> table position.
    pub pz: Frf,
    /// Periods averaged, `P` (`None`: Welch averaging, fewer than
    /// [`MIN_BLOCKS_FOR_SPREAD`], or a file without the column).
    pub blocks: Option<usize>,
    /// Amplitude of the averaged `y_m` / `y_t` at each line, mm.
    pub ym_amp: Option<Vec<f64>>,
    pub yt_amp: Option<Vec<f64>>,
    /// RMS amplitude of the floor under `y_m` / `y_t` at each line, mm
    /// (NaN on a line: unknown).
    pub ym_floor: Option<Vec<f64>>,
    pub yt_floor: Option<Vec<f64>>,
    /// Non-repeating noise of `y_m` / `y_t` during the record, one-sided
    /// amplitude spectral density at each line, mm/sqrt(Hz) (module doc).
    pub ym_noise_asd: Option<Vec<f64>>,
    pub yt_noise_asd: Option<Vec<f64>>,
}

impl MeasuredFrf {
    /// The two FRFs alone (no period count, no encoder levels).
    pub fn new(px: Frf, pz: Frf) -> Self {
        MeasuredFrf {
            px,
            pz,
            blocks: None,
            ym_amp: None,
            yt_amp: None,
            ym_floor: None,
            yt_floor: None,
            ym_noise_asd: None,
            yt_noise_asd: None,
        }
    }

    /// The estimates of `identify` with the encoder levels of the record
    /// they came from (`step`: the encoder steps `[motor, table]`, mm, when
    /// known; see [`super::floor::encoder_lines`]).
    pub fn from_record(rec: &Record, set: &FrfSet, step: Option<[f64; 2]>) -> Result<Self> {
        let mut m = MeasuredFrf::from(set);
        if let Some(e) = encoder_lines(rec, set, step)? {
            let some = |v: Vec<f64>| (!v.iter().all(|x| x.is_nan())).then_some(v);
            let SignalLines {
                amp: a_m,
                floor: f_m,
                noise_asd: n_m,
            } = e.y_m;
            let SignalLines {
                amp: a_t,
                floor: f_t,
                noise_asd: n_t,
            } = e.y_t;
            m.ym_amp = Some(a_m);
            m.yt_amp = Some(a_t);
            m.ym_floor = some(f_m);
            m.yt_floor = some(f_t);
            m.ym_noise_asd = some(n_m);
            m.yt_noise_asd = some(n_t);
        }
        Ok(m)
    }

    /// [`MeasuredFrf::from_record`] with the encoder steps of a config's
    /// `[simulation.encoder]` (the simulated machine's; milc keeps no
    /// other encoder resolution), if a config is given and its
    /// `[simulation]` is not ideal. Used only where the record has no
    /// non-excited line to read the floor from.
    pub fn from_record_with_config(
        rec: &Record,
        set: &FrfSet,
        cfg: Option<(&crate::config::MachineConfig, &Path)>,
    ) -> Result<Self> {
        let step = match cfg {
            Some((c, path)) => {
                let t = c.simulation.clone().unwrap_or_default();
                let sim = crate::sim::config::SimulationConfig::from_table(&t, path)?;
                let e = sim.encoder;
                (!sim.ideal && (e.motor > 0.0 || e.table > 0.0)).then_some([e.motor, e.table])
            }
            None => None,
        };
        Self::from_record(rec, set, step)
    }

    /// Line frequencies, Hz (common to both).
    pub fn freq_hz(&self) -> &[f64] {
        &self.px.freq_hz
    }

    /// True when the file carried standard deviations (enough blocks).
    pub fn has_std(&self) -> bool {
        self.px
            .std_rel
            .iter()
            .chain(&self.pz.std_rel)
            .all(|s| s.is_finite())
    }

    /// True when the file carried the complex standard deviations
    /// (`px_se`, `pz_se`) on every line.
    pub fn has_complex_std(&self) -> bool {
        self.px.se.iter().chain(&self.pz.se).all(|s| s.is_finite())
    }
}

impl From<&FrfSet> for MeasuredFrf {
    fn from(s: &FrfSet) -> Self {
        let mut m = MeasuredFrf::new(s.px.clone(), s.pz.clone());
        if let Averaging::Periodic { blocks, .. } = s.averaging {
            if blocks >= MIN_BLOCKS_FOR_SPREAD {
                m.blocks = Some(blocks);
            }
        }
        m
    }
}

/// The FRF file's bytes (see the module doc).
pub fn frf_csv(m: &MeasuredFrf) -> Vec<u8> {
    let n = m.px.len();
    let cols = |f: &Frf| {
        let re: Vec<f64> = f.value.iter().map(|v| v.re).collect();
        let im: Vec<f64> = f.value.iter().map(|v| v.im).collect();
        let std: Vec<f64> = f
            .value
            .iter()
            .zip(&f.std_rel)
            .map(|(v, s)| v.norm() * s)
            .collect();
        [re, im, f.coherence.clone(), std]
    };
    // Not estimated (NaN) and unbounded (no input power) are empty cells.
    let finite = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .map(|x| if x.is_finite() { *x } else { f64::NAN })
            .collect()
    };
    let opt = |v: &Option<Vec<f64>>| v.as_deref().map_or(vec![f64::NAN; n], finite);
    let [pxr, pxi, pxc, pxs] = cols(&m.px);
    let [pzr, pzi, pzc, pzs] = cols(&m.pz);
    let blocks = vec![m.blocks.map_or(f64::NAN, |b| b as f64); n];
    let (pxe, pze) = (finite(&m.px.se), finite(&m.pz.se));
    let extra = [
        blocks,
        pxe,
        pze,
        opt(&m.ym_amp),
        opt(&m.yt_amp),
        opt(&m.ym_floor),
        opt(&m.yt_floor),
        opt(&m.ym_noise_asd),
        opt(&m.yt_noise_asd),
    ];
    let base_owned: [Vec<f64>; 9] = [
        m.px.freq_hz.clone(),
        pxr,
        pxi,
        finite(&pxc),
        finite(&pxs),
        pzr,
        pzi,
        finite(&pzc),
        finite(&pzs),
    ];
    let mut columns: Vec<(&str, &[f64])> = COLUMNS
        .iter()
        .copied()
        .zip(base_owned.iter().map(|v| v.as_slice()))
        .collect();
    columns.extend(
        EXTRA_COLUMNS
            .iter()
            .copied()
            .zip(extra.iter().map(|v| v.as_slice())),
    );
    format_csv(&columns)
}

/// Read an FRF file (see the module doc). Errors name the file, line and
/// column: a missing column, a cell that is no number, frequencies that are
/// not positive and increasing, a coherence outside [0, 1], a negative
/// standard deviation.
pub fn read_frf_csv(path: &Path) -> Result<MeasuredFrf> {
    let mut gaps = vec!["px_coherence", "px_std", "pz_coherence", "pz_std"];
    gaps.extend(EXTRA_COLUMNS);
    let t = read_csv_with_gaps(path, &COLUMNS, &EXTRA_COLUMNS, &gaps)?;
    let at = |k: usize, col: &str, msg: String| {
        Error::input(path, t.line_of_row(k), t.column_number(col), msg)
    };
    let f = t.col("f_hz");
    for k in 0..f.len() {
        if !(f[k] > 0.0) {
            return Err(at(
                k,
                "f_hz",
                format!("(f_hz): a line frequency must be > 0 Hz, found {}", f[k]),
            ));
        }
        if k > 0 && f[k] <= f[k - 1] {
            return Err(at(
                k,
                "f_hz",
                format!(
                    "(f_hz): frequencies must increase row by row, found {} after {}",
                    f[k],
                    f[k - 1]
                ),
            ));
        }
    }
    // An optional column: None when absent or empty throughout.
    let nonneg = |name: &str, what: &str| -> Result<Option<Vec<f64>>> {
        let Some(v) = t.get(name) else {
            return Ok(None);
        };
        if let Some(k) = v.iter().position(|x| *x < 0.0 || x.is_infinite()) {
            return Err(at(
                k,
                name,
                format!("({name}): {what} is finite and >= 0, found {}", v[k]),
            ));
        }
        Ok((!v.iter().all(|x| x.is_nan())).then(|| v.to_vec()))
    };
    let one = |p: &str| -> Result<Frf> {
        let (re, im) = (t.col(&format!("{p}_re")), t.col(&format!("{p}_im")));
        let coh_name = format!("{p}_coherence");
        let std_name = format!("{p}_std");
        let (coh, std) = (t.col(&coh_name), t.col(&std_name));
        let value: Vec<Complex<f64>> = re
            .iter()
            .zip(im)
            .map(|(&a, &b)| Complex::new(a, b))
            .collect();
        for k in 0..f.len() {
            if !coh[k].is_nan() && !(0.0..=1.0).contains(&coh[k]) {
                return Err(at(
                    k,
                    &coh_name,
                    format!(
                        "({coh_name}): a coherence lies in [0, 1], found {}; leave the cell empty where it was not estimated",
                        coh[k]
                    ),
                ));
            }
            if std[k] < 0.0 {
                return Err(at(
                    k,
                    &std_name,
                    format!(
                        "({std_name}): a standard deviation is >= 0, found {}",
                        std[k]
                    ),
                ));
            }
            if value[k].norm() == 0.0 {
                return Err(at(
                    k,
                    &format!("{p}_re"),
                    format!("({p}_re, {p}_im): the response is exactly 0 at {} Hz: no plant measures that", f[k]),
                ));
            }
        }
        let std_rel = value.iter().zip(std).map(|(v, s)| s / v.norm()).collect();
        let se = nonneg(&format!("{p}_se"), "a standard deviation")?
            .unwrap_or_else(|| vec![f64::NAN; f.len()]);
        Ok(Frf {
            freq_hz: f.to_vec(),
            value,
            coherence: coh.to_vec(),
            std_rel,
            se,
        })
    };
    let blocks = match t.get("blocks") {
        None => None,
        Some(b) => {
            let first = b.first().copied().unwrap_or(f64::NAN);
            for (k, &v) in b.iter().enumerate() {
                let same = v == first || (v.is_nan() && first.is_nan());
                if !same || !(v.is_nan() || (v >= 2.0 && v.fract() == 0.0)) {
                    return Err(at(
                        k,
                        "blocks",
                        format!(
                            "(blocks): the number of averaged periods, a whole number >= 2 and the same on every row, found {v} (first row: {first})"
                        ),
                    ));
                }
            }
            (!first.is_nan()).then_some(first as usize)
        }
    };
    let mut m = MeasuredFrf::new(one("px")?, one("pz")?);
    m.blocks = blocks;
    m.ym_amp = nonneg("ym_amp", "an amplitude")?;
    m.yt_amp = nonneg("yt_amp", "an amplitude")?;
    m.ym_floor = nonneg("ym_floor", "an amplitude")?;
    m.yt_floor = nonneg("yt_floor", "an amplitude")?;
    m.ym_noise_asd = nonneg("ym_noise_asd", "a spectral density")?;
    m.yt_noise_asd = nonneg("yt_noise_asd", "a spectral density")?;
    Ok(m)
}
