//! The interactive console, in the reference's modes: a letter and Enter per command
//! (scriptable from standard input).
//!
//! `c` calibrate (home), `g` go to the home position (workspace centre), `s PATH` select
//! a plan, `r` run the selected plan into a new numbered run directory, `b` blink at the
//! current position, `w` wait, `q` quit, `?` help.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use crate::error::{Error, Result};
use crate::executive::runner::{run_connected, RunRequest};
use crate::executive::{Executive, StderrEvents};
use crate::hardware::emitter::ALL_GROUPS;
use crate::progress::Silent;
use crate::rundir::HardwareMeta;
use crate::setup::Setup;

const HELP: &str = "commands: c calibrate (home) | g go home (centre) | s PATH select plan | r run plan | \
b blink | w wait | q quit | ? help";

/// Everything the console needs.
pub struct ConsoleSession<'a> {
    pub executive: &'a mut Executive,
    pub setup: &'a Setup,
    pub hardware: HardwareMeta,
    pub plan: Option<PathBuf>,
    pub out: PathBuf,
    pub spool_correction: bool,
}

fn next_run_dir(out: &Path) -> PathBuf {
    (1..).map(|n| out.join(format!("run{n:03}"))).find(|p| !p.exists()).expect("some name is free")
}

impl ConsoleSession<'_> {
    /// Reads commands until `q` or end of input. Hardware faults end the session with an error.
    pub fn run(&mut self, input: impl BufRead, mut output: impl Write, stop: &AtomicBool) -> Result<()> {
        let say =
            |output: &mut dyn Write, text: &str| writeln!(output, "{text}").map_err(|e| Error::Runtime(e.to_string()));
        say(&mut output, HELP)?;
        for line in input.lines() {
            let line = line.map_err(|e| Error::Runtime(format!("reading commands: {e}")))?;
            let line = line.trim();
            let (letter, argument) = line.split_at(line.chars().next().map_or(0, char::len_utf8));
            let argument = argument.trim();
            let centre = self.setup.geometry.default_center();
            let result: std::result::Result<String, String> = match letter {
                "" => continue,
                "c" => self
                    .executive
                    .home(centre, &mut StderrEvents)
                    .map(|r| format!("homed; stop counts {:?}; parked at the centre", r.stop_counts))
                    .map_err(|f| f.to_string()),
                "g" => self
                    .executive
                    .move_to(centre, &mut StderrEvents)
                    .map(|_| format!("at the home position ({:.1}, {:.1}) mm", centre.x * 1e3, centre.y * 1e3))
                    .map_err(|f| f.to_string()),
                "s" if !argument.is_empty() => {
                    self.plan = Some(PathBuf::from(argument));
                    Ok(format!("selected plan {argument}"))
                }
                "s" => Err("s needs a plan path".into()),
                "r" => match &self.plan {
                    None => Err("select a plan first (s PATH)".into()),
                    Some(plan) => {
                        let request = RunRequest {
                            plan_path: plan.clone(),
                            out: next_run_dir(&self.out),
                            resume: false,
                            spool_correction: self.spool_correction,
                        };
                        run_connected(self.executive, self.setup, self.hardware.clone(), &request, stop, &Silent)
                            .map(|o| format!("{:?}: {} dwells in {}", o.status, o.dwells_total, o.run_dir.display()))
                            .map_err(|e| e.to_string())
                    }
                },
                "b" => self
                    .executive
                    .chop(ALL_GROUPS)
                    .map(|edges| format!("blinked: {} emitter edges", edges.len()))
                    .map_err(|f| f.to_string()),
                "w" => Ok("waiting".into()),
                "q" => {
                    self.executive.safe_stop(&mut StderrEvents);
                    return say(&mut output, "bye");
                }
                "?" | "h" => Ok(HELP.into()),
                other => Err(format!("unknown command {other:?}; {HELP}")),
            };
            match result {
                Ok(text) => say(&mut output, &text)?,
                Err(text) => say(&mut output, &format!("error: {text}"))?,
            }
        }
        self.executive.safe_stop(&mut StderrEvents);
        Ok(())
    }
}
