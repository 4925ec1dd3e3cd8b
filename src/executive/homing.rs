//! Homing (EZHR17EN.md): one axis at a time with the other motors unpowered, retract in
//! fixed steps until the encoder stops decreasing (the raft eyelet against the stop on
//! the motor mount), three passes with successively smaller steps (5000, 500, 5 ticks),
//! the most negative reading is home and becomes zero. Then currents are restored, the
//! homed lengths are checked for consistency, and the raft is driven to the centre.

use crate::executive::axes::RUN_CURRENT;
use crate::executive::{EventSink, Executive, Fault};
use crate::geometry::{Corner, Point};
use crate::hardware::protocol::{Command, DriverError};

/// Retraction step of each pass (ticks).
pub const PASS_STEPS: [u64; 3] = [5000, 500, 5];
/// Largest rms disagreement of the four homed lengths that still counts as consistent (m).
/// A robot whose geometry is not yet calibrated disagrees by a few millimetres (a drum
/// radius 0.5 % off is 2.5 mm on a 0.5 m cable, eyelets surveyed to ±3 mm add as much);
/// a slipped or slack cable is centimetres off. 1 cm separates the two.
const HOMED_RESIDUAL_MAX_M: f64 = 0.010;
/// Safety limit on steps per pass (5000 ticks × 200 = 25 turns, more than any cable).
const MAX_STEPS_PER_PASS: usize = 200;

/// What homing found.
#[derive(Debug, Clone, PartialEq)]
pub struct HomingReport {
    /// Encoder count at the hard stop before zeroing, per corner.
    pub stop_counts: [i64; 4],
    /// Retraction steps taken per corner.
    pub steps: [usize; 4],
    /// Forward-kinematics residual of the homed lengths (m).
    pub residual_m: f64,
    /// Where the raft was driven afterwards.
    pub parked_at: Point,
}

/// Overload is expected when a retraction runs into the stop.
fn expected_at_stop(error: DriverError) -> bool {
    error == DriverError::Overload
}

impl Executive {
    /// Homes every axis and drives the raft to `park` (normally the workspace centre).
    pub fn home(&mut self, park: Point, events: &mut dyn EventSink) -> Result<HomingReport, Fault> {
        events.event(self.clock.now(), "homing: all motor currents off");
        self.axes.set_all_currents(0)?;
        let mut stop_counts = [0; 4];
        let mut steps = [0; 4];
        for corner in Corner::ALL {
            let (stop, taken) = self.home_axis(corner)?;
            stop_counts[corner.index()] = stop;
            steps[corner.index()] = taken;
            events
                .event(self.clock.now(), &format!("homing: {corner} at its stop, encoder {stop} -> 0 ({taken} steps)"));
        }
        self.axes.set_all_currents(RUN_CURRENT)?;
        // With every eyelet zeroed at its stop, the encoders now give absolute lengths; the
        // raft sits against the last homed corner. Check the four lengths agree.
        let counts = self.axes.encoders()?;
        let lengths = self.kinematics.lengths_for_ticks(counts.map(|c| c as f64));
        let solution = self.kinematics.forward(lengths);
        events.event(
            self.clock.now(),
            &format!(
                "homing: currents restored; raft at ({:.1}, {:.1}) mm, length residual {:.3} mm",
                solution.center.x * 1e3,
                solution.center.y * 1e3,
                solution.residual_rms_m * 1e3
            ),
        );
        if solution.residual_rms_m > HOMED_RESIDUAL_MAX_M {
            return Err(Fault(format!(
                "homing check failed: the homed cable lengths disagree by {:.2} mm rms",
                solution.residual_rms_m * 1e3
            )));
        }
        self.position = Some(solution.center);
        self.move_to(park, events)?;
        events.event(self.clock.now(), &format!("homing: parked at ({:.1}, {:.1}) mm", park.x * 1e3, park.y * 1e3));
        Ok(HomingReport { stop_counts, steps, residual_m: solution.residual_rms_m, parked_at: park })
    }

    /// Homes one axis (the others unpowered) and zeroes it; returns its stop count and
    /// the number of retraction steps.
    fn home_axis(&mut self, corner: Corner) -> Result<(i64, usize), Fault> {
        let current = RUN_CURRENT;
        let speed = self.settings.homing_speed;
        self.axes.run(
            corner,
            &[Command::MoveCurrent(current), Command::HoldCurrent(current), Command::Velocity(speed)],
            |_| false,
        )?;
        let mut most_negative = self.axes.bus.encoder(self.axes.address(corner))?;
        let mut taken = 0;
        for (pass, &step) in PASS_STEPS.iter().enumerate() {
            if pass > 0 {
                // Back off from the stop by two of this pass's steps, then creep back in.
                self.homing_step(corner, Command::MoveForward(2 * step))?;
            }
            let mut previous = self.axes.bus.encoder(self.axes.address(corner))?;
            for _ in 0..MAX_STEPS_PER_PASS {
                let count = self.homing_step(corner, Command::MoveBackward(step))?;
                taken += 1;
                most_negative = most_negative.min(count);
                // Blocked part-way: the encoder did not follow the whole step.
                let stopped = previous - count < step as i64 / 2 + 1;
                previous = count;
                if stopped {
                    break;
                }
                if taken >= MAX_STEPS_PER_PASS * PASS_STEPS.len() {
                    return Err(Fault(format!("homing: {corner} never reached its stop")));
                }
            }
        }
        // Zero the most negative reading: the current count maps to its distance from it.
        let now = self.axes.bus.encoder(self.axes.address(corner))?;
        self.axes.run(corner, &[Command::SetPosition(now - most_negative)], |_| false)?;
        self.axes.run(corner, &[Command::MoveCurrent(0), Command::HoldCurrent(0)], |_| false)?;
        Ok((most_negative, taken))
    }

    /// One homing move on one axis (a stop-induced overload is expected); returns the
    /// encoder count afterwards.
    fn homing_step(&mut self, corner: Corner, command: Command) -> Result<i64, Fault> {
        self.axes.run(corner, &[command], expected_at_stop)?;
        let (poll, timeout) = (self.rig.timing.poll_interval_s, self.settings.ready_timeout_s);
        self.axes.wait_ready(&[corner], self.clock.as_ref(), poll, timeout, expected_at_stop)?;
        Ok(self.axes.bus.encoder(self.axes.address(corner))?)
    }
}
