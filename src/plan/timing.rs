//! Duration estimate of a plan on the real robot.
//!
//! Model, per dwell (parameters in the rig's `[timing]` and `[motion]` tables):
//! - the move from the previous point (the first from the frame centre, where homing
//!   leaves the raft) in ≤ `segment_length_m` segments; each segment's axes run at
//!   synchronised speed with a trapezoidal profile at the driver's acceleration;
//! - per segment, the serial traffic of the executive's move loop: four encoder reads
//!   (`?8`), four loads (`V…A…`), one all-call run (`/_R`, unanswered), then rounds of `Q` polls of the
//!   four axes, `poll_interval_s` apart, until a round finds every axis ready (a round
//!   that starts after the move ends); each exchange costs `command_latency_s` plus its
//!   bytes at the bus baud rate (10 bits per byte) — the simulator charges each reply the
//!   same, so a simulated run takes what this estimate says;
//! - after the move, four encoder reads to verify the position, then `settle_s`;
//! - the chop sequence: `n_flashes` periods at `chop_hz` (starting OFF).

use crate::geometry::Point;
use crate::kinematics::{segment_endpoints, synchronised_move, Kinematics};
use crate::plan::Plan;
use crate::rig::Rig;

/// The paper's field figure: a 25 × 25 snaking raster took 42 minutes per mirror.
pub const PAPER_MINUTES_25X25: f64 = 42.0;
pub const PAPER_POINTS_25X25: usize = 625;

/// Typical bytes per exchange: a command such as `/2V25000A123456R\r\n` plus its reply
/// `\xff/0`+status+payload+ETX+CRLF.
const BYTES_PER_QUERY: f64 = 6.0 + 14.0;
const BYTES_PER_LOAD: f64 = 20.0 + 6.0;
const BYTES_PER_POLL: f64 = 5.0 + 6.0;
const BYTES_PER_RUN: f64 = 6.0;

/// Where the time goes (s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DurationEstimate {
    pub motion_s: f64,
    pub serial_s: f64,
    pub settle_s: f64,
    pub chop_s: f64,
    pub points: usize,
    pub segments: usize,
}

impl DurationEstimate {
    pub fn total_s(&self) -> f64 {
        self.motion_s + self.serial_s + self.settle_s + self.chop_s
    }

    pub fn points_per_minute(&self) -> f64 {
        if self.total_s() > 0.0 {
            self.points as f64 / (self.total_s() / 60.0)
        } else {
            0.0
        }
    }
}

/// Time of a trapezoidal (or triangular) move of `distance` ticks at `speed` ticks/s and
/// `accel` ticks/s².
fn trapezoid_time(distance: f64, speed: f64, accel: f64) -> f64 {
    if distance <= 0.0 {
        return 0.0;
    }
    if distance > speed * speed / accel {
        distance / speed + speed / accel
    } else {
        2.0 * (distance / accel).sqrt()
    }
}

/// Estimates how long the plan takes on the robot.
pub fn estimate_duration(plan: &Plan, kinematics: &Kinematics, rig: &Rig) -> DurationEstimate {
    let timing = &rig.timing;
    let motion = &rig.motion;
    let byte_s = 10.0 / f64::from(timing.baud);
    let exchange = |bytes: f64| timing.command_latency_s + bytes * byte_s;
    let accel = motion.acceleration_ticks_per_s2();
    let mut estimate = DurationEstimate { points: plan.len(), ..Default::default() };
    let mut position: Point = kinematics.geometry.frame_center();
    let mut ticks = kinematics.inverse(position).ticks_exact();
    for point in &plan.points {
        for end in segment_endpoints(position, point.position, motion.segment_length_m) {
            let next = kinematics.inverse(end).ticks_exact();
            let sync = synchronised_move(ticks, next, motion.max_speed_ticks_per_s);
            let longest = sync.duration_s * motion.max_speed_ticks_per_s;
            let move_s = trapezoid_time(longest, motion.max_speed_ticks_per_s, accel);
            // The executive's wait: a round queries the axes not yet ready, one exchange
            // each, then pauses `poll_interval_s`. Rounds start every `period` from the run
            // command; the one running when the move ends finds the axes queried after the
            // end ready, and the next round re-queries only those asked before it.
            let poll = exchange(BYTES_PER_POLL);
            let period = 4.0 * poll + timing.poll_interval_s;
            let last_start = (move_s / period).floor() * period;
            let asked_before_end = ((move_s - last_start) / poll).ceil().clamp(0.0, 4.0);
            let waited = last_start + period + asked_before_end * poll;
            estimate.motion_s += move_s;
            estimate.serial_s += 4.0 * exchange(BYTES_PER_QUERY)
                + 4.0 * exchange(BYTES_PER_LOAD)
                // The all-call run is answered by no board: its bytes only.
                + BYTES_PER_RUN * byte_s
                + (waited - move_s).max(0.0);
            estimate.segments += 1;
            ticks = next;
        }
        position = point.position;
        estimate.serial_s += 4.0 * exchange(BYTES_PER_QUERY);
        estimate.settle_s += timing.settle_s;
        estimate.chop_s += f64::from(timing.n_flashes) / timing.chop_hz;
    }
    estimate
}

/// The paper's rate applied to this many points (minutes).
pub fn paper_rate_minutes(points: usize) -> f64 {
    PAPER_MINUTES_25X25 * points as f64 / PAPER_POINTS_25X25 as f64
}
