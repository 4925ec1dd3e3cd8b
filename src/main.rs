//! The `hotspot` command line: argument types (in `cli/`) and dispatch only; the work is in
//! `hotspot::commands`.
//! Exit codes: 0 ok, 1 runtime failure, 2 invalid input or usage.

use std::path::PathBuf;
use std::process::ExitCode;

/// `println!`/`eprintln!` for the binary: a closed pipe is not a panic (`cli::output`).
macro_rules! println {
    ($($arg:tt)*) => { $crate::cli::output::out_line(format_args!($($arg)*)) };
}
macro_rules! eprintln {
    ($($arg:tt)*) => { $crate::cli::output::err_line(format_args!($($arg)*)) };
}

mod cli;

use clap::{Parser, Subcommand};
use cli::data_args::{parse_triple, PhotoCommand, ReduceArgs, RequirementArgs, SourceArgs, SynthArgs};
use cli::plan_args::{GridPlanArgs, PlanCommand, SetupArgs};
use cli::progress::TerminalProgress;
use cli::robot_args::{HardwareArgs, ImportCommand, SimCommand};
use hotspot::commands::accuracy::MeasuredRun;
use hotspot::commands::{self, beams, demo, plan, robot, timestreams};
use hotspot::executive::runner::{describe_run_dir, RunRequest, RunStatus};
use hotspot::hardware::sim::serve::serve;
use hotspot::hardware::sim::SimConfig;
use hotspot::instrument::synth::synthesize_with;
use hotspot::plan::request::PatternRequest;
use hotspot::publish::rerun_log::RerunTarget;
use hotspot::reduce::products::ReductionPaths;
use hotspot::setup::Setup;

/// Exit code of a run stopped by Ctrl-C after a completed dwell (resumable).
const EXIT_STOPPED: u8 = 130;

