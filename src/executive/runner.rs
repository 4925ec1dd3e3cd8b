//! Running a plan: check it, open (or resume) the run directory, connect, home, then per
//! point move, verify, settle, chop and commit; stop safely on faults and after the
//! current dwell when asked to.

use std::collections::BTreeSet;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::executive::bus::BusStats;
use crate::executive::{EventSink, Executive, Fault, HardwareSpec};
use crate::plan::check::check_plan;
use crate::plan::io::read_plan;
use crate::plan::Plan;
use crate::progress::{Progress, Stage};
use crate::rundir::{run_end, sha256_file, utc_string, ChopMeta, DwellRecord, HardwareMeta, RunDir, RunMeta};
use crate::setup::Setup;
use crate::workspace::check_pose;

/// What to run and where.
#[derive(Debug, Clone)]
pub struct RunRequest {
    pub plan_path: PathBuf,
    pub out: PathBuf,
    pub resume: bool,
    pub spool_correction: bool,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum RunStatus {
    Completed,
    /// Stopped on request after a completed dwell.
    Stopped,
    /// Stopped by a fault; the robot was stopped safely.
    Faulted(String),
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    pub status: RunStatus,
    pub dwells_this_session: usize,
    pub dwells_total: usize,
    pub plan_points: usize,
    pub bus: BusStats,
    pub run_dir: PathBuf,
}

impl RunDir {
    fn sink(&mut self) -> RunEvents<'_> {
        RunEvents { dir: self }
    }
}

/// Events into `events.log` (and to stderr if the log cannot be written).
struct RunEvents<'a> {
    dir: &'a mut RunDir,
}

impl EventSink for RunEvents<'_> {
    fn event(&mut self, t: f64, message: &str) {
        if let Err(e) = self.dir.log(t, message) {
            // Not eprintln!: a closed stderr must not stop the robot mid-run.
            let _ = writeln!(std::io::stderr(), "{} {message} (events.log: {e})", utc_string(t));
        }
    }
}

pub fn hardware_meta(spec: &HardwareSpec) -> HardwareMeta {
    match spec {
        HardwareSpec::Simulator { config, speedup, .. } => {
            HardwareMeta::Simulator { seed: config.seed, faults: config.faults.to_string(), speedup: *speedup }
        }
        HardwareSpec::Serial { stepper_port, emitter_port, speedup } => HardwareMeta::Serial {
            stepper_port: stepper_port.clone(),
            emitter_port: emitter_port.clone(),
            speedup: *speedup,
        },
    }
}

/// A plan with its run directory, ready to execute.
struct Prepared {
    plan: Plan,
    run_dir: RunDir,
    remaining: Vec<usize>,
    outcome: RunOutcome,
}

/// Reads and checks the plan and opens (or resumes) the run directory.
/// `now` is the run's clock at the start: a simulation's virtual start when it was given,
/// so `run.toml` and the first events are stamped on the clock the dwells use.
fn prepare(setup: &Setup, hardware: HardwareMeta, simulated: bool, request: &RunRequest, now: f64) -> Result<Prepared> {
    let plan = read_plan(&request.plan_path)?;
    let plan_sha256 = sha256_file(&request.plan_path)?;
    let kinematics = setup.kinematics().with_spool_correction(request.spool_correction);
    check_plan(&plan, &kinematics, &setup.rig).into_result()?;
    let timing = &setup.rig.timing;
    let chop = ChopMeta { hz: timing.chop_hz, n_flashes: timing.n_flashes, duty: timing.duty };
    let start = now;
    let meta = RunMeta {
        software_version: env!("CARGO_PKG_VERSION").to_string(),
        start_time_unix: start,
        start_time_utc: utc_string(start),
        plan_path: request.plan_path.display().to_string(),
        plan_sha256,
        plan_points: plan.len(),
        geometry: setup.geometry.label(),
        geometry_eyelets: RunMeta::eyelets_of(&setup.geometry),
        hardware,
        chop,
        spool_correction: request.spool_correction,
        rig: setup.rig.clone(),
    };
    let (mut run_dir, completed) = if request.resume && request.out.join("dwells.csv").exists() {
        RunDir::resume(&request.out, &meta, simulated)?
    } else {
        (RunDir::create(&request.out, &meta, simulated)?, BTreeSet::new())
    };
    let remaining: Vec<usize> = (0..plan.len()).filter(|&i| !completed.contains(&plan.points[i].id)).collect();
    let note = if completed.is_empty() {
        format!("run started: {} points from {}", plan.len(), request.plan_path.display())
    } else {
        format!("run resumed: {} of {} dwells already complete", completed.len(), plan.len())
    };
    run_dir.sink().event(now, &note);
    let outcome = RunOutcome {
        status: RunStatus::Completed,
        dwells_this_session: 0,
        dwells_total: completed.len(),
        plan_points: plan.len(),
        bus: BusStats::default(),
        run_dir: request.out.clone(),
    };
    Ok(Prepared { plan, run_dir, remaining, outcome })
}

