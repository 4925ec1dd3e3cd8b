//! The simulated robot: four virtual EZHR17EN boards on one bus, the virtual emitter
//! board, the mechanism, and fault injection — all on one clock.
//!
//! [`SimWorld`] is driven by bytes and time: bytes written to its buses are handled at
//! the clock's current time, motion is evaluated lazily at the time of the next
//! exchange, and replies are released after their transmission time (or later, or
//! never, when faults say so). [`SimTransport`] connects the executive to it in-process;
//! `serve` puts it behind pseudo-terminals.

pub mod board;
pub mod faults;
pub mod plant;
pub mod serve;

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex};

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::clock::Clock;
use crate::geometry::{Corner, Geometry, Point};
use crate::hardware::emitter;
use crate::hardware::protocol::{split_frame, Address};
use crate::hardware::transport::Transport;
use crate::hardware::{POWER_UP_BAUD, REFERENCE_ADDRESSES};
use crate::rig::Rig;
use board::SimBoard;
use faults::FaultSpec;
use plant::Plant;

/// Everything needed to build a simulated robot.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub geometry: Geometry,
    pub rig: Rig,
    pub faults: FaultSpec,
    pub seed: u64,
}

impl SimConfig {
    /// The geometry and rig the simulated mechanism really has. A truth whose shifted
    /// eyelets make no frame cannot get here (`SimConfig::check` refuses it first), so
    /// the nominal mechanism stands in only as a last resort.
    pub fn true_mechanism(&self) -> (Geometry, Rig) {
        match &self.rig.sim.truth {
            Some(truth) => {
                truth.apply(&self.geometry, &self.rig).unwrap_or_else(|_| (self.geometry.clone(), self.rig.clone()))
            }
            None => (self.geometry.clone(), self.rig.clone()),
        }
    }

    /// Refuses a simulator truth that cannot be built.
    pub fn check(&self) -> std::result::Result<(), String> {
        match &self.rig.sim.truth {
            Some(truth) => truth.apply(&self.geometry, &self.rig).map(|_| ()),
            None => Ok(()),
        }
    }
}

/// One emitter command as the virtual board saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmitterEdge {
    pub t: f64,
    pub mask: u8,
}

/// The simulated hardware.
pub struct SimWorld {
    plant: Plant,
    boards: [SimBoard; 4],
    bus_baud: u32,
    /// A board's turnaround before its reply starts (the rig's `command_latency_s`, the
    /// same figure the plan's duration estimate charges per exchange).
    turnaround_s: f64,
    faults: FaultSpec,
    rng: SmallRng,
    stepper_line: Vec<u8>,
    emitter_line: Vec<u8>,
    stepper_out: VecDeque<(f64, Vec<u8>)>,
    emitter_mask: u8,
    emitter_edges: Vec<EmitterEdge>,
    dwells_started: u32,
    moved_since_burst: bool,
    last_update: f64,
}

