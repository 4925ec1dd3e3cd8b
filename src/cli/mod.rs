//! The binary's argument types, grouped like the commands, its terminal progress bars and
//! its printing.

pub mod data_args;
pub mod output;
pub mod plan_args;
pub mod progress;
pub mod robot_args;