/// Runs (or resumes) a plan on the given hardware. `stop` asks for a clean stop after
/// the current dwell (Ctrl-C).
pub fn run_plan(
    setup: &Setup,
    spec: &HardwareSpec,
    request: &RunRequest,
    stop: Arc<AtomicBool>,
    progress: &dyn Progress,
) -> Result<RunOutcome> {
    let simulated = matches!(spec, HardwareSpec::Simulator { .. });
    let now = match spec {
        HardwareSpec::Simulator { start: Some(t), .. } => *t,
        _ => crate::clock::unix_now(),
    };
    let mut prepared = prepare(setup, hardware_meta(spec), simulated, request, now)?;
    if prepared.remaining.is_empty() {
        prepared.run_dir.sink().event(now, run_end::NOTHING_LEFT);
        return Ok(prepared.outcome);
    }
    let spec = &resumed_clock(spec, prepared.run_dir.last_time())?;
    let mut executive = match Executive::connect(spec, &setup.geometry, &setup.rig, request.spool_correction) {
        Ok(executive) => executive,
        Err(e) => {
            prepared.run_dir.sink().event(crate::clock::unix_now(), &format!("{} {e}", run_end::FAULT));
            return Err(e);
        }
    };
    execute(&mut executive, setup, prepared, progress, &stop)
}

/// A resumed simulation continues its virtual clock one second after the last logged time
/// (the virtual clock runs ahead of the wall clock, so "now" would go back in time); an
/// explicit `--sim-start` must lie after it.
fn resumed_clock(spec: &HardwareSpec, last_time: Option<f64>) -> Result<HardwareSpec> {
    let (HardwareSpec::Simulator { config, speedup, start }, Some(last)) = (spec, last_time) else {
        return Ok(spec.clone());
    };
    if let Some(start) = start.filter(|&s| s <= last) {
        return Err(Error::Rejected(format!(
            "--sim-start {start} is not after the run's last logged time {last}: leave it out to continue from there"
        )));
    }
    Ok(HardwareSpec::Simulator { config: config.clone(), speedup: *speedup, start: Some(start.unwrap_or(last + 1.0)) })
}

/// Runs a plan on an already connected robot (the console's `r`).
pub fn run_connected(
    executive: &mut Executive,
    setup: &Setup,
    hardware: HardwareMeta,
    request: &RunRequest,
    stop: &AtomicBool,
    progress: &dyn Progress,
) -> Result<RunOutcome> {
    let simulated = executive.simulator().is_some();
    let prepared = prepare(setup, hardware, simulated, request, executive.clock.now())?;
    execute(executive, setup, prepared, progress, stop)
}

