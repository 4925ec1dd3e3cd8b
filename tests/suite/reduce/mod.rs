//! The reduction against synthetic TIME data with known truth: maps follow the true
//! beams through spikes, 1/f, drift, detector lag, dropped frames and dead channels; the
//! clock offset is recovered; noise-only dwells average to zero in phase; a bright source
//! is not a spike; bad inputs are refused.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::reduction::{assert_pulls_are_honest, f64s, pixel_pulls, read_frame};
use crate::common::{hotspot, path_str, stderr};
use hotspot::beam::{read_beam_table, GaussianBeam};
use hotspot::hardware::emitter::lit_emitters;
use polars::prelude::*;

mod gridding;
mod nuisances;
mod refusals;
mod statistics;

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n9,*,0.60,0.60,0.05,0.05,0\n";

/// A 7 × 5 K1 snake with a tie point after every row, run on the simulator.
fn run_dir(dir: &Path) -> PathBuf {
    let args = [
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "7",
        "--ny",
        "5",
        "--span",
        "0.24,0.16",
        "--center",
        "0.29,0.23",
        "--tie",
        "0.29,0.23",
        "--tie-every",
        "row",
    ];
    let run = common::simulated_run(dir, &args);
    std::fs::write(dir.join("beams.csv"), BEAMS).unwrap();
    run
}

fn synth(dir: &Path, run: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec!["--feeds", "0,5,9", "--specs", "0-2", "--pols", "0", "--format", "parquet"];
    args.extend_from_slice(extra);
    common::synthesize(run, &dir.join("beams.csv"), &out, &args);
    out
}

fn reduce(run: &Path, synth: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let ts = synth.join("timestreams.parquet");
    let channels = synth.join("channels.csv");
    let mut args =
        vec!["reduce", "--timestreams", path_str(&ts), "--channels", path_str(&channels), "--run", path_str(run)];
    args.extend_from_slice(&["--out", path_str(out)]);
    args.extend_from_slice(extra);
    hotspot(&args)
}

/// The map of one feed against the true beam (summed over the lit emitters): the best
/// scale and the rms residual relative to the peak.
fn map_vs_truth(maps: &DataFrame, feed: u32, beam: &GaussianBeam) -> (f64, f64) {
    let feeds = f64s(maps, "feed");
    let (x, y, v) = (f64s(maps, "x_m"), f64s(maps, "y_m"), f64s(maps, "value"));
    let peak: f64 = lit_emitters(1).iter().map(|o| beam.response(beam.center + o)).sum();
    let pairs: Vec<(f64, f64)> = (0..feeds.len())
        .filter(|&k| feeds[k] as u32 == feed)
        .map(|k| {
            (
                v[k],
                lit_emitters(1)
                    .iter()
                    .map(|o| beam.response(hotspot::geometry::Point::new(x[k], y[k]) + o))
                    .sum::<f64>()
                    / peak,
            )
        })
        .collect();
    assert_eq!(pairs.len(), 35);
    let scale = pairs.iter().map(|(m, t)| m * t).sum::<f64>() / pairs.iter().map(|(_, t)| t * t).sum::<f64>();
    let rms = (pairs.iter().map(|(m, t)| (m - scale * t).powi(2)).sum::<f64>() / pairs.len() as f64).sqrt();
    (scale, rms / scale)
}
