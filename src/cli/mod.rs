//! The binary's argument types, grouped like the commands, and its terminal progress bars.

pub mod data_args;
pub mod plan_args;
pub mod progress;
pub mod robot_args;
