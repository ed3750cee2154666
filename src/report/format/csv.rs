//! `--format csv`: one row per iteration of every run (`dir` first), full
//! precision, for spreadsheets and scripts. Every column is always there
//! (empty when unknown); the actuator ones follow `rms_u_c`, with
//! `bandwidth_hz`, the band edge of their `*_above_bw`.

use super::{Formatter, ACTUATOR_COLUMNS};
use crate::error::{Error, Result};
use crate::report::Report;

pub struct CsvFormatter;

impl Formatter for CsvFormatter {
    fn serialize(&self, report: &Report) -> Result<Vec<u8>> {
        let mut w = csv::Writer::from_writer(Vec::new());
        let err = |e: csv::Error| Error::Numeric(format!("CSV: {e}"));
        w.write_record(
            [
                "dir",
                "iteration",
                "rms_e_z_um",
                "max_e_z_um",
                "rms_e_c_um",
                "max_e_c_um",
                "rms_u_c",
            ]
            .into_iter()
            .chain(ACTUATOR_COLUMNS.iter().map(|c| c.1))
            .chain(["bandwidth_hz", "samples", "file"]),
        )
        .map_err(err)?;
        for run in &report.runs {
            for it in &run.iterations {
                let actuator = ACTUATOR_COLUMNS.iter().map(|c| {
                    it.actuator
                        .as_ref()
                        .and_then(c.2)
                        .map_or(String::new(), |v| v.to_string())
                });
                w.write_record(
                    [
                        run.dir.clone(),
                        it.iteration.to_string(),
                        it.rms_e_z_um.to_string(),
                        it.max_e_z_um.to_string(),
                        it.rms_e_c_um.to_string(),
                        it.max_e_c_um.to_string(),
                        it.rms_u_c.map_or(String::new(), |v| v.to_string()),
                    ]
                    .into_iter()
                    .chain(actuator)
                    .chain([
                        it.actuator
                            .as_ref()
                            .and_then(|a| a.bandwidth_hz)
                            .map_or(String::new(), |v| v.to_string()),
                        it.samples.to_string(),
                        it.file.clone(),
                    ]),
                )
                .map_err(err)?;
            }
        }
        w.into_inner()
            .map_err(|e| Error::Numeric(format!("CSV: {e}")))
    }
}
