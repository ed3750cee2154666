//! One step of the gain pass's Riccati recursion on flat row-major buffers,
//! with no allocation per step (issue 21).
//!
//! The gain pass runs the recursion for the settling length (~700 steps on
//! the shipped axis) and its rounding-band probe for a few time constants
//! more (~1000): on `nalgebra`'s dynamic matrices each step allocated a
//! dozen small matrices and went through the general matrix product, about
//! 18k instructions a step for `nx = 10`, 28 % of a whole N = 4000 `learn`.
//! Here the same products are loops over preallocated buffers, and the
//! symmetric `P` is formed on its upper triangle and mirrored.
//!
//! The step, with `G = R_u + B'PB` and `W = N_x' + B'PA` (`m x nx`):
//! `K = G^{-1} W`, `P <- Q_x + A'PA - K'GK`, where `K'GK = W' G^{-1} W =
//! W'K` (one product fewer than forming `GK`; the same value up to rounding,
//! and the gain pass's tolerance is judged against a rounding band measured
//! with this very step, see `rounding_band`).

use nalgebra::DMatrix;

use crate::error::{Error, Result};

/// The model and weight matrices of the recursion, row-major, and the
/// scratch one step needs.
pub(super) struct GainStep {
    nx: usize,
    m: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    qx: Vec<f64>,
    nxm: Vec<f64>,
    ru: Vec<f64>,
    /// `P B` (`nx x m`).
    pb: Vec<f64>,
    /// `G` (`m x m`), its Cholesky factor and the factor's inverse.
    g: Vec<f64>,
    l: Vec<f64>,
    linv: Vec<f64>,
    /// `W = N_x' + B'PA` (`m x nx`).
    w: Vec<f64>,
    /// `P A` (`nx x nx`).
    pa: Vec<f64>,
    /// The same step with the dimensions fixed at compile time, for the
    /// shapes milc uses (1 or 2 inputs, up to 16 states): loops of known
    /// length, unrolled and without bounds tests (a step of the shipped
    /// 9-state axis in ~1/6 of the instructions of the general loop).
    fixed: Option<Box<dyn FixedStep>>,
}

/// [`GainStep::step`] for fixed dimensions.
trait FixedStep {
    fn step(&self, pm: &[f64], kk: &mut [f64], gi: &mut [f64], pn: &mut [f64]) -> Result<()>;
}

/// The matrices of [`GainStep`] as arrays.
struct Fixed<const NX: usize, const M: usize> {
    a: [[f64; NX]; NX],
    b: [[f64; M]; NX],
    qx: [[f64; NX]; NX],
    nxm: [[f64; M]; NX],
    ru: [[f64; M]; M],
}

impl<const NX: usize, const M: usize> Fixed<NX, M> {
    fn from_row_major(a: &[f64], b: &[f64], qx: &[f64], nxm: &[f64], ru: &[f64]) -> Self {
        use std::array::from_fn;
        Fixed {
            a: from_fn(|i| from_fn(|j| a[i * NX + j])),
            b: from_fn(|i| from_fn(|j| b[i * M + j])),
            qx: from_fn(|i| from_fn(|j| qx[i * NX + j])),
            nxm: from_fn(|i| from_fn(|j| nxm[i * M + j])),
            ru: from_fn(|i| from_fn(|j| ru[i * M + j])),
        }
    }
}