#[derive(Parser)]
#[command(
    name = "hotspot",
    version,
    about = "Plan, run and reduce beam maps with the hotspot cable-driven mirror mapper"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job on embedded defaults (today: plan and check the default K1 scan).
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// All 1920 detectors as MCE flat files (default: 128 channels as Parquet).
        #[arg(long)]
        full: bool,
    },
    /// Run a list of reductions from a TOML job file, skipping up-to-date ones.
    Batch {
        /// Job file with [[job]] tables (name, timestreams, channels, run, out, predicted, specs, pols).
        job: PathBuf,
    },
    /// Plan scans, or check an existing plan or hotspot profile.
    Plan {
        #[command(subcommand)]
        pattern: PlanCommand,
    },
    /// Map the reachable and wrench-feasible region of a frame (CSV + PNG).
    Workspace {
        #[command(flatten)]
        setup: SetupArgs,
        /// Grid step (m).
        #[arg(long, default_value_t = 0.0025)]
        step: f64,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a plan on the robot or the simulator, writing a run directory.
    Run {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long)]
        plan: PathBuf,
        #[command(flatten)]
        hardware: HardwareArgs,
        /// Run directory.
        #[arg(long)]
        out: PathBuf,
        /// Continue after the last completed dwell of --out (same plan required).
        #[arg(long)]
        resume: bool,
        #[arg(long)]
        no_spool_correction: bool,
    },
    /// Home the axes and park the raft at the centre.
    Home {
        #[command(flatten)]
        setup: SetupArgs,
        #[command(flatten)]
        hardware: HardwareArgs,
    },
    /// Interactive console (a letter + Enter; scriptable from stdin).
    Console {
        #[command(flatten)]
        setup: SetupArgs,
        #[command(flatten)]
        hardware: HardwareArgs,
        /// Plan to run with `r` (or select one with `s PATH`).
        #[arg(long)]
        plan: Option<PathBuf>,
        /// Directory for the console's runs (run001, run002, ...).
        #[arg(long)]
        out: PathBuf,
    },
    /// The simulated robot.
    Sim {
        #[command(subcommand)]
        command: SimCommand,
    },
    /// Photogrammetry of the raft: the printable calibration board and targets, camera
    /// calibration, and raft positions from photographs.
    Photo {
        #[command(subcommand)]
        command: PhotoCommand,
    },
    /// Import another executive's logs as a run directory.
    Import {
        #[command(subcommand)]
        command: ImportCommand,
    },
    /// Positioning accuracy and repeatability of a measured run, and its error field.
    Accuracy {
        /// The plan that was run.
        #[arg(long)]
        plan: PathBuf,
        /// Measured positions `point_id,x_m,y_m,z_m` (or a simulator's sim_truth.csv).
        #[arg(long)]
        measured: PathBuf,
        /// Measured position X,Y,Z of the mapper-frame origin, subtracted from every point.
        #[arg(long, value_parser = parse_triple)]
        origin_measured: Option<[f64; 3]>,
        /// An earlier run to compare with (e.g. before a correction): its plan ...
        #[arg(long, requires = "before_measured")]
        before_plan: Option<PathBuf>,
        /// ... and its measurements.
        #[arg(long, requires = "before_plan")]
        before_measured: Option<PathBuf>,
        #[command(flatten)]
        requirements: RequirementArgs,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Print accuracy.json (statistics, requirement checks) instead of the tables.
        #[arg(long)]
        json: bool,
    },
    /// What a timestream file (MCE flat file or Parquet) holds, and channel health.
    Inspect {
        #[command(flatten)]
        source: SourceArgs,
    },
    /// Convert an MCE flat file to wide Parquet (`t` + one f32 column per channel).
    Convert {
        #[command(flatten)]
        source: SourceArgs,
        /// Keep (and require) only the channels of this map.
        #[arg(long)]
        channels: Option<PathBuf>,
        /// Parquet file to write.
        #[arg(long)]
        to: PathBuf,
    },
    /// Reduce timestreams and a run directory to beam maps.
    Reduce(Box<ReduceArgs>),
    /// Fit elliptical Gaussians to every map of maps.parquet and compare with predictions.
    Fit {
        /// maps.parquet written by `reduce`.
        #[arg(long)]
        maps: PathBuf,
        /// Predicted beams: `feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad`, or gridded
        /// intensity `feed,pol,x_m,y_m,intensity` (fitted like the measurement).
        #[arg(long)]
        predicted: Option<PathBuf>,
        /// Peak SNR below which a map has no detection.
        #[arg(long, default_value_t = 5.0)]
        snr_min: f64,
        #[arg(long)]
        out: PathBuf,
        /// Print the fits as a summary.json document instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Publish a reduction to Rerun (default: DIR/beammap.rrd).
    Publish {
        #[arg(long)]
        reduced: PathBuf,
        #[arg(long)]
        run: Option<PathBuf>,
        /// Open a Rerun viewer (needs `rerun` on PATH: `pip install rerun-sdk==0.36.3`).
        #[arg(long)]
        spawn: bool,
        /// Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
        #[arg(long, conflicts_with = "spawn")]
        connect: Option<String>,
        /// Channels whose timestreams to record, e.g. m0r03c05,m1r03c05 (default: one
        /// channel of each feed with a converged fit; at most 64; repeats are recorded once).
        #[arg(long = "channels-to-log", visible_alias = "channels", value_delimiter = ',')]
        channels: Vec<String>,
    },
    /// Fits, FITS/PNG maps and the alignment report of a reduction directory.
    Report {
        /// Directory written by `reduce`.
        #[arg(long)]
        reduced: PathBuf,
        /// Run directory (default: the one recorded in provenance.json).
        #[arg(long)]
        run: Option<PathBuf>,
        #[arg(long)]
        predicted: Option<PathBuf>,
    },
    /// What to move, and by how much: reductions' fitted beams solved against an alignment
    /// model (MODEL.toml: [solve] dof = [...], one [[beam]] per feed/pol with its ZBF and
    /// surface) for the source plane's and the mapper frame's misalignments.
    Align {
        /// A reduction directory (its fits.csv); repeat to solve several together.
        #[arg(long, required = true)]
        reduced: Vec<PathBuf>,
        /// The alignment model TOML.
        #[arg(long)]
        model: PathBuf,
        /// Where alignment.json, alignment.md and alignment.png go.
        #[arg(long)]
        out: PathBuf,
    },
    /// Predicted beam on a mirror: a Zemax POP field (ZBF) propagated by Rayleigh-Sommerfeld
    /// summation onto the surface in a TOML file, as gridded intensity (feed,pol,x_m,y_m,intensity).
    Predict {
        /// Zemax beam file (format version 0 or 1); repeat for several frequencies, each file
        /// at the wavelength in its header.
        #[arg(long, required = true)]
        source: Vec<PathBuf>,
        /// Frequencies (GHz, e.g. 186,220,255,290,324) to propagate one --source's aperture
        /// field at, its wavelength set to c/ν (the beam scales with wavelength).
        #[arg(long, value_delimiter = ',')]
        freqs: Vec<f64>,
        /// Surface TOML: [source] and [target] placements, target grid and sag, [output] feed/pol/mirror frame.
        #[arg(long)]
        surface: PathBuf,
        /// Output CSV (predicted_grid.csv).
        #[arg(long)]
        out: PathBuf,
        /// Also write the intensity with its half-intensity contour as OUT.png.
        #[arg(long)]
        png: bool,
    },
    /// Synthetic TIME timestreams for a run directory from known beams.
    Synth(Box<SynthArgs>),
    /// Build the full TIME channel map from the one-MCE layout file.
    Channels {
        /// Layout `mux_col,mux_row,feed,spec,...` (e.g. time_channel_map_pol0.csv).
        #[arg(long)]
        layout: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's positioning and visibility requirements, as a calculator.
    Requirements {
        #[command(flatten)]
        requirements: RequirementArgs,
    },
    /// The robot's geometry (eyelets, cable lengths at encoder zero, drum radius) fitted to
    /// raft positions measured at a plan's poses; cross-validated beside the thin-plate
    /// spline; writes OUT/geometry.csv, OUT/rig.toml, calibration.json and calibration.md.
    CalibrateGeometry {
        /// The plan that was run (its positions were commanded with --geometry/--rig).
        #[arg(long)]
        plan: PathBuf,
        /// Measured positions `point_id,x_m,y_m,z_m` (photo measure, any metrology, or sim_truth.csv).
        #[arg(long)]
        measured: PathBuf,
        /// The run directory: its recorded encoder counts replace the ones recomputed from the plan.
        #[arg(long)]
        run: Option<PathBuf>,
        #[command(flatten)]
        setup: SetupArgs,
        /// σ of one measured coordinate (mm); default: estimated from the residuals.
        #[arg(long)]
        sigma_mm: Option<f64>,
        /// Cross-validation folds (every k-th pose held back in turn); 0 for none.
        #[arg(long, default_value_t = 4)]
        folds: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Per-point cable lengths, drum angles and encoder targets of a plan.
    Kinematics {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long)]
        plan: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Command uncorrected drum angles (ignore the axial cable exit of the helix).
        #[arg(long)]
        no_spool_correction: bool,
    },
}

