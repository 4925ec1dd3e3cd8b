//! What each CLI subcommand does, as library functions: load inputs, run the stage,
//! write outputs, and return something printable. The binary only maps arguments here.

use std::path::{Path, PathBuf};

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::accuracy::field::{ErrorField, ErrorSamples};
use crate::accuracy::requirements::{RequirementInputs, Requirements};
use crate::accuracy::{analyse, plots, read_measured, AccuracyReport};
use crate::csvio::{fmt_f64, write_atomically, write_csv};
use crate::error::{Error, Result};
use crate::executive::console::ConsoleSession;
use crate::executive::run_dir::utc_string;
use crate::executive::runner::{self, hardware_meta, RunOutcome, RunRequest};
use crate::executive::{Executive, HardwareSpec, StderrEvents};
use crate::geometry::{Geometry, Point};
use crate::hardware::sim::faults::FaultSpec;
use crate::hardware::sim::SimConfig;
use crate::instrument::channels::ChannelMap;
use crate::instrument::mce::{is_raw_mode, FlatFile};
use crate::instrument::parquet::{read_parquet, write_parquet};
use crate::instrument::runfile::Runfile;
use crate::instrument::{read_mce, summarise, ChannelSummary, FrameTiming, Timestreams};
use crate::kinematics::{segmented_move_time, Kinematics};
use crate::plan::check::{check_plan, CheckReport};
use crate::plan::io::{read_plan, write_plan};
use crate::plan::patterns::{self, GridSpec, TieEvery};
use crate::plan::Plan;
use crate::publish::workspace_plot::plot_workspace;
use crate::rig::Rig;
use crate::workspace::{check_pose, WorkspaceMap};

/// Geometry and rig, loaded once per command.
#[derive(Debug, Clone)]
pub struct Setup {
    pub geometry: Geometry,
    pub rig: Rig,
}

impl Setup {
    /// `geometry` is a preset name (K1, K2, K3, F1, P1, breadboard24, breadboard25) or a CSV path.
    pub fn load(geometry: &str, rig: Option<&Path>) -> Result<Setup> {
        Ok(Setup { geometry: Geometry::load(geometry)?, rig: Rig::load(rig)? })
    }

    pub fn kinematics(&self) -> Kinematics {
        Kinematics::new(&self.geometry, &self.rig)
    }

    fn ok_at(&self, p: Point) -> bool {
        check_pose(&self.geometry, &self.rig, p).ok()
    }
}

/// How big the grid is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Span {
    Given(Point),
    /// As large as the workspace allows around the centre (whole millimetres).
    Max,
}

/// A grid request as the CLI gives it: span with point counts or a pixel size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridRequest {
    pub center: Option<Point>,
    pub span: Option<Span>,
    pub counts: Option<(usize, usize)>,
    pub pixel: Option<Point>,
}

/// A pattern to plan.
#[derive(Debug, Clone, PartialEq)]
pub enum PatternRequest {
    Snake { grid: GridRequest, tie: Option<(Point, TieEvery)> },
    Raster { grid: GridRequest, tie: Option<(Point, TieEvery)> },
    Circle { center: Option<Point>, radius: f64, n: usize },
    Point { at: Point },
    Repeat { a: Point, b: Point, n: usize },
}

