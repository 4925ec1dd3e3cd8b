//! The binary's printing: results on stdout, messages on stderr, through one place so that
//! a reader that stops early (`hotspot plan check ... | head -1`) is not a crash. `println!`
//! panics when the pipe is closed (Rust ignores SIGPIPE, so the write fails instead); here a
//! closed pipe only ends the printing, since whoever closed it has what they wanted and the
//! command's work and exit code stand. Any other failure to write stdout (a full disk under
//! a redirect) loses output the user asked for, so it is said on stderr and exits 1.

use std::fmt::Arguments;
use std::io::{ErrorKind, Write};
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once stdout failed for a reason other than a closed pipe.
static STDOUT_LOST: AtomicBool = AtomicBool::new(false);

/// One line on stdout.
pub fn out_line(args: Arguments) {
    let mut stdout = std::io::stdout().lock();
    let written = stdout.write_fmt(args).and_then(|()| stdout.write_all(b"\n")).and_then(|()| stdout.flush());
    match written {
        Ok(()) => {}
        Err(e) if e.kind() == ErrorKind::BrokenPipe => {}
        Err(e) => {
            if !STDOUT_LOST.swap(true, Ordering::Relaxed) {
                err_line(format_args!("error: writing to standard output: {e}"));
            }
        }
    }
}

/// One line on stderr; a closed or failing stderr has nowhere left to be reported.
pub fn err_line(args: Arguments) {
    let mut stderr = std::io::stderr().lock();
    let _ = stderr.write_fmt(args).and_then(|()| stderr.write_all(b"\n"));
}

/// Whether some output was lost (the command then exits 1 whatever it did).
pub fn stdout_lost() -> bool {
    STDOUT_LOST.load(Ordering::Relaxed)
}
