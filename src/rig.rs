//! The rig file: drum, encoder, motion, statics and timing constants of the mapper.
//!
//! Every field has a documented default equal to the reference hardware, so the rig
//! file is optional; `data/rig/reference.toml` spells the defaults out and a test keeps
//! it equal to [`Rig::default`]. Unknown keys are rejected so a typo cannot silently
//! fall back to a default.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Location, Result};
use crate::geometry::{Geometry, Point};

/// Helical cable drum (ISO M32x1.5 thread form on the reference).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Drum {
    /// Thread pitch p: axial advance of the groove per revolution (m).
    pub pitch_m: f64,
    /// Minor diameter d of the thread: the groove bottom the cable sits in (m).
    pub minor_diameter_m: f64,
    /// Distance s from the drum to the frame eyelet the cable runs through (m).
    pub spool_span_m: f64,
    /// Apply the spool-span correction of the reference's latest control code.
    pub spool_correction: bool,
    /// Cable length raft eyelet → frame eyelet when the encoder reads zero, per axis in
    /// sw, nw, ne, se order (m). Homing zeroes the encoder at the hard stop, which the
    /// kinematics takes as length 0; a stop that leaves some cable out (or a cable end
    /// crimped short) shifts every length by a constant, which `calibrate-geometry` measures.
    pub homed_length_m: [f64; 4],
}

impl Default for Drum {
    fn default() -> Self {
        Drum {
            pitch_m: 1.5e-3,
            minor_diameter_m: 30.14e-3,
            spool_span_m: 0.494,
            spool_correction: true,
            homed_length_m: [0.0; 4],
        }
    }
}

/// Motor, encoder and move constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Motion {
    /// Encoder ticks per motor revolution.
    pub encoder_ticks_per_rev: u32,
    /// Microsteps per revolution (200 full steps x 256).
    pub microsteps_per_rev: u32,
    /// Speed of the axis with the longest move (ticks/s); the others are scaled down.
    pub max_speed_ticks_per_s: f64,
    /// EZHR17EN acceleration factor `L`: accel = L * 400e6/65536 microsteps/s^2.
    pub acceleration_factor: u32,
    /// Longest straight segment of a move (m); longer moves are cut so cables stay taut.
    pub segment_length_m: f64,
}

impl Default for Motion {
    fn default() -> Self {
        Motion {
            encoder_ticks_per_rev: 40_000,
            microsteps_per_rev: 200 * 256,
            max_speed_ticks_per_s: 25_000.0,
            acceleration_factor: 400,
            segment_length_m: 0.005,
        }
    }
}

/// Operands the EZHR17EN boards accept for what the motion settings become at start-up
/// (`L` acceleration factor, `aE` encoder ratio, `V` speed in encoder ticks/s once the
/// ratio is set). A rig outside them would pass as input and fail at the boards, after
/// homing began; the simulator's boards refuse the same operands.
pub const BOARD_ACCELERATION: std::ops::RangeInclusive<u64> = 1..=65_000;
pub const BOARD_ENCODER_RATIO: std::ops::RangeInclusive<u64> = 1..=1_000_000;
pub const BOARD_VELOCITY: std::ops::RangeInclusive<u64> = 1..=2_000_000;

impl Motion {
    /// The boards' encoder ratio `aE`: microsteps per encoder tick × 1000.
    pub fn encoder_ratio(&self) -> u64 {
        1000 * u64::from(self.microsteps_per_rev) / u64::from(self.encoder_ticks_per_rev).max(1)
    }

    /// Acceleration in encoder ticks/s^2 (the `L` factor counts microsteps).
    pub fn acceleration_ticks_per_s2(&self) -> f64 {
        let microsteps_per_s2 = f64::from(self.acceleration_factor) * 400e6 / 65536.0;
        microsteps_per_s2 * f64::from(self.encoder_ticks_per_rev) / f64::from(self.microsteps_per_rev)
    }
}

/// Payload and the static (tension) check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Statics {
    /// Raft + emitters + cable ends (kg).
    pub payload_kg: f64,
    /// Gravity in the mapper frame as a fraction of g per axis: [0, -1] is a vertical
    /// mirror with north up; [0, 0] a horizontal one; [0, -0.5] a mirror tilted 60° from vertical.
    pub gravity: [f64; 2],
    /// Smallest tension that keeps a cable taut (N).
    pub tension_min_n: f64,
    /// Largest tension the motors hold and the line survives (N).
    pub tension_max_n: f64,
}

