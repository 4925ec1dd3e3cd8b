//! Planning commands: plan a pattern (optionally pre-distorted by a measured error
//! field), check a plan, tabulate its kinematics, and map the workspace.

use std::path::Path;

use crate::accuracy::field::{ErrorField, ErrorSamples};
use crate::csvio::{fmt_f64, write_csv};
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::kinematics::segmented_move_time;
use crate::plan::check::{check_plan, CheckReport};
use crate::plan::io::{read_plan, write_plan};
use crate::plan::request::{build_plan, PatternRequest};
use crate::publish::workspace_plot::plot_workspace;
use crate::setup::Setup;
use crate::workspace::WorkspaceMap;

/// Plans a pattern, pre-distorts it with a measured error field if given, refuses it if
/// any (commanded) point is not allowed, and writes it to `out`.
pub fn make_plan(
    setup: &Setup,
    pattern: &PatternRequest,
    sources: Option<u8>,
    correction: Option<&Path>,
    out: &Path,
) -> Result<CheckReport> {
    let mut plan = build_plan(setup, pattern, sources)?;
    if let Some(field) = correction {
        plan = ErrorField::fit(&ErrorSamples::read(field)?, 0.0)?.correct(&plan)?;
    }
    let report = check_plan(&plan, &setup.kinematics(), &setup.rig).into_result()?;
    write_plan(out, &plan)?;
    Ok(report)
}

/// Checks an existing plan file (any hotspot profile or plan).
pub fn check_plan_file(setup: &Setup, plan: &Path, spool_correction: Option<bool>) -> Result<CheckReport> {
    let plan = read_plan(plan)?;
    let kinematics =
        setup.kinematics().with_spool_correction(spool_correction.unwrap_or(setup.rig.drum.spool_correction));
    Ok(check_plan(&plan, &kinematics, &setup.rig))
}

/// Columns of the `hotspot kinematics` table.
pub const KINEMATICS_COLUMNS: [&str; 16] = [
    "point_id", "x_m", "y_m", "l_sw", "l_nw", "l_ne", "l_se", "theta_sw", "theta_nw", "theta_ne", "theta_se",
    "ticks_sw", "ticks_nw", "ticks_ne", "ticks_se", "t_move_s",
];

/// Per-point inverse kinematics of a plan. `t_move_s` is the constant-speed time of the
/// segmented, synchronised move from the previous point (0 for the first).
pub fn kinematics_table(setup: &Setup, plan: &Path, out: &Path, spool_correction: bool) -> Result<usize> {
    let plan = read_plan(plan)?;
    let kinematics = setup.kinematics().with_spool_correction(spool_correction);
    let motion = &setup.rig.motion;
    let mut previous: Option<Point> = None;
    let mut rows = Vec::with_capacity(plan.len());
    for point in &plan.points {
        let pose = kinematics.inverse(point.position);
        let t_move = previous.map_or(0.0, |from| {
            segmented_move_time(
                &kinematics,
                from,
                point.position,
                motion.segment_length_m,
                motion.max_speed_ticks_per_s,
            )
        });
        previous = Some(point.position);
        let mut row = vec![point.id.to_string(), fmt_f64(point.position.x), fmt_f64(point.position.y)];
        row.extend(pose.axes.iter().map(|a| fmt_f64(a.length_m)));
        row.extend(pose.axes.iter().map(|a| fmt_f64(a.theta_rad)));
        row.extend(pose.axes.iter().map(|a| a.ticks.to_string()));
        row.push(fmt_f64(t_move));
        rows.push(row);
    }
    let count = rows.len();
    write_csv(out, &KINEMATICS_COLUMNS, rows)?;
    Ok(count)
}

/// Maps the workspace on a grid: `workspace.csv` and `workspace.png` in `out_dir`.
pub fn workspace_map(setup: &Setup, out_dir: &Path, step_m: f64) -> Result<String> {
    if !(0.0005..=1.0).contains(&step_m) {
        return Err(Error::Rejected(format!("--step must lie in 0.5 mm .. 1 m, found {step_m} m")));
    }
    let map = WorkspaceMap::compute(&setup.geometry, &setup.rig, step_m);
    let csv = out_dir.join("workspace.csv");
    let png = out_dir.join("workspace.png");
    map.write_csv(&csv)?;
    plot_workspace(&png, &setup.geometry, &map)?;
    let (reachable, feasible) = map.coverage();
    Ok(format!(
        "{}: {} x {} cells at {:.1} mm; {:.1}% reachable, {:.1}% reachable and wrench-feasible\nwrote {}\nwrote {}",
        setup.geometry.label(),
        map.xs.len(),
        map.ys.len(),
        step_m * 1e3,
        reachable * 100.0,
        feasible * 100.0,
        csv.display(),
        png.display()
    ))
}
