//! The `hotspot` command line: argument parsing only; the work is in `hotspot::commands`.
//! Exit codes: 0 ok, 1 runtime failure, 2 invalid input or usage.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::{Args, Parser, Subcommand};
use hotspot::accuracy::requirements::RequirementInputs;
use hotspot::commands::{
    self, GridRequest, HardwareChoice, MeasuredRun, PatternRequest, Setup, Span, TimestreamSource,
};
use hotspot::executive::runner::{describe_run_dir, RunRequest, RunStatus};
use hotspot::geometry::Point;
use hotspot::hardware::sim::faults::FaultSpec;
use hotspot::hardware::sim::serve::serve;
use hotspot::hardware::sim::SimConfig;
use hotspot::instrument::synth::{synthesize, SynthConfig, SynthFormat};
use hotspot::instrument::FrameTiming;
use hotspot::plan::patterns::TieEvery;
use hotspot::publish::rerun_log::RerunTarget;
use hotspot::reduce::{ClockOffset, ReduceConfig, ReduceInputs};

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
    /// Predicted beam on a mirror: a Zemax POP field (ZBF) propagated by Rayleigh-Sommerfeld
    /// summation onto the surface in a TOML file, as gridded intensity (feed,pol,x_m,y_m,intensity).
    Predict {
        /// Zemax beam file (format version 1).
        #[arg(long)]
        source: PathBuf,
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

/// A timestream file and how to time it.
#[derive(Args)]
struct SourceArgs {
    /// MCE flat file or `.parquet`.
    file: PathBuf,
    /// Runfile (default: FILE.run).
    #[arg(long)]
    runfile: Option<PathBuf>,
    /// UNIX time of the first frame (default: the runfile's CTIME).
    #[arg(long, conflicts_with = "sync")]
    t0: Option<f64>,
    /// Sync table CSV `sync,t` giving the time of each sync-box number.
    #[arg(long)]
    sync: Option<PathBuf>,
    /// MCE index (= polarisation) for channel names `m{mce}r..c..`.
    #[arg(long, default_value_t = 0)]
    mce: usize,
}

impl SourceArgs {
    fn source(&self) -> hotspot::Result<TimestreamSource> {
        let timing = match (&self.t0, &self.sync) {
            (Some(t0), _) => Some(FrameTiming::Start(*t0)),
            (None, Some(sync)) => Some(FrameTiming::read_sync_table(sync)?),
            (None, None) => None,
        };
        Ok(TimestreamSource { file: self.file.clone(), runfile: self.runfile.clone(), timing, mce: self.mce })
    }
}

/// Inputs of the requirement derivation (defaults: the paper's).
#[derive(Args)]
struct RequirementArgs {
    /// FWHM of the smallest beam (m).
    #[arg(long, default_value_t = 0.040)]
    fwhm_min: f64,
    /// In-plane footprint shift per unit out-of-plane error (~1.7 at 55° incidence).
    #[arg(long, default_value_t = 1.7)]
    parallax: f64,
    /// Tolerated fractional amplitude error.
    #[arg(long, default_value_t = 0.2)]
    amp_tolerance: f64,
    /// The paper's rounded steepest beam gradient (1/mm).
    #[arg(long, default_value_t = 0.04)]
    rounded_gradient_per_mm: f64,
    /// Emitter film temperature (K).
    #[arg(long, default_value_t = 920.0)]
    temperature: f64,
    /// Emitter film emissivity.
    #[arg(long, default_value_t = 0.8)]
    emissivity: f64,
    /// Side of the square emitter film (m).
    #[arg(long, default_value_t = 1.7e-3)]
    emitter_side: f64,
    /// System efficiency.
    #[arg(long, default_value_t = 0.3)]
    efficiency: f64,
    /// Observing frequency (GHz).
    #[arg(long, default_value_t = 250.0)]
    freq_ghz: f64,
    /// Beam FWHM on the mirror for the visibility estimate (m).
    #[arg(long, default_value_t = 0.120)]
    beam_fwhm_mirror: f64,
    /// The same beam's FWHM on the sky (arcsec).
    #[arg(long, default_value_t = 30.0)]
    sky_fwhm_arcsec: f64,
    /// NEFD range LOW,HIGH (Jy s^0.5).
    #[arg(long, default_value = "0.15,0.19", value_parser = parse_point)]
    nefd: Point,
    /// Detector sample time (s).
    #[arg(long, default_value_t = 0.01)]
    sample_time: f64,
}

impl RequirementArgs {
    fn inputs(&self) -> RequirementInputs {
        RequirementInputs {
            fwhm_min: self.fwhm_min,
            parallax: self.parallax,
            amp_tolerance: self.amp_tolerance,
            rounded_gradient: self.rounded_gradient_per_mm * 1e3,
            emitter_temperature: self.temperature,
            emissivity: self.emissivity,
            emitter_side: self.emitter_side,
            efficiency: self.efficiency,
            frequency: self.freq_ghz * 1e9,
            beam_fwhm_mirror: self.beam_fwhm_mirror,
            sky_fwhm: self.sky_fwhm_arcsec / 206_264.806,
            nefd: (self.nefd.x, self.nefd.y),
            sample_time: self.sample_time,
        }
    }
}

/// Arguments of `hotspot reduce`.
#[derive(Args)]
struct ReduceArgs {
    /// MCE flat files (channel names m{N} from "mce{N}" in the name, else file order) or Parquet.
    #[arg(long, num_args = 1.., required = true)]
    timestreams: Vec<PathBuf>,
    /// Runfile for MCE files (default: FILE.run).
    #[arg(long)]
    runfile: Option<PathBuf>,
    /// Channel map (channels.csv).
    #[arg(long)]
    channels: PathBuf,
    /// Run directory (dwells.csv, chop_edges.csv).
    #[arg(long)]
    run: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// Spectral channels to use, e.g. 0-59.
    #[arg(long, value_parser = parse_list)]
    specs: Option<IndexList>,
    /// Polarisations to use.
    #[arg(long, value_parser = parse_list)]
    pols: Option<IndexList>,
    /// Spike threshold (robust σ).
    #[arg(long, default_value_t = 6.0)]
    spike_threshold: f64,
    /// Samples masked either side of a spike.
    #[arg(long, default_value_t = 2)]
    spike_dilate: usize,
    /// Largest fraction of a dwell's window that may be masked before the dwell is flagged.
    #[arg(long, default_value_t = 0.2)]
    max_masked_fraction: f64,
    /// Per-dwell SNR above which a dwell pins its channel's response phase.
    #[arg(long, default_value_t = 5.0)]
    phase_snr_min: f64,
    /// Baseline polynomial order of the lock-in fit.
    #[arg(long, default_value_t = 1)]
    baseline_order: usize,
    /// `auto` or a detector − mapper offset in seconds.
    #[arg(long, default_value = "auto")]
    clock_offset: String,
    /// Skip the tie-point drift correction.
    #[arg(long)]
    no_drift: bool,
    /// Pixel DX,DY (m) for plans without a grid.
    #[arg(long, value_parser = parse_point)]
    pixel: Option<Point>,
    /// Co-add both polarisations of a feed into one map (labelled pol 2).
    #[arg(long)]
    combine_pols: bool,
    /// Memory budget (MB) for one block of streamed samples.
    #[arg(long, default_value_t = 1024.0)]
    memory_mb: f64,
    /// Predicted beams to compare the fits with.
    #[arg(long)]
    predicted: Option<PathBuf>,
}

impl ReduceArgs {
    fn run(&self) -> hotspot::Result<String> {
        let clock_offset = match self.clock_offset.as_str() {
            "auto" => ClockOffset::Auto { range: 1.5 },
            text => ClockOffset::Fixed(text.parse().map_err(|_| {
                hotspot::Error::Rejected(format!("--clock-offset must be 'auto' or seconds, found {text:?}"))
            })?),
        };
        let config = ReduceConfig {
            specs: self.specs.clone().map(|l| l.0),
            pols: self.pols.clone().map(|l| l.0),
            spike_threshold: self.spike_threshold,
            spike_dilate: self.spike_dilate,
            max_masked_fraction: self.max_masked_fraction,
            phase_snr_min: self.phase_snr_min,
            baseline_order: self.baseline_order,
            clock_offset,
            drift: !self.no_drift,
            pixel: self.pixel,
            combine_pols: self.combine_pols,
            memory_mb: self.memory_mb,
            progress: true,
        };
        let inputs = ReduceInputs {
            timestreams: self.timestreams.clone(),
            runfile: self.runfile.clone(),
            channels: self.channels.clone(),
            run: self.run.clone(),
            out: self.out.clone(),
        };
        commands::reduce_report_publish(&inputs, &config, self.predicted.as_deref())
    }
}

/// Arguments of `hotspot synth`.
#[derive(Args)]
struct SynthArgs {
    /// Run directory (dwells.csv, chop_edges.csv).
    #[arg(long)]
    run: PathBuf,
    /// Beams `feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad` (pol may be *).
    #[arg(long)]
    beams: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// mce, parquet or both.
    #[arg(long, default_value = "both")]
    format: SynthFormat,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Feeds, e.g. 0-15 or 0,3,5.
    #[arg(long, default_value = "0-15", value_parser = parse_list)]
    feeds: IndexList,
    /// Polarisations (= MCEs).
    #[arg(long, default_value = "0-1", value_parser = parse_list)]
    pols: IndexList,
    /// Spectral channels.
    #[arg(long, default_value = "0-59", value_parser = parse_list)]
    specs: IndexList,
    /// Per-sample SNR at the beam peak (inf = noiseless).
    #[arg(long, default_value_t = 1.0)]
    snr: f64,
    /// Detector time constant (s).
    #[arg(long, default_value_t = 0.01)]
    tau: f64,
    /// 1/f knee (Hz); 0 = white noise.
    #[arg(long, default_value_t = 0.0)]
    knee: f64,
    /// Fractional gain drift over the run.
    #[arg(long, default_value_t = 0.0)]
    drift: f64,
    /// Spike probability per sample.
    #[arg(long, default_value_t = 0.0)]
    spikes: f64,
    /// Frames to drop.
    #[arg(long, default_value_t = 0)]
    dropped_frames: usize,
    /// Dead channels.
    #[arg(long, default_value_t = 0)]
    dead: usize,
    /// Detector clock minus mapper clock (s).
    #[arg(long, default_value_t = 0.0)]
    clock_offset: f64,
    /// FWHM ∝ 1/ν across the band.
    #[arg(long)]
    fwhm_scaling: bool,
    /// Source amplitude at the beam peak (detector units).
    #[arg(long, default_value_t = 1000.0)]
    amplitude: f64,
}

impl SynthArgs {
    fn config(&self) -> SynthConfig {
        SynthConfig {
            feeds: self.feeds.0.clone(),
            pols: self.pols.0.clone(),
            specs: self.specs.0.clone(),
            snr: self.snr,
            tau: self.tau,
            knee: self.knee,
            drift: self.drift,
            spikes: self.spikes,
            dropped_frames: self.dropped_frames,
            dead: self.dead,
            clock_offset: self.clock_offset,
            fwhm_scaling: self.fwhm_scaling,
            amplitude: self.amplitude,
            format: self.format,
            seed: self.seed,
        }
    }
}

/// A list of indices given as ranges.
#[derive(Clone, Debug)]
struct IndexList(Vec<u32>);

/// "0-15", "0,3,5" or "0-3,8".
fn parse_list(text: &str) -> Result<IndexList, String> {
    let mut values = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let number = |s: &str| {
            s.trim().parse::<u32>().map_err(|_| format!("expected an index or a range like 0-15, found {part:?}"))
        };
        match part.split_once('-') {
            Some((a, b)) => values.extend(number(a)?..=number(b)?),
            None => values.push(number(part)?),
        }
    }
    Ok(IndexList(values))
}