impl Default for Statics {
    fn default() -> Self {
        Statics { payload_kg: 0.040, gravity: [0.0, -1.0], tension_min_n: 0.1, tension_max_n: 20.0 }
    }
}

/// Limits of the reachable workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkspaceLimits {
    /// How far inside the frame-eyelet quadrilateral every raft eyelet must stay (m).
    pub margin_m: f64,
    /// Shortest allowed cable between raft eyelet and frame eyelet (m).
    pub min_cable_m: f64,
}

impl Default for WorkspaceLimits {
    fn default() -> Self {
        WorkspaceLimits { margin_m: 0.005, min_cable_m: 0.010 }
    }
}

/// Parameters of the duration estimate and of the default chop sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Timing {
    /// Stepper bus baud rate after start-up.
    pub baud: u32,
    /// Per command/reply exchange: line turnaround plus the driver's processing (s).
    pub command_latency_s: f64,
    /// Interval between `Q` polls while waiting for the axes to finish (s).
    pub poll_interval_s: f64,
    /// Wait after a move before flashing, for the raft to stop swinging (s).
    pub settle_s: f64,
    /// Chop frequency (Hz).
    pub chop_hz: f64,
    /// Number of ON flashes per dwell.
    pub n_flashes: u32,
    /// Fraction of each chop period spent ON.
    pub duty: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            baud: 115_200,
            command_latency_s: 0.02,
            poll_interval_s: 0.05,
            settle_s: 0.5,
            chop_hz: 5.0,
            n_flashes: 10,
            duty: 0.5,
        }
    }
}

/// Options of the simulated mechanism.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimModel {
    /// Let the payload's weight stretch the cables (elastic cables, gravity from `[statics]`).
    pub sag: bool,
    /// Axial stiffness EA of the cable (N): stiffness of one cable = EA / free length.
    pub cable_axial_stiffness_n: f64,
    /// The simulated robot's true mechanism where it differs from the geometry and rig it
    /// is commanded with (`[sim.truth]`, or `--sim-truth-geometry`); none = exactly nominal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<SimTruth>,
}

impl Default for SimModel {
    fn default() -> Self {
        SimModel { sag: false, cable_axial_stiffness_n: 1000.0, truth: None }
    }
}

/// One value per corner, named (`sw = …`, `nw = …`, `ne = …`, `se = …`); missing corners
/// take the default (no change).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerCorner<T> {
    pub sw: T,
    pub nw: T,
    pub ne: T,
    pub se: T,
}

impl<T: Copy> PerCorner<T> {
    /// The values in [`Corner::ALL`] order.
    pub fn values(&self) -> [T; 4] {
        [self.sw, self.nw, self.ne, self.se]
    }

    pub fn from_values(v: [T; 4]) -> Self {
        PerCorner { sw: v[0], nw: v[1], ne: v[2], se: v[3] }
    }
}

/// How a simulated robot's real mechanism departs from the nominal one it is commanded
/// with: what a survey, the raft's assembly and homing leave unknown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimTruth {
    /// The nominal geometry the shifts are relative to (preset name or CSV path, relative
    /// to this file); default: the geometry the robot is commanded with. Give it when the
    /// robot is commanded with a calibrated geometry, so the truth stays put.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_geometry: Option<String>,
    /// With `base_geometry`: the rig whose `[drum]` the drum scale and cable offsets are
    /// relative to (path, relative to this file); default: the reference rig.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_rig: Option<std::path::PathBuf>,
    /// Each frame eyelet's displacement from the nominal geometry, [dx, dy] (m).
    pub eyelet_shift_m: PerCorner<[f64; 2]>,
    /// Each raft attachment point's displacement from the nominal (±w/2, ±h/2), [dx, dy] (m).
    pub raft_shift_m: PerCorner<[f64; 2]>,
    /// Each cable's true length at encoder zero after homing (m); adds to the rig's
    /// `homed_length_m`.
    pub cable_offset_m: PerCorner<f64>,
    /// The drums' true effective radius over the rig's (the minor diameter is scaled).
    pub drum_radius_scale: f64,
}

impl Default for SimTruth {
    fn default() -> Self {
        SimTruth {
            base_geometry: None,
            base_rig: None,
            eyelet_shift_m: PerCorner::default(),
            raft_shift_m: PerCorner::default(),
            cable_offset_m: PerCorner::default(),
            drum_radius_scale: 1.0,
        }
    }
}

