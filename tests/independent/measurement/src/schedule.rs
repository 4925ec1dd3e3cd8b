//! The mapper's side of a measurement: the snaking raster with its tie visits, move times,
//! and every dwell's emitter edges on the mapper clock.

use rand::Rng;

use crate::config::Config;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Grid,
    Tie,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Grid => "grid",
            Role::Tie => "tie",
        }
    }
}

/// One dwell as the mapper logged it.
#[derive(Clone, Debug)]
pub struct Dwell {
    pub point_id: u32,
    pub role: Role,
    /// Grid indices (`col` grows with x, `row` with y); −1 for the tie point.
    pub row: i32,
    pub col: i32,
    pub x: f64,
    pub y: f64,
    /// (mapper time, state): the initial OFF, then ON/OFF for every period.
    pub edges: Vec<(f64, u8)>,
}

impl Dwell {
    /// First ON edge (the run directory's `t_start`).
    pub fn t_start(&self) -> f64 {
        self.edges[1].0
    }
    /// Last OFF edge (`t_end`).
    pub fn t_end(&self) -> f64 {
        self.edges[self.edges.len() - 1].0
    }
    /// The chop window: the initial OFF to the last OFF, whole periods.
    pub fn window(&self) -> (f64, f64) {
        (self.edges[0].0, self.t_end())
    }
}

/// Raster positions in visiting order with the tie visits: tie, row, tie, row, …, tie.
/// The snake starts at the NW corner (top row, toward +x) and steps toward −y, rows
/// alternating in direction.
fn visits(cfg: &Config) -> Vec<(Role, i32, i32, f64, f64)> {
    let step = |range: (f64, f64), n: usize, k: usize| {
        if n == 1 {
            0.5 * (range.0 + range.1)
        } else {
            range.0 + (range.1 - range.0) * k as f64 / (n - 1) as f64
        }
    };
    let (tx, ty) = cfg.tie_position();
    let mut out = vec![(Role::Tie, -1, -1, tx, ty)];
    for k in 0..cfg.ny {
        let row = cfg.ny - 1 - k;
        let cols: Vec<usize> = if k % 2 == 0 { (0..cfg.nx).collect() } else { (0..cfg.nx).rev().collect() };
        for col in cols {
            out.push((
                Role::Grid,
                row as i32,
                col as i32,
                step(cfg.x_range, cfg.nx, col),
                step(cfg.y_range, cfg.ny, row),
            ));
        }
        out.push((Role::Tie, -1, -1, tx, ty));
    }
    out
}

/// Move time (s) of a cable robot between two points: a fixed overhead (serial traffic,
/// acceleration), travel at ~0.12 m/s, settling, all a little irregular; moves to or from
/// the tie point also re-verify the encoders, which takes longer.
fn move_time(rng: &mut impl Rng, from: (f64, f64), to: (f64, f64), tie: bool) -> f64 {
    let distance = ((to.0 - from.0).powi(2) + (to.1 - from.1).powi(2)).sqrt();
    let base = 0.55 + distance / 0.12 + 0.45;
    let extra = if tie { 0.6 + rng.random_range(0.0..0.4) } else { 0.0 };
    base * rng.random_range(0.92..1.12) + rng.random_range(0.0..0.25) + extra
}

/// The whole run on the mapper clock.
pub fn schedule(cfg: &Config, rng: &mut impl Rng) -> Vec<Dwell> {
    let half = 0.5 / cfg.chop_hz;
    // Homing and parking come first; the robot parks at the mirror centre.
    let mut t = cfg.run_start_unix + 12.0 + rng.random_range(0.0..3.0);
    let mut at = cfg.mirror_centre;
    let mut previous_tie = false;
    let mut dwells = Vec::new();
    for (point_id, (role, row, col, x, y)) in visits(cfg).into_iter().enumerate() {
        let tie = role == Role::Tie;
        t += move_time(rng, at, (x, y), tie || previous_tie);
        let mut edges = vec![(t, 0u8)];
        for k in 0..cfg.periods_per_dwell {
            for (offset, state) in [(2 * k + 1, 1u8), (2 * k + 2, 0u8)] {
                let jitter = cfg.edge_jitter_s * crate::gauss(rng);
                edges.push((t + offset as f64 * half + jitter, state));
            }
        }
        t = edges[edges.len() - 1].0 + 0.05;
        dwells.push(Dwell { point_id: point_id as u32, role, row, col, x, y, edges });
        at = (x, y);
        previous_tie = tie;
    }
    dwells
}