impl SimWorld {
    /// Powers up the robot at time `t`: the raft somewhere near the frame centre (seeded),
    /// every board counting from 0 at its current shaft angle, bus at 9600 baud. The
    /// mechanism is the rig's `[sim.truth]` when it has one (validated when the rig was
    /// read), else exactly the nominal geometry and rig.
    pub fn new(config: &SimConfig, t: f64) -> Self {
        let mut rng = SmallRng::seed_from_u64(config.seed);
        let offset = Point::new(rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02));
        let (geometry, rig) = config.true_mechanism();
        let plant = Plant::new(&geometry, &rig, geometry.frame_center() + offset);
        let boards =
            std::array::from_fn(|j| SimBoard::new(REFERENCE_ADDRESSES[j], plant.shaft_ticks(Corner::ALL[j]), 0.0));
        SimWorld {
            plant,
            boards,
            bus_baud: POWER_UP_BAUD,
            turnaround_s: config.rig.timing.command_latency_s,
            faults: config.faults,
            rng,
            stepper_line: Vec::new(),
            emitter_line: Vec::new(),
            stepper_out: VecDeque::new(),
            emitter_mask: 0,
            emitter_edges: Vec::new(),
            dwells_started: 0,
            moved_since_burst: false,
            last_update: t,
        }
    }

    /// The raft's true centre.
    pub fn true_center(&self) -> Point {
        self.plant.center()
    }

    /// Encoder count each board would read with its raft eyelet at the hard stop.
    pub fn hard_stop_counts(&self) -> [f64; 4] {
        std::array::from_fn(|j| self.boards[j].offset_ticks())
    }

    pub fn emitter_edges(&self) -> &[EmitterEdge] {
        &self.emitter_edges
    }

    /// Dwells seen so far (emitter ON bursts separated by motion).
    pub fn dwells_started(&self) -> u32 {
        self.dwells_started
    }

    pub fn bus_baud(&self) -> u32 {
        self.bus_baud
    }

    fn fault_active(&self, fault: Option<faults::AxisFault>, corner: Corner) -> bool {
        fault.is_some_and(|f| f.corner == corner && self.dwells_started >= f.after_dwells)
    }

    /// Brings the mechanism to time `t`.
    pub fn update(&mut self, t: f64) {
        let t = t.max(self.last_update);
        let intended = std::array::from_fn(|j| self.boards[j].intended_shaft(t));
        let powered = std::array::from_fn(|j| self.boards[j].powered(t));
        let stalled = std::array::from_fn(|j| self.fault_active(self.faults.stall, Corner::ALL[j]));
        self.plant.update(intended, powered, stalled);
        for (j, board) in self.boards.iter_mut().enumerate() {
            board.finish_if_done(t, self.plant.shaft_ticks(Corner::ALL[j]));
        }
        self.last_update = t;
    }

    /// Bytes sent on the stepper bus at time `t` at `baud`: each frame reaches the boards
    /// once its last byte is on the wire (10 bits a byte), as on the real line.
    pub fn receive_stepper(&mut self, bytes: &[u8], baud: u32, t: f64) {
        self.update(t);
        let byte_s = 10.0 / f64::from(baud.max(1));
        for (k, &byte) in bytes.iter().enumerate() {
            let t = t + (k + 1) as f64 * byte_s;
            if byte != b'\n' && byte != b'\r' {
                self.stepper_line.push(byte);
                continue;
            }
            if self.stepper_line.is_empty() {
                continue;
            }
            let line = std::mem::take(&mut self.stepper_line);
            // At the wrong line speed the boards only see noise.
            if baud == self.bus_baud {
                self.handle_frame(&String::from_utf8_lossy(&line), t);
            }
        }
    }

    fn handle_frame(&mut self, line: &str, t: f64) {
        let Some((address, text)) = split_frame(line) else { return };
        let moving_before: Vec<bool> = self.boards.iter().map(|b| b.busy(t)).collect();
        for j in 0..4 {
            let corner = Corner::ALL[j];
            let board_address = Address::Board(self.boards[j].address);
            if address != Address::All && address != board_address {
                continue;
            }
            if self.fault_active(self.faults.dead, corner) {
                continue;
            }
            let shaft = self.plant.shaft_ticks(corner);
            let reply = self.boards[j].receive(text, t, shaft);
            if address != Address::All {
                self.queue_reply(reply.to_bytes(), t);
            }
            if let Some(baud) = self.boards[j].take_baud_request() {
                self.bus_baud = baud;
            }
        }
        if self.boards.iter().zip(moving_before).any(|(b, before)| b.busy(t) && !before) {
            self.moved_since_burst = true;
        }
    }

    fn queue_reply(&mut self, mut bytes: Vec<u8>, t: f64) {
        if self.rng.random_bool(self.faults.drop) {
            return;
        }
        if self.rng.random_bool(self.faults.garbage) {
            let n = self.rng.random_range(1..=8);
            let mut noise: Vec<u8> = (0..n).map(|_| self.rng.random()).collect();
            noise.append(&mut bytes);
            bytes = noise;
        }
        // Board turnaround plus the bytes on the wire.
        let mut release = t + self.turnaround_s + bytes.len() as f64 * 10.0 / f64::from(self.bus_baud);
        if self.rng.random_bool(self.faults.delay) {
            release += self.rng.random_range(0.3..1.0);
        }
        let position = self.stepper_out.iter().position(|(r, _)| *r > release).unwrap_or(self.stepper_out.len());
        self.stepper_out.insert(position, (release, bytes));
    }

    /// Reply bytes that have arrived by time `t`.
    pub fn take_stepper_output(&mut self, t: f64) -> Vec<u8> {
        let mut out = Vec::new();
        while self.stepper_out.front().is_some_and(|(release, _)| *release <= t) {
            out.extend(self.stepper_out.pop_front().expect("front exists").1);
        }
        out
    }

    /// When the next queued reply arrives.
    pub fn next_release(&self) -> Option<f64> {
        self.stepper_out.front().map(|(release, _)| *release)
    }

    /// Bytes arriving at the emitter board at time `t`.
    pub fn receive_emitter(&mut self, bytes: &[u8], t: f64) {
        self.update(t);
        for &byte in bytes {
            if byte != b'\n' && byte != b'\r' {
                self.emitter_line.push(byte);
                continue;
            }
            let line = std::mem::take(&mut self.emitter_line);
            let Some(mask) = emitter::parse_command(&String::from_utf8_lossy(&line)) else { continue };
            if mask != 0 && self.emitter_mask == 0 && self.moved_since_burst {
                self.dwells_started += 1;
                self.moved_since_burst = false;
            }
            self.emitter_mask = mask;
            self.emitter_edges.push(EmitterEdge { t, mask });
        }
    }
}