impl<const NX: usize, const M: usize> FixedStep for Fixed<NX, M> {
    /// The operations of the general loop in the same order (the same bits).
    fn step(&self, pm: &[f64], kk: &mut [f64], gi: &mut [f64], pn: &mut [f64]) -> Result<()> {
        use std::array::from_fn;
        let (a, b) = (&self.a, &self.b);
        let p: [[f64; NX]; NX] = from_fn(|i| from_fn(|j| pm[i * NX + j]));
        let mut pb = [[0.0; M]; NX];
        let mut pa = [[0.0; NX]; NX];
        for i in 0..NX {
            for j in 0..M {
                let mut v = 0.0;
                for l in 0..NX {
                    v += p[i][l] * b[l][j];
                }
                pb[i][j] = v;
            }
            for l in 0..NX {
                let c = p[i][l];
                for j in 0..NX {
                    pa[i][j] += c * a[l][j];
                }
            }
        }
        let mut g = [[0.0; M]; M];
        let mut w = [[0.0; NX]; M];
        for i in 0..M {
            for j in 0..M {
                let mut v = self.ru[i][j];
                for l in 0..NX {
                    v += b[l][i] * pb[l][j];
                }
                g[i][j] = v;
            }
            for j in 0..NX {
                w[i][j] = self.nxm[j][i];
            }
            for l in 0..NX {
                let c = pb[l][i];
                for j in 0..NX {
                    w[i][j] += c * a[l][j];
                }
            }
        }
        // M <= 2 (see `GainStep::new`): the M x M scratch fits in 4.
        let mut gf = [0.0; 4];
        for i in 0..M {
            for j in 0..M {
                gf[i * M + j] = g[i][j];
            }
        }
        let (mut l, mut linv) = ([0.0; 4], [0.0; 4]);
        inverse_spd(&gf[..M * M], &mut l[..M * M], &mut linv[..M * M], M, gi)?;
        let mut k = [[0.0; NX]; M];
        for i in 0..M {
            for l in 0..M {
                let c = gi[i * M + l];
                for j in 0..NX {
                    k[i][j] += c * w[l][j];
                }
            }
        }
        let mut out = self.qx;
        for i in 0..NX {
            for l in 0..NX {
                let c = a[l][i];
                for j in i..NX {
                    out[i][j] += c * pa[l][j];
                }
            }
            for l in 0..M {
                let c = w[l][i];
                for j in i..NX {
                    out[i][j] -= c * k[l][j];
                }
            }
        }
        for i in 0..NX {
            for j in 0..NX {
                pn[i * NX + j] = if j >= i { out[i][j] } else { out[j][i] };
            }
        }
        for i in 0..M {
            kk[i * NX..(i + 1) * NX].copy_from_slice(&k[i]);
        }
        Ok(())
    }
}

/// A matrix's entries in row-major order.
pub(super) fn row_major(m: &DMatrix<f64>) -> Vec<f64> {
    let mut v = Vec::with_capacity(m.len());
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            v.push(m[(i, j)]);
        }
    }
    v
}

