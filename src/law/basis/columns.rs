//! The columns of `Psi` for one reference (module doc of `law::basis`:
//! the discrete scheme, the force columns through `C_v^{-1}` at the hold's
//! midpoint).

use nalgebra::DVector;

use super::{Basis, Channel, Function};
use crate::io::Feedforward;
use crate::lti::StateSpace;

/// The columns of `Psi` for one reference: per parameter, one signal per
/// input channel of the model (`[u, r]` for MILC, `[u]` for DILC).
#[derive(Debug, Clone)]
pub struct Columns {
    pub params: Vec<(Channel, Function)>,
    pub cols: Vec<Vec<Vec<f64>>>,
}

/// Value of `x` at index `i`, held at the ends.
fn at(x: &[f64], i: isize) -> f64 {
    x[i.clamp(0, x.len() as isize - 1) as usize]
}

/// The central-difference derivative of `order` (0-4) at every sample.
pub fn derivative(x: &[f64], order: usize, ts: f64) -> Vec<f64> {
    (0..x.len() as isize)
        .map(|k| {
            let p = |d: isize| at(x, k + d);
            match order {
                0 => p(0),
                1 => (p(1) - p(-1)) / (2.0 * ts),
                2 => (p(1) - 2.0 * p(0) + p(-1)) / (ts * ts),
                3 => (p(2) - 2.0 * p(1) + 2.0 * p(-1) - p(-2)) / (2.0 * ts.powi(3)),
                _ => (p(2) - 4.0 * p(1) + 6.0 * p(0) - 4.0 * p(-1) + p(-2)) / ts.powi(4),
            }
        })
        .collect()
}

/// `x` at `k + d + 1/2`: the mean of the samples `k + d` and `k + d + 1`.
pub(super) fn ahead_half(x: &[f64], d: usize) -> Vec<f64> {
    let d = d as isize;
    (0..x.len() as isize)
        .map(|k| 0.5 * (at(x, k + d) + at(x, k + d + 1)))
        .collect()
}

/// Backward difference `(x_k - x_{k-1}) / Ts`, from rest.
fn backward(x: &[f64], ts: f64) -> Vec<f64> {
    (0..x.len() as isize)
        .map(|k| (at(x, k) - at(x, k - 1)) / ts)
        .collect()
}

/// `C_v^{-1}` applied to a force signal, from rest: with `C_v = (A, B, C,
/// D)` (1x1, `D != 0`), `e_k = (F_k - C x_k) / D`, `x_{k+1} = A x_k + B e_k`.
fn cv_inverse(cv: &StateSpace, f: &[f64]) -> Vec<f64> {
    let d = cv.d[(0, 0)];
    let n = cv.n_states();
    let mut x = DVector::<f64>::zeros(n);
    f.iter()
        .map(|&fk| {
            let cx = if n > 0 { (&cv.c * &x)[(0, 0)] } else { 0.0 };
            let e = (fk - cx) / d;
            if n > 0 {
                x = &cv.a * &x + &cv.b * e;
            }
            e
        })
        .collect()
}

impl Basis {
    /// The columns of `Psi` for `r_d` in the update's coordinates (at rest
    /// at 0), `origin` its absolute start (for the lead error's phase).
    pub fn columns(&self, r_d: &[f64], origin: f64) -> Columns {
        let ts = self.ts;
        let n = r_d.len();
        let mut derivs: [Option<Vec<f64>>; 5] = Default::default();
        let mut der = |o: usize| -> Vec<f64> {
            derivs[o]
                .get_or_insert_with(|| derivative(r_d, o, ts))
                .clone()
        };
        let params = self.params();
        let cols = params
            .iter()
            .map(|&(ch, f)| {
                let (u, r) = match (ch, f) {
                    (Channel::U, Function::V) => (backward(r_d, ts), vec![0.0; n]),
                    (Channel::U, _) => {
                        // The force's shape: a derivative of r_d, its smooth
                        // sign, or the lead error's acceleration along r_d.
                        let g = match f {
                            Function::SignV => {
                                let e = self.section.sign_scale();
                                der(1).iter().map(|v| (v / e).tanh()).collect()
                            }
                            Function::LeadSin | Function::LeadCos => {
                                derivative(&self.lead_wave(r_d, origin, f), 2, ts)
                            }
                            _ => der(f.order()),
                        };
                        (
                            cv_inverse(&self.cv, &ahead_half(&g, self.delay)),
                            vec![0.0; n],
                        )
                    }
                    (Channel::R, Function::LeadSin | Function::LeadCos) => {
                        let psi = self.lead_wave(r_d, origin, f);
                        (backward(&psi, ts), psi)
                    }
                    (Channel::R, Function::SignV) => {
                        let e = self.section.sign_scale();
                        let psi: Vec<f64> = der(1).iter().map(|v| (v / e).tanh()).collect();
                        (backward(&psi, ts), psi)
                    }
                    (Channel::R, _) => {
                        let psi = der(f.order());
                        (backward(&psi, ts), psi)
                    }
                };
                match self.channels() {
                    2 => vec![u, r],
                    _ => vec![u],
                }
            })
            .collect();
        Columns { params, cols }
    }

    /// `sin` or `cos` of `2 pi (r_d + origin) / lead_period_mm`: the phase
    /// of the screw's periodic lead error along the reference.
    fn lead_wave(&self, r_d: &[f64], origin: f64, f: Function) -> Vec<f64> {
        let w = 2.0 * std::f64::consts::PI / self.section.lead_period_mm.unwrap_or(1.0);
        let g = if f == Function::LeadSin {
            f64::sin
        } else {
            f64::cos
        };
        r_d.iter().map(|x| g(w * (x + origin))).collect()
    }

    /// The feedforward `f_0 + Psi theta` for `r_d` (absolute coordinates:
    /// every column is a derivative, `f_0`'s `r` is `r_d` itself).
    pub fn feedforward(&self, r_d: &[f64], origin: f64, theta: &[f64]) -> Feedforward {
        let c = self.columns(r_d, origin);
        let psi = c.combine(theta);
        let mut it = psi.into_iter();
        let u = it.next().unwrap_or_default();
        let r = match it.next() {
            Some(dr) => r_d.iter().zip(&dr).map(|(a, b)| a + b).collect(),
            None => r_d.to_vec(),
        };
        Feedforward {
            ts: self.ts,
            r_d: r_d.to_vec(),
            r,
            u,
        }
    }
}

impl Columns {
    /// `Psi theta`, per channel.
    pub fn combine(&self, theta: &[f64]) -> Vec<Vec<f64>> {
        let ch = self.cols.first().map_or(0, |c| c.len());
        let n = self
            .cols
            .first()
            .and_then(|c| c.first())
            .map_or(0, |v| v.len());
        let mut out = vec![vec![0.0; n]; ch];
        for (col, &t) in self.cols.iter().zip(theta) {
            for (o, c) in out.iter_mut().zip(col) {
                for (a, b) in o.iter_mut().zip(c) {
                    *a += t * b;
                }
            }
        }
        out
    }
}
