//! The mechanical set-up of one command: the frame geometry and the rig constants,
//! loaded once and handed to planning, the executive and the simulator.

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::{Geometry, Point};
use crate::kinematics::Kinematics;
use crate::rig::Rig;
use crate::workspace::check_pose;

/// Geometry and rig, loaded once per command.
#[derive(Debug, Clone)]
pub struct Setup {
    pub geometry: Geometry,
    pub rig: Rig,
}

impl Setup {
    /// `geometry` is a preset name (K1, K2, K3, F1, P1, breadboard24, breadboard25) or a CSV path.
    pub fn load(geometry: &str, rig: Option<&Path>) -> Result<Setup> {
        Ok(Setup { geometry: Geometry::load(geometry)?, rig: Rig::load(rig)? })
    }

    pub fn kinematics(&self) -> Kinematics {
        Kinematics::new(&self.geometry, &self.rig)
    }

    /// Whether the raft may stand at `p` (reachable and statically feasible).
    pub fn ok_at(&self, p: Point) -> bool {
        check_pose(&self.geometry, &self.rig, p).ok()
    }
}

/// Largest span (whole mm) of a rectangle centred on `center` whose boundary is entirely
/// reachable and statically feasible.
pub fn max_span(setup: &Setup, center: Point) -> Result<Point> {
    if !setup.ok_at(center) {
        return Err(Error::Rejected(format!(
            "the scan centre ({:.1}, {:.1}) mm is not reachable",
            center.x * 1e3,
            center.y * 1e3
        )));
    }
    let rectangle_ok = |half: Point| {
        let steps = 40;
        (0..=steps).all(|k| {
            let t = -1.0 + 2.0 * k as f64 / steps as f64;
            [
                Point::new(t * half.x, -half.y),
                Point::new(t * half.x, half.y),
                Point::new(-half.x, t * half.y),
                Point::new(half.x, t * half.y),
            ]
            .into_iter()
            .all(|offset| setup.ok_at(center + offset))
        })
    };
    let search = |direction: Point| {
        let (mut lo, mut hi) = (0.0, 2.0);
        for _ in 0..50 {
            let mid = (lo + hi) / 2.0;
            if rectangle_ok(direction * mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    let mut half = Point::new(search(Point::new(1.0, 0.0)), search(Point::new(0.0, 1.0)));
    // Corners may fail even when both axes pass: shrink both until the whole boundary is in.
    while !rectangle_ok(half) && half.norm() > 1e-4 {
        half *= 0.99;
    }
    Ok(Point::new((2.0 * half.x * 1e3).floor() / 1e3, (2.0 * half.y * 1e3).floor() / 1e3))
}
