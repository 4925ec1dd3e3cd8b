//! Robot commands: run or resume a plan, home, and the interactive console, on the
//! simulator or the serial hardware.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::executive::console::ConsoleSession;
use crate::executive::runner::{self, hardware_meta, RunOutcome, RunRequest};
use crate::executive::{Executive, HardwareSpec, StderrEvents};
use crate::hardware::sim::faults::FaultSpec;
use crate::hardware::sim::SimConfig;
use crate::progress::Progress;
use crate::setup::Setup;

/// How the CLI names the hardware.
#[derive(Debug, Clone, PartialEq)]
pub struct HardwareChoice {
    pub sim: bool,
    pub stepper_port: Option<String>,
    pub emitter_port: Option<String>,
    pub speedup: Option<f64>,
    pub faults: FaultSpec,
    pub seed: u64,
    /// The simulator's clock start (UNIX s); None = now.
    pub sim_start: Option<f64>,
}

impl HardwareChoice {
    /// The hardware spec, or a usage error when neither `--sim` nor both ports are given.
    pub fn spec(&self, setup: &Setup) -> Result<HardwareSpec> {
        if let Some(k) = self.speedup.filter(|k| !(1e-3..=1e6).contains(k)) {
            return Err(Error::Rejected(format!("--speedup must lie in 0.001 .. 1e6, found {k}")));
        }
        let times = crate::clock::UNIX_TIMES;
        if let Some(t) = self.sim_start.filter(|t| !times.contains(t)) {
            let (low, high) = (times.start(), times.end());
            return Err(Error::Rejected(format!("--sim-start must be a UNIX time ({low} .. {high} s), found {t}")));
        }
        match (self.sim, &self.stepper_port, &self.emitter_port) {
            (true, None, None) => {
                let config = SimConfig {
                    geometry: setup.geometry.clone(),
                    rig: setup.rig.clone(),
                    faults: self.faults,
                    seed: self.seed,
                };
                config
                    .check()
                    .map_err(|why| Error::Rejected(format!("the simulator's true geometry is not a frame: {why}")))?;
                Ok(HardwareSpec::Simulator { config: Box::new(config), speedup: self.speedup, start: self.sim_start })
            }
            (false, Some(stepper), Some(emitter)) => Ok(HardwareSpec::Serial {
                stepper_port: stepper.clone(),
                emitter_port: emitter.clone(),
                speedup: self.speedup,
            }),
            _ => Err(Error::Rejected("give either --sim or both --stepper-port and --emitter-port".into())),
        }
    }
}

/// `hotspot run`: runs (or resumes) a plan.
pub fn run(
    setup: &Setup,
    hardware: &HardwareChoice,
    request: &RunRequest,
    stop: Arc<AtomicBool>,
    progress: &dyn Progress,
) -> Result<RunOutcome> {
    let spec = hardware.spec(setup)?;
    runner::run_plan(setup, &spec, request, stop, progress)
}

/// `hotspot home`: connects, homes and parks at the centre; reports what homing found.
pub fn home(setup: &Setup, hardware: &HardwareChoice) -> Result<String> {
    let spec = hardware.spec(setup)?;
    let mut executive = Executive::connect(&spec, &setup.geometry, &setup.rig, setup.rig.drum.spool_correction)?;
    let report = executive.home(setup.geometry.default_center(), &mut StderrEvents).map_err(|fault| {
        executive.safe_stop(&mut StderrEvents);
        Error::Runtime(format!("homing failed: {fault}"))
    })?;
    let mut text = format!(
        "homed: stop counts (sw, nw, ne, se) {:?}, {:?} retraction steps, length residual {:.3} mm, parked at ({:.1}, {:.1}) mm",
        report.stop_counts,
        report.steps,
        report.residual_m * 1e3,
        report.parked_at.x * 1e3,
        report.parked_at.y * 1e3
    );
    if let Some(world) = executive.simulator() {
        let counts = world.lock().expect("simulator lock").hard_stop_counts();
        text.push_str(&format!(
            "
simulator: encoder counts at the true hard stops {:?}",
            counts.map(|c| c.round() as i64)
        ));
    }
    Ok(text)
}

/// `hotspot console`: the interactive console on stdin/stdout.
pub fn console(
    setup: &Setup,
    hardware: &HardwareChoice,
    plan: Option<PathBuf>,
    out: PathBuf,
    stop: &AtomicBool,
) -> Result<()> {
    let spec = hardware.spec(setup)?;
    let correction = setup.rig.drum.spool_correction;
    let mut executive = Executive::connect(&spec, &setup.geometry, &setup.rig, correction)?;
    let mut session = ConsoleSession {
        executive: &mut executive,
        setup,
        hardware: hardware_meta(&spec),
        plan,
        out,
        spool_correction: correction,
    };
    session.run(std::io::stdin().lock(), std::io::stdout().lock(), stop)
}

/// `hotspot import hotspot-log`: the reference executive's telemetry as a run directory.
pub fn import_hotspot_log(setup: &Setup, logs: &[PathBuf], profile: &Path, out: &Path) -> Result<String> {
    let imported = crate::telemetry::import_hotspot_log(logs, profile, &setup.geometry, &setup.rig, out)?;
    Ok(format!(
        "imported {} dwells from {} log(s) into {} (chop edges reconstructed from the reference schedule: {} flashes at {} Hz after a {} ms settle)",
        imported.dwells,
        imported.logs.len(),
        imported.run_dir.display(),
        crate::telemetry::FLASHES,
        crate::telemetry::CHOP_HZ,
        crate::telemetry::SETTLE_S * 1e3
    ))
}
