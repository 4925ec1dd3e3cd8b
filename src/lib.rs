//! hotspot: plan, run and reduce beam maps made with a planar cable-driven robot that
//! carries chopped infrared sources across the mirrors of the TIME relay optics.
//!
//! Modules follow the pipeline stages of `docs/formats.md`: geometry and rig constants,
//! workspace/statics, kinematics, planning, and publishing of figures. `commands` holds
//! what each CLI subcommand does, so the binary only parses arguments.

pub mod accuracy;
pub mod align;
pub mod assess;
pub mod beam;
pub mod calibration;
pub mod clock;
pub mod commands;
pub mod csvio;
pub mod error;
pub mod executive;
pub mod geometry;
pub mod hardware;
pub mod instrument;
pub mod kinematics;
pub mod photo;
pub mod pipeline;
pub mod plan;
pub mod plot;
pub mod progress;
pub mod publish;
pub mod reduce;
pub mod rig;
pub mod rundir;
pub mod setup;
pub mod telemetry;
pub mod workspace;

pub use error::{Error, Result};