use cli::stop_flag;

fn run(cli: Cli) -> hotspot::Result<ExitCode> {
    match cli.command {
        Command::Run { setup, plan, hardware, out, resume, no_spool_correction } => {
            let setup = hardware.setup(&setup)?;
            let request = RunRequest {
                plan_path: plan,
                out,
                resume,
                spool_correction: !no_spool_correction && setup.rig.drum.spool_correction,
            };
            let outcome = robot::run(&setup, &hardware.choice(), &request, stop_flag(), &TerminalProgress)?;
            println!("{}", describe_run_dir(&outcome.run_dir));
            let done = format!("{} of {} dwells", outcome.dwells_total, outcome.plan_points);
            let retries = format!("{} retries, {} timeouts", outcome.bus.retries, outcome.bus.timeouts);
            return Ok(match outcome.status {
                RunStatus::Completed => {
                    println!("run complete: {done} ({retries})");
                    ExitCode::SUCCESS
                }
                RunStatus::Stopped => {
                    println!("stopped on request: {done}; --resume continues");
                    ExitCode::from(EXIT_STOPPED)
                }
                RunStatus::Faulted(reason) => {
                    eprintln!("error: run stopped by a fault after {done}: {reason}");
                    eprintln!("all axes terminated, emitters off; see events.log; --resume continues");
                    ExitCode::from(1)
                }
            });
        }
        Command::Accuracy {
            plan,
            measured,
            origin_measured,
            before_plan,
            before_measured,
            requirements,
            out,
            json,
        } => {
            let origin = origin_measured.unwrap_or([0.0; 3]);
            let run = MeasuredRun { plan, measured, origin };
            let before =
                before_plan.zip(before_measured).map(|(plan, measured)| MeasuredRun { plan, measured, origin });
            let text = commands::accuracy::accuracy(&run, before.as_ref(), requirements.inputs(), &out)?;
            if json {
                let path = out.join(commands::accuracy::ACCURACY_JSON);
                println!("{}", std::fs::read_to_string(&path).map_err(|e| hotspot::Error::reading(&path, e))?);
            } else {
                println!("{text}");
            }
        }
        Command::Inspect { source } => println!("{}", timestreams::inspect(&source.source()?)?),
        Command::Convert { source, channels, to } => {
            println!("{}", timestreams::convert(&source.source()?, channels.as_deref(), &to)?)
        }
        Command::Reduce(args) => println!("{}", args.run()?),
        Command::Publish { reduced, run, spawn, connect, channels } => {
            let target = match (spawn, connect) {
                (true, _) => RerunTarget::Spawn,
                (false, Some(address)) => RerunTarget::Connect(address),
                (false, None) => RerunTarget::Save(ReductionPaths::new(&reduced).recording()),
            };
            println!("{}", beams::publish(&reduced, run.as_deref(), &target, &channels)?);
        }
        Command::Report { reduced, run, predicted } => {
            println!("{}", beams::report(&reduced, run.as_deref(), predicted.as_deref(), &TerminalProgress)?)
        }
        Command::Fit { maps, predicted, snr_min, out, json } => {
            println!("{}", beams::fit(&maps, predicted.as_deref(), snr_min, &out, json)?)
        }
        Command::Align { reduced, model, out } => println!("{}", beams::align(&reduced, &model, &out)?),
        Command::Predict { source, freqs, surface, out, png } => {
            println!("{}", beams::predict(&source, &freqs, &surface, &out, png, &TerminalProgress)?)
        }
        Command::Synth(args) => {
            println!("{}", synthesize_with(&args.run, &args.beams, &args.out, &args.config(), &TerminalProgress)?)
        }
        Command::Channels { layout, out } => println!("{}", timestreams::channel_map(&layout, &out)?),
        Command::Requirements { requirements } => {
            println!("{}", commands::accuracy::requirements(requirements.inputs()))
        }
        Command::Home { setup, hardware } => {
            let setup = hardware.setup(&setup)?;
            println!("{}", robot::home(&setup, &hardware.choice())?);
        }
        Command::Console { setup, hardware, plan, out } => {
            let setup = hardware.setup(&setup)?;
            robot::console(&setup, &hardware.choice(), plan, out, &stop_flag())?;
        }
        Command::Photo { command: PhotoCommand::Board { board, dpi, out } } => {
            println!("{}", commands::photo::board(board.as_deref(), dpi, &out)?)
        }
        Command::Photo { command: PhotoCommand::Detect { images, board, camera, overlays, out } } => {
            println!(
                "{}",
                commands::photo::detect(
                    &images,
                    board.as_deref(),
                    camera.as_deref(),
                    overlays,
                    &out,
                    &TerminalProgress
                )?
            )
        }
        Command::Photo { command: PhotoCommand::Calibrate { images, board, out } } => {
            println!("{}", commands::photo::calibrate(&images, board.as_deref(), &out, &TerminalProgress)?)
        }
        Command::Photo {
            command: PhotoCommand::Measure { images, camera, plan, run, camera_utc_offset, board, out, overlays },
        } => {
            let matching = match &run {
                Some(dir) => commands::photo::Matching::Run { dir, utc_offset_hours: camera_utc_offset },
                None => commands::photo::Matching::Order,
            };
            let request = commands::photo::MeasureRequest {
                images: &images,
                camera: &camera,
                plan: &plan,
                matching,
                board: board.as_deref(),
                out: &out,
                overlays,
            };
            println!("{}", commands::photo::measure(request, &TerminalProgress)?)
        }
        Command::Import { command: ImportCommand::HotspotLog { log, profile, setup, out } } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            println!("{}", robot::import_hotspot_log(&setup, &log, &profile, &out)?);
        }
        Command::Sim { command: SimCommand::Serve { setup, speedup, sim_faults, seed, truth } } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            let config =
                SimConfig { geometry: setup.geometry, rig: setup.rig, faults: sim_faults.unwrap_or_default(), seed };
            let mut truth_file = match &truth {
                Some(path) => Some(std::fs::File::create(path).map_err(|e| hotspot::Error::writing(path, e))?),
                None => None,
            };
            let stop = stop_flag();
            let on_ready = |ports: &hotspot::hardware::sim::serve::ServedPorts| {
                println!("stepper port: {}\nemitter port: {}", ports.stepper, ports.emitter);
                use std::io::Write as _;
                std::io::stdout().flush().ok();
            };
            let sink = truth_file.as_mut().map(|f| f as &mut dyn std::io::Write);
            serve(&config, speedup, &stop, on_ready, sink)
                .map_err(|e| hotspot::Error::Runtime(format!("simulator: {e}")))?;
        }
        Command::Demo { out, full } => println!("{}", demo::demo(&out, full, &TerminalProgress)?),
        Command::Batch { job } => {
            // The jobs that ran are reported even when others failed; then the failures.
            let (report, failures) = beams::batch(&job, &TerminalProgress)?;
            println!("{report}");
            if let Some(failures) = failures {
                return Err(failures);
            }
        }
        Command::Workspace { setup, step, out } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            println!("{}", plan::workspace_map(&setup, &out, step)?);
        }
        Command::CalibrateGeometry { plan, measured, run, setup, sigma_mm, folds, out } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            let inputs = hotspot::commands::calibration::CalibrationInputs {
                plan,
                measured,
                run,
                sigma_m: sigma_mm.map(|s| s * 1e-3),
                folds,
            };
            println!("{}", hotspot::commands::calibration::calibrate_geometry(&setup, &inputs, &out)?);
        }
        Command::Kinematics { setup, plan, out, no_spool_correction } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            let correction = !no_spool_correction && setup.rig.drum.spool_correction;
            let n = plan::kinematics_table(&setup, &plan, &out, correction)?;
            println!(
                "wrote {} ({n} points, spool correction {})",
                out.display(),
                if correction { "on" } else { "off" }
            );
        }
        Command::Plan { pattern } => run_plan(pattern)?,
    }
    Ok(ExitCode::SUCCESS)
}

