//! Accuracy commands: positioning accuracy and repeatability of a measured run against
//! the requirements (with the error field for corrections), and the requirement derivation.

use std::path::{Path, PathBuf};

use crate::accuracy::field::ErrorSamples;
use crate::accuracy::requirements::{RequirementInputs, Requirements};
use crate::accuracy::{analyse, plots, read_measured, AccuracyReport};
use crate::csvio::write_atomically;
use crate::error::Result;
use crate::plan::io::read_plan;
use crate::plan::Plan;

/// A measured run for `accuracy`: plan, measurements and the metrology origin.
#[derive(Debug, Clone)]
pub struct MeasuredRun {
    pub plan: PathBuf,
    pub measured: PathBuf,
    pub origin: [f64; 3],
}

impl MeasuredRun {
    fn analyse(&self) -> Result<(Plan, AccuracyReport)> {
        let plan = read_plan(&self.plan)?;
        let measured = read_measured(&self.measured, self.origin)?;
        let report = analyse(&plan, &measured, &self.measured)?;
        Ok((plan, report))
    }
}

/// The accuracy analysis for scripts, written beside `accuracy.md`.
pub const ACCURACY_JSON: &str = "accuracy.json";

/// `accuracy.json`: the statistics and requirement checks of one measured run (metres).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AccuracyRecord {
    pub software: String,
    pub version: String,
    pub plan: String,
    pub measured: String,
    pub points: usize,
    pub unmeasured: usize,
    pub rmse_xy_m: f64,
    pub max_xy_m: f64,
    pub x: crate::accuracy::AxisStats,
    pub y: crate::accuracy::AxisStats,
    pub z_dev: crate::accuracy::AxisStats,
    pub repeatability: Option<crate::accuracy::Repeatability>,
    pub checks: Vec<CheckRecord>,
    /// The earlier run's in-plane RMSE and worst error, when one was compared with.
    pub before: Option<[f64; 2]>,
}

/// One requirement check.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckRecord {
    pub metric: String,
    pub value_m: f64,
    pub requirement_m: f64,
    pub pass: bool,
}

/// `hotspot accuracy`: absolute accuracy and repeatability against requirements, the
/// measured error field for `plan --correction`, figures, and (with `before`) the
/// comparison with an earlier run.
pub fn accuracy(
    run: &MeasuredRun,
    before: Option<&MeasuredRun>,
    inputs: RequirementInputs,
    out: &Path,
) -> Result<String> {
    let (plan, report) = run.analyse()?;
    let requirements = Requirements::derive(inputs);
    let repeat = requirements.repeatability_rounded.min(requirements.repeatability);
    let checks = report.checks(requirements.xy, requirements.z, repeat);
    report.write_points(&out.join("accuracy_points.csv"))?;
    let measured = read_measured(&run.measured, run.origin)?;
    ErrorSamples::of_run(&plan, &measured).write(&out.join("error_field.csv"))?;
    // Titles say what is plotted and for which plan and measurement, not a bare file stem.
    let stem = |p: &Path| p.file_name().map_or_else(|| "?".to_string(), |s| s.to_string_lossy().into_owned());
    let title = format!("positioning accuracy, plan {}, measured {}", stem(&run.plan), stem(&run.measured));
    plots::quiver(&out.join("quiver.png"), &report, &title)?;
    let magnitude = format!("{title}: |in-plane error|");
    plots::scalar_map(&out.join("error_magnitude.png"), &report, &magnitude, "|in-plane error| (mm)", false, |i| {
        report.points[i].error.norm() * 1e3
    })?;
    let z = format!("{title}: signed out-of-plane deviation");
    plots::scalar_map(&out.join("z_deviation.png"), &report, &z, "z deviation (mm)", true, |i| {
        report.points[i].z_dev * 1e3
    })?;
    plots::corner(&out.join("corner.png"), &report, &title)?;
    let mut text = format!(
        "{report}

requirement table:
| metric | value (mm) | requirement (mm) | result |
|---|---|---|---|
"
    );
    for check in &checks {
        text.push_str(&format!(
            "| {} | {:+.2} | {:.2} | {} |
",
            check.metric,
            check.value_m * 1e3,
            check.requirement_m * 1e3,
            if check.pass() { "pass" } else { "FAIL" }
        ));
    }
    let mut record = AccuracyRecord {
        software: "hotspot".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        plan: run.plan.display().to_string(),
        measured: run.measured.display().to_string(),
        points: report.points.len(),
        unmeasured: report.unmeasured,
        rmse_xy_m: report.rmse_xy,
        max_xy_m: report.max_xy,
        x: report.x,
        y: report.y,
        z_dev: report.z_dev,
        repeatability: report.repeatability,
        checks: checks
            .iter()
            .map(|c| CheckRecord {
                metric: c.metric.to_string(),
                value_m: c.value_m,
                requirement_m: c.requirement_m,
                pass: c.pass(),
            })
            .collect(),
        before: None,
    };
    if let Some(before) = before {
        let (_, earlier) = before.analyse()?;
        record.before = Some([earlier.rmse_xy, earlier.max_xy]);
        text.push_str(&format!(
            "
before -> after: in-plane RMSE {:.2} -> {:.2} mm ({:.1}x), worst {:.2} -> {:.2} mm
",
            earlier.rmse_xy * 1e3,
            report.rmse_xy * 1e3,
            earlier.rmse_xy / report.rmse_xy.max(1e-12),
            earlier.max_xy * 1e3,
            report.max_xy * 1e3
        ));
    }
    let json = serde_json::to_string_pretty(&record).map_err(|e| crate::error::Error::Runtime(e.to_string()))?;
    write_atomically(&out.join(ACCURACY_JSON), |w| w.write_all(json.as_bytes()))?;
    let summary = text.clone();
    write_atomically(&out.join("accuracy.md"), |w| {
        write!(w, "# Positioning accuracy: {title}\n\n```\n{summary}```\n")
    })?;
    text.push_str(&format!("wrote {} (accuracy.md, accuracy.json, accuracy_points.csv, error_field.csv, quiver.png, error_magnitude.png, z_deviation.png, corner.png)", out.display()));
    Ok(text)
}

/// `hotspot requirements`.
pub fn requirements(inputs: RequirementInputs) -> String {
    Requirements::derive(inputs).to_string()
}
