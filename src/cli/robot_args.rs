//! Arguments of the robot commands: which hardware (simulator or serial ports), its
//! faults, and the simulator server.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use hotspot::commands::robot::HardwareChoice;
use hotspot::hardware::sim::faults::FaultSpec;
use hotspot::setup::Setup;

use super::plan_args::SetupArgs;

#[derive(Subcommand)]
pub(crate) enum SimCommand {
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
pub(crate) struct HardwareArgs {
    /// Use the in-process simulator.
    #[arg(long)]
    pub(crate) sim: bool,
    /// Stepper bus serial port (RS-485 adapter).
    #[arg(long)]
    pub(crate) stepper_port: Option<String>,
    /// Emitter microcontroller serial port.
    #[arg(long)]
    pub(crate) emitter_port: Option<String>,
    /// Run K× faster than real time (the simulator, or ports of `hotspot sim serve --speedup K`).
    #[arg(long)]
    pub(crate) speedup: Option<f64>,
    /// Simulator faults, e.g. drop=0.01,garbage=0.01,delay=0.2,stall=sw@30,dead=ne@50.
    #[arg(long, value_parser = parse_faults)]
    pub(crate) sim_faults: Option<FaultSpec>,
    /// Simulator random seed.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Simulator clock start, UNIX seconds (default: now); pins a simulated run's times.
    #[arg(long)]
    pub(crate) sim_start: Option<f64>,
    /// Simulate gravity sag (elastic cables; see the rig's [sim] table).
    #[arg(long)]
    pub(crate) sim_sag: bool,
    /// The simulated robot's true mechanism (TOML: eyelet_shift_m, raft_shift_m,
    /// cable_offset_m, drum_radius_scale); it is still commanded with --geometry/--rig.
    #[arg(long)]
    pub(crate) sim_truth_geometry: Option<PathBuf>,
}

impl HardwareArgs {
    /// Geometry and rig, with `--sim-sag` and `--sim-truth-geometry` applied.
    pub(crate) fn setup(&self, args: &SetupArgs) -> hotspot::Result<Setup> {
        let mut setup = Setup::load(&args.geometry, args.rig.as_deref())?;
        setup.rig.sim.sag |= self.sim_sag;
        if let Some(path) = &self.sim_truth_geometry {
            setup.rig.sim.truth = Some(hotspot::rig::SimTruth::from_toml_file(path)?);
        }
        Ok(setup)
    }

    pub(crate) fn choice(&self) -> HardwareChoice {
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

pub(crate) fn parse_faults(text: &str) -> Result<FaultSpec, String> {
    text.parse()
}

/// Logs of other executives to import.
#[derive(Subcommand)]
pub(crate) enum ImportCommand {
    /// The reference (Python) executive's HDF5 telemetry and the profile it ran, as a run
    /// directory `reduce` reads; the flash trains are reconstructed from its schedule.
    HotspotLog {
        /// A telemetry log (hotspot_<local time>.hdf5); repeat for the files of one sequence.
        #[arg(long, required = true)]
        log: Vec<PathBuf>,
        /// The profile (plan) the executive ran.
        #[arg(long)]
        profile: PathBuf,
        #[command(flatten)]
        setup: SetupArgs,
        /// The run directory to write (must not exist yet or be empty).
        #[arg(long)]
        out: PathBuf,
    },
}
