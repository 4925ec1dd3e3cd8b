//! The demo: the main job on embedded defaults, from a plan to a published reduction.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::csvio::write_atomically;
use crate::error::{Error, Result};
use crate::executive::runner::RunRequest;
use crate::geometry::Point;
use crate::hardware::sim::faults::FaultSpec;
use crate::instrument::synth::{synthesize_with, SynthConfig, SynthFormat};
use crate::plan::patterns::TieEvery;
use crate::plan::request::{GridRequest, PatternRequest, Span};
use crate::progress::Progress;
use crate::reduce::products::ReductionPaths;
use crate::reduce::{ReduceConfig, ReduceInputs};
use crate::setup::Setup;

use super::beams::reduction_summary;
use super::plan::{make_plan, workspace_map};
use super::robot::{run, HardwareChoice};

/// The demo's simulated run starts at this UNIX time (2026-06-01 00:00 UTC).
const DEMO_START: f64 = 1_780_272_000.0;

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
pub fn demo(out_dir: &Path, full: bool, progress: &dyn Progress) -> Result<String> {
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
    let request =
        RunRequest { plan_path: plan_path.clone(), out: run_dir.clone(), resume: false, spool_correction: true };
    let outcome = run(&setup, &hardware, &request, Arc::new(AtomicBool::new(false)), progress)?;

    let predicted = out_dir.join("predicted_beams.csv");
    write_atomically(&predicted, |w| w.write_all(demo_beams(1.0, Point::zeros()).as_bytes()))?;
    let truth = out_dir.join("true_beams.csv");
    write_atomically(&truth, |w| w.write_all(demo_beams(0.92, Point::new(0.002, -0.0015)).as_bytes()))?;
    let synth_dir = out_dir.join("timestreams");
    let config = SynthConfig {
        specs: if full { (0..60).collect() } else { vec![5, 20, 35, 50] },
        snr: 3.0,
        tau: 0.01,
        drift: 0.05,
        spikes: 1e-5,
        dropped_frames: 20,
        dead: 2,
        clock_offset: 0.25,
        format: if full { SynthFormat::Mce } else { SynthFormat::Parquet },
        seed: 1,
        ..Default::default()
    };
    let synthesis = synthesize_with(&run_dir, &truth, &synth_dir, &config, progress)?;
    let timestreams = if full {
        vec![synth_dir.join("mce0.dat"), synth_dir.join("mce1.dat")]
    } else {
        vec![synth_dir.join("timestreams.parquet")]
    };
    let inputs = ReduceInputs {
        timestreams,
        runfile: None,
        archive_t0: None,
        channels: synth_dir.join("channels.csv"),
        run: run_dir.clone(),
        out: out_dir.join("reduced"),
    };
    let result = crate::pipeline::reduce_report_publish(&inputs, &ReduceConfig::default(), Some(&predicted), progress)?;
    let reduction = reduction_summary(&result, &inputs.out);
    let published = ReductionPaths::new(&inputs.out);
    Ok(format!(
        "hotspot demo: K1, embedded defaults ({:.0} s)\n\nplan: {} ({} points; {})\nrun: {} ({} dwells, simulated)\ntimestreams: {synthesis}\n\n{reduction}\n\nopen: pip install rerun-sdk==0.36.3 && rerun {}\nreport: {}",
        started.elapsed().as_secs_f64(),
        plan_path.display(),
        check.points,
        check_text.lines().find(|l| l.starts_with("estimated duration")).unwrap_or(""),
        run_dir.display(),
        outcome.dwells_total,
        published.recording().display(),
        published.report_html().display()
    ))
}
