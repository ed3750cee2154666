//! The figures milc reports: RMS and MAX of a signal, and the error figures
//! of one trial (files are in mm; reports in um, the paper's Table 1 unit).

use serde::{Deserialize, Serialize};

/// Root mean square.
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Largest absolute value.
pub fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// mm -> um.
pub const UM_PER_MM: f64 = 1e3;

/// RMS and MAX of the table error `e_z` and the motor error `e_c`, in um.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorFigures {
    /// RMS of `e_z = r_d - y_t` (table side, linear encoder), um.
    pub rms_e_z_um: f64,
    /// MAX |e_z|, um.
    pub max_e_z_um: f64,
    /// RMS of `e_c = r - y_m` (motor side, the feedback error), um.
    pub rms_e_c_um: f64,
    /// MAX |e_c|, um.
    pub max_e_c_um: f64,
}

impl ErrorFigures {
    /// Figures of `e_c`, `e_z` given in mm.
    pub fn from_errors_mm(e_c: &[f64], e_z: &[f64]) -> Self {
        ErrorFigures {
            rms_e_z_um: rms(e_z) * UM_PER_MM,
            max_e_z_um: max_abs(e_z) * UM_PER_MM,
            rms_e_c_um: rms(e_c) * UM_PER_MM,
            max_e_c_um: max_abs(e_c) * UM_PER_MM,
        }
    }
}
