//! Run logs and settings no run can have are refused where they are read, naming the file,
//! line and value, with nothing written — instead of panicking, hanging or "succeeding"
//! (reproductions from the input-mutation sweep of issue 15).

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{hotspot, path_str, stderr};

mod limits;
mod outputs;
mod refusals;
mod reports;
mod run_logs;
mod stdout;

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.29,0.23,0.10,0.08,0.4\n";

/// A small simulated run with synthetic timestreams: (run, timestreams dir).
fn measurement(dir: &Path) -> (PathBuf, PathBuf) {
    let run = common::simulated_run(
        dir,
        &["snake", "--geometry", "K1", "--nx", "4", "--ny", "3", "--span", "0.12,0.08", "--center", "0.29,0.23"],
    );
    let beams = dir.join("beams.csv");
    std::fs::write(&beams, BEAMS).unwrap();
    let synth = dir.join("synth");
    common::synthesize(&run, &beams, &synth, &["--feeds", "0", "--specs", "0-1", "--format", "parquet"]);
    (run, synth)
}

/// A copy of `run` with `edit(file name, line number, fields)` applied to its two logs.
fn edited(run: &Path, to: &Path, edit: impl Fn(&str, usize, &mut Vec<String>)) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for name in ["dwells.csv", "chop_edges.csv"] {
        let text = std::fs::read_to_string(run.join(name)).unwrap();
        let lines: Vec<String> = text
            .lines()
            .enumerate()
            .map(|(k, line)| {
                let mut fields: Vec<String> = line.split(',').map(str::to_string).collect();
                if k > 0 {
                    edit(name, k + 1, &mut fields);
                }
                fields.join(",")
            })
            .collect();
        std::fs::write(to.join(name), lines.join("\n") + "\n").unwrap();
    }
    to.to_path_buf()
}

fn reduce(run: &Path, synth: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let (timestreams, channels) = (synth.join("timestreams.parquet"), synth.join("channels.csv"));
    let mut args = vec!["reduce", "--timestreams", path_str(&timestreams), "--channels", path_str(&channels)];
    args.extend(["--run", path_str(run), "--out", path_str(out)]);
    // These runs are 12-point rasters at a regular cadence, which the automatic clock search
    // rightly calls ambiguous (offsets a dwell apart catch the same chop); the synthetic
    // clocks agree exactly, and these tests are about the outputs, not the clock.
    if !extra.iter().any(|a| a.starts_with("--clock-offset")) {
        args.extend(["--clock-offset", "0"]);
    }
    args.extend_from_slice(extra);
    hotspot(&args)
}