/// Largest departure a true mechanism may have from its nominal one (m): beyond 10 cm the
/// file describes another robot, not an error in this one.
const LARGEST_TRUTH_SHIFT_M: f64 = 0.1;

impl SimTruth {
    /// Reads a truth TOML (the keys of `[sim.truth]` at the top level).
    pub fn from_toml_file(path: &Path) -> Result<SimTruth> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let mut truth: SimTruth = crate::csvio::parse_toml(path, &text)?;
        let here = path.parent().unwrap_or(Path::new(""));
        if let Some(base) = truth.base_geometry.as_mut() {
            if here.join(&*base).exists() {
                *base = here.join(&*base).to_string_lossy().into_owned();
            }
        }
        if let Some(base) = truth.base_rig.as_mut() {
            *base = here.join(&*base);
        }
        truth.validate().map_err(|(key, message)| {
            let line = text.lines().position(|l| l.trim_start().starts_with(key)).map(|k| k as u64 + 1);
            let location = Location::file(path);
            Error::input(line.map_or(location.clone(), |l| location.at_line(l)).at_column(key), message)
        })?;
        Ok(truth)
    }

    fn validate(&self) -> std::result::Result<(), (&'static str, String)> {
        let shifts = [
            ("eyelet_shift_m", self.eyelet_shift_m.values().iter().flatten().copied().collect::<Vec<_>>()),
            ("raft_shift_m", self.raft_shift_m.values().iter().flatten().copied().collect()),
            ("cable_offset_m", self.cable_offset_m.values().to_vec()),
        ];
        for (key, values) in shifts {
            if let Some(v) = values.iter().find(|v| !(v.is_finite() && v.abs() <= LARGEST_TRUTH_SHIFT_M)) {
                return Err((key, format!("{key}: {v} m lies outside ±{LARGEST_TRUTH_SHIFT_M} m")));
            }
        }
        let scale = self.drum_radius_scale;
        if !(scale.is_finite() && (0.9..=1.1).contains(&scale)) {
            return Err(("drum_radius_scale", format!("drum_radius_scale = {scale} lies outside 0.9 .. 1.1")));
        }
        Ok(())
    }

    /// The true mechanism as a geometry and rig the plant can be built from. The raft does
    /// not rotate (the simulator does not model it), so a cable only sees its frame eyelet
    /// minus its raft attachment point: an attachment shift is folded into its eyelet,
    /// exactly. Fails when the shifted eyelets no longer form a frame.
    pub fn apply(&self, geometry: &Geometry, rig: &Rig) -> std::result::Result<(Geometry, Rig), String> {
        let mut true_rig = rig.clone();
        let mut true_geometry = match &self.base_geometry {
            Some(spec) => {
                let base_rig = Rig::load(self.base_rig.as_deref()).map_err(|e| e.to_string())?;
                true_rig.drum = base_rig.drum;
                Geometry::load(spec).map_err(|e| e.to_string())?
            }
            None => geometry.clone(),
        };
        let (eyelets, raft) = (self.eyelet_shift_m.values(), self.raft_shift_m.values());
        for j in 0..4 {
            true_geometry.frame[j] += Point::new(eyelets[j][0] - raft[j][0], eyelets[j][1] - raft[j][1]);
        }
        true_geometry.validate()?;
        true_rig.drum.minor_diameter_m *= self.drum_radius_scale;
        for (o, extra) in true_rig.drum.homed_length_m.iter_mut().zip(self.cable_offset_m.values()) {
            *o += extra;
        }
        true_rig.sim.truth = None;
        Ok((true_geometry, true_rig))
    }
}

/// The whole rig description.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rig {
    pub drum: Drum,
    pub motion: Motion,
    pub statics: Statics,
    pub workspace: WorkspaceLimits,
    pub timing: Timing,
    pub sim: SimModel,
}

