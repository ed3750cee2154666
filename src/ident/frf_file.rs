//! The measured FRFs as a file: what `milc identify --frf FRF.csv` writes
//! and `milc certify --frf FRF.csv` reads.
//!
//! One row per excited line, the columns
//!
//! | column | meaning |
//! | --- | --- |
//! | `f_hz` | line frequency, Hz |
//! | `px_re`, `px_im` | `P_x(e^{j w Ts})`, force command -> motor velocity, (mm/s)/cmd |
//! | `px_coherence` | coherence `g^2` of the `P_x` estimate, 0..1 |
//! | `px_std` | standard deviation of the complex estimate, in `P_x`'s unit |
//! | `pz_re`, `pz_im`, `pz_coherence`, `pz_std` | the same for `P_z` (`y_m -> y_t`, mm/mm) |
//!
//! Coherence and standard deviation come from the spread between averaged
//! blocks. With fewer than [`MIN_BLOCKS_FOR_SPREAD`] blocks that spread
//! says nothing (one block always gives coherence 1 and deviation 0, two
//! give a coherence biased far towards 1: its expected value is 1/2 for
//! pure noise; Bendat & Piersol, *Random Data*, 4th ed., Sect. 9.2.3), so
//! the cells are left empty rather than claiming perfect data. milc reads
//! an empty cell back as "not estimated".
//!
//! The standard deviation is written in absolute units (a control engineer
//! compares it with `|P|` directly); in memory it is relative
//! ([`Frf::std_rel`]), the form the fit and `certify` use.

use std::path::Path;

use nalgebra::Complex;

use super::frf::{Averaging, Frf, FrfSet, MIN_BLOCKS_FOR_SPREAD};
use crate::error::{Error, Result};
use crate::io::table::{format_csv, read_csv_with_gaps};

/// The columns of the file, in order.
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

/// Measured `P_x` and `P_z` on common lines, as read from an FRF file.
#[derive(Debug, Clone)]
pub struct MeasuredFrf {
    /// Force command -> motor velocity.
    pub px: Frf,
    /// Motor position -> table position.
    pub pz: Frf,
}

impl MeasuredFrf {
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
}

impl From<&FrfSet> for MeasuredFrf {
    fn from(s: &FrfSet) -> Self {
        MeasuredFrf {
            px: s.px.clone(),
            pz: s.pz.clone(),
        }
    }
}

/// The FRF file's bytes for the estimates of `identify` (see the module doc).
pub fn frf_csv(set: &FrfSet) -> Vec<u8> {
    let blocks = match set.averaging {
        Averaging::Periodic { blocks, .. } | Averaging::Welch { blocks, .. } => blocks,
    };
    let spread = blocks >= MIN_BLOCKS_FOR_SPREAD;
    let cols = |f: &Frf| {
        let re: Vec<f64> = f.value.iter().map(|v| v.re).collect();
        let im: Vec<f64> = f.value.iter().map(|v| v.im).collect();
        let coh: Vec<f64> = if spread {
            f.coherence.clone()
        } else {
            vec![f64::NAN; f.len()]
        };
        let std: Vec<f64> = f
            .value
            .iter()
            .zip(&f.std_rel)
            .map(|(v, s)| if spread { v.norm() * s } else { f64::NAN })
            .collect();
        [re, im, coh, std]
    };
    let [pxr, pxi, pxc, pxs] = cols(&set.px);
    let [pzr, pzi, pzc, pzs] = cols(&set.pz);
    let data: [&[f64]; 9] = [
        &set.px.freq_hz,
        &pxr,
        &pxi,
        &pxc,
        &pxs,
        &pzr,
        &pzi,
        &pzc,
        &pzs,
    ];
    let columns: Vec<(&str, &[f64])> = COLUMNS.iter().copied().zip(data).collect();
    format_csv(&columns)
}

/// Read an FRF file (see the module doc). Errors name the file, line and
/// column: a missing column, a cell that is no number, frequencies that are
/// not positive and increasing, a coherence outside [0, 1], a negative
/// standard deviation.
pub fn read_frf_csv(path: &Path) -> Result<MeasuredFrf> {
    let gaps = ["px_coherence", "px_std", "pz_coherence", "pz_std"];
    let t = read_csv_with_gaps(path, &COLUMNS, &[], &gaps)?;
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
        Ok(Frf {
            freq_hz: f.to_vec(),
            value,
            coherence: coh.to_vec(),
            std_rel,
        })
    };
    Ok(MeasuredFrf {
        px: one("px")?,
        pz: one("pz")?,
    })
}