impl GainStep {
    /// `a` (`nx x nx`), `b` (`nx x m`), `qx = C'QC`, `nxm = C'QD`, `ru = D'QD + R + S`.
    pub(super) fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        qx: &DMatrix<f64>,
        nxm: &DMatrix<f64>,
        ru: &DMatrix<f64>,
    ) -> GainStep {
        let (nx, m) = (a.nrows(), b.ncols());
        let (a, b, qx, nxm, ru) = (
            row_major(a),
            row_major(b),
            row_major(qx),
            row_major(nxm),
            row_major(ru),
        );
        macro_rules! fixed {
            ($m:literal, $($nx:literal)*) => {
                match nx {
                    $($nx => Some(Box::new(Fixed::<$nx, $m>::from_row_major(&a, &b, &qx, &nxm, &ru)) as Box<dyn FixedStep>),)*
                    _ => None,
                }
            };
        }
        let fixed = match m {
            1 => fixed!(1, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            2 => fixed!(2, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            _ => None,
        };
        GainStep {
            nx,
            m,
            fixed,
            a,
            b,
            qx,
            nxm,
            ru,
            pb: vec![0.0; nx * m],
            g: vec![0.0; m * m],
            l: vec![0.0; m * m],
            linv: vec![0.0; m * m],
            w: vec![0.0; m * nx],
            pa: vec![0.0; nx * nx],
        }
    }

    pub(super) fn nx(&self) -> usize {
        self.nx
    }

    pub(super) fn m(&self) -> usize {
        self.m
    }

    /// From `P_{k+1}` (`pm`, symmetric `nx x nx`) the step's gains `K`
    /// (`kk`, `m x nx`), `G^{-1}` (`gi`, `m x m`) and `P_k` (`pn`), all
    /// row-major. An error if `G` is not positive definite.
    pub(super) fn step(
        &mut self,
        pm: &[f64],
        kk: &mut [f64],
        gi: &mut [f64],
        pn: &mut [f64],
    ) -> Result<()> {
        if let Some(f) = &self.fixed {
            return f.step(pm, kk, gi, pn);
        }
        let (nx, m) = (self.nx, self.m);
        let (a, b) = (&self.a, &self.b);
        // P B and P A (P symmetric: row i of P is its column i).
        for i in 0..nx {
            let prow = &pm[i * nx..(i + 1) * nx];
            for j in 0..m {
                let mut v = 0.0;
                for (l, p) in prow.iter().enumerate() {
                    v += p * b[l * m + j];
                }
                self.pb[i * m + j] = v;
            }
            let parow = &mut self.pa[i * nx..(i + 1) * nx];
            parow.fill(0.0);
            for (l, p) in prow.iter().enumerate() {
                let arow = &a[l * nx..(l + 1) * nx];
                for (o, x) in parow.iter_mut().zip(arow) {
                    *o += p * x;
                }
            }
        }
        // G = R_u + B'PB, W = N_x' + (PB)'A.
        for i in 0..m {
            for j in 0..m {
                let mut v = self.ru[i * m + j];
                for l in 0..nx {
                    v += b[l * m + i] * self.pb[l * m + j];
                }
                self.g[i * m + j] = v;
            }
            let wrow = &mut self.w[i * nx..(i + 1) * nx];
            for (j, o) in wrow.iter_mut().enumerate() {
                *o = self.nxm[j * m + i];
            }
            for l in 0..nx {
                let c = self.pb[l * m + i];
                let arow = &a[l * nx..(l + 1) * nx];
                for (o, x) in wrow.iter_mut().zip(arow) {
                    *o += c * x;
                }
            }
        }
        inverse_spd(&self.g, &mut self.l, &mut self.linv, m, gi)?;
        // K = G^{-1} W.
        for i in 0..m {
            let krow = &mut kk[i * nx..(i + 1) * nx];
            krow.fill(0.0);
            for l in 0..m {
                let c = gi[i * m + l];
                for (o, x) in krow.iter_mut().zip(&self.w[l * nx..(l + 1) * nx]) {
                    *o += c * x;
                }
            }
        }
        // P_k = Q_x + A'(PA) - W'K on the upper triangle, row by row as
        // sums of row segments (contiguous: the compiler vectorises them),
        // then mirrored.
        pn.copy_from_slice(&self.qx);
        for i in 0..nx {
            let out = &mut pn[i * nx + i..(i + 1) * nx];
            for l in 0..nx {
                let c = a[l * nx + i];
                for (o, x) in out.iter_mut().zip(&self.pa[l * nx + i..(l + 1) * nx]) {
                    *o += c * x;
                }
            }
            for l in 0..m {
                let c = self.w[l * nx + i];
                for (o, x) in out.iter_mut().zip(&kk[l * nx + i..(l + 1) * nx]) {
                    *o -= c * x;
                }
            }
        }
        for i in 0..nx {
            for j in 0..i {
                pn[i * nx + j] = pn[j * nx + i];
            }
        }
        Ok(())
    }
}

/// `gi = G^{-1}` for the symmetric positive definite `g` (`m x m`) through
/// its Cholesky factor `G = L L'` (in `l`, its inverse in `linv`); `gi` is symmetric by
/// construction (both triangles from the same sums). An error if `G` is
/// not positive definite.
fn inverse_spd(g: &[f64], l: &mut [f64], linv: &mut [f64], m: usize, gi: &mut [f64]) -> Result<()> {
    l.fill(0.0);
    for j in 0..m {
        let mut d = g[j * m + j];
        for k in 0..j {
            d -= l[j * m + k] * l[j * m + k];
        }
        if !(d > 0.0) {
            return Err(Error::Numeric(
                "Riccati: G = R_u + B'PB is not positive definite".into(),
            ));
        }
        let d = d.sqrt();
        l[j * m + j] = d;
        for i in j + 1..m {
            let mut v = g[i * m + j];
            for k in 0..j {
                v -= l[i * m + k] * l[j * m + k];
            }
            l[i * m + j] = v / d;
        }
    }
    // Columns of L^{-1} by forward substitution, then G^{-1} = L^{-T} L^{-1}.
    for c in 0..m {
        for i in c..m {
            let mut v = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                v -= l[i * m + k] * linv[k * m + c];
            }
            linv[i * m + c] = v / l[i * m + i];
        }
    }
    for i in 0..m {
        for j in i..m {
            let mut v = 0.0;
            for k in j..m {
                v += linv[k * m + i] * linv[k * m + j];
            }
            gi[i * m + j] = v;
            gi[j * m + i] = v;
        }
    }
    Ok(())
}

