//! The product's files as typed values (SPEC "Files"): reference, feedforward,
//! trial. Reading checks the columns, finiteness and the time base; writing
//! goes through [`super::atomic`].

use std::path::Path;

use super::table::{check_writable, format_csv, parse_csv, time_column, Table};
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

    /// The trial with every position (`r_d`, `r`, `y_m`, `y_t`) moved by
    /// `d` mm; the errors, `u`, `u_c` and `tau` are unchanged.
    pub fn shifted(mut self, d: f64) -> Trial {
        for sig in [&mut self.r_d, &mut self.r, &mut self.y_m, &mut self.y_t] {
            sig.iter_mut().for_each(|v| *v += d);
        }
        self
    }

    /// [`Trial::shifted`] without the copy when the shift changes no bit:
    /// `v + (-0.0) == v` for every `v` (`-0.0` included), so a trial whose
    /// `r_d(0)` is `+0` is its own deviation from the start (issue 21: the
    /// update copied the whole trial, 40 MB at N = 1e6, at the moment of
    /// `learn`'s peak memory). Any other shift copies.
    pub fn shifted_view(&self, d: f64) -> std::borrow::Cow<'_, Trial> {
        if d == 0.0 && d.is_sign_negative() {
            std::borrow::Cow::Borrowed(self)
        } else {
            std::borrow::Cow::Owned(self.clone().shifted(d))
        }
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

/// Read and check a table (in blocks when large, see
/// [`super::table::read_csv_with_gaps`]).
fn read(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    ts: Option<f64>,
) -> Result<(Table, f64)> {
    let t = super::table::read_csv(path, required, optional)?;
    let ts = t.check_time(ts)?;
    Ok((t, ts))
}

/// Parse and check a table's bytes; `path` is only used in messages.
fn parse(
    bytes: &[u8],
    path: &Path,
    required: &[&str],
    optional: &[&str],
    ts: Option<f64>,
) -> Result<(Table, f64)> {
    let t = parse_csv(bytes, path, required, optional)?;
    let ts = t.check_time(ts)?;
    Ok((t, ts))
}

impl Reference {
    const COLUMNS: [&'static str; 2] = ["t", "r_d"];

    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        Ok(Self::from_table(read(path, &Self::COLUMNS, &[], ts)?))
    }

    /// Parse a reference from bytes; `path` is only used in messages.
    pub fn parse(bytes: &[u8], path: &Path, ts: Option<f64>) -> Result<Self> {
        Ok(Self::from_table(parse(
            bytes,
            path,
            &Self::COLUMNS,
            &[],
            ts,
        )?))
    }

    fn from_table((mut t, ts): (Table, f64)) -> Self {
        Reference {
            ts,
            r_d: take(&mut t, "r_d"),
        }
    }

    pub fn to_csv(&self) -> Vec<u8> {
        let t = time_column(self.r_d.len(), self.ts);
        format_csv(&[("t", &t), ("r_d", &self.r_d)])
    }

    /// [`Self::to_csv`], refused when a value is one the reader rejects.
    pub fn checked_csv(&self, path: &Path) -> Result<Vec<u8>> {
        check_writable(path, &[("r_d", &self.r_d)])?;
        Ok(self.to_csv())
    }
}

impl Feedforward {
    /// The feedforward with its positions (`r_d`, `r`) moved by `d` mm.
    pub fn shifted(mut self, d: f64) -> Feedforward {
        for sig in [&mut self.r_d, &mut self.r] {
            sig.iter_mut().for_each(|v| *v += d);
        }
        self
    }

    const COLUMNS: [&'static str; 4] = ["t", "r_d", "r", "u"];

    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        Ok(Self::from_table(read(path, &Self::COLUMNS, &[], ts)?))
    }

    /// Parse a feedforward from bytes; `path` is only used in messages.
    pub fn parse(bytes: &[u8], path: &Path, ts: Option<f64>) -> Result<Self> {
        Ok(Self::from_table(parse(
            bytes,
            path,
            &Self::COLUMNS,
            &[],
            ts,
        )?))
    }

    fn from_table((mut t, ts): (Table, f64)) -> Self {
        Feedforward {
            ts,
            r_d: take(&mut t, "r_d"),
            r: take(&mut t, "r"),
            u: take(&mut t, "u"),
        }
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

    /// [`Self::to_csv`], refused when a value is one the reader rejects.
    pub fn checked_csv(&self, path: &Path) -> Result<Vec<u8>> {
        check_writable(path, &[("r_d", &self.r_d), ("r", &self.r), ("u", &self.u)])?;
        Ok(self.to_csv())
    }
}

impl Trial {
    pub fn read(path: &Path, ts: Option<f64>) -> Result<Self> {
        Self::read_with_resolution(path, ts).map(|x| x.0)
    }

