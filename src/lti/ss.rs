//! State-space systems `x+ = A x + B u, y = C x + D u` (discrete, with a
//! sample period) or `x' = A x + B u` (continuous), and the interconnections
//! a control engineer composes loops with. Closed loops are built here, in
//! state space, never by multiplying polynomials: it keeps the realisations
//! well conditioned and the zero initial state of every block explicit.

use nalgebra::{Complex, DMatrix};

use crate::error::{Error, Result};

/// A linear time-invariant system in state space.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    /// Sample period in s; `None` for a continuous-time system.
    pub ts: Option<f64>,
}

impl StateSpace {
    /// A system from its matrices; checks that the dimensions agree.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
        ts: Option<f64>,
    ) -> Result<Self> {
        let n = a.nrows();
        let ok = a.ncols() == n
            && b.nrows() == n
            && c.ncols() == n
            && d.nrows() == c.nrows()
            && d.ncols() == b.ncols();
        if !ok {
            return Err(Error::Model(format!(
                "state-space dimensions disagree: A {}x{}, B {}x{}, C {}x{}, D {}x{}",
                a.nrows(),
                a.ncols(),
                b.nrows(),
                b.ncols(),
                c.nrows(),
                c.ncols(),
                d.nrows(),
                d.ncols()
            )));
        }
        Ok(StateSpace { a, b, c, d, ts })
    }

    /// A static gain `y = D u` (no states).
    pub fn gain(d: DMatrix<f64>, ts: Option<f64>) -> Self {
        let (p, m) = d.shape();
        StateSpace {
            a: DMatrix::zeros(0, 0),
            b: DMatrix::zeros(0, m),
            c: DMatrix::zeros(p, 0),
            d,
            ts,
        }
    }

    /// A SISO static gain `y = k u`.
    pub fn scalar(k: f64, ts: Option<f64>) -> Self {
        Self::gain(DMatrix::from_element(1, 1, k), ts)
    }

    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }
    pub fn n_inputs(&self) -> usize {
        self.b.ncols()
    }
    pub fn n_outputs(&self) -> usize {
        self.c.nrows()
    }

    fn same_timebase(&self, other: &Self) -> Result<Option<f64>> {
        match (self.ts, other.ts) {
            (None, None) => Ok(None),
            (Some(a), Some(b)) if (a - b).abs() <= 1e-12 * a.abs() => Ok(Some(a)),
            _ => Err(Error::Model(format!(
                "cannot connect systems with different time bases ({:?} s and {:?} s)",
                self.ts, other.ts
            ))),
        }
    }

    /// `other * self`: the signal passes `self` first, then `other`
    /// (python-control's `series(sys1, sys2)`). State `[x_self; x_other]`.
    pub fn series(&self, other: &Self) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        if self.n_outputs() != other.n_inputs() {
            return Err(Error::Model(format!(
                "series: {} outputs feed {} inputs",
                self.n_outputs(),
                other.n_inputs()
            )));
        }
        let (n1, n2) = (self.n_states(), other.n_states());
        let n = n1 + n2;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (n1, n1)).copy_from(&self.a);
        a.view_mut((n1, 0), (n2, n1))
            .copy_from(&(&other.b * &self.c));
        a.view_mut((n1, n1), (n2, n2)).copy_from(&other.a);
        let mut b = DMatrix::zeros(n, self.n_inputs());
        b.view_mut((0, 0), (n1, self.n_inputs())).copy_from(&self.b);
        b.view_mut((n1, 0), (n2, self.n_inputs()))
            .copy_from(&(&other.b * &self.d));
        let mut c = DMatrix::zeros(other.n_outputs(), n);
        c.view_mut((0, 0), (other.n_outputs(), n1))
            .copy_from(&(&other.d * &self.c));
        c.view_mut((0, n1), (other.n_outputs(), n2))
            .copy_from(&other.c);
        let d = &other.d * &self.d;
        Self::new(a, b, c, d, ts)
    }

    /// `self + other`: same inputs, outputs added.
    pub fn parallel(&self, other: &Self) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        if self.n_inputs() != other.n_inputs() || self.n_outputs() != other.n_outputs() {
            return Err(Error::Model("parallel: shapes differ".into()));
        }
        let mut s = self.vstack(other)?;
        let p = self.n_outputs();
        let sum = DMatrix::from_fn(p, 2 * p, |i, j| if j % p == i { 1.0 } else { 0.0 });
        s = s.series(&Self::gain(sum, ts))?;
        Ok(s)
    }

    /// Block-diagonal append: inputs `[u1; u2]`, outputs `[y1; y2]`.
    pub fn append(&self, other: &Self) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        Self::new(
            block_diag(&self.a, &other.a),
            block_diag(&self.b, &other.b),
            block_diag(&self.c, &other.c),
            block_diag(&self.d, &other.d),
            ts,
        )
    }

    /// Same inputs, outputs stacked: `[self; other]`.
    pub fn vstack(&self, other: &Self) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        if self.n_inputs() != other.n_inputs() {
            return Err(Error::Model("vstack: input counts differ".into()));
        }
        let b = DMatrix::from_fn(
            self.n_states() + other.n_states(),
            self.n_inputs(),
            |i, j| {
                if i < self.n_states() {
                    self.b[(i, j)]
                } else {
                    other.b[(i - self.n_states(), j)]
                }
            },
        );
        let d = DMatrix::from_fn(
            self.n_outputs() + other.n_outputs(),
            self.n_inputs(),
            |i, j| {
                if i < self.n_outputs() {
                    self.d[(i, j)]
                } else {
                    other.d[(i - self.n_outputs(), j)]
                }
            },
        );
        Self::new(
            block_diag(&self.a, &other.a),
            b,
            block_diag(&self.c, &other.c),
            d,
            ts,
        )
    }

    /// Inputs stacked, outputs added: `[self, other]` acting on `[u1; u2]`.
    pub fn hstack(&self, other: &Self) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        if self.n_outputs() != other.n_outputs() {
            return Err(Error::Model("hstack: output counts differ".into()));
        }
        let p = self.n_outputs();
        let c = DMatrix::from_fn(p, self.n_states() + other.n_states(), |i, j| {
            if j < self.n_states() {
                self.c[(i, j)]
            } else {
                other.c[(i, j - self.n_states())]
            }
        });
        let d = DMatrix::from_fn(p, self.n_inputs() + other.n_inputs(), |i, j| {
            if j < self.n_inputs() {
                self.d[(i, j)]
            } else {
                other.d[(i, j - self.n_inputs())]
            }
        });
        Self::new(
            block_diag(&self.a, &other.a),
            block_diag(&self.b, &other.b),
            c,
            d,
            ts,
        )
    }

    /// Closed loop of `self` (forward path) with `other` in the feedback
    /// path: `u = r + sign * other(y)`, output `y` of `self`. `sign = -1.0`
    /// is the usual negative feedback, `y = self (I + other self)^{-1} r`.
    /// Fails if the loop is algebraic and ill-posed (`I - sign D1 D2` singular).
    pub fn feedback(&self, other: &Self, sign: f64) -> Result<Self> {
        let ts = self.same_timebase(other)?;
        let (m1, p1) = (self.n_inputs(), self.n_outputs());
        if other.n_inputs() != p1 || other.n_outputs() != m1 {
            return Err(Error::Model("feedback: shapes do not close a loop".into()));
        }
        let (n1, n2) = (self.n_states(), other.n_states());
        // y1 = C1 x1 + D1 (r + s (C2 x2 + D2 y1))  =>  (I - s D1 D2) y1 = C1 x1 + s D1 C2 x2 + D1 r
        let m = DMatrix::<f64>::identity(p1, p1) - &self.d * &other.d * sign;
        let e = m.clone().lu().try_inverse().ok_or_else(|| {
            Error::Model("feedback: algebraic loop is ill-posed (I - D1 D2 singular)".into())
        })?;
        // y1 = Y1 x + Yr r
        let mut y1x = DMatrix::zeros(p1, n1 + n2);
        y1x.view_mut((0, 0), (p1, n1)).copy_from(&(&e * &self.c));
        y1x.view_mut((0, n1), (p1, n2))
            .copy_from(&(&e * &self.d * &other.c * sign));
        let y1r = &e * &self.d;
        // u1 = r + s (C2 x2 + D2 y1)
        let mut u1x = &other.d * &y1x * sign;
        {
            let mut v = u1x.view_mut((0, n1), (m1, n2));
            v += &other.c * sign;
        }
        let u1r = DMatrix::<f64>::identity(m1, m1) + &other.d * &y1r * sign;
        let n = n1 + n2;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (n1, n1)).copy_from(&self.a);
        a.view_mut((n1, n1), (n2, n2)).copy_from(&other.a);
        {
            let mut top = a.view_mut((0, 0), (n1, n));
            top += &self.b * &u1x;
        }
        {
            let mut bot = a.view_mut((n1, 0), (n2, n));
            bot += &other.b * &y1x;
        }
        let mut b = DMatrix::zeros(n, m1);
        b.view_mut((0, 0), (n1, m1)).copy_from(&(&self.b * &u1r));
        b.view_mut((n1, 0), (n2, m1)).copy_from(&(&other.b * &y1r));
        Self::new(a, b, y1x, y1r, ts)
    }

    /// The subsystem from input `j` to output `i`.
    pub fn channel(&self, i: usize, j: usize) -> Self {
        StateSpace {
            a: self.a.clone(),
            b: self.b.columns(j, 1).into_owned(),
            c: self.c.rows(i, 1).into_owned(),
            d: DMatrix::from_element(1, 1, self.d[(i, j)]),
            ts: self.ts,
        }
    }

    /// Zero-order-hold discretisation with period `ts`: the input is held
    /// over each sample interval, `[Ad Bd; 0 I] = exp([A B; 0 0] ts)`.
    pub fn c2d(&self, ts: f64) -> Result<Self> {
        if self.ts.is_some() {
            return Err(Error::Model("c2d: the system is already discrete".into()));
        }
        let (n, m) = (self.n_states(), self.n_inputs());
        let mut big = DMatrix::zeros(n + m, n + m);
        big.view_mut((0, 0), (n, n)).copy_from(&(&self.a * ts));
        big.view_mut((0, n), (n, m)).copy_from(&(&self.b * ts));
        let e = big.exp();
        Self::new(
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, m)).into_owned(),
            self.c.clone(),
            self.d.clone(),
            Some(ts),
        )
    }

    /// Markov parameters `h[0] = D`, `h[k] = C A^{k-1} B` for `k < len` (eq. 2).
    pub fn markov(&self, len: usize) -> Vec<DMatrix<f64>> {
        let mut out = Vec::with_capacity(len);
        if len == 0 {
            return out;
        }
        out.push(self.d.clone());
        let mut ak_b = self.b.clone();
        for _ in 1..len {
            out.push(&self.c * &ak_b);
            ak_b = &self.a * &ak_b;
        }
        out
    }

    /// The lifted matrix of eq. (2) over `n` samples, zero initial state.
    /// For `p` outputs and `m` inputs it is `(p n) x (m n)`, blocked by
    /// signal: block `(i, j)` is the `n x n` lower-triangular Toeplitz matrix
    /// of the channel from input `j` to output `i` (the stacking `f = [u; r]`
    /// the paper's weights `blockdiag(w_i I_N)` assume).
    pub fn lifted(&self, n: usize) -> DMatrix<f64> {
        let (p, m) = (self.n_outputs(), self.n_inputs());
        let h = self.markov(n);
        let mut big = DMatrix::zeros(p * n, m * n);
        for i in 0..p {
            for j in 0..m {
                for col in 0..n {
                    for row in col..n {
                        big[(i * n + row, j * n + col)] = h[row - col][(i, j)];
                    }
                }
            }
        }
        big
    }

    /// Response to `inputs` (one slice per input channel, equal lengths)
    /// from zero initial state; one vector per output channel.
    pub fn forced_response(&self, inputs: &[&[f64]]) -> Vec<Vec<f64>> {
        assert_eq!(
            inputs.len(),
            self.n_inputs(),
            "one input signal per channel"
        );
        let len = inputs.first().map_or(0, |s| s.len());
        let (n, m, p) = (self.n_states(), self.n_inputs(), self.n_outputs());
        macro_rules! fixed {
            ($m:literal, $p:literal, $($nx:literal)*) => {
                match n {
                    $($nx => return self.forced_fixed::<$nx, $m, $p>(inputs, len),)*
                    _ => {}
                }
            };
        }
        match (m, p) {
            (1, 1) => fixed!(1, 1, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            (2, 2) => fixed!(2, 2, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            _ => {}
        }
        // Row-major copies of [A B; C D], one row per next state or output,
        // and plain loops over them: for the few states of a drive model
        // this is several times faster than a dynamic-size gemv per sample
        // (it is on the path of every filtered update, `law::qfilter`).
        let w = n + m;
        let mut abcd = Vec::with_capacity((n + p) * w);
        for i in 0..n {
            abcd.extend((0..n).map(|l| self.a[(i, l)]));
            abcd.extend((0..m).map(|l| self.b[(i, l)]));
        }
        for i in 0..p {
            abcd.extend((0..n).map(|l| self.c[(i, l)]));
            abcd.extend((0..m).map(|l| self.d[(i, l)]));
        }
        // The stacked vector [x; u] of this sample, and the next state.
        let mut xu = vec![0.0; w];
        let mut xn = vec![0.0; n];
        let mut out = vec![Vec::with_capacity(len); p];
        for k in 0..len {
            for j in 0..m {
                xu[n + j] = inputs[j][k];
            }
            for (i, o) in out.iter_mut().enumerate() {
                let row = &abcd[(n + i) * w..(n + i + 1) * w];
                o.push(row.iter().zip(&xu).map(|(a, b)| a * b).sum());
            }
            for (i, v) in xn.iter_mut().enumerate() {
                let row = &abcd[i * w..(i + 1) * w];
                *v = row.iter().zip(&xu).map(|(a, b)| a * b).sum();
            }
            xu[..n].copy_from_slice(&xn);
        }
        out
    }

    /// [`Self::forced_response`] with the dimensions fixed at compile time
    /// ([`FixedSs`]), for the shapes milc's learning models have (SISO and
    /// 2x2, up to 16 states), as the Riccati pass does.
    fn forced_fixed<const N: usize, const M: usize, const P: usize>(
        &self,
        inputs: &[&[f64]],
        len: usize,
    ) -> Vec<Vec<f64>> {
        let sys = FixedSs::<N, M, P>::from_fn(
            |i, j| self.a[(i, j)],
            |i, j| self.b[(i, j)],
            |i, j| self.c[(i, j)],
            |i, j| self.d[(i, j)],
        );
        let mut out = vec![vec![0.0; len]; P];
        let mut x = [0.0; N];
        for k in 0..len {
            let u: [f64; M] = std::array::from_fn(|j| inputs[j][k]);
            for (o, y) in out.iter_mut().zip(sys.output(&x, &u)) {
                o[k] = y;
            }
            x = sys.next(&x, &u);
        }
        out
    }

    /// Frequency response at angular frequencies `omega_rad_s`:
    /// `C (zI - A)^{-1} B + D` with `z = exp(j omega Ts)` (discrete) or
    /// `s = j omega` (continuous). One `p x m` complex matrix per frequency.
    pub fn frequency_response(&self, omega_rad_s: &[f64]) -> Vec<DMatrix<Complex<f64>>> {
        let n = self.n_states();
        let ac = self.a.map(|v| Complex::new(v, 0.0));
        let bc = self.b.map(|v| Complex::new(v, 0.0));
        let cc = self.c.map(|v| Complex::new(v, 0.0));
        let dc = self.d.map(|v| Complex::new(v, 0.0));
        omega_rad_s
            .iter()
            .map(|&w| {
                let s = match self.ts {
                    Some(ts) => Complex::from_polar(1.0, w * ts),
                    None => Complex::new(0.0, w),
                };
                if n == 0 {
                    return dc.clone();
                }
                let m = DMatrix::<Complex<f64>>::identity(n, n) * s - &ac;
                match m.lu().solve(&bc) {
                    Some(x) => &cc * x + &dc,
                    None => DMatrix::from_element(
                        dc.nrows(),
                        dc.ncols(),
                        Complex::new(f64::INFINITY, 0.0),
                    ),
                }
            })
            .collect()
    }

    /// The SISO frequency response (input 0 -> output 0) as a function of
    /// `omega` (rad/s), for many evaluations one at a time (a bisection).
    /// `A` is brought to upper Hessenberg form `H = Q'AQ` once (orthogonal:
    /// `c (sI - A)^{-1} b = (cQ) (sI - H)^{-1} (Q'b)`), so that each point
    /// is one O(n^2) elimination of the Hessenberg system, with pivoting
    /// between the two rows that hold each column's entries, in one reused
    /// buffer. Issue 21: the position loop's bandwidth search evaluated
    /// ~3000 points, each building and LU-factoring fresh n x n complex
    /// matrices (O(n^3)), a sixth of a short `learn`. Infinite at a pole,
    /// as [`Self::frequency_response`].
    pub fn siso_response_fn(&self) -> impl FnMut(f64) -> Complex<f64> + '_ {
        let n = self.n_states();
        let d = Complex::new(self.d[(0, 0)], 0.0);
        let (q, h) = self.a.clone().hessenberg().unpack();
        let bt = q.tr_mul(&self.b.columns(0, 1));
        let ct = self.c.rows(0, 1) * &q;
        let cols = n + 1;
        let mut aug = vec![Complex::new(0.0, 0.0); n * cols];
        move |w: f64| {
            let s = match self.ts {
                Some(ts) => Complex::from_polar(1.0, w * ts),
                None => Complex::new(0.0, w),
            };
            // [sI - H | Q'b], row-major; below the subdiagonal H is 0.
            for i in 0..n {
                for j in i.saturating_sub(1)..n {
                    let diag = if i == j { s } else { Complex::new(0.0, 0.0) };
                    aug[i * cols + j] = diag - h[(i, j)];
                }
                aug[i * cols + n] = Complex::new(bt[i], 0.0);
            }
            for k in 0..n {
                if k + 1 < n && aug[(k + 1) * cols + k].norm_sqr() > aug[k * cols + k].norm_sqr() {
                    for j in k..cols {
                        aug.swap(k * cols + j, (k + 1) * cols + j);
                    }
                }
                let piv = aug[k * cols + k];
                if piv.norm_sqr() == 0.0 {
                    return Complex::new(f64::INFINITY, 0.0);
                }
                if k + 1 < n {
                    let f = aug[(k + 1) * cols + k] / piv;
                    for j in k + 1..cols {
                        let v = aug[k * cols + j];
                        aug[(k + 1) * cols + j] -= f * v;
                    }
                }
            }
            // Back substitution into the last column, then y = (cQ) x + d.
            let mut y = d;
            for i in (0..n).rev() {
                let mut v = aug[i * cols + n];
                for j in i + 1..n {
                    v -= aug[i * cols + j] * aug[j * cols + n];
                }
                v /= aug[i * cols + i];
                aug[i * cols + n] = v;
                y += v * ct[(0, i)];
            }
            y
        }
    }

    /// SISO frequency response (input 0 -> output 0).
    pub fn freqresp_siso(&self, omega_rad_s: &[f64]) -> Vec<Complex<f64>> {
        self.frequency_response(omega_rad_s)
            .into_iter()
            .map(|m| m[(0, 0)])
            .collect()
    }

    /// Eigenvalues of `A` (the poles of a minimal realisation), by the
    /// bounded QR of [`super::eig`]; all NaN should it not converge (no
    /// stability test passes then), [`Self::try_poles`] says so as an error.
    pub fn poles(&self) -> Vec<Complex<f64>> {
        self.try_poles()
            .unwrap_or_else(|_| vec![Complex::new(f64::NAN, f64::NAN); self.n_states()])
    }

    /// Eigenvalues of `A`, or the eigenvalue routine's non-convergence.
    pub fn try_poles(&self) -> crate::error::Result<Vec<Complex<f64>>> {
        let mut p = super::eig::eigenvalues(&self.a)?;
        super::sort_roots(&mut p);
        Ok(p)
    }

    /// Asymptotically stable: all poles inside the unit circle (discrete)
    /// or in the open left half plane (continuous).
    pub fn is_stable(&self) -> bool {
        let p = self.poles();
        match self.ts {
            Some(_) => p.iter().all(|z| z.norm() < 1.0),
            None => p.iter().all(|s| s.re < 0.0),
        }
    }

    /// Largest pole magnitude (discrete) — the spectral radius of `A`.
    /// NaN when the poles could not be computed (`f64::max` would drop it).
    pub fn spectral_radius(&self) -> f64 {
        self.poles()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, |m: f64, r| {
                if r.is_nan() || m.is_nan() {
                    f64::NAN
                } else {
                    m.max(r)
                }
            })
    }
}