fn parse_triple(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected X,Y,Z in metres, found {text:?}"))?;
    <[f64; 3]>::try_from(values).map_err(|_| format!("expected X,Y,Z in metres, found {text:?}"))
}

#[derive(Subcommand)]
enum SimCommand {
    /// Serve the simulator on two pseudo-terminals (stepper bus, emitter board) until stopped.
    Serve {
        #[command(flatten)]
        setup: SetupArgs,
        /// Run the simulator's clock K× faster than real time (give the executive the same K).
        #[arg(long, default_value_t = 1.0)]
        speedup: f64,
        #[arg(long, value_parser = parse_faults)]
        sim_faults: Option<FaultSpec>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write the true raft position at each dwell here (`point_id,x_true_m,y_true_m`).
        #[arg(long)]
        truth: Option<PathBuf>,
    },
}

#[derive(Args)]
struct HardwareArgs {
    /// Use the in-process simulator.
    #[arg(long)]
    sim: bool,
    /// Stepper bus serial port (RS-485 adapter).
    #[arg(long)]
    stepper_port: Option<String>,
    /// Emitter microcontroller serial port.
    #[arg(long)]
    emitter_port: Option<String>,
    /// Run K× faster than real time (the simulator, or ports of `hotspot sim serve --speedup K`).
    #[arg(long)]
    speedup: Option<f64>,
    /// Simulator faults, e.g. drop=0.01,garbage=0.01,delay=0.2,stall=sw@30,dead=ne@50.
    #[arg(long, value_parser = parse_faults)]
    sim_faults: Option<FaultSpec>,
    /// Simulator random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulator clock start, UNIX seconds (default: now); pins a simulated run's times.
    #[arg(long)]
    sim_start: Option<f64>,
    /// Simulate gravity sag (elastic cables; see the rig's [sim] table).
    #[arg(long)]
    sim_sag: bool,
}

