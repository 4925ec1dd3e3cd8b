//! The run executive: connects to the robot (serial ports or the in-process simulator),
//! homes it, moves it with synchronised cable speeds, chops the emitters at each dwell,
//! and records everything durably in a run directory. Faults stop the robot safely:
//! every axis terminated, emitters off, the reason logged.

pub mod axes;
pub mod bus;
pub mod console;
pub mod homing;
pub mod runner;

use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use crate::clock::{unix_now, Clock, ScaledClock, VirtualClock, WallClock};
use crate::error::{Error, Result};
use crate::geometry::{Corner, Geometry, Point};
use crate::hardware::emitter::EmitterDriver;
use crate::hardware::sim::{SimConfig, SimPort, SimTransport, SimWorld};
use crate::hardware::transport::{SerialTransport, Transport};
use crate::hardware::{POWER_UP_BAUD, REFERENCE_ADDRESSES};
use crate::kinematics::{segment_endpoints, synchronised_move, Kinematics};
use crate::rig::Rig;
use axes::{Axes, WaitError};
use bus::{BusError, BusTiming, StepperBus};

/// Where the hardware is.
#[derive(Debug, Clone)]
pub enum HardwareSpec {
    /// The in-process simulator on a virtual clock (paced `speedup`× real time if given).
    /// `start`: the simulated clock's first UNIX time (default: now), for reproducible runs.
    Simulator { config: Box<SimConfig>, speedup: Option<f64>, start: Option<f64> },
    /// Real serial ports (or pseudo-terminals of `hotspot sim serve`, with its `speedup`).
    Serial { stepper_port: String, emitter_port: String, speedup: Option<f64> },
}

/// An unrecoverable problem: the robot has been (or must be) stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Fault(pub String);

impl From<BusError> for Fault {
    fn from(error: BusError) -> Self {
        Fault(error.to_string())
    }
}

impl From<WaitError> for Fault {
    fn from(error: WaitError) -> Self {
        Fault(error.to_string())
    }
}

/// Receives the executive's human-readable events.
pub trait EventSink {
    fn event(&mut self, t: f64, message: &str);
}

/// Events to standard error (commands run outside a run directory).
pub struct StderrEvents;

impl EventSink for StderrEvents {
    fn event(&mut self, t: f64, message: &str) {
        // Not eprintln!: a closed stderr must not stop the robot mid-run.
        let _ = writeln!(std::io::stderr(), "{} {message}", crate::rundir::utc_string(t));
    }
}

/// Tunables of the executive that are not properties of the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecSettings {
    /// Largest accepted |encoder − target| after a move (ticks).
    pub tolerance_ticks: i64,
    /// Extra attempts of a move that missed its target or reported an error.
    pub move_retries: u32,
    /// Longest wait for the ready bit, on top of the move's own duration (s).
    pub ready_timeout_s: f64,
    /// Axis speed while homing (ticks/s).
    pub homing_speed: u64,
}

impl Default for ExecSettings {
    fn default() -> Self {
        ExecSettings { tolerance_ticks: 20, move_retries: 1, ready_timeout_s: 10.0, homing_speed: 5000 }
    }
}

/// The transports and clock of a connection, before the axes are configured.
struct Connection {
    stepper: Box<dyn Transport>,
    emitter: Box<dyn Transport>,
    clock: Arc<dyn Clock>,
    sim: Option<Arc<Mutex<SimWorld>>>,
}

/// A connected robot.
pub struct Executive {
    pub axes: Axes,
    pub emitters: EmitterDriver,
    pub clock: Arc<dyn Clock>,
    pub kinematics: Kinematics,
    pub rig: Rig,
    pub settings: ExecSettings,
    sim: Option<Arc<Mutex<SimWorld>>>,
    /// Where the raft is believed to be (after homing).
    position: Option<Point>,
    stop: Arc<AtomicBool>,
}

