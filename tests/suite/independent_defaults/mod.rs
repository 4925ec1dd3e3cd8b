//! The reduction's defaults judged on measurements from an independent generator
//! (`tests/independent/measurement`: its own mapper, detector and fault models, none of
//! hotspot's code): the tie-point drift correction, glitch masking, the automatic clock
//! offset and the channel-map check, each against that generator's truth. Every test prints
//! its numbers to stderr (which the harness does not capture) before it asserts, so a
//! failing run still shows every cell.
//!
//! The automatic clock search costs about a minute per dev-profile reduction, so only the
//! clock test uses it; the others give the true offset (`--clock-offset`) and leave every
//! other setting at its default. `HOTSPOT_INDEPENDENT_AUTO_CLOCK=1` makes every reduction
//! use the automatic offset; `HOTSPOT_INDEPENDENT_KEEP=1` keeps the realisations (their
//! folder is printed).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use crate::common::reduction::{f64s, fit_rows, read_frame};
use hotspot_measurement::write::Written;
use hotspot_measurement::{Config, GainDrift, Glitches, Measurement, Role, Tie};

mod channel_map;
mod clock;
mod drift;
mod generator;
mod glitches;

/// Fixed, so a failure reproduces.
const SEED: u64 = 20_261_221;

fn say(text: impl AsRef<str>) {
    let _ = writeln!(std::io::stderr(), "{}", text.as_ref());
}

/// A folder for one test's realisations (kept, and named, with HOTSPOT_INDEPENDENT_KEEP=1).
fn workdir(test: &str) -> (Option<tempfile::TempDir>, PathBuf) {
    let dir = tempfile::Builder::new().prefix(&format!("indep-{test}-")).tempdir().unwrap();
    if std::env::var_os("HOTSPOT_INDEPENDENT_KEEP").is_some() {
        let path = dir.keep();
        say(format!("{test}: realisations kept in {}", path.display()));
        (None, path)
    } else {
        let path = dir.path().to_path_buf();
        (Some(dir), path)
    }
}

/// Runs `f` on every item, two at a time (the machine has two cores; each reduction is
/// partly serial), returning the results in item order.
fn in_parallel<I: Sync, T: Send>(items: &[I], f: impl Fn(&I) -> T + Sync) -> Vec<T> {
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some(item) = items.get(k) else { break };
                let value = f(item);
                results.lock().unwrap().push((k, value));
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, v)| v).collect()
}

fn generate(cfg: &Config, dir: &Path) -> (Measurement, Written) {
    let measurement = Measurement::generate(cfg);
    let written = measurement.write(dir).unwrap();
    (measurement, written)
}

