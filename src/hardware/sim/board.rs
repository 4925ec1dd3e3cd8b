//! One virtual EZHR17EN board: command strings stored and run, the status byte, the
//! encoder query, trapezoidal moves at the commanded speed and acceleration, and the
//! error codes (bad command, operand out of range, overload, command overflow).
//!
//! The board moves its *intended* shaft position; the plant (`sim::plant`) decides where
//! the shaft really is (hard stops, stalls, unpowered drums). Positions are in encoder
//! ticks internally; commands are in board units, which are encoder ticks once the
//! encoder ratio `aE` is set and microsteps before.

use crate::hardware::protocol::{parse_commands, Command, DriverError, Reply, Status};
use crate::rig::{BOARD_ACCELERATION, BOARD_ENCODER_RATIO, BOARD_VELOCITY};

/// Microsteps per encoder tick of the reference motor/encoder (51200 / 40000).
const MICROSTEPS_PER_TICK: f64 = 1.28;
const BAUD_RATES: [u64; 6] = [9600, 19200, 38400, 57600, 115200, 230400];

/// A trapezoidal move in shaft ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    t0: f64,
    start: f64,
    end: f64,
    speed: f64,
    accel: f64,
}

impl Profile {
    fn ramp_time(&self) -> f64 {
        self.speed / self.accel
    }

    fn duration(&self) -> f64 {
        let distance = (self.end - self.start).abs();
        if distance > self.speed * self.ramp_time() {
            distance / self.speed + self.ramp_time()
        } else {
            2.0 * (distance / self.accel).sqrt()
        }
    }

    fn done(&self, t: f64) -> bool {
        t >= self.t0 + self.duration()
    }

    /// Intended position at time t.
    fn position(&self, t: f64) -> f64 {
        let distance = (self.end - self.start).abs();
        let sign = (self.end - self.start).signum();
        let elapsed = (t - self.t0).clamp(0.0, self.duration());
        let travelled = if distance > self.speed * self.ramp_time() {
            let ramp = self.ramp_time();
            let cruise_end = self.duration() - ramp;
            if elapsed < ramp {
                0.5 * self.accel * elapsed * elapsed
            } else if elapsed < cruise_end {
                0.5 * self.speed * ramp + self.speed * (elapsed - ramp)
            } else {
                let left = self.duration() - elapsed;
                distance - 0.5 * self.accel * left * left
            }
        } else {
            let half = self.duration() / 2.0;
            if elapsed < half {
                0.5 * self.accel * elapsed * elapsed
            } else {
                let left = self.duration() - elapsed;
                distance - 0.5 * self.accel * left * left
            }
        };
        self.start + sign * travelled.min(distance)
    }
}

/// A virtual EZHR17EN.
#[derive(Debug, Clone)]
pub struct SimBoard {
    pub address: u8,
    stored: Vec<Command>,
    velocity_units: u64,
    accel_factor: u64,
    move_current: u8,
    hold_current: u8,
    mode: u8,
    encoder_ratio: Option<u64>,
    coarse_deadband: u64,
    /// Encoder count = shaft ticks + offset.
    offset_ticks: f64,
    motion: Option<Profile>,
    error: Option<DriverError>,
    requested_baud: Option<u32>,
}

impl SimBoard {
    /// A board at power-up (assumed defaults: V 10000, L 1000, m 25 %, h 10 %, no encoder
    /// ratio, no special mode); its counter reads `initial_count` at the current shaft angle.
    pub fn new(address: u8, shaft_ticks: f64, initial_count: f64) -> Self {
        SimBoard {
            address,
            stored: Vec::new(),
            velocity_units: 10_000,
            accel_factor: 1000,
            move_current: 25,
            hold_current: 10,
            mode: 0,
            encoder_ratio: None,
            coarse_deadband: 200,
            offset_ticks: initial_count - shaft_ticks,
            motion: None,
            error: None,
            requested_baud: None,
        }
    }

    fn units_per_tick(&self) -> f64 {
        if self.encoder_ratio.is_some() {
            1.0
        } else {
            MICROSTEPS_PER_TICK
        }
    }

    /// Encoder counts per true shaft tick offset (test access: the count at shaft tick 0).
    pub fn offset_ticks(&self) -> f64 {
        self.offset_ticks
    }

    pub fn busy(&self, t: f64) -> bool {
        self.motion.is_some_and(|m| !m.done(t))
    }

    /// Whether the motor holds or drives its shaft at time t (0 % current = free drum).
    pub fn powered(&self, t: f64) -> bool {
        if self.busy(t) {
            self.move_current > 0
        } else {
            self.hold_current > 0
        }
    }

    /// Where the board wants its shaft (ticks) while a move is under way.
    pub fn intended_shaft(&self, t: f64) -> Option<f64> {
        self.motion.map(|m| m.position(t) - self.offset_ticks)
    }

    /// Ends a completed move; in encoder-correction mode a shaft that did not reach the
    /// target (blocked or stalled) latches an overload error.
    pub fn finish_if_done(&mut self, t: f64, shaft_ticks: f64) {
        if let Some(motion) = self.motion {
            if motion.done(t) {
                let missed = (shaft_ticks + self.offset_ticks - motion.end).abs();
                if self.mode == 8 && missed > self.coarse_deadband as f64 {
                    self.error = Some(DriverError::Overload);
                }
                self.motion = None;
            }
        }
    }

