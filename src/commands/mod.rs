//! What each CLI subcommand does, as library functions grouped by area: load inputs, run
//! the stage, write outputs, and return something printable. The binary only parses
//! arguments and dispatches here. This is the one layer whose messages may name CLI flags.

pub mod accuracy;
pub mod beams;
pub mod calibration;
pub mod demo;
pub mod photo;
pub mod plan;
pub mod robot;
pub mod timestreams;
