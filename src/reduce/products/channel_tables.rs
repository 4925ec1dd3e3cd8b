//! `qa.csv` and `phases.csv`: a row per selected channel of its QA and of its phase
//! calibration.

use std::path::Path;

use crate::csvio::{fmt_f64, write_csv};
use crate::error::Result;
use crate::reduce::calibrate::PhaseCal;
use crate::reduce::qa::ChannelQa;

/// Writes `qa.csv`: each selected channel's QA.
pub fn write_qa(path: &Path, channels: &[&str], quality: &[ChannelQa]) -> Result<()> {
    let rows = channels.iter().zip(quality).map(|(c, q)| {
        vec![
            c.to_string(),
            fmt_f64(q.sigma),
            fmt_f64(q.nan_fraction),
            fmt_f64(q.railed_fraction),
            q.jumps.to_string(),
            q.flag.map_or_else(String::new, |f| f.to_string()),
        ]
    });
    write_csv(path, &["channel", "sigma", "nan_fraction", "railed_fraction", "flux_jumps", "flag"], rows)
}

/// Writes `phases.csv`: each channel's phase calibration.
pub fn write_phases(path: &Path, channels: &[&str], phases: &[Option<PhaseCal>]) -> Result<()> {
    let rows = channels.iter().zip(phases).map(|(c, p)| {
        vec![
            c.to_string(),
            p.map_or_else(String::new, |p| fmt_f64(p.phase)),
            p.and_then(|p| p.tau).map_or_else(String::new, fmt_f64),
            p.map_or(0, |p| p.dwells_used).to_string(),
        ]
    });
    write_csv(path, &["channel", "phase_rad", "tau_s", "dwells_used"], rows)
}
