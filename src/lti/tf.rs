//! Transfer functions `num(z)/den(z)`, coefficients in descending powers,
//! as `milc identify` writes them and the config's `transfer_functions`
//! plant form reads them. Converted to state space for every computation.

use nalgebra::{Complex, DMatrix};

use super::ss::StateSpace;
use crate::error::{Error, Result};

/// A SISO transfer function.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    /// Numerator, descending powers of z (or s).
    pub num: Vec<f64>,
    /// Denominator, descending powers, `den[0] != 0`.
    pub den: Vec<f64>,
    /// Sample period, s; `None` for continuous time.
    pub ts: Option<f64>,
}

impl TransferFunction {
    /// A proper transfer function; leading zeros of `num` are dropped.
    pub fn new(num: Vec<f64>, den: Vec<f64>, ts: Option<f64>) -> Result<Self> {
        let num = strip_leading_zeros(num);
        let den = strip_leading_zeros(den);
        if den.is_empty() {
            return Err(Error::Model(
                "transfer function with a zero denominator".into(),
            ));
        }
        if num.len() > den.len() {
            return Err(Error::Model(
                "improper transfer function (deg num > deg den)".into(),
            ));
        }
        Ok(TransferFunction { num, den, ts })
    }

    /// Controllable canonical realisation (`D` = the direct feedthrough).
    pub fn to_ss(&self) -> Result<StateSpace> {
        let a0 = self.den[0];
        let n = self.den.len() - 1;
        let den: Vec<f64> = self.den.iter().map(|v| v / a0).collect();
        let mut num = vec![0.0; n + 1 - self.num.len()];
        num.extend(self.num.iter().map(|v| v / a0));
        let b0 = num[0];
        let mut a = DMatrix::zeros(n, n);
        for j in 0..n {
            a[(0, j)] = -den[j + 1];
        }
        for i in 1..n {
            a[(i, i - 1)] = 1.0;
        }
        let mut b = DMatrix::zeros(n, 1);
        if n > 0 {
            b[(0, 0)] = 1.0;
        }
        let c = DMatrix::from_fn(1, n, |_, j| num[j + 1] - den[j + 1] * b0);
        let d = DMatrix::from_element(1, 1, b0);
        StateSpace::new(a, b, c, d, self.ts)
    }

    /// The transfer function of a SISO state-space system: the denominator
    /// from the eigenvalues of `A`, the numerator from the Markov parameters
    /// (`num = den * h` truncated, exact for a system of that order).
    pub fn from_ss(sys: &StateSpace) -> Result<Self> {
        let den = super::poly_from_roots(&sys.poles());
        Self::from_ss_with_den(sys, &den)
    }

    /// The transfer function of a SISO system over a known monic
    /// denominator of degree `n_states` (e.g. shared with another block).
    pub fn from_ss_with_den(sys: &StateSpace, den: &[f64]) -> Result<Self> {
        if sys.n_inputs() != 1 || sys.n_outputs() != 1 {
            return Err(Error::Model("from_ss needs a SISO system".into()));
        }
        let n = sys.n_states();
        if den.len() != n + 1 {
            return Err(Error::Model(
                "from_ss_with_den: denominator degree differs from the state count".into(),
            ));
        }
        let h: Vec<f64> = sys.markov(n + 1).iter().map(|m| m[(0, 0)]).collect();
        // num_i (coefficient of z^{n-i}) = sum_{j<=i} den_j h_{i-j}
        let num: Vec<f64> = (0..=n)
            .map(|i| (0..=i).map(|j| den[j] * h[i - j]).sum())
            .collect();
        Self::new(num, den.to_vec(), sys.ts)
    }

    /// Value at a complex point.
    pub fn eval(&self, z: Complex<f64>) -> Complex<f64> {
        super::polyval(&self.num, z) / super::polyval(&self.den, z)
    }

    pub fn poles(&self) -> Vec<Complex<f64>> {
        super::roots(&self.den)
    }

    pub fn zeros(&self) -> Vec<Complex<f64>> {
        super::roots(&self.num)
    }

    /// The poles, or the root finder's non-convergence (see [`super::try_roots`]).
    pub fn try_poles(&self) -> crate::error::Result<Vec<Complex<f64>>> {
        super::try_roots(&self.den)
    }

    /// The zeros, or the root finder's non-convergence.
    pub fn try_zeros(&self) -> crate::error::Result<Vec<Complex<f64>>> {
        super::try_roots(&self.num)
    }

    /// Static gain: value at z = 1 (discrete) or s = 0 (continuous).
    pub fn dcgain(&self) -> f64 {
        let p = match self.ts {
            Some(_) => Complex::new(1.0, 0.0),
            None => Complex::new(0.0, 0.0),
        };
        self.eval(p).re
    }
}

fn strip_leading_zeros(mut v: Vec<f64>) -> Vec<f64> {
    let k = v.iter().position(|&x| x != 0.0).unwrap_or(v.len());
    v.drain(..k);
    v
}
