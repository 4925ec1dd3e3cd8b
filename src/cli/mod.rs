//! The binary's argument types, grouped like the commands, its terminal progress bars and
//! its printing.

pub mod data_args;
pub mod output;
pub mod plan_args;
pub mod progress;
pub mod robot_args;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Ctrl-C asks for a stop: a run after the current dwell, a live reduction before its next
/// look at the files.
pub(crate) fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        output::err_line(format_args!("warning: Ctrl-C will not stop cleanly: {e}"));
    }
    stop
}
