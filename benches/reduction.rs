//! Reduction throughput on full-size synthetic mirrors, for each input path:
//! - `parquet`: one wide Parquet file of 256 channels (16 feeds × 2 pols × 8 spectral
//!   channels), a 25 × 25 dwell map at 100 Hz (~0.27 G samples, ~1 GB as f32);
//! - `mce`: 1920 channels (16 feeds × 2 pols × 60 spectral channels) in two MCE flat files,
//!   the same map (~0.5 G samples);
//! - `netcdf`: the `mce` mirror as TIME's netCDF archives (both MCEs, a file every 100 s;
//!   ~4 GB of f8 at side 25), written by `benches/time_archive.py` where python3 has numpy
//!   and netCDF4 (skipped, saying so, elsewhere).
//!
//! Phases, each as the median of fresh processes: `read` (decode every mapped sample block
//! by block, opening included: the frame scan, checksums and the SHA-256 provenance
//! records), `fixed` and `auto` (the core reduction with a given and with a searched clock
//! offset), and `pipeline` (everything `hotspot reduce` does by default: the reduction, the
//! fits, the report with its FITS and figures, and `beammap.rrd`). Each prints samples per
//! second and peak RSS (and of it the heap); `pipeline` prints its per-stage table. Ratios:
//! reduction ÷ read per source, and for Parquet the core reduction ÷ a bare pyarrow read of
//! the same columns (alone in fresh processes) and the end-to-end time against `benches/numpy_reduce.py`, a vectorised
//! numpy/scipy reduction of the same file doing the same stages up to the fits, clock search
//! included (where python3 has numpy, scipy and pyarrow); and like for like, hotspot's
//! fixed-offset reduction and fit against the peer without its clock search.
//!
//! `cargo bench --bench reduction`. `HOTSPOT_BENCH_SIDE` sets the map side (default 25),
//! `HOTSPOT_BENCH_REPEATS` the repeats (default 3), `HOTSPOT_BENCH_SOURCES` the inputs
//! (default `parquet,mce,netcdf`), `HOTSPOT_BENCH_DIR` where the synthetic data are kept
//! between runs (default: the system temporary directory).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use hotspot::csvio::{fmt_f64, write_csv};
use hotspot::instrument::stream::StreamSet;
use hotspot::instrument::synth::{synthesize, SynthConfig, SynthFormat};
use hotspot::pipeline::reduce_report_publish;
use hotspot::reduce::{reduce, ClockOffset, ReduceConfig, ReduceInputs};
use hotspot::rundir::{DWELL_COLUMNS, EDGE_COLUMNS};

/// Seconds between dwell starts (move + settle + a 10-flash 5 Hz chop), as in the paper's
/// ~42 min for 625 points.
const DWELL_SPACING: f64 = 4.0;
const T0: f64 = 1_780_000_000.0;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// A run directory for a `side` × `side` snake over the K1 mirror, chopped at 5 Hz.
fn write_run(dir: &Path, side: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let (center, span) = ((0.29, 0.23), 0.24);
    let mut dwells = Vec::new();
    let mut edges = Vec::new();
    for k in 0..side * side {
        let (row, col_in_row) = (k / side, k % side);
        let col = if row % 2 == 0 { col_in_row } else { side - 1 - col_in_row };
        let step = span / (side - 1) as f64;
        let (x, y) = (center.0 - span / 2.0 + col as f64 * step, center.1 - span / 2.0 + row as f64 * step);
        let start = T0 + 1.5 + k as f64 * DWELL_SPACING;
        edges.push(vec![k.to_string(), fmt_f64(start), "0".into()]);
        for flash in 0..10 {
            let on = start + flash as f64 * 0.2 + 0.1;
            edges.push(vec![k.to_string(), fmt_f64(on), "1".into()]);
            edges.push(vec![k.to_string(), fmt_f64(on + 0.1), "0".into()]);
        }
        let mut fields = vec![k.to_string(), "grid".into(), row.to_string(), col.to_string(), fmt_f64(x), fmt_f64(y)];
        fields.extend(["1".into(), fmt_f64(start + 0.1), fmt_f64(start + 2.0), "5".into(), "10".into(), "0.5".into()]);
        fields.extend(["0".into(), "0".into(), "0".into(), "0".into()]);
        dwells.push(fields);
    }
    write_csv(&dir.join("dwells.csv"), &DWELL_COLUMNS, dwells).unwrap();
    write_csv(&dir.join("chop_edges.csv"), &EDGE_COLUMNS, edges).unwrap();
}