impl Executive {
    /// Connects to the hardware and configures the axes (baud switch, start-up string).
    pub fn connect(spec: &HardwareSpec, geometry: &Geometry, rig: &Rig, spool_correction: bool) -> Result<Executive> {
        let Connection { stepper, emitter, clock, sim } = match spec {
            HardwareSpec::Simulator { config, speedup, start } => {
                let clock: Arc<dyn Clock> = Arc::new(VirtualClock::new(start.unwrap_or_else(unix_now), *speedup));
                let world = Arc::new(Mutex::new(SimWorld::new(config, clock.now())));
                let stepper = SimTransport::new(world.clone(), clock.clone(), SimPort::Steppers, POWER_UP_BAUD);
                let emitter = SimTransport::new(world.clone(), clock.clone(), SimPort::Emitter, POWER_UP_BAUD);
                Connection { stepper: Box::new(stepper), emitter: Box::new(emitter), clock, sim: Some(world) }
            }
            HardwareSpec::Serial { stepper_port, emitter_port, speedup } => {
                let clock: Arc<dyn Clock> = match speedup {
                    Some(k) => Arc::new(ScaledClock::new(*k)),
                    None => Arc::new(WallClock),
                };
                let open = |path: &str, baud| {
                    SerialTransport::open(path, baud, clock.clone()).map_err(|e| Error::Runtime(e.to_string()))
                };
                let stepper = Box::new(open(stepper_port, POWER_UP_BAUD)?);
                Connection { stepper, emitter: Box::new(open(emitter_port, 115_200)?), clock, sim: None }
            }
        };
        let bus = StepperBus::new(stepper, clock.clone(), BusTiming::default());
        let mut executive = Executive {
            axes: Axes::new(bus, REFERENCE_ADDRESSES),
            emitters: EmitterDriver::new(emitter),
            clock,
            kinematics: Kinematics::new(geometry, rig).with_spool_correction(spool_correction),
            rig: rig.clone(),
            settings: ExecSettings::default(),
            sim,
            position: None,
            stop: Arc::new(AtomicBool::new(false)),
        };
        let ratio = rig.motion.encoder_ratio();
        let startup: std::result::Result<(), BusError> =
            executive.axes.connect().and_then(|()| executive.axes.configure(rig.motion.acceleration_factor, ratio));
        startup.map_err(|e| Error::Runtime(format!("start-up failed on {}: {e}", executive.axes.bus.describe())))?;
        executive.emitters.set(0).map_err(|e| Error::Runtime(format!("emitter board: {e}")))?;
        Ok(executive)
    }

    /// The flag that asks the executive to stop after the current dwell (set by Ctrl-C).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The simulator, for simulated runs.
    pub fn simulator(&self) -> Option<Arc<Mutex<SimWorld>>> {
        self.sim.clone()
    }

    /// The raft's true position (simulated runs only).
    pub fn true_position(&self) -> Option<Point> {
        self.sim.as_ref().map(|w| w.lock().expect("simulator lock").true_center())
    }

    pub fn position(&self) -> Option<Point> {
        self.position
    }

    /// Stops everything: all axes terminated, emitters off. Errors are reported, not
    /// raised: this runs on the way out of a fault.
    pub fn safe_stop(&mut self, events: &mut dyn EventSink) {
        let t = self.clock.now();
        match self.axes.terminate_all() {
            Ok(()) => events.event(t, "all axes terminated (/_T)"),
            Err(e) => events.event(t, &format!("could not send /_T: {e}")),
        }
        match self.emitters.set(0) {
            Ok(()) => events.event(t, "emitters off"),
            Err(e) => events.event(t, &format!("could not switch the emitters off: {e}")),
        }
    }