/// Largest span (whole mm) of a rectangle centred on `center` whose boundary is entirely
/// reachable and statically feasible.
pub fn max_span(setup: &Setup, center: Point) -> Result<Point> {
    if !setup.ok_at(center) {
        return Err(Error::Rejected(format!(
            "the scan centre ({:.1}, {:.1}) mm is not reachable",
            center.x * 1e3,
            center.y * 1e3
        )));
    }
    let rectangle_ok = |half: Point| {
        let steps = 40;
        (0..=steps).all(|k| {
            let t = -1.0 + 2.0 * k as f64 / steps as f64;
            [
                Point::new(t * half.x, -half.y),
                Point::new(t * half.x, half.y),
                Point::new(-half.x, t * half.y),
                Point::new(half.x, t * half.y),
            ]
            .into_iter()
            .all(|offset| setup.ok_at(center + offset))
        })
    };
    let search = |direction: Point| {
        let (mut lo, mut hi) = (0.0, 2.0);
        for _ in 0..50 {
            let mid = (lo + hi) / 2.0;
            if rectangle_ok(direction * mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    let mut half = Point::new(search(Point::new(1.0, 0.0)), search(Point::new(0.0, 1.0)));
    // Corners may fail even when both axes pass: shrink both until the whole boundary is in.
    while !rectangle_ok(half) && half.norm() > 1e-4 {
        half *= 0.99;
    }
    Ok(Point::new((2.0 * half.x * 1e3).floor() / 1e3, (2.0 * half.y * 1e3).floor() / 1e3))
}

fn resolve_grid(setup: &Setup, request: &GridRequest) -> Result<GridSpec> {
    let center = request.center.unwrap_or_else(|| setup.geometry.default_center());
    let span = match request.span {
        Some(Span::Given(s)) => Some(s),
        Some(Span::Max) => Some(max_span(setup, center)?),
        None => None,
    };
    match (span, request.counts, request.pixel) {
        (Some(span), Some((nx, ny)), None) => Ok(GridSpec { center, span, nx, ny }),
        (Some(span), None, Some(pixel)) => GridSpec::from_pixel(center, span, pixel),
        (None, Some((nx, ny)), Some(pixel)) => Ok(GridSpec::from_pixel_count(center, pixel, nx, ny)),
        _ => Err(Error::Rejected(
            "give the grid as --span with --nx/--ny, --span with --pixel, or --pixel with --nx/--ny".into(),
        )),
    }
}

/// Builds a plan for a pattern (not yet checked).
pub fn build_plan(setup: &Setup, pattern: &PatternRequest, sources: Option<u8>) -> Result<Plan> {
    let sources = sources.unwrap_or_else(|| setup.geometry.default_sources());
    if sources > 7 {
        return Err(Error::Rejected(format!("--sources must be a bitmask 0..7, found {sources}")));
    }
    match pattern {
        PatternRequest::Snake { grid, tie } => patterns::snake(&resolve_grid(setup, grid)?, sources, *tie),
        PatternRequest::Raster { grid, tie } => patterns::raster(&resolve_grid(setup, grid)?, sources, *tie),
        PatternRequest::Circle { center, radius, n } => {
            patterns::circle(center.unwrap_or_else(|| setup.geometry.default_center()), *radius, *n, sources)
        }
        PatternRequest::Point { at } => Ok(patterns::point(*at, sources)),
        PatternRequest::Repeat { a, b, n } => patterns::repeat(*a, *b, *n, sources),
    }
}

/// Plans a pattern, pre-distorts it with a measured error field if given, refuses it if
/// any (commanded) point is not allowed, and writes it to `out`.
pub fn make_plan(
    setup: &Setup,
    pattern: &PatternRequest,
    sources: Option<u8>,
    correction: Option<&Path>,
    out: &Path,
) -> Result<CheckReport> {
    let mut plan = build_plan(setup, pattern, sources)?;
    if let Some(field) = correction {
        plan = ErrorField::fit(&ErrorSamples::read(field)?, 0.0)?.correct(&plan);
    }
    let report = check_plan(&plan, &setup.kinematics(), &setup.rig).into_result()?;
    write_plan(out, &plan)?;
    Ok(report)
}

/// Checks an existing plan file (any hotspot profile or plan).
pub fn check_plan_file(setup: &Setup, plan: &Path, spool_correction: Option<bool>) -> Result<CheckReport> {
    let plan = read_plan(plan)?;
    let kinematics =
        setup.kinematics().with_spool_correction(spool_correction.unwrap_or(setup.rig.drum.spool_correction));
    Ok(check_plan(&plan, &kinematics, &setup.rig))
}

/// Columns of the `hotspot kinematics` table.
/// The demo's simulated run starts at this UNIX time (2026-06-01 00:00 UTC).
const DEMO_START: f64 = 1_780_272_000.0;

pub const KINEMATICS_COLUMNS: [&str; 16] = [
    "point_id", "x_m", "y_m", "l_sw", "l_nw", "l_ne", "l_se", "theta_sw", "theta_nw", "theta_ne", "theta_se",
    "ticks_sw", "ticks_nw", "ticks_ne", "ticks_se", "t_move_s",
];

/// Per-point inverse kinematics of a plan. `t_move_s` is the constant-speed time of the
/// segmented, synchronised move from the previous point (0 for the first).
pub fn kinematics_table(setup: &Setup, plan: &Path, out: &Path, spool_correction: bool) -> Result<usize> {
    let plan = read_plan(plan)?;
    let kinematics = setup.kinematics().with_spool_correction(spool_correction);
    let motion = &setup.rig.motion;
    let mut previous: Option<Point> = None;
    let mut rows = Vec::with_capacity(plan.len());
    for point in &plan.points {
        let pose = kinematics.inverse(point.position);
        let t_move = previous.map_or(0.0, |from| {
            segmented_move_time(
                &kinematics,
                from,
                point.position,
                motion.segment_length_m,
                motion.max_speed_ticks_per_s,
            )
        });
        previous = Some(point.position);
        let mut row = vec![point.id.to_string(), fmt_f64(point.position.x), fmt_f64(point.position.y)];
        row.extend(pose.axes.iter().map(|a| fmt_f64(a.length_m)));
        row.extend(pose.axes.iter().map(|a| fmt_f64(a.theta_rad)));
        row.extend(pose.axes.iter().map(|a| a.ticks.to_string()));
        row.push(fmt_f64(t_move));
        rows.push(row);
    }
    let count = rows.len();
    write_csv(out, &KINEMATICS_COLUMNS, rows)?;
    Ok(count)
}

/// Maps the workspace on a grid: `workspace.csv` and `workspace.png` in `out_dir`.
pub fn workspace_map(setup: &Setup, out_dir: &Path, step_m: f64) -> Result<String> {
    if step_m.is_nan() || step_m < 0.0005 {
        return Err(Error::Rejected(format!("--step must be at least 0.5 mm, found {step_m} m")));
    }
    let map = WorkspaceMap::compute(&setup.geometry, &setup.rig, step_m);
    let csv = out_dir.join("workspace.csv");
    let png = out_dir.join("workspace.png");
    map.write_csv(&csv)?;
    plot_workspace(&png, &setup.geometry, &map)?;
    let (reachable, feasible) = map.coverage();
    Ok(format!(
        "{}: {} x {} cells at {:.1} mm; {:.1}% reachable, {:.1}% reachable and wrench-feasible\nwrote {}\nwrote {}",
        setup.geometry.label(),
        map.xs.len(),
        map.ys.len(),
        step_m * 1e3,
        reachable * 100.0,
        feasible * 100.0,
        csv.display(),
        png.display()
    ))
}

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
        if let Some(k) = self.speedup.filter(|k| !(k.is_finite() && *k > 0.0)) {
            return Err(Error::Rejected(format!("--speedup must be a positive number, found {k}")));
        }
        match (self.sim, &self.stepper_port, &self.emitter_port) {
            (true, None, None) => Ok(HardwareSpec::Simulator {
                config: Box::new(SimConfig {
                    geometry: setup.geometry.clone(),
                    rig: setup.rig.clone(),
                    faults: self.faults,
                    seed: self.seed,
                }),
                speedup: self.speedup,
                start: self.sim_start,
            }),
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
) -> Result<RunOutcome> {
    let spec = hardware.spec(setup)?;
    runner::run_plan(setup, &spec, request, stop)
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

/// A measured run for `accuracy`: plan, measurements and the metrology origin.
#[derive(Debug, Clone)]
pub struct MeasuredRun {
    pub plan: PathBuf,
    pub measured: PathBuf,
    pub origin: [f64; 3],
}

impl MeasuredRun {
    fn analyse(&self) -> Result<(crate::plan::Plan, AccuracyReport)> {
        let plan = read_plan(&self.plan)?;
        let measured = read_measured(&self.measured, self.origin)?;
        let report = analyse(&plan, &measured, &self.measured)?;
        Ok((plan, report))
    }
}

/// `hotspot accuracy`: absolute accuracy and repeatability against requirements, the
/// measured error field for `plan --correction`, figures, and (with `before`) the
/// comparison with an earlier run.
pub fn accuracy(
    run: &MeasuredRun,
    before: Option<&MeasuredRun>,
    inputs: RequirementInputs,
    out: &Path,
) -> Result<String> {
    let (plan, report) = run.analyse()?;
    let requirements = Requirements::derive(inputs);
    let repeat = requirements.repeatability_rounded.min(requirements.repeatability);
    let checks = report.checks(requirements.xy, requirements.z, repeat);
    let header = ["point_id", "x_target_m", "y_target_m", "dx_m", "dy_m", "z_dev_m"];
    write_csv(&out.join("accuracy_points.csv"), &header, report.point_rows())?;
    // The field is robot error at the *commanded* position (what a correction must undo).
    let measured = read_measured(&run.measured, run.origin)?;
    let commanded: std::collections::BTreeMap<u32, Point> =
        plan.points.iter().filter(|p| p.role == crate::plan::Role::Grid).map(|p| (p.id, p.position)).collect();
    let mut samples = ErrorSamples { positions: Vec::new(), errors: Vec::new() };
    for m in &measured {
        if let Some(c) = commanded.get(&m.point_id) {
            samples.positions.push(*c);
            samples.errors.push(Point::new(m.x, m.y) - c);
        }
    }
    samples.write(&out.join("error_field.csv"))?;
    let title = run.plan.file_stem().map_or_else(|| "run".to_string(), |s| s.to_string_lossy().into_owned());
    plots::quiver(&out.join("quiver.png"), &report, &title)?;
    plots::scalar_map(&out.join("error_magnitude.png"), &report, &format!("{title}: |in-plane error|"), "mm", |i| {
        report.points[i].error.norm() * 1e3
    })?;
    plots::scalar_map(&out.join("z_deviation.png"), &report, &format!("{title}: out-of-plane deviation"), "mm", |i| {
        report.points[i].z_dev * 1e3
    })?;
    plots::corner(&out.join("corner.png"), &report, &title)?;
    let mut text = format!(
        "{report}

requirement table:
| metric | value (mm) | requirement (mm) | result |
|---|---|---|---|
"
    );
    for check in &checks {
        text.push_str(&format!(
            "| {} | {:+.2} | {:.2} | {} |
",
            check.metric,
            check.value_m * 1e3,
            check.requirement_m * 1e3,
            if check.pass() { "pass" } else { "FAIL" }
        ));
    }
    if let Some(before) = before {
        let (_, earlier) = before.analyse()?;
        text.push_str(&format!(
            "
before -> after: in-plane RMSE {:.2} -> {:.2} mm ({:.1}x), worst {:.2} -> {:.2} mm
",
            earlier.rmse_xy * 1e3,
            report.rmse_xy * 1e3,
            earlier.rmse_xy / report.rmse_xy.max(1e-12),
            earlier.max_xy * 1e3,
            report.max_xy * 1e3
        ));
    }
    let summary = text.clone();
    write_atomically(&out.join("accuracy.md"), |w| {
        write!(w, "# Positioning accuracy: {title}\n\n```\n{summary}```\n")
    })?;
    text.push_str(&format!("wrote {} (accuracy.md, accuracy_points.csv, error_field.csv, quiver.png, error_magnitude.png, z_deviation.png, corner.png)", out.display()));
    Ok(text)
}

/// `hotspot requirements`.
pub fn requirements(inputs: RequirementInputs) -> String {
    Requirements::derive(inputs).to_string()
}

/// How `inspect` and `convert` should read a timestream file.
#[derive(Debug, Clone, PartialEq)]
pub struct TimestreamSource {
    pub file: PathBuf,
    pub runfile: Option<PathBuf>,
    pub timing: Option<FrameTiming>,
    pub mce: usize,
}

impl TimestreamSource {
    fn is_parquet(&self) -> bool {
        self.file.extension().is_some_and(|e| e == "parquet")
    }

    fn runfile(&self) -> Result<Runfile> {
        let path = self.runfile.clone().unwrap_or_else(|| {
            let mut p = self.file.clone().into_os_string();
            p.push(".run");
            PathBuf::from(p)
        });
        Runfile::read(&path)
    }
}

/// `hotspot inspect`: what a timestream file holds and how healthy it looks.
pub fn inspect(source: &TimestreamSource) -> Result<String> {
    let mut text = String::new();
    let (streams, limits): (Timestreams, Option<Vec<(f64, f64)>>) = if source.is_parquet() {
        text.push_str(&format!("{}: Parquet timestreams\n", source.file.display()));
        (read_parquet(&source.file)?, None)
    } else {
        let runfile = source.runfile()?;
        let file = FlatFile::open(&source.file, &runfile)?;
        let (good, bad) = file.scan();
        let rate = runfile.sample_rate()?;
        let layout = &file.layout;
        text.push_str(&format!(
            "{}: MCE flat file, {} frames ({} good), {} bytes per frame\n  cards {:?}, {} rows x {} columns per card, data modes {:?}\n  sample rate {:.4} Hz (50 MHz / (num_rows {} x row_len {} x data_rate {}))\n",
            source.file.display(),
            file.frame_count(),
            good.len(),
            file.frame_bytes(),
            layout.cards,
            layout.rows,
            layout.cols,
            layout.data_modes,
            rate,
            runfile.require_rb("cc", "num_rows")?,
            runfile.require_rb("cc", "row_len")?,
            runfile.require_rb("cc", "data_rate")?,
        ));
        if bad.is_clean() {
            text.push_str("  bad frames: none\n");
        } else {
            text.push_str(&format!(
                "  bad frames: {} checksum failures at {:?}; {} counter gaps ({} frames dropped) at {:?}; truncated tail {} bytes\n",
                bad.checksum.len(),
                bad.checksum,
                bad.counter_gaps.len(),
                bad.dropped(),
                bad.counter_gaps.iter().map(|g| g.0).collect::<Vec<_>>(),
                bad.truncated_tail_bytes
            ));
        }
        if layout.data_modes.iter().any(|&m| is_raw_mode(m)) {
            return Ok(text + "  raw 50 MHz data: no detector timestreams to summarise");
        }
        let limits = (0..layout.channel_count()).map(|j| file.full_scale(j)).collect();
        let timing = source.timing.clone().unwrap_or(FrameTiming::Ctime);
        let timing = if matches!(timing, FrameTiming::Ctime) && runfile.frameacq::<f64>("CTIME").is_none() {
            FrameTiming::Start(0.0)
        } else {
            timing
        };
        (read_mce(&source.file, &runfile, &timing, source.mce)?.timestreams, Some(limits))
    };
    let span = streams.times.last().zip(streams.times.first()).map_or(0.0, |(b, a)| b - a);
    text.push_str(&format!(
        "  {} channels, {} samples, {:.3} s from {} to {}\n",
        streams.channels.len(),
        streams.samples(),
        span,
        streams.times.first().map_or_else(String::new, |t| utc_string(*t)),
        streams.times.last().map_or_else(String::new, |t| utc_string(*t)),
    ));
    let summary = summarise(&streams, |j| limits.as_ref().map(|l| l[j]));
    let flat = summary.iter().filter(|c| c.flat).count();
    let railed = summary.iter().filter(|c| c.railed_fraction > 0.01).count();
    let nan = summary.iter().filter(|c| c.nan > 0).count();
    let mut rms: Vec<f64> = summary.iter().filter(|c| !c.flat).map(|c| c.rms).collect();
    rms.sort_by(f64::total_cmp);
    let median = rms.get(rms.len() / 2).copied().unwrap_or(0.0);
    text.push_str(&format!(
        "  channel health: {flat} flat, {railed} railed (>1 % of samples at full scale), {nan} with NaN; median RMS {median:.4}"
    ));
    let mut noisiest: Vec<&ChannelSummary> = summary.iter().collect();
    noisiest.sort_by(|a, b| b.rms.total_cmp(&a.rms));
    for c in noisiest.iter().take(3) {
        text.push_str(&format!("\n    noisiest: {} RMS {:.4}", c.channel, c.rms));
    }
    Ok(text)
}

/// `hotspot convert`: an MCE flat file to the wide Parquet contract, optionally keeping
/// only (and checking) the channels of a channel map.
pub fn convert(source: &TimestreamSource, channels: Option<&Path>, out: &Path) -> Result<String> {
    let runfile = source.runfile()?;
    let timing = source.timing.clone().unwrap_or(FrameTiming::Ctime);
    let decoded = read_mce(&source.file, &runfile, &timing, source.mce)?;
    let mut streams = decoded.timestreams;
    if let Some(map_path) = channels {
        let map = ChannelMap::read(map_path)?;
        let wanted: Vec<&str> =
            map.channels.iter().filter(|c| c.mce as usize == source.mce).map(|c| c.channel.as_str()).collect();
        let subset =
            ChannelMap { channels: map.channels.iter().filter(|c| c.mce as usize == source.mce).cloned().collect() };
        subset.check_against(&streams.channels, map_path, &source.file)?;
        let indices: Vec<usize> =
            wanted.iter().map(|w| streams.channels.iter().position(|c| c == w).expect("checked")).collect();
        streams = Timestreams {
            times: streams.times,
            channels: wanted.iter().map(|w| w.to_string()).collect(),
            data: streams.data.select(ndarray::Axis(1), &indices),
        };
    }
    write_parquet(out, &streams)?;
    Ok(format!(
        "wrote {}: {} samples x {} channels ({} bad frames left out)",
        out.display(),
        streams.samples(),
        streams.channels.len(),
        decoded.bad.checksum.len() + usize::from(decoded.bad.truncated_tail_bytes > 0)
    ))
}

/// `hotspot channels`: the full TIME channel map from the one-MCE layout.
pub fn channel_map(layout: &Path, out: &Path) -> Result<String> {
    let map = ChannelMap::time_from_layout(layout)?;
    map.write(out)?;
    Ok(format!("wrote {}: {} channels (2 MCEs = 2 polarisations)", out.display(), map.channels.len()))
}

/// `hotspot fit`: fits every map, compares with predictions, writes `fits.csv`; returns
/// a one-screen summary.
pub fn fit(maps: &Path, predicted: Option<&Path>, snr_min: f64, out: &Path) -> Result<String> {
    let (results, summary) = crate::beam::results::fit_maps(maps, predicted, out, snr_min)?;
    Ok(fit_summary(&results, summary.as_ref(), predicted.is_some(), &out.join("fits.csv")))
}

/// `hotspot report`: fits, FITS and PNG maps, the panel, and report.md/report.html for a
/// reduction directory.
pub fn report(reduced: &Path, run: Option<&Path>, predicted: Option<&Path>) -> Result<String> {
    use crate::publish::maps::{plot_map, plot_panel, read_map_images, write_map_fits};
    // Keep the prediction with the reduction, so later `publish`/`report` runs see it too.
    // It is copied only once it has been read and fitted, so a bad file leaves nothing behind.
    let kept = reduced.join("predicted_beams.csv");
    let given = predicted.filter(|p| *p != kept);
    let source = given.map(Path::to_path_buf).or_else(|| kept.exists().then(|| kept.clone()));
    let (results, summary) =
        crate::beam::results::fit_maps(&reduced.join("maps.parquet"), source.as_deref(), reduced, 5.0)?;
    if let Some(p) = given {
        std::fs::copy(p, &kept).map_err(|e| Error::writing(&kept, e))?;
    }
    let context = crate::publish::report::ReportContext::gather(run, reduced);
    let mirror = if context.mirror.is_empty() { "mirror".to_string() } else { context.mirror.clone() };
    let maps_dir = reduced.join("maps");
    std::fs::create_dir_all(&maps_dir).map_err(|e| Error::writing(&maps_dir, e))?;
    let images = read_map_images(&reduced.join("maps.parquet"))?;
    let run_id = Path::new(&context.run_dir)
        .file_name()
        .map_or_else(|| context.run_dir.clone(), |n| n.to_string_lossy().into_owned());
    for image in &images {
        let result = results.iter().find(|r| r.feed == image.feed && r.pol == image.pol);
        write_map_fits(&maps_dir, image, &mirror, &run_id, result)?;
        plot_map(&maps_dir.join(format!("feed{:02}_pol{}.png", image.feed, image.pol)), image, result, &mirror)?;
    }
    plot_panel(&maps_dir.join("panel.png"), &images, &results, &mirror)?;
    crate::publish::report::write_report(reduced, &context, &results, summary.as_ref())?;
    let mut text = fit_summary(&results, summary.as_ref(), source.is_some(), &reduced.join("fits.csv"));
    for sentence in crate::publish::report::diagnose(summary.as_ref(), &results) {
        text.push_str(&format!("\n{sentence}"));
    }
    text.push_str(&format!(
        "\nwrote {} FITS and PNG maps in {}, panel.png, {}, {}",
        images.len(),
        maps_dir.display(),
        reduced.join("report.md").display(),
        reduced.join("report.html").display()
    ));
    Ok(text)
}

/// `hotspot publish`: the reduction (and its run) as a Rerun recording.
pub fn publish(reduced: &Path, run: Option<&Path>, target: &crate::publish::rerun_log::RerunTarget) -> Result<String> {
    use crate::publish::rerun_log::{publish as publish_rerun, PublishInputs};
    let predicted = reduced.join("predicted_beams.csv");
    let predicted = predicted.exists().then_some(predicted);
    let results = crate::beam::results::fit_file(&reduced.join("maps.parquet"), predicted.as_deref(), 5.0)?;
    let maps = crate::publish::maps::read_map_images(&reduced.join("maps.parquet"))?;
    let provenance: serde_json::Value = std::fs::read_to_string(reduced.join("provenance.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let inputs: Vec<PathBuf> = provenance["inputs"]
        .as_array()
        .map(|a| a.iter().filter_map(|i| i["path"].as_str().map(PathBuf::from)).collect())
        .unwrap_or_default();
    let run = run
        .map(Path::to_path_buf)
        .or_else(|| inputs.iter().find(|p| p.ends_with("dwells.csv")).and_then(|p| p.parent().map(Path::to_path_buf)));
    let timestream_files: Vec<PathBuf> =
        inputs.iter().filter(|p| p.extension().is_some_and(|e| e == "parquet" || e == "dat")).cloned().collect();
    let channel_map = inputs.iter().find(|p| {
        p.extension().is_some_and(|e| e == "csv") && !p.ends_with("dwells.csv") && !p.ends_with("chop_edges.csv")
    });
    let mut series = Vec::new();
    if let (false, Some(map_path)) = (timestream_files.is_empty(), channel_map) {
        let map = ChannelMap::read(map_path)?;
        let set = crate::instrument::stream::StreamSet::open(&timestream_files, None)?;
        // One channel of each of the first two feeds with converged fits.
        let feeds: Vec<u32> = results
            .iter()
            .filter(|r| r.fit.status == crate::beam::fit::FitStatus::Converged)
            .map(|r| r.feed)
            .take(2)
            .collect();
        for feed in feeds {
            let column = map
                .channels
                .iter()
                .filter(|c| c.feed == feed)
                .find_map(|c| set.channels.iter().position(|n| n == &c.channel));
            if let Some(j) = column {
                let step = (set.frames() / 100_000).max(1);
                let times: Vec<f64> = set.times.iter().step_by(step).copied().collect();
                let values: Vec<f32> = set.read(0..set.frames(), &[j])?.iter().step_by(step).copied().collect();
                series.push((feed, set.channels[j].clone(), times, values));
            }
        }
    }
    publish_rerun(
        &PublishInputs { reduced, run: run.as_deref(), maps: &maps, results: &results, timestreams: &series },
        target,
    )
}

/// The one-screen table of fits (and comparison, when predicted).
fn fit_summary(
    results: &[crate::beam::results::FeedResult],
    summary: Option<&crate::beam::results::MirrorSummary>,
    predicted: bool,
    fits_csv: &Path,
) -> String {
    let mut text = format!("fitted {} maps -> {}\n", results.len(), fits_csv.display());
    text.push_str("feed pol status        x0 (mm)  y0 (mm)  FWHM maj x min (mm)  theta (deg)");
    if predicted {
        text.push_str("  dx (mm)  dy (mm)  ratio maj/min");
    }
    for r in results {
        let f = &r.fit;
        text.push_str(&format!(
            "\n{:>4} {:>3} {:<12} {:>8.2} {:>8.2}  {:>7.2} x {:>7.2}  {:>8.1}",
            r.feed,
            r.pol,
            f.status.to_string(),
            f.beam.center.x * 1e3,
            f.beam.center.y * 1e3,
            f.beam.fwhm_major * 1e3,
            f.beam.fwhm_minor * 1e3,
            f.beam.theta.to_degrees()
        ));
        if let Some(c) = r.comparison() {
            text.push_str(&format!(
                "  {:>+7.2}  {:>+7.2}  {:.3}/{:.3}",
                c.offset.x * 1e3,
                c.offset.y * 1e3,
                c.fwhm_major_ratio,
                c.fwhm_minor_ratio
            ));
        }
    }
    if let Some(s) = summary {
        text.push_str(&format!(
            "\nmirror: mean offset ({:+.2}, {:+.2}) mm, spread ({:.2}, {:.2}) mm over {} beams; mean FWHM ratio {:.3} (spread {:.3})",
            s.mean_offset.x * 1e3,
            s.mean_offset.y * 1e3,
            s.offset_spread.x * 1e3,
            s.offset_spread.y * 1e3,
            s.beams,
            s.mean_fwhm_ratio,
            s.fwhm_ratio_spread
        ));
    }
    text
}

/// `reduce` as the CLI runs it: the reduction, then fits/maps/report, then `beammap.rrd`.
pub fn reduce_report_publish(
    inputs: &crate::reduce::ReduceInputs,
    config: &crate::reduce::ReduceConfig,
    predicted: Option<&Path>,
) -> Result<String> {
    let outcome = crate::reduce::reduce(inputs, config)?;
    let fits = report(&inputs.out, Some(&inputs.run), predicted)?;
    let rrd = inputs.out.join("beammap.rrd");
    let published = publish(&inputs.out, Some(&inputs.run), &crate::publish::rerun_log::RerunTarget::Save(rrd))?;
    Ok(format!(
        "reduced {} dwells ({} flagged) with {} channels ({:?} flagged) in {} blocks; clock offset {:+.4} s{}; tie-point gain scatter {}; {} maps\nwrote {}/lockin.parquet, maps.parquet, qa.csv, phases.csv, provenance.json\n{fits}\n{published}",
        outcome.dwells,
        outcome.dwells_flagged,
        outcome.channels_used,
        outcome.channels_flagged,
        outcome.blocks,
        outcome.clock_offset,
        outcome.clock_offset_interval.map_or_else(String::new, |(low, high)| format!(
            " (68 % interval {:+.1} .. {:+.1} ms about it)",
            (low - outcome.clock_offset) * 1e3,
            (high - outcome.clock_offset) * 1e3
        )),
        outcome.tie_scatter.map_or_else(|| "n/a".to_string(), |s| format!("{:.2} %", s * 100.0)),
        outcome.maps,
        inputs.out.display()
    ))
}

/// The demo's 16 predicted beams on K1: along x across the mapped area, alternating ±8 mm
/// in y, FWHM growing from 60 mm with a slight ellipticity.
fn demo_beams(scale: f64, shift: Point) -> String {
    let mut text = String::from("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n");
    for feed in 0..16u32 {
        let x = 0.14 + f64::from(feed) * 0.0213 + shift.x;
        let y = 0.23 + if feed % 2 == 0 { 0.008 } else { -0.008 } + shift.y;
        let (major, minor) = ((0.060 + 0.002 * f64::from(feed)) * scale, 0.050 * scale);
        text.push_str(&format!("{feed},*,{x},{y},{major},{minor},0.2\n"));
    }
    text
}

/// The main job on embedded defaults: K1, a 25 × 25 snaking plan with tie points, a
/// simulated run on the virtual clock, synthetic TIME data whose beams are 8 % smaller
/// and shifted (+2.0, −1.5) mm from the predicted set, then reduction, fits, maps,
/// report and `beammap.rrd`.
pub fn demo(out_dir: &Path, full: bool) -> Result<String> {
    let started = std::time::Instant::now();
    let setup = Setup::load("K1", None)?;
    let center = setup.geometry.default_center();
    let grid = GridRequest { center: Some(center), span: Some(Span::Max), counts: Some((25, 25)), pixel: None };
    let pattern = PatternRequest::Snake { grid, tie: Some((center, TieEvery::Row)) };
    std::fs::create_dir_all(out_dir).map_err(|e| Error::writing(out_dir, e))?;
    let plan_path = out_dir.join("plan_K1_snake_25x25_tie.csv");
    let check = make_plan(&setup, &pattern, None, None, &plan_path)?;
    let check_text = check.to_string();
    write_atomically(&out_dir.join("plan_check.txt"), |out| writeln!(out, "{check_text}"))?;
    workspace_map(&setup, out_dir, 0.0025)?;

    let run_dir = out_dir.join("run");
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir).map_err(|e| Error::writing(&run_dir, e))?;
    }
    let hardware = HardwareChoice {
        sim: true,
        stepper_port: None,
        emitter_port: None,
        speedup: None,
        faults: FaultSpec::default(),
        seed: 1,
        // A fixed start makes the demo reproducible: chop phases against detector frames
        // follow the clock, so a run started "now" differs from the last one.
        sim_start: Some(DEMO_START),
    };
    let request = RunRequest {
        plan_path: plan_path.clone(),
        out: run_dir.clone(),
        resume: false,
        spool_correction: true,
        progress: true,
    };
    let outcome = run(&setup, &hardware, &request, Arc::new(AtomicBool::new(false)))?;

    let predicted = out_dir.join("predicted_beams.csv");
    write_atomically(&predicted, |w| w.write_all(demo_beams(1.0, Point::zeros()).as_bytes()))?;
    let truth = out_dir.join("true_beams.csv");
    write_atomically(&truth, |w| w.write_all(demo_beams(0.92, Point::new(0.002, -0.0015)).as_bytes()))?;
    let synth_dir = out_dir.join("timestreams");
    let config = crate::instrument::synth::SynthConfig {
        specs: if full { (0..60).collect() } else { vec![5, 20, 35, 50] },
        snr: 3.0,
        tau: 0.01,
        drift: 0.05,
        spikes: 1e-5,
        dropped_frames: 20,
        dead: 2,
        clock_offset: 0.25,
        format: if full {
            crate::instrument::synth::SynthFormat::Mce
        } else {
            crate::instrument::synth::SynthFormat::Parquet
        },
        seed: 1,
        ..Default::default()
    };
    let synthesis = crate::instrument::synth::synthesize(&run_dir, &truth, &synth_dir, &config)?;
    let timestreams = if full {
        vec![synth_dir.join("mce0.dat"), synth_dir.join("mce1.dat")]
    } else {
        vec![synth_dir.join("timestreams.parquet")]
    };
    let inputs = crate::reduce::ReduceInputs {
        timestreams,
        runfile: None,
        channels: synth_dir.join("channels.csv"),
        run: run_dir.clone(),
        out: out_dir.join("reduced"),
    };
    let reduction = reduce_report_publish(
        &inputs,
        &crate::reduce::ReduceConfig { progress: true, ..Default::default() },
        Some(&predicted),
    )?;
    Ok(format!(
        "hotspot demo: K1, embedded defaults ({:.0} s)\n\nplan: {} ({} points; {})\nrun: {} ({} dwells, simulated)\ntimestreams: {synthesis}\n\n{reduction}\n\nopen: pip install rerun-sdk==0.36.3 && rerun {}\nreport: {}",
        started.elapsed().as_secs_f64(),
        plan_path.display(),
        check.points,
        check_text.lines().find(|l| l.starts_with("estimated duration")).unwrap_or(""),
        run_dir.display(),
        outcome.dwells_total,
        out_dir.join("reduced/beammap.rrd").display(),
        out_dir.join("reduced/report.html").display()
    ))
}

/// `hotspot batch JOB.toml`.
pub fn batch(job: &Path) -> Result<String> {
    crate::batch::run_batch(job)
}
