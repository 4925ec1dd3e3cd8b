//! The emitter microcontroller: it takes the group bitmask as ASCII digits + CR LF
//! (`7\r\n` = all three groups, `0\r\n` = off) and forwards it to the raft's shift register.

use std::io;

use crate::geometry::Point;
use crate::hardware::transport::Transport;

/// Emitter groups (bit 0 centre, bit 1 inner ring of 6, bit 2 outer ring of 6).
pub const ALL_GROUPS: u8 = 0b111;

// The raft's emitter layout: a centre emitter and two rings of six.
/// Radius of the inner emitter ring (m) — an assumption: half the outer ring's.
pub const INNER_RING_RADIUS: f64 = 9.25e-3;
/// Radius of the outer emitter ring (m), from the paper.
pub const OUTER_RING_RADIUS: f64 = 18.5e-3;

/// Emitter offsets from the raft centre lit by a group bitmask.
pub fn lit_emitters(sources: u8) -> Vec<Point> {
    let mut points = Vec::new();
    if sources & 1 != 0 {
        points.push(Point::zeros());
    }
    for (bit, radius) in [(2u8, INNER_RING_RADIUS), (4u8, OUTER_RING_RADIUS)] {
        if sources & bit != 0 {
            points.extend((0..6).map(|k| {
                let a = std::f64::consts::PI / 3.0 * f64::from(k);
                Point::new(a.cos(), a.sin()) * radius
            }));
        }
    }
    points
}

/// Radius of the outermost lit ring (m), or None when no ring is lit (the centre alone is
/// a point source): the size of the source the raft carries.
pub fn lit_ring_radius(sources: u8) -> Option<f64> {
    if sources & 4 != 0 {
        Some(OUTER_RING_RADIUS)
    } else if sources & 2 != 0 {
        Some(INNER_RING_RADIUS)
    } else {
        None
    }
}

/// The bytes that switch the emitters to `mask`.
pub fn command(mask: u8) -> Vec<u8> {
    format!("{mask}\r\n").into_bytes()
}

/// Parses one emitter command line (without CR LF).
pub fn parse_command(line: &str) -> Option<u8> {
    line.trim().parse::<u8>().ok().filter(|m| *m <= ALL_GROUPS)
}

/// Drives the emitter board.
pub struct EmitterDriver {
    transport: Box<dyn Transport>,
}

impl EmitterDriver {
    pub fn new(transport: Box<dyn Transport>) -> Self {
        EmitterDriver { transport }
    }

    pub fn set(&mut self, mask: u8) -> io::Result<()> {
        self.transport.write_all(&command(mask))
    }

    pub fn describe(&self) -> String {
        self.transport.describe()
    }
}
