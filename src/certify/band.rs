//! The band check of `milc certify` (issue 23), beside the certificate.

use super::{certify_with, Certificate};
use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::ident::frf_file::MeasuredFrf;
use crate::law::settings::LearningSection;

/// `certify_with` for a band, as `milc certify` states it ("no filter
/// needed on the certified lines"): an FRF of one line is refused, since
/// one line certifies nothing about the band around it (issue 23: it said
/// "no filter needed"). A single line's factor stays available through
/// [`certify_with`].
pub fn certify_band(
    cfg: &AxisConfig,
    frf: &MeasuredFrf,
    learning: &LearningSection,
    budget: usize,
) -> Result<Certificate> {
    if let [f0] = frf.freq_hz() {
        return Err(Error::Usage(format!(
            "the FRF holds one line ({f0} Hz): one line certifies nothing about the band around it (a resonance beside it goes unseen); \
             measure the band: milc simulate --excite multisine, then milc identify --frf"
        )));
    }
    certify_with(cfg, frf, learning, budget)
}