impl HardwareArgs {
    /// Geometry and rig, with `--sim-sag` applied.
    fn setup(&self, args: &SetupArgs) -> hotspot::Result<Setup> {
        let mut setup = Setup::load(&args.geometry, args.rig.as_deref())?;
        setup.rig.sim.sag |= self.sim_sag;
        Ok(setup)
    }

    fn choice(&self) -> HardwareChoice {
        HardwareChoice {
            sim: self.sim,
            stepper_port: self.stepper_port.clone(),
            emitter_port: self.emitter_port.clone(),
            speedup: self.speedup,
            faults: self.sim_faults.unwrap_or_default(),
            seed: self.seed,
            sim_start: self.sim_start,
        }
    }
}

fn parse_faults(text: &str) -> Result<FaultSpec, String> {
    text.parse()
}

#[derive(Args)]
struct SetupArgs {
    /// Geometry CSV, or a preset: K1, K2, K3, F1, P1, breadboard24, breadboard25.
    #[arg(long)]
    geometry: String,
    /// Rig TOML (defaults: the reference hardware).
    #[arg(long)]
    rig: Option<PathBuf>,
}

#[derive(Args)]
struct GridArgs {
    /// Points along x.
    #[arg(long, requires = "ny")]
    nx: Option<usize>,
    /// Points along y.
    #[arg(long, requires = "nx")]
    ny: Option<usize>,
    /// Full extent WX,WY (m), or `max` for as large as the workspace allows.
    #[arg(long, value_parser = parse_span)]
    span: Option<Span>,
    /// Pixel size DX,DY (m), instead of --nx/--ny.
    #[arg(long, value_parser = parse_point)]
    pixel: Option<Point>,
    /// Grid centre X,Y (m); default: the mirror centre of a preset, else the frame centre.
    #[arg(long, value_parser = parse_point)]
    center: Option<Point>,
    /// Tie point X,Y (m), visited first and then every --tie-every.
    #[arg(long, value_parser = parse_point, requires = "tie_every")]
    tie: Option<Point>,
    /// `row` or a number of grid points between tie-point visits.
    #[arg(long, requires = "tie")]
    tie_every: Option<TieEvery>,
}