impl Rig {
    /// Reads a rig TOML file; missing keys take the reference defaults.
    pub fn from_toml_file(path: &Path) -> Result<Rig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        Rig::from_toml_str(path, &text)
    }

    pub fn from_toml_str(source: &Path, text: &str) -> Result<Rig> {
        let rig: Rig = crate::csvio::parse_toml(source, text)?;
        rig.validate().map_err(|(key, message)| {
            // Point at the key's line when the file sets it; a default out of range cannot be.
            let line = text.lines().position(|l| l.trim_start().starts_with(key)).map(|k| k as u64 + 1);
            let location = Location::file(source);
            Error::input(line.map_or(location.clone(), |l| location.at_line(l)).at_column(key), message)
        })?;
        Ok(rig)
    }

    /// Loads `path` if given, else the reference defaults.
    pub fn load(path: Option<&Path>) -> Result<Rig> {
        path.map_or_else(|| Ok(Rig::default()), Rig::from_toml_file)
    }

    /// Every number against the range a rig of this kind can have, as (key, what is wrong):
    /// finite and physical, so no later stage divides by zero, overflows a duration or
    /// allocates for an absurd grid.
    fn validate(&self) -> std::result::Result<(), (&'static str, String)> {
        let (d, m, st, w, t) = (&self.drum, &self.motion, &self.statics, &self.workspace, &self.timing);
        let ranges: [(&'static str, f64, f64, f64); 21] = [
            ("pitch_m", d.pitch_m, 1e-4, 0.05),
            ("minor_diameter_m", d.minor_diameter_m, 1e-3, 1.0),
            ("spool_span_m", d.spool_span_m, 1e-3, 10.0),
            ("max_speed_ticks_per_s", m.max_speed_ticks_per_s, 1.0, *BOARD_VELOCITY.end() as f64),
            ("segment_length_m", m.segment_length_m, 1e-4, 1.0),
            ("encoder_ticks_per_rev", f64::from(m.encoder_ticks_per_rev), 100.0, 1e6),
            ("microsteps_per_rev", f64::from(m.microsteps_per_rev), 1.0, 1e7),
            ("acceleration_factor", f64::from(m.acceleration_factor), 1.0, *BOARD_ACCELERATION.end() as f64),
            ("payload_kg", st.payload_kg, 0.0, 100.0),
            ("tension_max_n", st.tension_max_n, 1e-3, 1e4),
            ("tension_min_n", st.tension_min_n, 0.0, st.tension_max_n * (1.0 - 1e-9)),
            ("margin_m", w.margin_m, 0.0, 1.0),
            ("min_cable_m", w.min_cable_m, 0.0, 1.0),
            ("baud", f64::from(t.baud), 300.0, 4e6),
            ("command_latency_s", t.command_latency_s, 0.0, 10.0),
            ("poll_interval_s", t.poll_interval_s, 1e-4, 10.0),
            ("settle_s", t.settle_s, 0.0, 60.0),
            ("chop_hz", t.chop_hz, 0.01, 1000.0),
            ("n_flashes", f64::from(t.n_flashes), 1.0, 1e4),
            ("duty", t.duty, 1e-3, 0.999),
            ("cable_axial_stiffness_n", self.sim.cable_axial_stiffness_n, 1e-3, 1e9),
        ];
        for (name, value, low, high) in ranges {
            if !(value.is_finite() && (low..=high).contains(&value)) {
                return Err((name, format!("{name} = {value} lies outside {low} .. {high}")));
            }
        }
        let ratio = m.encoder_ratio();
        if !BOARD_ENCODER_RATIO.contains(&ratio) {
            return Err((
                "microsteps_per_rev",
                format!(
                    "microsteps_per_rev = {} with encoder_ticks_per_rev = {} gives the boards an encoder ratio \
                     aE{ratio} (1000 × microsteps per tick), outside the {}..{} they accept",
                    m.microsteps_per_rev,
                    m.encoder_ticks_per_rev,
                    BOARD_ENCODER_RATIO.start(),
                    BOARD_ENCODER_RATIO.end()
                ),
            ));
        }
        if let Some(o) = d.homed_length_m.iter().find(|o| !(o.is_finite() && o.abs() <= 0.1)) {
            return Err(("homed_length_m", format!("homed_length_m entry {o} lies outside -0.1 .. 0.1 m")));
        }
        if let Some(truth) = &self.sim.truth {
            truth.validate()?;
        }
        if let Some(g) = st.gravity.iter().find(|g| !(g.is_finite() && (-1.0..=1.0).contains(*g))) {
            return Err(("gravity", format!("gravity component {g} lies outside -1 .. 1 (fractions of g)")));
        }
        Ok(())
    }

    /// The rig as TOML, for run metadata.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("rig serialises")
    }
}
