//! Inverse and forward kinematics of the four-cable planar robot, the helical drum
//! (including the spool-span correction), synchronised axis speeds and move segmentation.
//!
//! Conventions: encoder zero is the homed position, where a raft eyelet touches its
//! frame eyelet (cable length 0); positive rotation pays cable out. Per-axis arrays are
//! in [`Corner::ALL`] order (sw, nw, ne, se).

use std::f64::consts::PI;

use nalgebra::{Matrix2, Vector2};

use crate::geometry::{Corner, Geometry, Point};
use crate::rig::Rig;

/// One axis' commanded values for a raft position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisTarget {
    /// Straight cable length from raft eyelet to frame eyelet (m).
    pub length_m: f64,
    /// Commanded drum angle, corrected when the spool correction is on (rad).
    pub theta_rad: f64,
    /// Commanded angle in encoder ticks before rounding.
    pub ticks_exact: f64,
    /// The integer target sent to the driver.
    pub ticks: i64,
}

impl AxisTarget {
    /// What rounding to an integer target lost (ticks, in [-0.5, 0.5]).
    pub fn rounding_error_ticks(&self) -> f64 {
        self.ticks as f64 - self.ticks_exact
    }
}

/// Inverse-kinematics result for one raft position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub center: Point,
    pub axes: [AxisTarget; 4],
}

impl Pose {
    pub fn ticks_exact(&self) -> [f64; 4] {
        self.axes.map(|a| a.ticks_exact)
    }

    pub fn ticks(&self) -> [i64; 4] {
        self.axes.map(|a| a.ticks)
    }
}

/// Forward-kinematics result: the best centre for four lengths, and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardSolution {
    pub center: Point,
    /// RMS of (model length - given length) over the four cables (m). Consistent lengths
    /// give ~1e-12; anything above a fraction of a millimetre means the lengths disagree.
    pub residual_rms_m: f64,
    pub iterations: usize,
}

/// Synchronised speeds for one straight move so that every axis arrives together.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncMove {
    /// Time of the move at constant speed (s): max |Δθ| / θ̇_max.
    pub duration_s: f64,
    /// Speed of each axis (ticks/s): |Δθ_j| / duration.
    pub speeds_ticks_per_s: [f64; 4],
}

/// The robot's kinematic model: geometry plus drum and encoder constants.
#[derive(Debug, Clone)]
pub struct Kinematics {
    pub geometry: Geometry,
    pitch: f64,
    minor_diameter: f64,
    span: f64,
    ticks_per_rev: f64,
    spool_correction: bool,
    /// Cable length at encoder zero per axis (the rig's `homed_length_m`).
    homed: [f64; 4],
}

impl Kinematics {
    pub fn new(geometry: &Geometry, rig: &Rig) -> Self {
        Kinematics {
            geometry: geometry.clone(),
            pitch: rig.drum.pitch_m,
            minor_diameter: rig.drum.minor_diameter_m,
            span: rig.drum.spool_span_m,
            ticks_per_rev: f64::from(rig.motion.encoder_ticks_per_rev),
            spool_correction: rig.drum.spool_correction,
            homed: rig.drum.homed_length_m,
        }
    }

    /// The same model with the spool-span correction switched on or off.
    pub fn with_spool_correction(mut self, on: bool) -> Self {
        self.spool_correction = on;
        self
    }

    pub fn spool_correction(&self) -> bool {
        self.spool_correction
    }

    /// Cable paid out per drum revolution: one turn of the helix, √(p² + (πd)²).
    pub fn cable_per_rev(&self) -> f64 {
        self.pitch.hypot(PI * self.minor_diameter)
    }

    /// Straight cable lengths raft eyelet → frame eyelet for a raft centre.
    pub fn cable_lengths(&self, center: Point) -> [f64; 4] {
        Corner::ALL.map(|c| (self.geometry.raft_eyelet(c, center) - self.geometry.frame_eyelet(c)).norm())
    }

    /// Extra drum-to-eyelet span when the cable leaves the groove at axial offset pθ/2π:
    /// √(s² + (pθ/2π)²) − s (m).
    pub fn spool_excess(&self, theta: f64) -> f64 {
        let axial = self.pitch * theta / (2.0 * PI);
        self.span.hypot(axial) - self.span
    }

    /// Commanded drum angle for a cable length: θ = 2π l / √(p² + (πd)²), minus the
    /// spool excess converted to angle when the correction is on (the reference's equation,
    /// evaluated at the uncorrected angle).
    pub fn theta_for_length(&self, length: f64) -> f64 {
        let theta = 2.0 * PI * length / self.cable_per_rev();
        if self.spool_correction {
            theta - 2.0 * PI * self.spool_excess(theta) / self.cable_per_rev()
        } else {
            theta
        }
    }

    /// Cable length for a commanded angle: the inverse of [`Self::theta_for_length`],
    /// by Newton iteration (the correction's slope is ~1e-4, so two steps suffice).
    pub fn length_for_theta(&self, theta: f64) -> f64 {
        let per_rev = self.cable_per_rev();
        let mut length = theta * per_rev / (2.0 * PI);
        for _ in 0..8 {
            let error = self.theta_for_length(length) - theta;
            let step = 1e-6;
            let slope = (self.theta_for_length(length + step) - self.theta_for_length(length - step)) / (2.0 * step);
            let correction = error / slope;
            length -= correction;
            if correction.abs() < 1e-15 {
                break;
            }
        }
        length
    }

