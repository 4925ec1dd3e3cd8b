//! Outputs for people: PNG figures (embedded font, no system dependencies), FITS maps,
//! and the alignment report.

pub mod alignment;
pub mod fits;
pub mod live_view;
pub mod maps;
pub mod report;
pub mod rerun_log;
pub mod review;
pub mod summary;
pub mod workspace_plot;