/// `[a 0; 0 b]` for any shapes.
pub fn block_diag(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let (r1, c1) = a.shape();
    let (r2, c2) = b.shape();
    let mut m = DMatrix::zeros(r1 + r2, c1 + c2);
    m.view_mut((0, 0), (r1, c1)).copy_from(a);
    m.view_mut((r1, c1), (r2, c2)).copy_from(b);
    m
}

/// A discrete state space with its dimensions fixed at compile time: stack
/// arrays and loops the compiler unrolls, for the per-sample recursions
/// over a million samples (`forced_response`, the Riccati pass of
/// `law::riccati`). One sample is `y = C x + D u`, `x+ = A x + B u`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FixedSs<const N: usize, const M: usize, const P: usize> {
    pub a: [[f64; N]; N],
    pub b: [[f64; M]; N],
    pub c: [[f64; N]; P],
    pub d: [[f64; M]; P],
}

impl<const N: usize, const M: usize, const P: usize> FixedSs<N, M, P> {
    /// From element accessors `(row, column) -> value` of each matrix.
    pub fn from_fn(
        a: impl Fn(usize, usize) -> f64,
        b: impl Fn(usize, usize) -> f64,
        c: impl Fn(usize, usize) -> f64,
        d: impl Fn(usize, usize) -> f64,
    ) -> Self {
        FixedSs {
            a: std::array::from_fn(|i| std::array::from_fn(|j| a(i, j))),
            b: std::array::from_fn(|i| std::array::from_fn(|j| b(i, j))),
            c: std::array::from_fn(|i| std::array::from_fn(|j| c(i, j))),
            d: std::array::from_fn(|i| std::array::from_fn(|j| d(i, j))),
        }
    }

