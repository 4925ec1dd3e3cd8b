//! Plan validation: every point reachable and statically feasible, with the reasons for
//! every offending point, plus the tension range and the duration estimate.

use std::fmt;

use crate::error::{Error, Result};
use crate::kinematics::Kinematics;
use crate::plan::timing::{estimate_duration, paper_rate_minutes, DurationEstimate, PAPER_MINUTES_25X25};
use crate::plan::{Plan, Role};
use crate::rig::Rig;
use crate::workspace::{check_pose, Violation};

/// One refused point.
#[derive(Debug, Clone, PartialEq)]
pub struct Offence {
    pub point_id: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub violations: Vec<Violation>,
}

impl fmt::Display for Offence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let reasons: Vec<String> = self.violations.iter().map(ToString::to_string).collect();
        write!(
            f,
            "point {} at ({:.1}, {:.1}) mm: {}",
            self.point_id,
            self.x_m * 1e3,
            self.y_m * 1e3,
            reasons.join("; ")
        )
    }
}

/// Everything `plan check` reports.
#[derive(Debug, Clone)]
pub struct CheckReport {
    pub points: usize,
    pub grid_points: usize,
    pub tie_points: usize,
    pub grid_shape: Option<(usize, usize)>,
    pub offences: Vec<Offence>,
    /// Smallest and largest cable tension over the feasible points (N).
    pub tension_range_n: Option<(f64, f64)>,
    pub duration: DurationEstimate,
    /// The rig figures the estimate rests on, and the command latency that would give the
    /// paper's rate for this plan.
    pub timing: TimingBasis,
    pub spool_correction: bool,
}

/// What decides a plan's duration, for printing beside the estimate: the rig's timing
/// and motion tables the estimate used.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingBasis {
    pub timing: crate::rig::Timing,
    pub motion: crate::rig::Motion,
    /// Latency per exchange (s) at which the estimate equals the paper's rate; None when
    /// even none would (motion, settle and chop alone take longer).
    pub latency_for_paper_s: Option<f64>,
}

impl TimingBasis {
    fn of(plan: &Plan, kinematics: &Kinematics, rig: &Rig) -> TimingBasis {
        let target = paper_rate_minutes(plan.len()) * 60.0;
        let with_latency = |latency: f64| {
            let mut trial = rig.clone();
            trial.timing.command_latency_s = latency;
            estimate_duration(plan, kinematics, &trial).total_s()
        };
        // The estimate grows with the latency: bisect on [0, 1 s] to 1 s / 2²⁴ ≈ 60 ns, far
        // below the 0.1 ms printed.
        let latency_for_paper_s = (!plan.is_empty() && with_latency(0.0) <= target).then(|| {
            let (mut low, mut high) = (0.0, 1.0);
            for _ in 0..24 {
                let mid = 0.5 * (low + high);
                if with_latency(mid) > target {
                    high = mid;
                } else {
                    low = mid;
                }
            }
            0.5 * (low + high)
        });
        TimingBasis { timing: rig.timing.clone(), motion: rig.motion.clone(), latency_for_paper_s }
    }
}

impl CheckReport {
    pub fn ok(&self) -> bool {
        self.offences.is_empty()
    }

    /// The report as an error when any point is refused.
    pub fn into_result(self) -> Result<CheckReport> {
        if self.ok() {
            Ok(self)
        } else {
            Err(Error::Rejected(self.offence_list(Some(8))))
        }
    }

    /// Every offence, or (as an error) the first `shown` and a count of the rest with the
    /// way out: hundreds of per-point reasons bury the line that matters.
    fn offence_list(&self, shown: Option<usize>) -> String {
        let mut text = format!("{} of {} plan points are not allowed:\n", self.offences.len(), self.points);
        let limit = shown.unwrap_or(usize::MAX);
        for offence in self.offences.iter().take(limit) {
            text.push_str(&format!("  {offence}\n"));
        }
        if shown.is_some() {
            if self.offences.len() > limit {
                let more = self.offences.len() - limit;
                text.push_str(&format!("  … and {more} more (`hotspot plan check` lists every point)\n"));
            }
            text.push_str(
                "(planning a grid: give a smaller --span, or `--span max` for the largest this frame allows)",
            );
        }
        text
    }
}