    /// A baud-rate change the board accepted since the last call.
    pub fn take_baud_request(&mut self) -> Option<u32> {
        self.requested_baud.take()
    }

    /// Handles one frame's command string (address already stripped). Returns the reply
    /// the board would send (the caller drops it for all-call frames).
    pub fn receive(&mut self, text: &str, t: f64, shaft_ticks: f64) -> Reply {
        let payload = match parse_commands(text) {
            Err(error) => {
                self.error = Some(error);
                String::new()
            }
            Ok((commands, run)) => self.accept(&commands, run, t, shaft_ticks),
        };
        let status = Status { ready: !self.busy(t), error: self.error };
        // Command errors are reported once; an overload stays until the next move.
        if self.error != Some(DriverError::Overload) {
            self.error = None;
        }
        Reply { status, payload }
    }

    fn accept(&mut self, commands: &[Command], run: bool, t: f64, shaft_ticks: f64) -> String {
        let (immediate, stored): (Vec<Command>, Vec<Command>) = commands.iter().partition(|c| c.is_immediate());
        let mut payload = String::new();
        for command in &immediate {
            payload = self.immediate(*command, t, shaft_ticks);
        }
        if stored.is_empty() && !run {
            return payload;
        }
        if self.busy(t) && !immediate.contains(&Command::Terminate) {
            self.error = Some(DriverError::CommandOverflow);
            return payload;
        }
        if !stored.is_empty() {
            self.stored = stored;
        }
        if run {
            let program = std::mem::take(&mut self.stored);
            self.error = None;
            for command in program {
                if let Err(error) = self.execute(command, t, shaft_ticks) {
                    self.error = Some(error);
                    break;
                }
            }
        }
        payload
    }

    fn immediate(&mut self, command: Command, t: f64, shaft_ticks: f64) -> String {
        match command {
            Command::QueryEncoder => format!("{}", (shaft_ticks + self.offset_ticks).round() as i64),
            Command::QueryPosition => {
                let ticks = self.motion.map_or(shaft_ticks + self.offset_ticks, |m| m.position(t));
                format!("{}", (ticks * self.units_per_tick()).round() as i64)
            }
            Command::Terminate => {
                // Stop where the shaft is: the remaining move is abandoned.
                self.motion = None;
                String::new()
            }
            _ => String::new(),
        }
    }

    /// Runs one stored command at time t.
    fn execute(&mut self, command: Command, t: f64, shaft_ticks: f64) -> Result<(), DriverError> {
        let in_range = |value: u64, low: u64, high: u64| {
            if (low..=high).contains(&value) {
                Ok(value)
            } else {
                Err(DriverError::OperandOutOfRange)
            }
        };
        let count = shaft_ticks + self.offset_ticks;
        match command {
            Command::MoveTo(n) => {
                if n.unsigned_abs() > i32::MAX as u64 {
                    return Err(DriverError::OperandOutOfRange);
                }
                self.start_move(count, n as f64 / self.units_per_tick(), t);
            }
            Command::MoveForward(n) | Command::MoveBackward(n) => {
                if n == 0 {
                    // Endless velocity mode is not part of the simulated subset.
                    return Err(DriverError::MoveNotAllowed);
                }
                in_range(n, 1, i32::MAX as u64)?;
                let delta = n as f64 / self.units_per_tick();
                let sign = if matches!(command, Command::MoveForward(_)) { 1.0 } else { -1.0 };
                self.start_move(count, count + sign * delta, t);
            }
            Command::Velocity(n) => self.velocity_units = in_range(n, *BOARD_VELOCITY.start(), *BOARD_VELOCITY.end())?,
            Command::Acceleration(n) => {
                self.accel_factor = in_range(n, *BOARD_ACCELERATION.start(), *BOARD_ACCELERATION.end())?
            }
            Command::MoveCurrent(n) => self.move_current = in_range(u64::from(n), 0, 100)? as u8,
            Command::HoldCurrent(n) => self.hold_current = in_range(u64::from(n), 0, 100)? as u8,
            Command::Mode(n) => self.mode = n,
            Command::EncoderRatio(n) => {
                self.encoder_ratio = Some(in_range(n, *BOARD_ENCODER_RATIO.start(), *BOARD_ENCODER_RATIO.end())?)
            }
            Command::CoarseDeadband(n) => self.coarse_deadband = in_range(n, 0, 65_000)?,
            Command::FineDeadband(n) | Command::StallRetries(n) => {
                in_range(n, 0, 65_000)?;
            }
            Command::SetPosition(n) => {
                if n.unsigned_abs() > i32::MAX as u64 {
                    return Err(DriverError::OperandOutOfRange);
                }
                self.offset_ticks = n as f64 / self.units_per_tick() - shaft_ticks;
            }
            Command::Baud(n) => {
                if !BAUD_RATES.contains(&n) {
                    return Err(DriverError::OperandOutOfRange);
                }
                self.requested_baud = Some(n as u32);
            }
            Command::Terminate | Command::QueryStatus | Command::QueryPosition | Command::QueryEncoder => {}
        }
        Ok(())
    }

    fn start_move(&mut self, from_count: f64, to_count: f64, t: f64) {
        let speed = self.velocity_units as f64 / self.units_per_tick();
        // L counts microsteps/s² whatever the encoder ratio.
        let accel = self.accel_factor as f64 * 400e6 / 65536.0 / MICROSTEPS_PER_TICK;
        self.motion = Some(Profile { t0: t, start: from_count, end: to_count, speed, accel });
    }
}