    /// Moves the raft to `target` in ≤ segment-length straight segments with synchronised
    /// speeds, then verifies every encoder is within tolerance (retrying the last segment
    /// if not). Returns the final encoder counts.
    pub fn move_to(&mut self, target: Point, events: &mut dyn EventSink) -> std::result::Result<[i64; 4], Fault> {
        let from = self.position.ok_or_else(|| Fault("the robot is not homed".into()))?;
        let segment = self.rig.motion.segment_length_m;
        for end in segment_endpoints(from, target, segment) {
            self.move_segment(end, events)?;
        }
        let goal = self.kinematics.inverse(target).ticks();
        for attempt in 0..=self.settings.move_retries {
            let counts = self.axes.encoders()?;
            let worst = Corner::ALL.into_iter().max_by_key(|c| (counts[c.index()] - goal[c.index()]).abs()).expect("4");
            let miss = (counts[worst.index()] - goal[worst.index()]).abs();
            if miss <= self.settings.tolerance_ticks {
                self.position = Some(target);
                return Ok(counts);
            }
            if attempt == self.settings.move_retries {
                return Err(Fault(format!(
                    "{worst} axis missed its target by {miss} ticks after {} attempts",
                    attempt + 1
                )));
            }
            events.event(self.clock.now(), &format!("{worst} axis {miss} ticks off target; retrying the move"));
            self.move_segment(target, events)?;
        }
        unreachable!("the loop returns on its last attempt")
    }

    /// One synchronised straight segment: read encoders, load `V…A…` on every axis, start
    /// them together with `/_R`, and wait for the ready bits.
    fn move_segment(&mut self, end: Point, events: &mut dyn EventSink) -> std::result::Result<(), Fault> {
        let mut attempt = 0;
        loop {
            let counts = self.axes.encoders()?;
            let pose = self.kinematics.inverse(end);
            let sync =
                synchronised_move(counts.map(|c| c as f64), pose.ticks_exact(), self.rig.motion.max_speed_ticks_per_s);
            for corner in Corner::ALL {
                let speed = sync.speeds_ticks_per_s[corner.index()].round() as u64;
                self.axes.load_move(corner, speed, pose.axes[corner.index()].ticks)?;
            }
            self.axes.run_all()?;
            let timeout = 2.0 * sync.duration_s + self.settings.ready_timeout_s;
            let poll = self.rig.timing.poll_interval_s;
            match self.axes.wait_ready(&Corner::ALL, self.clock.as_ref(), poll, timeout, |_| false) {
                Ok(()) => return Ok(()),
                Err(error) if attempt < self.settings.move_retries => {
                    attempt += 1;
                    events.event(self.clock.now(), &format!("move segment failed ({error}); retrying"));
                }
                Err(error) => return Err(error.into()),
            }
        }
    }

    /// The chop sequence at the current position: OFF first, then `n_flashes` periods of
    /// OFF (1 − duty) and ON (duty), timed from the clock. Returns every emitter command
    /// as (time, mask): 1 + 2·n_flashes edges.
    pub fn chop(&mut self, sources: u8) -> std::result::Result<Vec<(f64, u8)>, Fault> {
        let timing = &self.rig.timing;
        let period = 1.0 / timing.chop_hz;
        let on_time = timing.duty * period;
        let mut edges = Vec::with_capacity(1 + 2 * timing.n_flashes as usize);
        let emitter_error = |e: std::io::Error| Fault(format!("emitter board: {e}"));
        // Edges are scheduled on the monotonic clock and stamped in UTC (docs/formats.md).
        let start = self.clock.monotonic();
        self.emitters.set(0).map_err(emitter_error)?;
        edges.push((self.clock.now(), 0));
        for k in 0..timing.n_flashes {
            let on_at = start + f64::from(k) * period + (period - on_time);
            self.clock.sleep(on_at - self.clock.monotonic());
            self.emitters.set(sources).map_err(emitter_error)?;
            edges.push((self.clock.now(), sources));
            let off_at = start + f64::from(k + 1) * period;
            self.clock.sleep(off_at - self.clock.monotonic());
            self.emitters.set(0).map_err(emitter_error)?;
            edges.push((self.clock.now(), 0));
        }
        Ok(edges)
    }
}