/// The largest entry of `x - y` in magnitude.
pub(super) fn max_diff(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0, f64::max)
}

/// The largest entry of `x` in magnitude.
pub(super) fn amax(x: &[f64]) -> f64 {
    x.iter().map(|v| v.abs()).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flat step against the recursion written in `nalgebra`'s
    /// matrices (`K = G^{-1}(N' + B'PA)`, `P <- Q_x + A'PA - K'GK`) on a
    /// random stable 5-state, 2-input system from a random symmetric `P`:
    /// the same quantities up to rounding (1e-12 relative: a handful of
    /// roundings of sums of ~10 terms, of entries of order 1).
    #[test]
    fn flat_step_is_the_recursion() {
        let (nx, m) = (5, 2);
        let mut z: u64 = 0x9E3779B97F4A7C15;
        let mut rnd = || {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            (z % 2_000_001) as f64 / 1e6 - 1.0
        };
        let a = DMatrix::from_fn(nx, nx, |_, _| 0.3 * rnd());
        let b = DMatrix::from_fn(nx, m, |_, _| rnd());
        let c = DMatrix::from_fn(m, nx, |_, _| rnd());
        let d = DMatrix::from_fn(m, m, |_, _| 0.1 * rnd());
        let qx = c.tr_mul(&c);
        let nxm = c.tr_mul(&d);
        let ru = d.tr_mul(&d) + DMatrix::identity(m, m) * 0.5;
        let h = DMatrix::from_fn(nx, nx, |_, _| rnd());
        let pm = &h * h.transpose();
        let g = &ru + b.tr_mul(&(&pm * &b));
        let gi_ref = g.clone().cholesky().unwrap().inverse();
        let k_ref = &gi_ref * (nxm.transpose() + (&pm * &b).tr_mul(&a));
        let p_ref = &qx + a.tr_mul(&(&pm * &a)) - k_ref.tr_mul(&(&g * &k_ref));

        let mut s = GainStep::new(&a, &b, &qx, &nxm, &ru);
        let (mut kk, mut gi, mut pn) = (vec![0.0; m * nx], vec![0.0; m * m], vec![0.0; nx * nx]);
        s.step(&row_major(&pm), &mut kk, &mut gi, &mut pn).unwrap();
        let rel = |x: &[f64], y: &DMatrix<f64>| max_diff(x, &row_major(y)) / amax(&row_major(y));
        assert!(rel(&kk, &k_ref) < 1e-12, "K {:e}", rel(&kk, &k_ref));
        assert!(rel(&gi, &gi_ref) < 1e-12, "G^-1 {:e}", rel(&gi, &gi_ref));
        assert!(rel(&pn, &p_ref) < 1e-12, "P {:e}", rel(&pn, &p_ref));

        // The fixed-size step (taken above: 5 states, 2 inputs) and the
        // general loop do the same operations in the same order: the same bits.
        let mut general = GainStep::new(&a, &b, &qx, &nxm, &ru);
        assert!(general.fixed.is_some());
        general.fixed = None;
        let (mut k2, mut g2, mut p2) = (vec![0.0; m * nx], vec![0.0; m * m], vec![0.0; nx * nx]);
        general
            .step(&row_major(&pm), &mut k2, &mut g2, &mut p2)
            .unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&k2), bits(&kk));
        assert_eq!(bits(&g2), bits(&gi));
        assert_eq!(bits(&p2), bits(&pn));

        // A G that is not positive definite is refused, not inverted.
        let neg = DMatrix::identity(m, m) * -1.0;
        let mut s = GainStep::new(&a, &b, &qx, &nxm, &neg);
        let zero = vec![0.0; nx * nx];
        assert!(s.step(&zero, &mut kk, &mut gi, &mut pn).is_err());
        s.fixed = None;
        assert!(s.step(&zero, &mut kk, &mut gi, &mut pn).is_err());
    }
}
