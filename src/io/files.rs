//! The product's files as typed values (SPEC "Files"): reference, feedforward,
//! trial. Reading checks the columns, finiteness and the time base; writing
//! goes through [`super::atomic`].

use std::path::Path;

use super::table::{format_csv, read_csv, time_column, Table};
use crate::error::{Error, Result};

/// `ref.csv`: the desired table trajectory `r_d`, mm.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub ts: f64,
    pub r_d: Vec<f64>,
}

/// `ff_NN.csv`: what the controller plays in trial NN: reference `r` (mm)
/// and velocity-command offset `u` (mm/s), with the desired `r_d` for checking.
#[derive(Debug, Clone, PartialEq)]
pub struct Feedforward {
    pub ts: f64,
    pub r_d: Vec<f64>,
    pub r: Vec<f64>,
    pub u: Vec<f64>,
}

/// `trial_NN.csv`: a recorded trial. `u_c` is the position-loop output,
/// `tau` the force command (both optional).
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub ts: f64,
    pub r_d: Vec<f64>,
    pub r: Vec<f64>,
    pub u: Vec<f64>,
    pub y_m: Vec<f64>,
    pub y_t: Vec<f64>,
    pub u_c: Option<Vec<f64>>,
    pub tau: Option<Vec<f64>>,
}

impl Trial {
    pub fn len(&self) -> usize {
        self.r_d.len()
    }

    pub fn is_empty(&self) -> bool {
        self.r_d.is_empty()
    }

    /// Motor-side (feedback) error `e_c = r - y_m`, eq. (25).
    pub fn e_c(&self) -> Vec<f64> {
        self.r.iter().zip(&self.y_m).map(|(r, y)| r - y).collect()
    }

    /// Table-side (performance) error `e_z = r_d - y_t`, eq. (26).
    pub fn e_z(&self) -> Vec<f64> {
        self.r_d.iter().zip(&self.y_t).map(|(r, y)| r - y).collect()
    }

    /// The feedforward that was played.
    pub fn feedforward(&self) -> Feedforward {
        Feedforward {
            ts: self.ts,
            r_d: self.r_d.clone(),
            r: self.r.clone(),
            u: self.u.clone(),
        }
    }
}

fn take(t: &mut Table, name: &str) -> Vec<f64> {
    t.take(name).unwrap_or_default()
}

/// Read and check a table's time base: `ts` from the config when known.
fn open(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    ts: Option<f64>,
) -> Result<(Table, f64)> {
    let t = read_csv(path, required, optional)?;
    let ts = t.check_time(ts)?;
    Ok((t, ts))
}

impl Reference {
    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        let (mut t, ts) = open(path, &["t", "r_d"], &[], ts)?;
        Ok(Reference {
            ts,
            r_d: take(&mut t, "r_d"),
        })
    }

    pub fn to_csv(&self) -> Vec<u8> {
        let t = time_column(self.r_d.len(), self.ts);
        format_csv(&[("t", &t), ("r_d", &self.r_d)])
    }
}

impl Feedforward {
    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        let (mut t, ts) = open(path, &["t", "r_d", "r", "u"], &[], ts)?;
        Ok(Feedforward {
            ts,
            r_d: take(&mut t, "r_d"),
            r: take(&mut t, "r"),
            u: take(&mut t, "u"),
        })
    }

    pub fn len(&self) -> usize {
        self.r_d.len()
    }

    pub fn is_empty(&self) -> bool {
        self.r_d.is_empty()
    }

    pub fn to_csv(&self) -> Vec<u8> {
        let t = time_column(self.r_d.len(), self.ts);
        format_csv(&[
            ("t", &t),
            ("r_d", &self.r_d),
            ("r", &self.r),
            ("u", &self.u),
        ])
    }
}

impl Trial {
    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        let (mut t, ts) = open(
            path,
            &["t", "r_d", "r", "u", "y_m", "y_t"],
            &["u_c", "tau"],
            ts,
        )?;
        Ok(Trial {
            ts,
            r_d: take(&mut t, "r_d"),
            r: take(&mut t, "r"),
            u: take(&mut t, "u"),
            y_m: take(&mut t, "y_m"),
            y_t: take(&mut t, "y_t"),
            u_c: t.take("u_c"),
            tau: t.take("tau"),
        })
    }

    pub fn to_csv(&self) -> Vec<u8> {
        let t = time_column(self.len(), self.ts);
        let mut cols: Vec<(&str, &[f64])> = vec![
            ("t", &t),
            ("r_d", &self.r_d),
            ("r", &self.r),
            ("u", &self.u),
            ("y_m", &self.y_m),
            ("y_t", &self.y_t),
        ];
        if let Some(u_c) = &self.u_c {
            cols.push(("u_c", u_c));
        }
        if let Some(tau) = &self.tau {
            cols.push(("tau", tau));
        }
        format_csv(&cols)
    }
}

/// Check that two files describe the same number of samples.
pub fn check_same_length(a: &Path, na: usize, b: &Path, nb: usize) -> Result<()> {
    if na != nb {
        return Err(Error::Usage(format!(
            "{} has {na} samples but {} has {nb}: they must describe the same trial",
            a.display(),
            b.display()
        )));
    }
    Ok(())
}