/// Which of the simulator's two ports a transport is plugged into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimPort {
    Steppers,
    Emitter,
}

/// An in-process connection to a [`SimWorld`].
pub struct SimTransport {
    world: Arc<Mutex<SimWorld>>,
    clock: Arc<dyn Clock>,
    port: SimPort,
    baud: u32,
    /// Bytes that arrived but did not fit the caller's buffer.
    pending: VecDeque<u8>,
}

impl SimTransport {
    pub fn new(world: Arc<Mutex<SimWorld>>, clock: Arc<dyn Clock>, port: SimPort, baud: u32) -> Self {
        SimTransport { world, clock, port, baud, pending: VecDeque::new() }
    }

    fn drain_pending(&mut self, buf: &mut [u8]) -> usize {
        let n = self.pending.len().min(buf.len());
        for (slot, byte) in buf.iter_mut().zip(self.pending.drain(..n)) {
            *slot = byte;
        }
        n
    }
}

impl Transport for SimTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        let now = self.clock.now();
        let mut world = self.world.lock().expect("simulator lock");
        match self.port {
            SimPort::Steppers => world.receive_stepper(bytes, self.baud, now),
            SimPort::Emitter => world.receive_emitter(bytes, now),
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8], timeout_s: f64) -> io::Result<usize> {
        if self.port == SimPort::Emitter {
            self.clock.sleep(timeout_s);
            return Ok(0);
        }
        let deadline = self.clock.now() + timeout_s;
        loop {
            if !self.pending.is_empty() {
                return Ok(self.drain_pending(buf));
            }
            let now = self.clock.now();
            let next = {
                let mut world = self.world.lock().expect("simulator lock");
                world.update(now);
                let bytes = world.take_stepper_output(now);
                // A reply at another line speed arrives as noise.
                let garbled = world.bus_baud() != self.baud;
                self.pending.extend(bytes.into_iter().map(|b| if garbled { b.rotate_left(3) ^ 0x5a } else { b }));
                world.next_release()
            };
            if !self.pending.is_empty() {
                continue;
            }
            if now >= deadline {
                return Ok(0);
            }
            let wake = next.map_or(deadline, |r| r.min(deadline));
            self.clock.sleep((wake - now).max(1e-6));
        }
    }

    fn set_baud(&mut self, baud: u32) -> io::Result<()> {
        self.baud = baud;
        Ok(())
    }

    fn describe(&self) -> String {
        match self.port {
            SimPort::Steppers => "simulated stepper bus".into(),
            SimPort::Emitter => "simulated emitter board".into(),
        }
    }
}