fn execute(
    executive: &mut Executive,
    setup: &Setup,
    prepared: Prepared,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<RunOutcome> {
    let Prepared { plan, mut run_dir, remaining, mut outcome } = prepared;
    let stage = progress.stage("dwells", plan.len() as u64);
    stage.advance(outcome.dwells_total as u64);
    let result = drive(executive, &plan, &remaining, &mut run_dir, &mut outcome, stop, stage.as_ref(), setup);
    drop(stage);
    outcome.bus = executive.axes.bus.stats();
    let bus = outcome.bus;
    let summary = format!(
        "bus: {} exchanges, {} retries, {} timeouts, {} late replies, {} unexpected replies, {} garbage bytes",
        bus.exchanges, bus.retries, bus.timeouts, bus.late_replies, bus.unexpected_replies, bus.garbage_bytes
    );
    let t = executive.clock.now();
    match result {
        Ok(()) if outcome.status == RunStatus::Stopped => {
            executive.safe_stop(&mut run_dir.sink());
            run_dir
                .sink()
                .event(t, &format!("{} after {} dwells; {summary}", run_end::STOPPED_ON_REQUEST, outcome.dwells_total));
        }
        Ok(()) => {
            executive.emitters.set(0).ok();
            run_dir.sink().event(t, &format!("{} {} dwells; {summary}", run_end::COMPLETE, outcome.dwells_total));
        }
        Err(Stop::Fault(fault)) => {
            run_dir.sink().event(t, &format!("{} {fault}", run_end::FAULT));
            executive.safe_stop(&mut run_dir.sink());
            run_dir.sink().event(t, &format!("{} {} dwells; {summary}", run_end::STOPPED, outcome.dwells_total));
            outcome.status = RunStatus::Faulted(fault.0);
        }
        Err(Stop::Io(error)) => {
            executive.safe_stop(&mut run_dir.sink());
            return Err(error);
        }
    }
    Ok(outcome)
}

enum Stop {
    Fault(Fault),
    Io(Error),
}

impl From<Fault> for Stop {
    fn from(fault: Fault) -> Self {
        Stop::Fault(fault)
    }
}

#[allow(clippy::too_many_arguments)] // one call site; the pieces are distinct
fn drive(
    executive: &mut Executive,
    plan: &Plan,
    remaining: &[usize],
    run_dir: &mut RunDir,
    outcome: &mut RunOutcome,
    stop: &AtomicBool,
    progress: &dyn Stage,
    setup: &Setup,
) -> std::result::Result<(), Stop> {
    if executive.position().is_none() {
        let park = setup.geometry.default_center();
        let report = executive.home(park, &mut run_dir.sink())?;
        let stops: Vec<String> = report.stop_counts.iter().map(ToString::to_string).collect();
        run_dir.sink().event(executive.clock.now(), &format!("homed: stop counts {}", stops.join(", ")));
    }
    let chop = ChopMeta {
        hz: executive.rig.timing.chop_hz,
        n_flashes: executive.rig.timing.n_flashes,
        duty: executive.rig.timing.duty,
    };
    for &index in remaining {
        if stop.load(Ordering::Relaxed) {
            outcome.status = RunStatus::Stopped;
            return Ok(());
        }
        let point = plan.points[index];
        let check = check_pose(&setup.geometry, &setup.rig, point.position);
        if !check.ok() {
            let reasons: Vec<String> = check.violations().iter().map(ToString::to_string).collect();
            return Err(Fault(format!("point {} refused: {}", point.id, reasons.join("; "))).into());
        }
        let encoders = executive.move_to(point.position, &mut run_dir.sink())?;
        executive.clock.sleep(executive.rig.timing.settle_s);
        let edges = executive.chop(point.sources)?;
        let on_edges: Vec<f64> = edges.iter().filter(|(_, m)| *m != 0).map(|(t, _)| *t).collect();
        let window = (on_edges.first().copied().unwrap_or(edges[0].0), edges.last().map_or(edges[0].0, |e| e.0));
        let dwell = DwellRecord::at_point(&point, point.sources, window, chop, encoders);
        let truth = executive.true_position();
        run_dir.commit_dwell(&dwell, &edges, truth).map_err(Stop::Io)?;
        outcome.dwells_this_session += 1;
        outcome.dwells_total += 1;
        progress.advance(1);
    }
    Ok(())
}

/// Where a run directory's files are, for printing.
pub fn describe_run_dir(path: &Path) -> String {
    ["run.toml", "dwells.csv", "chop_edges.csv", "events.log", "sim_truth.csv"]
        .iter()
        .map(|f| path.join(f))
        .filter(|p| p.exists())
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join("\n")
}