/// Checks every point of a plan against the workspace and statics, and estimates its duration.
pub fn check_plan(plan: &Plan, kinematics: &Kinematics, rig: &Rig) -> CheckReport {
    let geometry = &kinematics.geometry;
    let mut offences = Vec::new();
    let mut tension_range: Option<(f64, f64)> = None;
    for point in &plan.points {
        let check = check_pose(geometry, rig, point.position);
        if let Some(tensions) = check.statics.tensions_n {
            for t in tensions {
                tension_range = Some(tension_range.map_or((t, t), |(lo, hi)| (lo.min(t), hi.max(t))));
            }
        }
        if !check.ok() {
            offences.push(Offence {
                point_id: point.id,
                x_m: point.position.x,
                y_m: point.position.y,
                violations: check.violations(),
            });
        }
    }
    CheckReport {
        points: plan.len(),
        grid_points: plan.count(Role::Grid),
        tie_points: plan.count(Role::Tie),
        grid_shape: plan.grid_shape(),
        offences,
        tension_range_n: tension_range,
        duration: estimate_duration(plan, kinematics, rig),
        timing: TimingBasis::of(plan, kinematics, rig),
        spool_correction: kinematics.spool_correction(),
    }
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "points: {} ({} grid, {} tie)", self.points, self.grid_points, self.tie_points)?;
        if let Some((rows, cols)) = self.grid_shape {
            write!(f, ", grid {cols} x {rows} (cols x rows)")?;
        }
        writeln!(f)?;
        if self.ok() {
            writeln!(f, "workspace: all points reachable and statically feasible")?;
        } else {
            write!(f, "{}", self.offence_list(None))?;
        }
        if let Some((lo, hi)) = self.tension_range_n {
            writeln!(f, "cable tensions (least-norm feasible): {lo:.2} .. {hi:.2} N")?;
        }
        let d = &self.duration;
        writeln!(
            f,
            "estimated duration: {:.1} min ({:.1} points/min): motion {:.1} min, serial {:.1} min, settle {:.1} min, chop {:.1} min; {} segments",
            d.total_s() / 60.0,
            d.points_per_minute(),
            d.motion_s / 60.0,
            d.serial_s / 60.0,
            d.settle_s / 60.0,
            d.chop_s / 60.0,
            d.segments
        )?;
        writeln!(
            f,
            "paper field figure: {PAPER_MINUTES_25X25:.0} min for a 25 x 25 snaking raster (~15 points/min), i.e. {:.1} min for {} points",
            paper_rate_minutes(self.points),
            self.points
        )?;
        let (t, m) = (&self.timing.timing, &self.timing.motion);
        writeln!(
            f,
            "the estimate is the simulator's model (a simulated run of the plan takes the same to within 3 %): {:.0} ms per bus exchange (rig timing.command_latency_s) at {} baud, axes polled every {:.0} ms, settle {:.2} s, {} flashes at {} Hz, moves in segments of at most {:.0} mm at up to {:.0} ticks/s",
            t.command_latency_s * 1e3,
            t.baud,
            t.poll_interval_s * 1e3,
            t.settle_s,
            t.n_flashes,
            t.chop_hz,
            m.segment_length_m * 1e3,
            m.max_speed_ticks_per_s
        )?;
        match self.timing.latency_for_paper_s {
            Some(latency) => writeln!(
                f,
                "the paper's rate corresponds to {:.1} ms per exchange with these settings (the latency is the least known of them: the rig file's value is an assumption, not a measurement)",
                latency * 1e3
            )?,
            None => writeln!(f, "the paper's rate is faster than motion, settle and chop alone allow with these settings")?,
        }
        write!(f, "spool correction: {}", if self.spool_correction { "on" } else { "off" })
    }
}