/// Sixteen beams on a 4 × 4 pattern across the mapped area.
fn write_beams(path: &Path) {
    let mut text = String::from("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n");
    for feed in 0..16 {
        let (i, j) = (feed % 4, feed / 4);
        let (x, y) = (0.20 + 0.06 * i as f64, 0.14 + 0.06 * j as f64);
        text.push_str(&format!("{feed},*,{x},{y},0.05,0.045,0.3\n"));
    }
    std::fs::write(path, text).unwrap();
}

/// The run and data directories of a source (`parquet` has its own, smaller array).
fn source_dirs(dir: &Path, side: usize, source: &str) -> (PathBuf, PathBuf) {
    let data = if source == "parquet" { format!("parquet{side}") } else { format!("data{side}") };
    (dir.join(format!("run{side}")), dir.join(data))
}

fn prepare(dir: &Path, side: usize, source: &str) -> (PathBuf, PathBuf) {
    let (run, data) = source_dirs(dir, side, source);
    if !data.join("channels.csv").exists() {
        let start = Instant::now();
        if !run.join("dwells.csv").exists() {
            write_run(&run, side);
        }
        write_beams(&dir.join("beams.csv"));
        let base = SynthConfig { snr: 1.0, knee: 0.1, spikes: 1e-5, ..Default::default() };
        let config = if source == "parquet" {
            SynthConfig { format: SynthFormat::Parquet, specs: (0..8).collect(), dead: 3, ..base }
        } else {
            SynthConfig { format: SynthFormat::Mce, dead: 20, ..base }
        };
        synthesize(&run, &dir.join("beams.csv"), &data, &config).unwrap();
        eprintln!("generated {} in {:.1} s", data.display(), start.elapsed().as_secs_f64());
    }
    (run, data)
}

/// Writes the mirror as netCDF archives beside the flat files, once; false (and says why)
/// where python3 lacks numpy or netCDF4.
fn prepare_archive(dir: &Path, side: usize) -> bool {
    let (run, data) = source_dirs(dir, side, "mce");
    let archive = data.join("archive");
    if archive.exists() {
        return true;
    }
    let available =
        Command::new("python3").args(["-c", "import numpy, netCDF4"]).output().is_ok_and(|o| o.status.success());
    if !available {
        println!("netcdf: skipped (python3 with numpy and netCDF4 is needed to write the archive)");
        return false;
    }
    let start = Instant::now();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/time_archive.py");
    let partial = data.join("archive.partial");
    let _ = std::fs::remove_dir_all(&partial);
    let output = Command::new("python3")
        .arg(script)
        .args([&run, &data.join("channels.csv"), &dir.join("beams.csv"), &partial])
        .args(["--t0", &fmt_f64(T0)])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    std::fs::rename(&partial, &archive).unwrap();
    eprintln!("generated {} in {:.1} s", archive.display(), start.elapsed().as_secs_f64());
    true
}

fn inputs(source: &str, run: &Path, data: &Path, out: &Path) -> ReduceInputs {
    ReduceInputs {
        timestreams: match source {
            "netcdf" => vec![data.join("archive")],
            "parquet" => vec![data.join("timestreams.parquet")],
            _ => vec![data.join("mce0.dat"), data.join("mce1.dat")],
        },
        runfile: None,
        archive_t0: None,
        channels: data.join("channels.csv"),
        run: run.to_path_buf(),
        out: out.to_path_buf(),
    }
}