    pub fn ticks_for_theta(&self, theta: f64) -> f64 {
        theta / (2.0 * PI) * self.ticks_per_rev
    }

    pub fn theta_for_ticks(&self, ticks: f64) -> f64 {
        ticks / self.ticks_per_rev * 2.0 * PI
    }

    /// Inverse kinematics: lengths, commanded angles and encoder targets for a centre
    /// (each drum pays out its cable's length less what was out at encoder zero).
    pub fn inverse(&self, center: Point) -> Pose {
        let lengths = self.cable_lengths(center);
        let axes = std::array::from_fn(|j| {
            let length_m = lengths[j];
            let theta_rad = self.theta_for_length(length_m - self.homed[j]);
            let ticks_exact = self.ticks_for_theta(theta_rad);
            AxisTarget { length_m, theta_rad, ticks_exact, ticks: ticks_exact.round() as i64 }
        });
        Pose { center, axes }
    }

    /// Cable lengths implied by four encoder readings.
    pub fn lengths_for_ticks(&self, ticks: [f64; 4]) -> [f64; 4] {
        std::array::from_fn(|j| self.axis_length_for_ticks(Corner::ALL[j], ticks[j]))
    }

    /// The cable length of one axis at an encoder reading: what was out at zero plus what
    /// the drum paid out since.
    pub fn axis_length_for_ticks(&self, corner: Corner, ticks: f64) -> f64 {
        self.homed[corner.index()] + self.length_for_theta(self.theta_for_ticks(ticks))
    }

    /// The encoder reading (before rounding) at which one axis has `length` of cable out.
    pub fn axis_ticks_for_length(&self, corner: Corner, length: f64) -> f64 {
        self.ticks_for_theta(self.theta_for_length(length - self.homed[corner.index()]))
    }

    /// Forward kinematics: the raft centre that best explains four cable lengths, by
    /// Gauss–Newton least squares from the frame centre. The residual is reported, not
    /// hidden: inconsistent lengths (a slack or slipped cable) show up there.
    pub fn forward(&self, lengths: [f64; 4]) -> ForwardSolution {
        self.fit_center(lengths.map(Some), self.geometry.frame_center())
    }

    /// Least-squares centre for the cables whose lengths are given (at least two), from
    /// `start`. With two cables the solution nearest `start` is found.
    pub fn fit_center(&self, lengths: [Option<f64>; 4], start: Point) -> ForwardSolution {
        let mut center = start;
        let mut iterations = 0;
        for iteration in 1..=100 {
            iterations = iteration;
            let mut normal = Matrix2::zeros();
            let mut gradient = Vector2::zeros();
            for corner in Corner::ALL {
                let Some(length) = lengths[corner.index()] else { continue };
                let d = self.geometry.raft_eyelet(corner, center) - self.geometry.frame_eyelet(corner);
                let model = d.norm().max(1e-12);
                let jac = d / model;
                normal += jac * jac.transpose();
                gradient += jac * (model - length);
            }
            let Some(step) = normal.lu().solve(&gradient) else { break };
            center -= step;
            if step.norm() < 1e-13 {
                break;
            }
        }
        let model = self.cable_lengths(center);
        let (sum_sq, n) = lengths
            .iter()
            .zip(model)
            .filter_map(|(l, m)| l.map(|l| (m - l).powi(2)))
            .fold((0.0, 0.0), |(s, n), r| (s + r, n + 1.0));
        ForwardSolution { center, residual_rms_m: (sum_sq / f64::max(n, 1.0)).sqrt(), iterations }
    }
}

/// Synchronised speeds: t_move = max_j |Δθ_j| / θ̇_max and θ̇_j = |Δθ_j| / t_move, so all
/// axes start and stop together (angles and speeds in ticks and ticks/s).
pub fn synchronised_move(from_ticks: [f64; 4], to_ticks: [f64; 4], max_speed_ticks_per_s: f64) -> SyncMove {
    let deltas: [f64; 4] = std::array::from_fn(|j| (to_ticks[j] - from_ticks[j]).abs());
    let longest = deltas.iter().copied().fold(0.0, f64::max);
    if longest == 0.0 {
        return SyncMove { duration_s: 0.0, speeds_ticks_per_s: [0.0; 4] };
    }
    let duration_s = longest / max_speed_ticks_per_s;
    SyncMove { duration_s, speeds_ticks_per_s: deltas.map(|d| d / duration_s) }
}

/// Cuts the straight move `from → to` into the fewest equal segments no longer than
/// `max_segment`; returns the segment end points (excluding `from`, ending at `to`).
pub fn segment_endpoints(from: Point, to: Point, max_segment: f64) -> Vec<Point> {
    let distance = (to - from).norm();
    if distance == 0.0 {
        return Vec::new();
    }
    // A hair of tolerance so a move of exactly k segments is not split into k + 1.
    let count = ((distance / max_segment) - 1e-9).ceil().max(1.0) as usize;
    (1..=count).map(|k| if k == count { to } else { from + (to - from) * (k as f64 / count as f64) }).collect()
}

/// Total constant-speed time of a segmented move between two raft positions (s).
pub fn segmented_move_time(kinematics: &Kinematics, from: Point, to: Point, max_segment: f64, max_speed: f64) -> f64 {
    let mut previous = kinematics.inverse(from).ticks_exact();
    let mut total = 0.0;
    for end in segment_endpoints(from, to, max_segment) {
        let next = kinematics.inverse(end).ticks_exact();
        total += synchronised_move(previous, next, max_speed).duration_s;
        previous = next;
    }
    total
}
