//! The simulated mechanism: four helical drums, four cables and the raft.
//!
//! Each drum's true shaft angle (in encoder ticks, 0 where the raft eyelet meets its
//! frame eyelet) sets the cable it pays out through the real groove geometry: one turn
//! is √(p² + (πd)²) of cable, and the cable leaves the groove at the axial offset pθ/2π,
//! which changes its drum-to-eyelet span by √(s² + (pθ/2π)²) − s. The simulator applies
//! that span term with the sign of the paper's correction (Sec. 4.1.2), so a controller
//! that commands the corrected angle puts the raft exactly where it meant to, and one
//! that does not is off by the span term.
//!
//! The raft sits where the powered cables put it (least squares over them); drums whose
//! motors are unpowered turn freely and just follow. A shaft cannot retract past its
//! hard stop (cable length 0): the encoder stops decreasing, as in real homing.
//!
//! Optional gravity sag (`[sim] sag`): the cables are elastic (stiffness EA / free
//! length, free length = raft-side cable + drum span) and the payload's weight along the
//! rig's gravity direction pulls the raft off the rigid solution until the cable
//! tensions balance it. Raft rotation is not modelled. The sag grows where the cables
//! that must carry the weight run nearly perpendicular to it — toward the edges.

use nalgebra::Matrix2;

use crate::geometry::{Corner, Geometry, Point};
use crate::kinematics::Kinematics;
use crate::rig::Rig;
use crate::workspace::STANDARD_GRAVITY;

/// Elastic cables under the payload's weight.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sag {
    axial_stiffness: f64,
    span: f64,
    weight: Point,
}

/// The mechanism's true state.
#[derive(Debug, Clone)]
pub struct Plant {
    physics: Kinematics,
    shaft_ticks: [f64; 4],
    center: Point,
    sag: Option<Sag>,
    /// The powered lengths the raft was last solved for (most updates change nothing).
    solved_for: Option<[Option<f64>; 4]>,
}

impl Plant {
    /// A mechanism with the raft at `center` and taut cables. `geometry` and `rig` are
    /// the true mechanism (see `SimTruth::apply`), not necessarily what the robot is
    /// commanded with.
    pub fn new(geometry: &Geometry, rig: &Rig, center: Point) -> Self {
        let physics = Kinematics::new(geometry, rig).with_spool_correction(true);
        let lengths = physics.cable_lengths(center);
        let shaft_ticks = std::array::from_fn(|j| physics.axis_ticks_for_length(Corner::ALL[j], lengths[j]));
        let weight = rig.statics.payload_kg * STANDARD_GRAVITY;
        let sag = rig.sim.sag.then(|| Sag {
            axial_stiffness: rig.sim.cable_axial_stiffness_n,
            span: rig.drum.spool_span_m,
            weight: Point::new(rig.statics.gravity[0], rig.statics.gravity[1]) * weight,
        });
        Plant { physics, shaft_ticks, center, sag, solved_for: None }
    }

    pub fn center(&self) -> Point {
        self.center
    }

    pub fn shaft_ticks(&self, corner: Corner) -> f64 {
        self.shaft_ticks[corner.index()]
    }

    /// Raft-side cable length of one axis at a shaft angle (m).
    pub fn cable_length(&self, corner: Corner, shaft_ticks: f64) -> f64 {
        self.physics.axis_length_for_ticks(corner, shaft_ticks).max(0.0)
    }

    fn shaft_for_length(&self, corner: Corner, length: f64) -> f64 {
        self.physics.axis_ticks_for_length(corner, length)
    }

    /// Advances the mechanism: powered shafts go to where their boards want them
    /// (clamped at the hard stop, frozen when stalled), the raft settles on the powered
    /// cables, and free drums follow the raft.
    pub fn update(&mut self, intended: [Option<f64>; 4], powered: [bool; 4], stalled: [bool; 4]) {
        for j in 0..4 {
            if let (true, false, Some(target)) = (powered[j], stalled[j], intended[j]) {
                self.shaft_ticks[j] = target.max(0.0);
            }
        }
        let lengths: [Option<f64>; 4] =
            std::array::from_fn(|j| powered[j].then(|| self.cable_length(Corner::ALL[j], self.shaft_ticks[j])));
        if self.solved_for == Some(lengths) {
            return;
        }
        self.solved_for = Some(lengths);
        let geometry = &self.physics.geometry;
        match lengths.iter().filter(|l| l.is_some()).count() {
            0 => {}
            1 => {
                // One taut cable: the raft is dragged along the line to that frame eyelet.
                let j = lengths.iter().position(Option::is_some).expect("one cable");
                let corner = Corner::ALL[j];
                let frame = geometry.frame_eyelet(corner);
                let eyelet = geometry.raft_eyelet(corner, self.center);
                let direction = (eyelet - frame).try_normalize(1e-12).unwrap_or_else(|| Point::new(0.0, 0.0));
                let new_eyelet = frame + direction * lengths[j].unwrap_or(0.0);
                self.center = new_eyelet - geometry.raft_offset(corner);
            }
            n => {
                let rigid = self.physics.fit_center(lengths, self.center).center;
                self.center = match self.sag {
                    Some(sag) if n >= 3 => self.sagged(rigid, &lengths, sag),
                    _ => rigid,
                };
            }
        }
        let distances = self.physics.cable_lengths(self.center);
        for j in 0..4 {
            if !powered[j] {
                self.shaft_ticks[j] = self.shaft_for_length(Corner::ALL[j], distances[j]);
            }
        }
    }

    /// Equilibrium of elastic cables and the payload's weight: the minimum of the energy
    /// Σ ½ k_j max(d_j − L_j, 0)² − W·r, by damped Newton iteration from the rigid
    /// solution. Cables within 0.1 mm of taut count in the Newton matrix, so the start
    /// (where every cable is exactly at its length) is not singular.
    fn sagged(&self, rigid: Point, lengths: &[Option<f64>; 4], sag: Sag) -> Point {
        let geometry = &self.physics.geometry;
        let cables: Vec<(Corner, f64, f64)> = Corner::ALL
            .into_iter()
            .filter_map(|c| lengths[c.index()].map(|free| (c, free, sag.axial_stiffness / (free + sag.span))))
            .collect();
        let energy = |center: Point| {
            let elastic: f64 = cables
                .iter()
                .map(|&(c, free, k)| {
                    let stretch = (geometry.frame_eyelet(c) - geometry.raft_eyelet(c, center)).norm() - free;
                    0.5 * k * stretch.max(0.0).powi(2)
                })
                .sum();
            elastic - sag.weight.dot(&center)
        };
        let mut center = rigid;
        for _ in 0..100 {
            let mut force = sag.weight;
            let mut stiffness = Matrix2::zeros();
            for &(corner, free, k) in &cables {
                let toward = geometry.frame_eyelet(corner) - geometry.raft_eyelet(corner, center);
                let d = toward.norm();
                let stretch = d - free;
                if stretch < -1e-4 || d < 1e-9 {
                    continue; // slack
                }
                let u = toward / d;
                let tension = k * stretch.max(0.0);
                force += u * tension;
                // Axial stiffness along u plus the geometric stiffness of the tension across it.
                stiffness += u * u.transpose() * k + (Matrix2::identity() - u * u.transpose()) * (tension / d);
            }
            let Some(step) = stiffness.lu().solve(&force) else { break };
            let (start, mut alpha) = (energy(center), 1.0);
            while alpha > 1e-6 && energy(center + step * alpha) > start {
                alpha /= 2.0;
            }
            center += step * alpha;
            if (step * alpha).norm() < 1e-12 {
                break;
            }
        }
        center
    }
}