fn status_mb(field: &str) -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Samples the anonymous (heap) resident memory every 20 ms; the peak RSS the kernel keeps
/// also counts the memory-mapped input's pages, which belong to the page cache.
fn watch_heap() -> (std::sync::Arc<std::sync::atomic::AtomicBool>, std::thread::JoinHandle<f64>) {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        let mut peak = 0.0f64;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            peak = peak.max(status_mb("RssAnon:"));
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        peak.max(status_mb("RssAnon:"))
    });
    (stop, handle)
}

/// One measurement in this (fresh) process; prints `seconds samples rss_mb heap_mb`, and
/// the stages' wall times on standard error.
fn measure(source: &str, phase: &str, run: &Path, data: &Path, beams: &Path) {
    let out = std::env::temp_dir().join(format!("hotspot-bench-out-{}", std::process::id()));
    let inputs = inputs(source, run, data, &out);
    let (stop, heap) = watch_heap();
    let start = Instant::now();
    let (seconds, samples) = match phase {
        "read" => {
            // Decode every sample of the mapped channels in the reduction's block size.
            let set = StreamSet::open(&inputs.timestreams, None).unwrap();
            let map = hotspot::instrument::channels::ChannelMap::read(&inputs.channels).unwrap();
            let columns: Vec<usize> =
                map.channels.iter().map(|c| set.channels.iter().position(|n| n == &c.channel).unwrap()).collect();
            let block = (1e9 / (16.0 * columns.len() as f64)) as usize;
            let mut checksum = 0.0f64;
            for first in (0..set.frames()).step_by(block) {
                let frames = set.read(first..(first + block).min(set.frames()), &columns).unwrap();
                checksum += f64::from(frames.sum());
            }
            std::hint::black_box(checksum);
            // The provenance hashes run beside the decoding; the read is done when both are.
            std::hint::black_box(set.hashes().unwrap());
            (start.elapsed().as_secs_f64(), set.frames() * columns.len())
        }
        "fixed" | "auto" => {
            let clock_offset =
                if phase == "fixed" { ClockOffset::Fixed(0.0) } else { ClockOffset::Auto { range: 1.5 } };
            let outcome =
                reduce(&inputs, &ReduceConfig { clock_offset, ..Default::default() }, &hotspot::progress::Silent)
                    .unwrap()
                    .outcome;
            // The clock stops before the files are opened again just to count the samples.
            let seconds = start.elapsed().as_secs_f64();
            // Where the time went, for the parent to show (standard output carries numbers).
            eprintln!("stages: {}", outcome.timings.line());
            assert!(outcome.maps >= 32, "{outcome:?}");
            let set = StreamSet::open_for_samples(&inputs.timestreams, None).unwrap();
            (seconds, set.frames() * (outcome.channels_used + outcome.channels_flagged.values().sum::<usize>()))
        }
        "pipeline" => {
            let config = ReduceConfig::default();
            let outcome = reduce_report_publish(&inputs, &config, Some(beams), &hotspot::progress::Silent).unwrap();
            let seconds = start.elapsed().as_secs_f64();
            for stage in &outcome.timings.0 {
                eprintln!("stage {} {}", stage.stage, stage.seconds);
            }
            let fits = &outcome.fits.results;
            let converged = fits.iter().filter(|r| r.fit.status == hotspot::beam::fit::FitStatus::Converged).count();
            let reduced = &outcome.reduction.outcome;
            eprintln!(
                "fits {converged} of {} converged; mean offset {:?}; clock offset {:.4} s, 68 % {:.4?} s",
                fits.len(),
                outcome.fits.summary.map(|s| s.mean_offset),
                reduced.clock_offset,
                reduced.clock_offset_interval
            );
            let set = StreamSet::open_for_samples(&inputs.timestreams, None).unwrap();
            (seconds, set.frames() * (reduced.channels_used + reduced.channels_flagged.values().sum::<usize>()))
        }
        other => panic!("unknown phase {other}"),
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let heap = heap.join().unwrap();
    println!("{seconds} {samples} {} {heap}", status_mb("VmHWM:"));
    let _ = std::fs::remove_dir_all(&inputs.out);
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let side = env_usize("HOTSPOT_BENCH_SIDE", 25);
    let dir =
        std::env::var("HOTSPOT_BENCH_DIR").map_or_else(|_| std::env::temp_dir().join("hotspot-bench"), PathBuf::from);
    if let Ok(phase) = std::env::var("HOTSPOT_BENCH_PHASE") {
        let source = std::env::var("HOTSPOT_BENCH_SOURCE").unwrap_or_else(|_| "mce".into());
        let (run, data) = source_dirs(&dir, side, &source);
        measure(&source, &phase, &run, &data, &dir.join("beams.csv"));
        return;
    }
    std::fs::create_dir_all(&dir).unwrap();
    let sources = std::env::var("HOTSPOT_BENCH_SOURCES").unwrap_or_else(|_| "parquet,mce,netcdf".into());
    for source in sources.split(',') {
        prepare(&dir, side, if source == "netcdf" { "mce" } else { source });
        if source == "netcdf" && !prepare_archive(&dir, side) {
            continue;
        }
        let results = bench_source(source, &dir, side);
        if source == "parquet" {
            compare_with_numpy(&dir, side, &results);
        }
    }
}

/// Median seconds of each phase of one source.
struct PhaseTimes {
    read: f64,
    fixed: f64,
    pipeline: f64,
    /// The fit stage of the last `pipeline` run (the core reduction does not fit).
    fit: f64,
}

/// The phases on one input format, each in fresh processes.
fn bench_source(source: &str, dir: &Path, side: usize) -> PhaseTimes {
    let repeats = env_usize("HOTSPOT_BENCH_REPEATS", 3);
    let exe = std::env::current_exe().unwrap();
    let mut results = Vec::new();
    let mut fit = f64::NAN;
    for phase in ["read", "fixed", "auto", "pipeline"] {
        let mut last_stages: Vec<(String, f64)> = Vec::new();
        let mut notes = String::new();
        let runs: Vec<(f64, f64, f64, f64)> = (0..repeats)
            .map(|_| {
                let output = Command::new(&exe)
                    .env("HOTSPOT_BENCH_PHASE", phase)
                    .env("HOTSPOT_BENCH_SOURCE", source)
                    .env("HOTSPOT_BENCH_SIDE", side.to_string())
                    .env("HOTSPOT_BENCH_DIR", dir)
                    .output()
                    .unwrap();
                assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
                let text = String::from_utf8_lossy(&output.stdout);
                let v: Vec<f64> = text.split_whitespace().map(|x| x.parse().unwrap()).collect();
                let errors = String::from_utf8_lossy(&output.stderr);
                let stages: Vec<(String, f64)> = errors
                    .lines()
                    .filter_map(|l| l.strip_prefix("stage "))
                    .filter_map(|l| {
                        l.rsplit_once(' ').map(|(name, s)| (name.to_string(), s.parse().unwrap_or(f64::NAN)))
                    })
                    .collect();
                if !stages.is_empty() {
                    last_stages = stages;
                }
                if let Some(line) = errors.lines().find(|l| l.starts_with("stages: ") || l.starts_with("fits ")) {
                    notes = line.to_string();
                }
                (v[0], v[1], v[2], v[3])
            })
            .collect();
        let seconds = median(runs.iter().map(|r| r.0).collect());
        let samples = runs[0].1;
        let rss = median(runs.iter().map(|r| r.2).collect());
        let heap = median(runs.iter().map(|r| r.3).collect());
        println!(
            "{source:>7} {phase:>8}: {seconds:7.2} s (median of {repeats}; all {:?}), {:6.1} M samples/s, peak RSS {rss:.0} MB (heap {heap:.0} MB; the rest is the mapped input)",
            runs.iter().map(|r| (r.0 * 100.0).round() / 100.0).collect::<Vec<_>>(),
            samples / seconds / 1e6
        );
        if !notes.is_empty() {
            println!("{source:>7} {phase:>8}   {notes} (last run)");
        }
        if let Some(stage) = last_stages.iter().find(|s| s.0 == "fit") {
            fit = stage.1;
        }
        if !last_stages.is_empty() {
            let total: f64 = last_stages.iter().map(|s| s.1).sum();
            println!("{source:>7} {phase:>8}   stage          seconds   share (last run)");
            for (stage, s) in &last_stages {
                println!("{source:>7} {phase:>8}   {stage:<12} {s:9.3}  {:5.1} %", 100.0 * s / total);
            }
        }
        results.push(seconds);
    }
    println!(
        "{source}: {side}x{side} dwells: reduction / read = {:.2} (fixed clock offset), {:.2} (automatic); everything `reduce` does / read = {:.2}",
        results[1] / results[0],
        results[2] / results[0],
        results[3] / results[0]
    );
    PhaseTimes { read: results[0], fixed: results[1], pipeline: results[3], fit }
}

/// The numpy/scipy peer on the Parquet mirror: its time, its bare pyarrow read, and the
/// ratios hotspot is measured by.
fn compare_with_numpy(dir: &Path, side: usize, hotspot: &PhaseTimes) {
    let available =
        Command::new("python3").args(["-c", "import numpy, scipy, pyarrow"]).output().is_ok_and(|o| o.status.success());
    if !available {
        println!("numpy peer: skipped (python3 with numpy, scipy and pyarrow is needed)");
        return;
    }
    let (run, data) = source_dirs(dir, side, "parquet");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/numpy_reduce.py");
    let out = std::env::temp_dir().join(format!("hotspot-bench-numpy-{}", std::process::id()));
    let repeats = env_usize("HOTSPOT_BENCH_REPEATS", 3);
    let python = |args: &[&Path]| -> serde_json::Value {
        let output = Command::new("python3").arg(&script).args(args).output().unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        serde_json::from_slice(&output.stdout).unwrap()
    };
    let (file, channels) = (data.join("timestreams.parquet"), data.join("channels.csv"));
    let runs: Vec<serde_json::Value> = (0..repeats).map(|_| python(&[&file, &channels, &run, &out])).collect();
    let _ = std::fs::remove_dir_all(&out);
    // The baseline read alone, each in a fresh process (file in the page cache, as for
    // hotspot's repeated runs).
    let bare_runs: Vec<f64> = (0..repeats.max(5))
        .map(|_| python(&[Path::new("--bare-read"), &file, &channels])["bare_read_s"].as_f64().unwrap())
        .collect();
    let total = median(runs.iter().map(|r| r["total_s"].as_f64().unwrap()).collect());
    let bare = median(bare_runs.clone());
    let last = runs.last().unwrap();
    // Without its clock search the peer does what hotspot's fixed-offset reduction and fit do.
    let given_clock =
        median(runs.iter().map(|r| r["total_s"].as_f64().unwrap() - r["stages"]["clock"].as_f64().unwrap()).collect());
    println!(
        "numpy peer: {total:.2} s (median of {repeats}; {} of {} maps fitted; clock offset {:.4} s, 68 % {}), stages of the last run: {}",
        last["converged"], last["maps"], last["clock_offset_s"].as_f64().unwrap_or(f64::NAN), last["clock_interval_s"], last["stages"]
    );
    println!(
        "pyarrow bare read of the same columns, alone in a fresh process: {bare:.2} s (median; all {bare_runs:.2?})"
    );
    println!(
        "parquet: core reduction / bare pyarrow read = {:.2}; hotspot read / bare pyarrow read = {:.2}; everything `reduce` does (with the report, its FITS and figures, and the recording, which the peer does not make) is {:.1}x faster than the numpy peer",
        hotspot.fixed / bare,
        hotspot.read / bare,
        total / hotspot.pipeline
    );
    println!(
        "parquet: like for like, with a given clock offset: hotspot's reduction and fit {:.2} s, the peer without its clock search {given_clock:.2} s: {:.1}x faster",
        hotspot.fixed + hotspot.fit,
        given_clock / (hotspot.fixed + hotspot.fit)
    );
}
