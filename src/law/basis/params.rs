//! Learned parameters read back from a sidecar: `init --params` (the
//! feedforward of a new reference with no trial) and `export params`.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::{Basis, BasisSection, Channel, Parameter, Trained, DEFAULT_SIGN_SCALE_MM_S};
use crate::error::{Error, Result};
use crate::io::Feedforward;
use crate::law::settings::Method;
use crate::lti::StateSpace;

/// What `init --params` records in `ff_00.json` (`basis`): the same keys
/// as a learning step's [`BasisReport`], so that either sidecar can be
/// given to `init --params` and `export params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitBasis {
    /// The sidecar the parameters were read from.
    pub from: String,
    pub theta: Vec<Parameter>,
    pub sign_scale_mm_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lead_period_mm: Option<f64>,
    /// The speeds the parameters were learned at, carried from the sidecar.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained: Option<Trained>,
    /// Where this reference leaves them ([`Trained::check`]); also printed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// The learned parameters of a sidecar (`basis.theta`, `basis.sign_scale_mm_s`).
pub fn read_params(path: &Path) -> Result<(Vec<Parameter>, BasisSection)> {
    read_sidecar(path).map(|(theta, section, _)| (theta, section))
}

/// [`read_params`] and the trained speeds (`basis.trained`, absent in a
/// sidecar written before it was recorded).
fn read_sidecar(path: &Path) -> Result<(Vec<Parameter>, BasisSection, Option<Trained>)> {
    let text = crate::io::read::read_text(path)?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            e.column(),
            format!("not a JSON sidecar: {e}"),
        )
    })?;
    let Some(b) = v.get("basis") else {
        return Err(Error::Usage(format!(
            "{}: holds no learned parameters (no \"basis\"): give the sidecar ff_NN.json of a trial learned with [learning.basis]",
            path.display()
        )));
    };
    let theta: Vec<Parameter> = b
        .get("theta")
        .cloned()
        .map(serde_json::from_value)
        .transpose()
        .map_err(|e| Error::Usage(format!("{}: basis.theta: {e}", path.display())))?
        .unwrap_or_default();
    if theta.is_empty() {
        return Err(Error::Usage(format!(
            "{}: basis.theta lists no parameter",
            path.display()
        )));
    }
    for p in &theta {
        if !p.value.is_finite() {
            return Err(Error::Usage(format!(
                "{}: basis.theta {:?}.{}: not a finite number",
                path.display(),
                p.channel,
                p.name.name()
            )));
        }
    }
    let scale = b
        .get("sign_scale_mm_s")
        .and_then(|s| s.as_f64())
        .unwrap_or(DEFAULT_SIGN_SCALE_MM_S);
    let lead = b.get("lead_period_mm").and_then(|s| s.as_f64());
    let section = section_of(&theta, scale, lead);
    let trained = b
        .get("trained")
        .cloned()
        .map(serde_json::from_value)
        .transpose()
        .map_err(|e| Error::Usage(format!("{}: basis.trained: {e}", path.display())))?;
    Ok((theta, section, trained))
}

/// The basis a parameter list was learned in.
pub fn section_of(
    theta: &[Parameter],
    sign_scale: f64,
    lead_period_mm: Option<f64>,
) -> BasisSection {
    let of = |c| {
        theta
            .iter()
            .filter(|p| p.channel == c)
            .map(|p| p.name)
            .collect()
    };
    BasisSection {
        u: of(Channel::U),
        r: of(Channel::R),
        sign_scale_mm_s: Some(sign_scale),
        residual: false,
        lead_period_mm,
    }
}

/// `init --params`: the feedforward `f_0 + Psi theta` of learned
/// parameters for a new reference, in its absolute coordinates.
pub fn from_params(
    params: &Path,
    method: Method,
    cv: &StateSpace,
    delay: usize,
    reference: &crate::io::Reference,
    cfg_path: &Path,
) -> Result<(Feedforward, InitBasis)> {
    let (theta, section, trained) = read_sidecar(params)?;
    if method == Method::Dilc && !section.r.is_empty() {
        return Err(Error::Usage(format!(
            "{}: holds r-channel parameters (MILC's), and {} learns with DILC, which keeps r = r_d: init with --method milc",
            params.display(),
            cfg_path.display()
        )));
    }
    let basis = Basis::new(&section, method, cv, reference.ts, delay, params)?;
    let values: Vec<f64> = theta.iter().map(|p| p.value).collect();
    // `section_of` keeps theta's order within each channel, u before r: the same as `params()`.
    let values = basis.theta_from(&theta, params).unwrap_or(values);
    let origin = crate::law::inverse::origin(&reference.r_d);
    let local: Vec<f64> = reference.r_d.iter().map(|v| v - origin).collect();
    let ff = basis.feedforward(&local, origin, &values).shifted(origin);
    let warnings = trained
        .as_ref()
        .and_then(|t| t.check(&reference.r_d, reference.ts))
        .into_iter()
        .collect();
    Ok((
        ff,
        InitBasis {
            from: params.display().to_string(),
            theta: basis.named(&values),
            sign_scale_mm_s: section.sign_scale(),
            lead_period_mm: section.lead_period_mm,
            trained,
            warnings,
        },
    ))
}