impl GridArgs {
    fn request(&self) -> (GridRequest, Option<(Point, TieEvery)>) {
        let counts = self.nx.zip(self.ny);
        let grid = GridRequest { center: self.center, span: self.span, counts, pixel: self.pixel };
        (grid, self.tie.zip(self.tie_every))
    }
}

#[derive(Args)]
struct PlanOutput {
    /// Emitter groups bitmask (bit 0 centre, 1 inner ring, 2 outer ring); default 1 for K1, else 7.
    #[arg(long)]
    sources: Option<u8>,
    /// Measured error field (`error_field.csv` from `accuracy`): pre-distort the commanded
    /// positions so the robot lands on the planned ones.
    #[arg(long)]
    correction: Option<PathBuf>,
    /// Plan CSV to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct GridPlanArgs {
    #[command(flatten)]
    setup: SetupArgs,
    #[command(flatten)]
    grid: GridArgs,
    #[command(flatten)]
    output: PlanOutput,
}

#[derive(Subcommand)]
enum PlanCommand {
    /// Snaking raster from the north-west corner, rows alternating, stepping toward −y.
    Snake(GridPlanArgs),
    /// Raster with every row toward +x, from the south-west corner, rows toward +y.
    Raster(GridPlanArgs),
    /// Points on a circle, counter-clockwise from +x.
    Circle {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        center: Option<Point>,
        #[arg(long)]
        radius: f64,
        #[arg(long)]
        n: usize,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// A single dwell.
    Point {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        at: Point,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// N round trips between A and B (repeatability).
    Repeat {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        a: Point,
        #[arg(long, value_parser = parse_point)]
        b: Point,
        #[arg(long)]
        n: usize,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// Validate a plan or hotspot profile: reachability, statics, estimated duration.
    Check {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long)]
        plan: PathBuf,
        #[arg(long)]
        no_spool_correction: bool,
    },
}

fn parse_point(text: &str) -> Result<Point, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    match parts.as_slice() {
        [x, y] => {
            let number = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
            match (number(x), number(y)) {
                (Some(x), Some(y)) => Ok(Point::new(x, y)),
                _ => Err(format!("expected two numbers X,Y in metres, found {text:?}")),
            }
        }
        _ => Err(format!("expected X,Y in metres, found {text:?}")),
    }
}