struct Reduced {
    out: PathBuf,
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Reduced {
    fn expect_ok(&self) -> &Reduced {
        assert_eq!(self.code, Some(0), "reduce into {} failed:\n{}\n{}", self.out.display(), self.stdout, self.stderr);
        self
    }
}

enum Clock {
    /// `--clock-offset` the generator's truth (unless HOTSPOT_INDEPENDENT_AUTO_CLOCK is set).
    Truth,
    /// The default: the automatic offset.
    Default,
}

/// `hotspot reduce` of a written measurement through `channels` into `DIR/name`, the true
/// beams as the prediction, every option at its default but the clock (see [`Clock`]) and `extra`.
fn reduce(m: &Measurement, w: &Written, channels: &Path, name: &str, clock: Clock, extra: &[&str]) -> Reduced {
    let out = w.dir.join(name);
    let offset = m.config.clock_offset_s.to_string();
    let mut args: Vec<&str> = vec!["reduce"];
    for (flag, path) in [
        ("--timestreams", w.timestreams.as_path()),
        ("--channels", channels),
        ("--run", &w.run),
        ("--predicted", &w.truth),
        ("--out", &out),
    ] {
        args.extend([flag, path.to_str().unwrap()]);
    }
    if matches!(clock, Clock::Truth) && std::env::var_os("HOTSPOT_INDEPENDENT_AUTO_CLOCK").is_none() {
        args.extend(["--clock-offset", &offset]);
    }
    args.extend_from_slice(extra);
    let output = Command::new(env!("CARGO_BIN_EXE_hotspot")).args(&args).output().expect("run hotspot");
    Reduced {
        out,
        code: output.status.code(),
        stdout: String::from_utf8_lossy(&output.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
    }
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The co-added fits (band −1) of pols 0 and 1, keyed by (feed, pol).
fn coadd_fits(out: &Path) -> BTreeMap<(u32, u32), BTreeMap<String, String>> {
    fit_rows(out)
        .into_iter()
        .filter(|r| r["band"] == "-1" && (r["pol"] == "0" || r["pol"] == "1"))
        .map(|r| ((r["feed"].parse().unwrap(), r["pol"].parse().unwrap()), r))
        .collect()
}

fn num(row: &BTreeMap<String, String>, key: &str) -> f64 {
    row.get(key).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)
}

const FIT_PARAMETERS: [&str; 4] = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m"];

/// A reduction against the truth.
#[derive(Debug, Default)]
struct Score {
    /// (fitted − true)/σ of x0, y0 and both FWHMs of every converged co-add.
    fit_pulls: Vec<f64>,
    /// fitted − true (m), the same parameters.
    fit_errors: Vec<f64>,
    /// fitted/true − 1 of each FWHM.
    fwhm_major: Vec<f64>,
    fwhm_minor: Vec<f64>,
    /// fitted peak / truth amplitude.
    peak_ratio: Vec<f64>,
    /// (map − truth)/σ of every co-add pixel; truth = run-mean-gain amplitude × beam.
    pixel_pulls: Vec<f64>,
    unconverged: Vec<String>,
}

impl Score {
    fn of(m: &Measurement, out: &Path) -> Score {
        let mut score = Score::default();
        for beam in &m.config.beams {
            let Some(row) = coadd_fits(out).remove(&(beam.feed, beam.pol)) else {
                score.unconverged.push(format!("feed {} pol {}: no fit", beam.feed, beam.pol));
                continue;
            };
            if row["status"] != "converged" {
                score.unconverged.push(format!("feed {} pol {}: {}", beam.feed, beam.pol, row["status"]));
                continue;
            }
            let truth = [beam.x0, beam.y0, beam.fwhm_major, beam.fwhm_minor];
            for (name, t) in FIT_PARAMETERS.iter().zip(truth) {
                let (value, err) = (num(&row, name), num(&row, &format!("{name}_err")));
                score.fit_pulls.push((value - t) / err);
                score.fit_errors.push(value - t);
            }
            score.fwhm_major.push(num(&row, "fwhm_major_m") / beam.fwhm_major - 1.0);
            score.fwhm_minor.push(num(&row, "fwhm_minor_m") / beam.fwhm_minor - 1.0);
            score.peak_ratio.push(num(&row, "peak") / m.map_amplitude(beam.feed, beam.pol));
        }
        let maps = read_frame(&out.join("maps.parquet"));
        let (feed, pol, band) = (f64s(&maps, "feed"), f64s(&maps, "pol"), f64s(&maps, "band"));
        let (x, y, value, sigma) = (f64s(&maps, "x_m"), f64s(&maps, "y_m"), f64s(&maps, "value"), f64s(&maps, "sigma"));
        for k in 0..feed.len() {
            if band[k] != -1.0 || pol[k] > 1.0 {
                continue;
            }
            let (f, p) = (feed[k] as u32, pol[k] as u32);
            let beam = m.config.beams.iter().find(|b| b.feed == f && b.pol == p).expect("a map of a true beam");
            let truth = m.map_amplitude(f, p) * beam.response(x[k], y[k]);
            score.pixel_pulls.push((value[k] - truth) / sigma[k]);
        }
        score
    }

    fn fit_pull_rms(&self) -> f64 {
        rms(&self.fit_pulls)
    }
    fn pixel_pull_rms(&self) -> f64 {
        rms(&self.pixel_pulls)
    }
    fn fit_error_rms(&self) -> f64 {
        rms(&self.fit_errors)
    }

    fn line(&self) -> String {
        format!(
            "fit pull {:5.2}  pixel pull {:5.2}  fit err {:6.3} mm  FWHM bias {:+6.2}/{:+6.2} %  peak/truth {:.4}{}",
            self.fit_pull_rms(),
            self.pixel_pull_rms(),
            1e3 * self.fit_error_rms(),
            100.0 * mean(&self.fwhm_major),
            100.0 * mean(&self.fwhm_minor),
            mean(&self.peak_ratio),
            if self.unconverged.is_empty() { String::new() } else { format!("  UNCONVERGED {:?}", self.unconverged) }
        )
    }
}

fn tie_name(tie: Tie) -> &'static str {
    match tie {
        Tie::OnBeam { .. } => "on a beam",
        Tie::MirrorCentre => "off beams",
        Tie::At { .. } => "faint (15 %)",
    }
}
