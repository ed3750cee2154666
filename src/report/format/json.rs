//! `--format json`: the [`Report`] as serde writes it; the field docs of
//! `IterationFigures` and `RunReport` are the schema (SPEC: `{"runs":
//! [{"dir", "iterations": [{"iteration", "rms_e_z_um", ...}]}]}`).

use super::Formatter;
use crate::error::{Error, Result};
use crate::report::Report;

pub struct JsonFormatter;

impl Formatter for JsonFormatter {
    fn serialize(&self, report: &Report) -> Result<Vec<u8>> {
        let mut v =
            serde_json::to_vec_pretty(report).map_err(|e| Error::Numeric(format!("JSON: {e}")))?;
        v.push(b'\n');
        Ok(v)
    }
}