fn parse_span(text: &str) -> Result<Span, String> {
    if text == "max" {
        Ok(Span::Max)
    } else {
        parse_point(text).map(Span::Given)
    }
}

/// Ctrl-C asks for a stop after the current dwell.
fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("warning: Ctrl-C will not stop cleanly: {e}");
    }
    stop
}

fn run(cli: Cli) -> hotspot::Result<ExitCode> {
    match cli.command {
        Command::Run { setup, plan, hardware, out, resume, no_spool_correction } => {
            let setup = hardware.setup(&setup)?;
            let request = RunRequest {
                plan_path: plan,
                out,
                resume,
                spool_correction: !no_spool_correction && setup.rig.drum.spool_correction,
                progress: true,
            };
            let outcome = commands::run(&setup, &hardware.choice(), &request, stop_flag())?;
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
        Command::Accuracy { plan, measured, origin_measured, before_plan, before_measured, requirements, out } => {
            let origin = origin_measured.unwrap_or([0.0; 3]);
            let run = MeasuredRun { plan, measured, origin };
            let before =
                before_plan.zip(before_measured).map(|(plan, measured)| MeasuredRun { plan, measured, origin });
            println!("{}", commands::accuracy(&run, before.as_ref(), requirements.inputs(), &out)?);
        }
        Command::Inspect { source } => println!("{}", commands::inspect(&source.source()?)?),
        Command::Convert { source, channels, to } => {
            println!("{}", commands::convert(&source.source()?, channels.as_deref(), &to)?)
        }
        Command::Reduce(args) => println!("{}", args.run()?),
        Command::Publish { reduced, run, spawn, connect } => {
            let target = match (spawn, connect) {
                (true, _) => RerunTarget::Spawn,
                (false, Some(address)) => RerunTarget::Connect(address),
                (false, None) => RerunTarget::Save(reduced.join("beammap.rrd")),
            };
            println!("{}", commands::publish(&reduced, run.as_deref(), &target)?);
        }
        Command::Report { reduced, run, predicted } => {
            println!("{}", commands::report(&reduced, run.as_deref(), predicted.as_deref())?)
        }
        Command::Fit { maps, predicted, snr_min, out } => {
            println!("{}", commands::fit(&maps, predicted.as_deref(), snr_min, &out)?)
        }
        Command::Predict { source, surface, out, png } => {
            println!("{}", hotspot::beam::optics::predict::predict(&source, &surface, &out, png, true)?)
        }
        Command::Synth(args) => println!("{}", synthesize(&args.run, &args.beams, &args.out, &args.config())?),
        Command::Channels { layout, out } => println!("{}", commands::channel_map(&layout, &out)?),
        Command::Requirements { requirements } => println!("{}", commands::requirements(requirements.inputs())),
        Command::Home { setup, hardware } => {
            let setup = hardware.setup(&setup)?;
            println!("{}", commands::home(&setup, &hardware.choice())?);
        }
        Command::Console { setup, hardware, plan, out } => {
            let setup = hardware.setup(&setup)?;
            commands::console(&setup, &hardware.choice(), plan, out, &stop_flag())?;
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
        Command::Demo { out, full } => println!("{}", commands::demo(&out, full)?),
        Command::Batch { job } => println!("{}", commands::batch(&job)?),
        Command::Workspace { setup, step, out } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            println!("{}", commands::workspace_map(&setup, &out, step)?);
        }
        Command::Kinematics { setup, plan, out, no_spool_correction } => {
            let setup = Setup::load(&setup.geometry, setup.rig.as_deref())?;
            let correction = !no_spool_correction && setup.rig.drum.spool_correction;
            let n = commands::kinematics_table(&setup, &plan, &out, correction)?;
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
            let report = commands::check_plan_file(&setup, &plan, no_spool_correction.then_some(false))?;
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
    let report = commands::make_plan(&setup, &pattern, output.sources, correction, &output.out)?;
    println!("wrote {}\n{report}", output.out.display());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(error.exit_code() as u8)
        }
    }
}
