//! Reduction throughput on a full-size synthetic mirror: 1920 channels (16 feeds × 2 pols
//! × 60 spectral channels, two MCE flat files), a 25 × 25 dwell map, 100 Hz — about 0.5 G
//! samples. Prints, as medians of fresh processes, the time merely to read (decode) the
//! input block by block, the reduction's wall time with a fixed and with an automatic clock
//! offset, samples per second, peak RSS (and of it the heap), and the ratio reduction ÷ read.
//! Reading includes opening the files: the frame scan with checksums and the SHA-256 the
//! provenance records.
//!
//! The same mirror as TIME's netCDF archives (both MCEs, 100 Hz, a file every 100 s; about
//! 4 GB of f8 at side 25) is written by `benches/time_archive.py` where python3 has numpy
//! and netCDF4, and measured the same way; without them that source is skipped, saying so.
//!
//! `cargo bench --bench reduction`. `HOTSPOT_BENCH_SIDE` sets the map side (default 25),
//! `HOTSPOT_BENCH_REPEATS` the repeats (default 3), `HOTSPOT_BENCH_SOURCES` the inputs
//! (default `mce,netcdf`), `HOTSPOT_BENCH_DIR` where the synthetic data are kept between
//! runs (default: the system temporary directory).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use hotspot::csvio::{fmt_f64, write_csv};
use hotspot::instrument::stream::StreamSet;
use hotspot::instrument::synth::{synthesize, SynthConfig, SynthFormat};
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

fn prepare(dir: &Path, side: usize) -> (PathBuf, PathBuf) {
    let (run, data) = (dir.join(format!("run{side}")), dir.join(format!("data{side}")));
    if !data.join("channels.csv").exists() {
        let start = Instant::now();
        write_run(&run, side);
        write_beams(&dir.join("beams.csv"));
        let config =
            SynthConfig { format: SynthFormat::Mce, snr: 1.0, knee: 0.1, spikes: 1e-5, dead: 20, ..Default::default() };
        synthesize(&run, &dir.join("beams.csv"), &data, &config).unwrap();
        eprintln!("generated {} in {:.1} s", data.display(), start.elapsed().as_secs_f64());
    }
    (run, data)
}

/// Writes the mirror as netCDF archives beside the flat files, once; false (and says why)
/// where python3 lacks numpy or netCDF4.
fn prepare_archive(dir: &Path, side: usize) -> bool {
    let (run, data) = (dir.join(format!("run{side}")), dir.join(format!("data{side}")));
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

fn inputs(run: &Path, data: &Path, out: &Path) -> ReduceInputs {
    let netcdf = std::env::var("HOTSPOT_BENCH_SOURCE").is_ok_and(|s| s == "netcdf");
    ReduceInputs {
        timestreams: if netcdf {
            vec![data.join("archive")]
        } else {
            vec![data.join("mce0.dat"), data.join("mce1.dat")]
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

/// One measurement in this (fresh) process; prints `seconds samples rss_mb`.
fn measure(phase: &str, run: &Path, data: &Path) {
    let inputs = inputs(run, data, &std::env::temp_dir().join(format!("hotspot-bench-out-{}", std::process::id())));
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
            let set = StreamSet::open(&inputs.timestreams, None).unwrap();
            (seconds, set.frames() * (outcome.channels_used + outcome.channels_flagged.values().sum::<usize>()))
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
        let (run, data) = (dir.join(format!("run{side}")), dir.join(format!("data{side}")));
        measure(&phase, &run, &data);
        return;
    }
    std::fs::create_dir_all(&dir).unwrap();
    prepare(&dir, side);
    let sources = std::env::var("HOTSPOT_BENCH_SOURCES").unwrap_or_else(|_| "mce,netcdf".into());
    for source in sources.split(',') {
        if source == "netcdf" && !prepare_archive(&dir, side) {
            continue;
        }
        bench_source(source, &dir, side);
    }
}

/// The three phases on one input format, each in fresh processes.
fn bench_source(source: &str, dir: &Path, side: usize) {
    let repeats = env_usize("HOTSPOT_BENCH_REPEATS", 3);
    let exe = std::env::current_exe().unwrap();
    let mut results = Vec::new();
    for phase in ["read", "fixed", "auto"] {
        let mut last_stages = String::new();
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
                let stages = String::from_utf8_lossy(&output.stderr);
                if let Some(line) = stages.lines().find(|l| l.starts_with("stages: ")) {
                    last_stages = line.to_string();
                }
                (v[0], v[1], v[2], v[3])
            })
            .collect();
        let seconds = median(runs.iter().map(|r| r.0).collect());
        let samples = runs[0].1;
        let rss = median(runs.iter().map(|r| r.2).collect());
        let heap = median(runs.iter().map(|r| r.3).collect());
        println!(
            "{source:>6} {phase:>5}: {seconds:7.2} s (median of {repeats}; all {:?}), {:6.1} M samples/s, peak RSS {rss:.0} MB (heap {heap:.0} MB; the rest is the mapped input)",
            runs.iter().map(|r| (r.0 * 100.0).round() / 100.0).collect::<Vec<_>>(),
            samples / seconds / 1e6
        );
        if !last_stages.is_empty() {
            println!("{source:>6} {phase:>5}   {last_stages} (last run)");
        }
        results.push(seconds);
    }
    println!(
        "{source}: {side}x{side} dwells, 1920 channels: reduction / read = {:.2} (fixed clock offset), {:.2} (automatic)",
        results[1] / results[0],
        results[2] / results[0]
    );
}