    /// `C x + D u`.
    #[inline]
    pub fn output(&self, x: &[f64; N], u: &[f64; M]) -> [f64; P] {
        std::array::from_fn(|i| affine(&self.c[i], &self.d[i], x, u))
    }

    /// `A x + B u`.
    #[inline]
    pub fn next(&self, x: &[f64; N], u: &[f64; M]) -> [f64; N] {
        std::array::from_fn(|i| affine(&self.a[i], &self.b[i], x, u))
    }
}

/// One row of `[A B] [x; u]`: the state's terms, then the input's.
#[inline]
fn affine<const N: usize, const M: usize>(
    rx: &[f64; N],
    ru: &[f64; M],
    x: &[f64; N],
    u: &[f64; M],
) -> f64 {
    let mut v = 0.0;
    for l in 0..N {
        v += rx[l] * x[l];
    }
    for l in 0..M {
        v += ru[l] * u[l];
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-point SISO evaluator (Hessenberg form) against the general
    /// frequency response (LU of `sI - A`), on the shipped axis's closed
    /// position loop (discrete, with a lightly damped two-mass mode: the
    /// hard case) on 400 points from 1 mHz to Nyquist: the same value to
    /// 1e-9 relative. Each route's error is about `kappa(sI - A) n eps`;
    /// near the lightly damped mode `kappa` reaches ~1e4..1e5, so 1e-9
    /// holds with margin where a wrong elimination (a lost pivot row, a
    /// dropped term) is off by O(1). |T| falls far below 1 past the
    /// bandwidth, so the bound is taken against max(|T|, 1e-3).
    #[test]
    fn siso_response_fn_is_the_frequency_response() {
        let cfg =
            crate::config::AxisConfig::load(std::path::Path::new("configs/axis_x.toml")).unwrap();
        let t = cfg.blocks().unwrap().position_loop().unwrap();
        let nyq_rad = std::f64::consts::PI / t.ts.unwrap();
        let omegas: Vec<f64> = (0..400)
            .map(|k| 2e-3 * std::f64::consts::PI * (nyq_rad / 2e-3).powf(k as f64 / 399.0))
            .collect();
        let want = t.freqresp_siso(&omegas);
        let mut f = t.siso_response_fn();
        for (w, z) in omegas.iter().zip(&want) {
            let got = f(*w);
            let err = (got - z).norm() / z.norm().max(1e-3);
            assert!(err < 1e-9, "omega {w}: {got} vs {z} ({err:e})");
        }
        // A continuous system: 1/(s + 2) at s = 2i is (2 - 2i)/8.
        let c = StateSpace::new(
            DMatrix::from_element(1, 1, -2.0),
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::zeros(1, 1),
            None,
        )
        .unwrap();
        let z = c.siso_response_fn()(2.0);
        assert!((z - Complex::new(0.25, -0.25)).norm() < 1e-15, "{z}");
    }
}
