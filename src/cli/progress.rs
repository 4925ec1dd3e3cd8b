//! Progress on standard error: the library's [`Progress`] drawn as indicatif bars on a
//! terminal, and as plain lines when standard error is a pipe or a log file (bars are
//! invisible there, and a long reduction would show nothing until it ended). Either way a
//! line with each stage's size and time is left behind as it finishes, so a failure later
//! on keeps the record of the stages before it.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use hotspot::progress::{Progress, Stage};
use indicatif::{ProgressBar, ProgressStyle};

/// Bars on a terminal, lines otherwise.
pub struct TerminalProgress;

/// A bar, and the line it leaves when done.
struct Bar {
    bar: ProgressBar,
    name: String,
    started: Instant,
}

impl Stage for Bar {
    fn advance(&self, units: u64) {
        self.bar.inc(units);
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        let done = self.bar.position();
        self.bar.finish_and_clear();
        eprintln!("{}", finished_line(&self.name, done, self.bar.length().unwrap_or(done), self.started));
    }
}

/// Progress as lines: one at each tenth of the stage, and one at its end.
struct Lines {
    name: String,
    total: u64,
    done: AtomicU64,
    tenths_shown: AtomicU64,
    started: Instant,
}

impl Stage for Lines {
    fn advance(&self, units: u64) {
        let done = self.done.fetch_add(units, Ordering::Relaxed) + units;
        let tenths = (done.saturating_mul(10) / self.total.max(1)).min(9);
        // The last step is reported by the stage's closing line.
        if done < self.total && tenths > self.tenths_shown.fetch_max(tenths, Ordering::Relaxed) {
            let elapsed = self.started.elapsed().as_secs_f64();
            eprintln!("{}: {}/{} ({}0 %) after {elapsed:.1} s", self.name, done, self.total, tenths);
        }
    }
}

impl Drop for Lines {
    fn drop(&mut self) {
        eprintln!("{}", finished_line(&self.name, self.done.load(Ordering::Relaxed), self.total, self.started));
    }
}

/// `name: done/total in T s` — or `stopped at` when the stage ended early (a failure).
fn finished_line(name: &str, done: u64, total: u64, started: Instant) -> String {
    let elapsed = started.elapsed().as_secs_f64();
    if done >= total {
        format!("{name}: {total} done in {elapsed:.1} s")
    } else {
        format!("{name}: stopped at {done}/{total} after {elapsed:.1} s")
    }
}

impl Progress for TerminalProgress {
    fn stage(&self, name: &str, total: u64) -> Box<dyn Stage + '_> {
        let started = Instant::now();
        if !std::io::stderr().is_terminal() {
            eprintln!("{name}: {total} to do");
            let done = AtomicU64::new(0);
            return Box::new(Lines { name: name.to_string(), total, done, tenths_shown: AtomicU64::new(0), started });
        }
        let bar = ProgressBar::new(total);
        let style = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style.progress_chars("=> "));
        bar.set_message(name.to_string());
        Box::new(Bar { bar, name: name.to_string(), started })
    }
}