fn run_plan(command: PlanCommand) -> hotspot::Result<()> {
    let (setup, pattern, output) = match command {
        PlanCommand::Check { setup, plan, no_spool_correction } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            let report = plan::check_plan_file(&setup, &plan, no_spool_correction.then_some(false))?;
            println!("{}: {report}", plan.display());
            if report.ok() {
                return Ok(());
            }
            let refused = report.offences.len();
            return Err(hotspot::Error::Rejected(format!(
                "{refused} of {} plan points are not allowed",
                report.points
            )));
        }
        PlanCommand::Calibration { setup, n, sources, out } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            println!("{}", hotspot::commands::calibration::plan_calibration(&setup, n, sources, &out)?);
            return Ok(());
        }
        PlanCommand::Snake(GridPlanArgs { setup, grid, output }) => {
            let (grid, tie) = grid.request();
            (setup, PatternRequest::Snake { grid, tie }, output)
        }
        PlanCommand::Raster(GridPlanArgs { setup, grid, output }) => {
            let (grid, tie) = grid.request();
            (setup, PatternRequest::Raster { grid, tie }, output)
        }
        PlanCommand::Circle { setup, center, radius, n, output } => {
            (setup, PatternRequest::Circle { center, radius, n }, output)
        }
        PlanCommand::Point { setup, at, output } => (setup, PatternRequest::Point { at }, output),
        PlanCommand::Repeat { setup, a, b, n, output } => (setup, PatternRequest::Repeat { a, b, n }, output),
    };
    let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
    let correction = output.correction.as_deref();
    let report = plan::make_plan(&setup, &pattern, output.sources, correction, &output.out)?;
    println!("wrote {}\n{report}", output.out.display());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let code = match run(cli) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(error.exit_code() as u8)
        }
    };
    if cli::output::stdout_lost() && code == ExitCode::SUCCESS {
        return ExitCode::from(1);
    }
    code
}