    /// Parse a trial from bytes; `path` is only used in messages.
    pub fn parse(bytes: &[u8], path: &Path, ts: Option<f64>) -> Result<Self> {
        Self::parse_with_resolution(bytes, path, ts).map(|x| x.0)
    }

    /// [`Trial::read`], with the resolution its text records `r_d`, `r`,
    /// `u` to (for [`Trial::check_played_within`]).
    pub fn read_with_resolution(path: &Path, ts: Option<f64>) -> Result<(Self, Resolution)> {
        Ok(Self::from_table(read(
            path,
            &Self::COLUMNS,
            &Self::OPTIONAL,
            ts,
        )?))
    }

    /// [`Trial::parse`], with the resolution of `r_d`, `r`, `u`.
    pub fn parse_with_resolution(
        bytes: &[u8],
        path: &Path,
        ts: Option<f64>,
    ) -> Result<(Self, Resolution)> {
        Ok(Self::from_table(parse(
            bytes,
            path,
            &Self::COLUMNS,
            &Self::OPTIONAL,
            ts,
        )?))
    }

    const COLUMNS: [&'static str; 6] = ["t", "r_d", "r", "u", "y_m", "y_t"];
    const OPTIONAL: [&'static str; 2] = ["u_c", "tau"];

    fn from_table((mut t, ts): (Table, f64)) -> (Self, Resolution) {
        let res = Resolution {
            r_d: t.quantum("r_d"),
            r: t.quantum("r"),
            u: t.quantum("u"),
        };
        let trial = Trial {
            ts,
            r_d: take(&mut t, "r_d"),
            r: take(&mut t, "r"),
            u: take(&mut t, "u"),
            y_m: take(&mut t, "y_m"),
            y_t: take(&mut t, "y_t"),
            u_c: t.take("u_c"),
            tau: t.take("tau"),
        };
        (trial, res)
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

    /// [`Self::to_csv`], refused when a value is one the reader rejects.
    pub fn checked_csv(&self, path: &Path) -> Result<Vec<u8>> {
        check_writable(
            path,
            &[
                ("r_d", &self.r_d),
                ("r", &self.r),
                ("u", &self.u),
                ("y_m", &self.y_m),
                ("y_t", &self.y_t),
            ],
        )?;
        for (name, c) in [("u_c", &self.u_c), ("tau", &self.tau)] {
            if let Some(c) = c {
                check_writable(path, &[(name, c)])?;
            }
        }
        Ok(self.to_csv())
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

/// Two recordings of the same commanded signal agree when they differ by at
/// most `MATCH_ABS + MATCH_REL |value|` (mm or mm/s): 10 nm absolute covers a
/// controller that logs in single precision or with 5 decimals, and is still
/// far below anything a changed feedforward would show.
pub const MATCH_ABS: f64 = 1e-5;
/// See [`MATCH_ABS`].
pub const MATCH_REL: f64 = 1e-7;

/// The first sample where `a` and `b` differ beyond the match tolerance.
pub fn first_mismatch(a: &[f64], b: &[f64]) -> Option<usize> {
    first_mismatch_within(a, b, 0.0)
}

/// [`first_mismatch`] for a recording `a` that resolves only `quantum`
/// (its text's last digit, or a trace's count): a played value rounded to
/// it differs by up to half of it, so that much more is allowed. A changed
/// trajectory still differs by far more than half a count.
pub fn first_mismatch_within(a: &[f64], b: &[f64], quantum: f64) -> Option<usize> {
    let q = 0.5 * quantum * (1.0 + 1e-9);
    a.iter()
        .zip(b)
        .position(|(x, y)| (x - y).abs() > MATCH_ABS + q + MATCH_REL * x.abs().max(y.abs()))
}

/// The resolution with which a trial recorded its `r_d`, `r`, `u` (mm,
/// mm, mm/s; 0 where it holds them to the last bit), for
/// [`Trial::check_played_within`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Resolution {
    pub r_d: f64,
    pub r: f64,
    pub u: f64,
}

impl Resolution {
    /// True when half a step of the recording exceeds [`MATCH_ABS`]: only
    /// then does the resolution change what [`first_mismatch`] accepts.
    pub fn is_coarse(&self) -> bool {
        [self.r_d, self.r, self.u]
            .iter()
            .any(|q| 0.5 * q > MATCH_ABS)
    }
}

/// The file line of data row `k` (one header row, no blank lines).
pub fn row_line(k: usize) -> usize {
    k + 2
}

impl Trial {
    /// Check that this trial (read from `path`) is a recording of `ff`
    /// (read from `ff_path`, the `ff_NN.csv` beside `trial_NN.csv`): same
    /// length, same `r_d`, and the `r`, `u` that were played. A mismatch
    /// means the wrong file was played or recorded, and learning from it
    /// would compute a correction for the wrong command.
    pub fn check_played(&self, path: &Path, ff: &Feedforward, ff_path: &Path) -> Result<()> {
        self.check_played_within(path, ff, ff_path, &Resolution::default())
    }

    /// [`Trial::check_played`] for a trial that recorded `r_d`, `r`, `u`
    /// only to `res` (see [`Trial::read_with_resolution`]).
    pub fn check_played_within(
        &self,
        path: &Path,
        ff: &Feedforward,
        ff_path: &Path,
        res: &Resolution,
    ) -> Result<()> {
        if self.len() != ff.len() {
            return Err(Error::input(
                path,
                row_line(self.len().min(ff.len())),
                0,
                format!(
                    "the trial has {} samples but {} (the feedforward played in it) has {}: the recording is cut short or belongs to another feedforward; record the whole trial",
                    self.len(),
                    ff_path.display(),
                    ff.len()
                ),
            ));
        }
        // (signal, recorded, played, recorded resolution, remedy)
        type Check<'a> = (&'a str, &'a [f64], &'a [f64], f64, &'a str);
        let checks: [Check; 3] = [
            (
                "r_d",
                &self.r_d,
                &ff.r_d,
                res.r_d,
                "the desired trajectory changed between iterations; learning carries over only for the same r_d: start again with `milc init` for the new reference",
            ),
            (
                "r",
                &self.r,
                &ff.r,
                res.r,
                "the trial did not play this feedforward; play it, or move the wrong file away (if the recording is shifted in time, --align corrects it)",
            ),
            (
                "u",
                &self.u,
                &ff.u,
                res.u,
                "the trial did not play this feedforward; play it, or move the wrong file away (if the recording is shifted in time, --align corrects it)",
            ),
        ];
        for (name, a, b, q, why) in checks {
            if let Some(k) = first_mismatch_within(a, b, q) {
                return Err(Error::input(
                    path,
                    row_line(k),
                    0,
                    format!(
                        "({name}): {} at sample {k} (t = {:.6} s) but {} has {}: {why}",
                        a[k],
                        k as f64 * self.ts,
                        ff_path.display(),
                        b[k]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The average of repeated trials of one iteration, and their
/// non-repetitive part.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Averaging {
    /// The trials averaged.
    pub trials: Vec<String>,
    /// RMS over samples and trials of the deviation of `y_t` (so of `e_z`)
    /// from the mean, um: the non-repetitive part ILC cannot learn.
    pub nonrepetitive_rms_e_z_um: f64,
    /// The same for `y_m` (`e_c`), um.
    pub nonrepetitive_rms_e_c_um: f64,
    /// Expected non-repetitive RMS left in the average (`/ sqrt(n)`), um.
    pub averaged_rms_e_z_um: f64,
}

/// Below this spread, um, repeated trials are one recording copied: a
/// picometre, a thousandth of the finest encoder step (0.083 um, the
/// paper's table encoder) and far above the rounding of the mean of
/// equal values (~1e-16 of the position, 1e-10 um at 1 m).
pub const NO_SPREAD_UM: f64 = 1e-6;

impl Averaging {
    /// The warning when the averaged trials have no spread (the same
    /// file twice, or one recording saved under two names): then the
    /// average suppresses no noise and the non-repetitive figures, 0,
    /// are meaningless (Sec. 5: noise is what ILC cannot learn).
    pub fn spread_warning(&self) -> Option<String> {
        (self.nonrepetitive_rms_e_z_um < NO_SPREAD_UM
            && self.nonrepetitive_rms_e_c_um < NO_SPREAD_UM)
            .then(|| {
                format!(
                    "the {} averaged trials ({}) are identical (non-repetitive RMS e_z {:.4} um): copies of one recording, not repeats; the non-repetitive estimate is meaningless and the average suppresses no noise; record the iteration again, or learn from one of them",
                    self.trials.len(),
                    self.trials.join(", "),
                    self.nonrepetitive_rms_e_z_um
                )
            })
    }
}

/// Average repeated trials of one iteration (they must share the time
/// base, `r_d`, `r`, `u` and the length): `y_m`, `y_t` (and `u_c`, `tau`
/// where all have them) are averaged, which suppresses non-repetitive noise
/// by `sqrt(n)` before the update.
pub fn average_trials(trials: &[(std::path::PathBuf, Trial)]) -> Result<(Trial, Averaging)> {
    let (p0, t0) = trials
        .first()
        .ok_or_else(|| Error::Usage("no trial to learn from".into()))?;
    for (p, t) in &trials[1..] {
        if t.len() != t0.len() {
            return Err(Error::input(
                p,
                row_line(t.len().min(t0.len())),
                0,
                format!(
                    "has {} samples but {} has {}: repeated trials of one iteration must have the same length",
                    t.len(),
                    p0.display(),
                    t0.len()
                ),
            ));
        }
        if (t.ts - t0.ts).abs() > 1e-9 * t0.ts {
            return Err(Error::input(
                p,
                row_line(1),
                0,
                format!(
                    "(t): sample period {} s differs from {}'s {} s",
                    t.ts,
                    p0.display(),
                    t0.ts
                ),
            ));
        }
        for (name, a, b) in [
            ("r_d", &t.r_d, &t0.r_d),
            ("r", &t.r, &t0.r),
            ("u", &t.u, &t0.u),
        ] {
            if let Some(k) = first_mismatch(a, b) {
                return Err(Error::input(
                    p,
                    row_line(k),
                    0,
                    format!(
                        "({name}): {} at sample {k} but {} has {}: trials averaged together must repeat the same feedforward; learn from them one at a time",
                        a[k],
                        p0.display(),
                        b[k]
                    ),
                ));
            }
        }
    }
    let n = trials.len() as f64;
    let mean = |f: &dyn Fn(&Trial) -> &[f64]| -> Vec<f64> {
        let mut m = vec![0.0; t0.len()];
        for (_, t) in trials {
            for (a, v) in m.iter_mut().zip(f(t)) {
                *a += v / n;
            }
        }
        m
    };
    let y_m = mean(&|t| &t.y_m);
    let y_t = mean(&|t| &t.y_t);
    let opt_mean = |f: &dyn Fn(&Trial) -> Option<&Vec<f64>>| -> Option<Vec<f64>> {
        if trials.iter().all(|(_, t)| f(t).is_some()) {
            Some(mean(&|t| f(t).map(|v| v.as_slice()).unwrap_or(&[])))
        } else {
            None
        }
    };
    let u_c = opt_mean(&|t| t.u_c.as_ref());
    let tau = opt_mean(&|t| t.tau.as_ref());
    let dev_rms = |f: &dyn Fn(&Trial) -> &[f64], m: &[f64]| -> f64 {
        let mut s = 0.0;
        for (_, t) in trials {
            s += f(t)
                .iter()
                .zip(m)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>();
        }
        (s / (n * m.len().max(1) as f64)).sqrt() * 1e3
    };
    let nz = dev_rms(&|t| &t.y_t, &y_t);
    let nc = dev_rms(&|t| &t.y_m, &y_m);
    let avg = Trial {
        ts: t0.ts,
        r_d: t0.r_d.clone(),
        r: t0.r.clone(),
        u: t0.u.clone(),
        y_m,
        y_t,
        u_c,
        tau,
    };
    Ok((
        avg,
        Averaging {
            trials: trials
                .iter()
                .map(|(p, _)| p.display().to_string())
                .collect(),
            nonrepetitive_rms_e_z_um: nz,
            nonrepetitive_rms_e_c_um: nc,
            // The deviations from the sample mean underestimate the noise by sqrt((n-1)/n).
            averaged_rms_e_z_um: if n > 1.0 {
                nz * (1.0 / (n - 1.0)).sqrt()
            } else {
                0.0
            },
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::Trial;
    use std::borrow::Cow;

    fn bits(t: &Trial) -> Vec<u64> {
        [&t.r_d, &t.r, &t.u, &t.y_m, &t.y_t]
            .iter()
            .flat_map(|s| s.iter().map(|v| v.to_bits()))
            .collect()
    }

    /// The view is [`Trial::shifted`] bit for bit, and borrows only when
    /// the shift is `-0.0`, the one shift that changes no bit (`+0.0`
    /// turns a `-0.0` sample into `+0.0`).
    #[test]
    fn shifted_view_is_shifted_bit_for_bit() {
        let s = vec![-0.0, 0.0, 1.5, -2.0e-300, 1e9];
        let t = Trial {
            ts: 1e-3,
            r_d: s.clone(),
            r: s.iter().map(|v| v * 3.0).collect(),
            u: s.clone(),
            y_m: s.iter().rev().copied().collect(),
            y_t: s.clone(),
            u_c: None,
            tau: None,
        };
        for d in [-0.0, 0.0, -1.5, 2.5e-7] {
            let view = t.shifted_view(d);
            assert_eq!(bits(&view), bits(&t.clone().shifted(d)), "shift {d}");
            let borrowed = matches!(view, Cow::Borrowed(_));
            assert_eq!(borrowed, d == 0.0 && d.is_sign_negative(), "shift {d}");
        }
        assert_ne!(bits(&t.shifted_view(0.0)), bits(&t), "+0 changes -0");
    }
}
