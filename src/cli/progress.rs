//! Progress on the terminal: the library's [`Progress`] drawn as indicatif bars.

use hotspot::progress::{Progress, Stage};
use indicatif::{ProgressBar, ProgressStyle};

/// Draws one bar per stage on standard error (indicatif hides them when it is no terminal).
pub struct TerminalProgress;

struct Bar(ProgressBar);

impl Stage for Bar {
    fn advance(&self, units: u64) {
        self.0.inc(units);
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

impl Progress for TerminalProgress {
    fn stage(&self, name: &str, total: u64) -> Box<dyn Stage + '_> {
        let bar = ProgressBar::new(total);
        let style = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style.progress_chars("=> "));
        bar.set_message(name.to_string());
        Box::new(Bar(bar))
    }
}
