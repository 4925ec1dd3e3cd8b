//! The mutation suite: every parser's entry point (photographs and camera files included),
//! fed thousands of broken versions of a valid input (`common::mutate`), must return `Ok`
//! or an `Err` naming the mutated file — never panic, hang, ask for absurd memory, or
//! refuse without saying which file. Cases run in-process under `catch_unwind`, with an
//! allocation cap (a refused allocation aborts the binary, naming the case) and a watchdog
//! (a case over its time budget aborts likewise). Fixed seeds make `cargo test` run the
//! same cases every time; `HOTSPOT_MUTATIONS=N` multiplies their number and
//! `HOTSPOT_MUTATION_SEED` changes them, for longer sweeps.

use crate::common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use crate::common::mutate::{mutants, scaled, seed, Shape};
use crate::common::path_str;

/// Largest single allocation and largest total live heap a case may ask for. Every input
/// here is under a few MB; a parser that sizes a buffer from a corrupt header must refuse
/// before allocating, not ask for gigabytes.
const LARGEST_ALLOCATION: usize = 512 << 20;
const LARGEST_HEAP: usize = 3 << 30;
/// A case slower than this is a hang (the slowest real case takes well under a second).
const CASE_BUDGET: Duration = Duration::from_secs(30);

static LIVE: AtomicUsize = AtomicUsize::new(0);

struct CappedAllocator;

// SAFETY: forwards to the system allocator; only refuses (returns null) over the caps.
unsafe impl GlobalAlloc for CappedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !reserve(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc(layout) };
        if p.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() && !reserve(new_size - layout.size()) {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if p.is_null() {
            if new_size > layout.size() {
                LIVE.fetch_sub(new_size - layout.size(), Ordering::Relaxed);
            }
        } else if new_size < layout.size() {
            LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
        }
        p
    }
}

/// Counts `size` more bytes against the caps, or refuses, naming the running cases.
fn reserve(size: usize) -> bool {
    let live = LIVE.fetch_add(size, Ordering::Relaxed) + size;
    if size <= LARGEST_ALLOCATION && live <= LARGEST_HEAP {
        return true;
    }
    LIVE.fetch_sub(size, Ordering::Relaxed);
    // No allocation here: the message is written from a fixed buffer.
    let mut stderr = std::io::stderr();
    let _ = stderr.write_all(b"\nmutation suite: allocation over the cap refused during case(s):\n");
    if let Ok(running) = RUNNING.try_lock() {
        for (case, _) in running.iter().flatten() {
            let _ = stderr.write_all(case.as_bytes());
            let _ = stderr.write_all(b"\n");
        }
    }
    false
}

#[global_allocator]
static ALLOCATOR: CappedAllocator = CappedAllocator;

/// The case each test thread is running and since when, for the watchdog and the
/// allocator's message (a fixed number of slots, so registering a case never allocates
/// inside the lock's holder beyond the case name).
static RUNNING: Mutex<[Option<(String, Instant)>; 32]> = Mutex::new([const { None }; 32]);

fn watchdog() {
    static STARTED: OnceLock<()> = OnceLock::new();
    STARTED.get_or_init(|| {
        std::thread::spawn(|| loop {
            std::thread::sleep(Duration::from_millis(250));
            let running = RUNNING.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((case, since)) = running.iter().flatten().find(|(_, since)| since.elapsed() > CASE_BUDGET) {
                eprintln!("mutation suite: case ran over {CASE_BUDGET:?} (a hang): {case} (since {since:?})");
                std::process::abort();
            }
        });
    });
}

/// Runs one case under the watchdog and `catch_unwind`; a panic is returned as a message.
fn run_case(slot: usize, case: String, body: impl FnOnce()) -> Option<String> {
    if std::env::var_os("HOTSPOT_MUTATION_VERBOSE").is_some() {
        let live = LIVE.load(Ordering::Relaxed) >> 20;
        let _ = std::io::stderr().write_all(format!("[{live} MiB live] {case}\n").as_bytes());
    }
    RUNNING.lock().unwrap_or_else(|e| e.into_inner())[slot] = Some((case.clone(), Instant::now()));
    let outcome = catch_unwind(AssertUnwindSafe(body));
    RUNNING.lock().unwrap_or_else(|e| e.into_inner())[slot] = None;
    outcome.err().map(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        format!("{case}: panicked: {message}")
    })
}

/// What an entry point made of its input: accepted, or refused with the message.
type Outcome = Result<(), String>;

fn outcome<T>(result: hotspot::Result<T>) -> Outcome {
    result.map(drop).map_err(|e| e.to_string())
}

/// A parser under test: its name, the valid input it starts from, the file name the input
/// must have, and the entry point (any `Result` is fine; only a panic fails).
struct Target {
    name: &'static str,
    original: Vec<u8>,
    shape: Shape,
    cases: usize,
    /// Where the mutated bytes are written, relative to the case's folder.
    file: &'static str,
    /// Files the case folder holds besides the mutated one (relative path, bytes).
    beside: Vec<(&'static str, Vec<u8>)>,
    entry: fn(&Path, &Path) -> Outcome,
}

/// Writes a case's folder: the files beside the mutated one, then the mutated bytes.
fn lay_out(dir: &Path, target: &Target, bytes: &[u8]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for (name, content) in &target.beside {
        let path = dir.join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, content).unwrap();
    }
    let file = dir.join(target.file);
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    std::fs::write(&file, bytes).unwrap();
    file
}

/// Every case of every target, in order; returns (cases run, failures, per-target lines).
/// Each target's unmutated input must be accepted first: a suite whose every case fails
/// for a reason of its own making would test nothing.
fn sweep(slot: usize, targets: Vec<Target>) -> (usize, Vec<String>, Vec<String>) {
    watchdog();
    let root = tempfile::tempdir().unwrap();
    let (mut ran, mut failures, mut lines) = (0, Vec::new(), Vec::new());
    for (t, target) in targets.iter().enumerate() {
        let valid = root.path().join(format!("{}-valid", target.name));
        let file = lay_out(&valid, target, &target.original);
        if let Err(e) = (target.entry)(&file, &valid) {
            panic!("{}: the unmutated input is refused: {e}", target.name);
        }
        let seed = seed() ^ (t as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let mut accepted = 0;
        let count = scaled(target.cases);
        for (k, mutant) in mutants(&target.original, target.shape, seed, count).enumerate() {
            let dir = root.path().join(format!("{}-{k}", target.name));
            let file = lay_out(&dir, target, &mutant.bytes);
            let case =
                format!("{} case {k} (seed {seed:#x}) in {}: {}", target.name, dir.display(), mutant.description);
            let mut result: Outcome = Ok(());
            if let Some(failure) = run_case(slot, case.clone(), || result = (target.entry)(&file, &dir)) {
                failures.push(failure);
            }
            if let Some(problem) = unlocated(target.file, &result) {
                failures.push(format!("{case}: {problem}"));
            }
            let ok = result.is_ok();
            accepted += usize::from(ok);
            ran += 1;
            if std::env::var_os("HOTSPOT_MUTATION_KEEP").is_none() {
                let _ = std::fs::remove_dir_all(&dir);
            }
        }
        lines.push(format!("  {}: {count} cases, {accepted} accepted, {} refused", target.name, count - accepted));
    }
    (ran, failures, lines)
}

/// A refusal must say which file it is about: the mutated one, by name (any path to it
/// will do). Returns what is wrong with an outcome that does not.
fn unlocated(file: &str, outcome: &Outcome) -> Option<String> {
    match outcome {
        Err(message) if !message.contains(file) => Some(format!("refused without naming {file}: {message}")),
        _ => None,
    }
}

#[test]
fn a_refusal_that_does_not_name_its_file_is_a_failure() {
    assert!(unlocated("plan.csv", &Err("expected a number, found \"x\"".into())).is_some());
    assert!(unlocated("plan.csv", &Err("/tmp/case-3/profile.csv, line 2: bad".into())).is_some(), "another file");
    assert!(unlocated("plan.csv", &Err("/tmp/case-3/plan.csv, line 2, column 'x': bad".into())).is_none());
    assert!(unlocated("plan.csv", &Ok(())).is_none());
}

/// Prints the count past the test harness's capture (so `cargo test` shows it) and fails
/// on any panic.
fn report(suite: &str, started: Instant, (ran, failures, lines): (usize, Vec<String>, Vec<String>)) {
    let line = format!(
        "mutation suite, {suite}: {ran} cases in {:.1} s, {} failed (panicked or unlocated)\n{}\n",
        started.elapsed().as_secs_f64(),
        failures.len(),
        lines.join("\n")
    );
    let _ = std::io::stderr().write_all(line.as_bytes());
    assert!(ran > 0);
    assert!(
        failures.is_empty(),
        "{} of {ran} cases panicked or were refused without naming their file:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

fn read(path: impl AsRef<Path>) -> Vec<u8> {
    std::fs::read(path.as_ref()).unwrap_or_else(|e| panic!("{}: {e}", path.as_ref().display()))
}

/// Real files of a small measurement made once per test binary: a simulated run, its
/// synthetic timestreams (MCE and Parquet) and their reduction.
struct Made {
    run: PathBuf,
    synth: PathBuf,
    reduced: PathBuf,
    _dir: tempfile::TempDir,
}

fn made() -> &'static Made {
    static MADE: OnceLock<Made> = OnceLock::new();
    MADE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let run = common::simulated_run(
            dir.path(),
            &["snake", "--geometry", "K1", "--nx", "4", "--ny", "3", "--span", "0.12,0.08", "--center", "0.29,0.23"],
        );
        let beams = dir.path().join("beams.csv");
        std::fs::write(&beams, BEAMS).unwrap();
        let synth = dir.path().join("synth");
        common::synthesize(&run, &beams, &synth, &["--feeds", "0", "--specs", "0-1", "--pols", "0"]);
        let reduced = dir.path().join("reduced");
        let timestreams = synth.join("timestreams.parquet");
        let output = common::hotspot(&[
            "reduce",
            "--timestreams",
            path_str(&timestreams),
            "--channels",
            path_str(&synth.join("channels.csv")),
            "--run",
            path_str(&run),
            "--out",
            path_str(&reduced),
            "--predicted",
            path_str(&beams),
            // The synthetic clock is exact: the products are what is mutated, not the search.
            "--clock-offset",
            "0",
        ]);
        assert!(output.status.success(), "{}", common::stderr(&output));
        Made { run, synth, reduced, _dir: dir }
    })
}

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.29,0.23,0.10,0.08,0.4\n";

fn k1() -> hotspot::setup::Setup {
    hotspot::setup::Setup::load("K1", None).unwrap()
}

/// A plan (or reference profile) read, then checked against K1's workspace and statics.
fn read_and_check_plan(file: &Path, _: &Path) -> Outcome {
    let plan = hotspot::plan::io::read_plan(file).map_err(|e| e.to_string())?;
    let setup = k1();
    let _ = hotspot::plan::check::check_plan(&plan, &setup.kinematics(), &setup.rig);
    Ok(())
}

#[test]
fn set_up_files_and_plans_never_panic() {
    use hotspot::plan::check::check_plan;
    let started = Instant::now();
    let m = made();
    let fixture = |p: &str| read(common::fixture(p));
    let targets = vec![
        Target {
            name: "geometry",
            original: fixture("hotspot/geometry_K1.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "geometry.csv",
            beside: vec![],
            entry: |file, _| {
                let geometry = hotspot::geometry::Geometry::from_csv(file).map_err(|e| e.to_string())?;
                // What a geometry is used for first: a plan around the frame centre, checked
                // against the frame's kinematics and statics.
                let setup = hotspot::setup::Setup { geometry, rig: hotspot::rig::Rig::default() };
                let circle = hotspot::plan::request::PatternRequest::Circle { center: None, radius: 0.05, n: 8 };
                if let Ok(plan) = hotspot::plan::request::build_plan(&setup, &circle, None) {
                    let _ = check_plan(&plan, &setup.kinematics(), &setup.rig);
                }
                Ok(())
            },
        },
        Target {
            name: "rig",
            original: read(common::repo_file("data/rig/reference.toml")),
            shape: Shape::Text,
            cases: 300,
            file: "rig.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::rig::Rig::from_toml_file(file)),
        },
        Target {
            name: "plan",
            original: read(m.run.parent().unwrap().join("plan.csv")),
            shape: Shape::Text,
            cases: 300,
            file: "plan.csv",
            beside: vec![],
            entry: read_and_check_plan,
        },
        Target {
            name: "reference profile",
            original: fixture("hotspot/profile_circle_frame.csv"),
            shape: Shape::Text,
            cases: 200,
            file: "profile.csv",
            beside: vec![],
            entry: read_and_check_plan,
        },
        Target {
            name: "batch TOML",
            original: b"[[job]]\nname = \"K1\"\ntimestreams = [\"a.parquet\"]\nchannels = \"c.csv\"\nrun = \"run\"\n\
                        out = \"out\"\nspecs = [0, 1]\npols = [0]\n\n[[job]]\nname = \"K2\"\ntimestreams = [\"b.parquet\"]\n\
                        channels = \"c.csv\"\nrun = \"run2\"\nout = \"out2\"\n"
                .to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "jobs.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::pipeline::batch::read_jobs(file)),
        },
        Target {
            name: "driver commands",
            original: b"/1m50h10V50000L5000R\n/2A1000R\n/_T\n/1?0\n/3P2000R\n/4aE1000R\n/1z-250R\n".to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "commands.txt",
            beside: vec![],
            entry: |file, _| {
                use hotspot::hardware::protocol::{parse_commands, split_frame};
                let text = String::from_utf8_lossy(&std::fs::read(file).unwrap()).into_owned();
                let mut all = true;
                for line in text.lines() {
                    let _ = hotspot::hardware::emitter::parse_command(line);
                    all &= split_frame(line).is_some_and(|(_, command)| parse_commands(command).is_ok());
                }
                if all { Ok(()) } else { Err(format!("{}: a command line refused", file.display())) }
            },
        },
    ];
    report("set-up files and plans", started, sweep(0, targets));
}

#[test]
fn run_directories_and_positions_never_panic() {
    let started = Instant::now();
    let m = made();
    let run_file = |name: &str| read(m.run.join(name));
    let beside = |skip: &str| -> Vec<(&'static str, Vec<u8>)> {
        ["run.toml", "dwells.csv", "chop_edges.csv", "sim_truth.csv"]
            .into_iter()
            .filter(|n| *n != skip)
            .map(|n| (n, run_file(n)))
            .collect()
    };
    let run_entry: fn(&Path, &Path) -> Outcome = |_, dir| {
        let log = hotspot::rundir::read_run_log(dir);
        let _ = hotspot::rundir::RunMeta::read(dir);
        let _ = hotspot::rundir::read_truth(dir);
        outcome(log)
    };
    let truth = run_file("sim_truth.csv");
    let measured: String = String::from_utf8_lossy(&truth).replace("x_true_m,y_true_m", "x_m,y_m");
    let targets = vec![
        Target {
            name: "dwells.csv",
            original: run_file("dwells.csv"),
            shape: Shape::Text,
            cases: 400,
            file: "dwells.csv",
            beside: beside("dwells.csv"),
            entry: run_entry,
        },
        Target {
            name: "chop_edges.csv",
            original: run_file("chop_edges.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "chop_edges.csv",
            beside: beside("chop_edges.csv"),
            entry: run_entry,
        },
        Target {
            name: "run.toml",
            original: run_file("run.toml"),
            shape: Shape::Text,
            cases: 300,
            file: "run.toml",
            beside: beside("run.toml"),
            entry: |_, dir| outcome(hotspot::rundir::RunMeta::read(dir)),
        },
        Target {
            name: "measured positions",
            original: measured.into_bytes(),
            shape: Shape::Text,
            cases: 300,
            file: "measured.csv",
            beside: vec![("plan.csv", read(m.run.parent().unwrap().join("plan.csv")))],
            entry: |file, dir| {
                let measured = hotspot::accuracy::read_measured(file, [0.0; 3]).map_err(|e| e.to_string())?;
                let plan = hotspot::plan::io::read_plan(&dir.join("plan.csv")).unwrap();
                let _ = hotspot::accuracy::analyse(&plan, &measured, file);
                let samples = hotspot::accuracy::field::ErrorSamples::of_run(&plan, &measured);
                let _ = hotspot::accuracy::field::ErrorField::fit(&samples, 1e-3);
                Ok(())
            },
        },
        Target {
            name: "error field",
            original: b"x_m,y_m,dx_m,dy_m\n0.2,0.2,0.001,0\n0.3,0.2,0,0.001\n0.3,0.3,-0.001,0\n0.2,0.3,0,-0.001\n"
                .to_vec(),
            shape: Shape::Text,
            cases: 300,
            file: "error_field.csv",
            beside: vec![],
            entry: |file, _| {
                let samples = hotspot::accuracy::field::ErrorSamples::read(file).map_err(|e| e.to_string())?;
                if let Ok(field) = hotspot::accuracy::field::ErrorField::fit(&samples, 1e-3) {
                    let _ = field.error_at(hotspot::geometry::Point::new(0.25, 0.25));
                }
                Ok(())
            },
        },
    ];
    report("run directories and positions", started, sweep(1, targets));
}

/// 64 frames in the synthetic runfile's layout (4 cards of 33 × 8, data mode 1): small
/// enough that each case decodes it in milliseconds.
fn small_flat_file() -> Vec<u8> {
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut bytes = Vec::new();
    let mut writer = FlatWriter::new(&mut bytes, layout.clone(), 33, 92, 165);
    for frame in 0..64u32 {
        let values: Vec<f64> =
            (0..layout.channel_count()).map(|c| (f64::from(frame) * 0.3 + c as f64).sin() * 1e3).collect();
        writer.write_frame(frame, 1000 + frame as i32, &writer.encode(&values)).unwrap();
    }
    drop(writer);
    bytes
}

/// The second telemetry log of the fixture sequence (the first is the one mutated).
const SECOND_LOG: &str = "hotspot_2026-05-28_20-27-33.hdf5";

#[test]
fn detector_files_never_panic() {
    use hotspot::instrument::inspect::describe;
    let started = Instant::now();
    let m = made();
    let runfile = read(m.synth.join("mce0.dat.run"));
    let flat_file = small_flat_file();
    let targets = vec![
        Target {
            name: "channel map",
            original: read(m.synth.join("channels.csv")),
            shape: Shape::Text,
            cases: 300,
            file: "channels.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::channels::ChannelMap::read(file)),
        },
        Target {
            name: "channel layout",
            original: read(common::fixture("time_channel_map_pol0.csv")),
            shape: Shape::Text,
            cases: 60,
            file: "layout.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::channels::ChannelMap::time_from_layout(file)),
        },
        Target {
            name: "sync table",
            original: b"sync,t\n100,1780000000.0\n200,1780000001.0\n300,1780000002.0\n".to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "sync.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::FrameTiming::read_sync_table(file)),
        },
        Target {
            name: "MCE runfile (real)",
            original: read(common::fixture("mce/time_iteration_1.run")),
            shape: Shape::Text,
            cases: 300,
            file: "real.run",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::runfile::Runfile::read(file)),
        },
        Target {
            name: "MCE runfile + flat file",
            original: runfile.clone(),
            shape: Shape::Text,
            cases: 200,
            file: "mce0.dat.run",
            beside: vec![("mce0.dat", flat_file.clone())],
            entry: |_, dir| outcome(describe(&dir.join("mce0.dat"), None, None, 0)),
        },
        Target {
            name: "MCE flat file",
            original: flat_file,
            shape: Shape::Binary,
            cases: 200,
            file: "mce0.dat",
            beside: vec![("mce0.dat.run", runfile)],
            entry: |file, _| outcome(describe(file, None, None, 0)),
        },
        Target {
            name: "Parquet timestreams",
            original: read(m.synth.join("timestreams.parquet")),
            shape: Shape::Binary,
            cases: 200,
            file: "timestreams.parquet",
            beside: vec![],
            entry: |file, _| {
                let set = hotspot::instrument::stream::StreamSet::open(&[file.to_path_buf()], None)
                    .map_err(|e| e.to_string())?;
                let _ = set.read_all();
                outcome(describe(file, None, None, 0))
            },
        },
        Target {
            name: "TIME netCDF archive",
            original: read(common::fixture("netcdf/measurement/archive/raw_mce_2026-05-28T20:27:40.nc")),
            shape: Shape::Binary,
            cases: 40,
            file: "raw_mce_2026-05-28T20:27:40.nc",
            beside: vec![],
            entry: |file, _| outcome(describe(file, None, None, 0)),
        },
        Target {
            name: "reference telemetry (HDF5)",
            original: read(common::fixture("hotspot_log/measurement/hotspot_2026-05-28_20-26-37.hdf5")),
            shape: Shape::Binary,
            cases: 80,
            file: "hotspot_2026-05-28_20-26-37.hdf5",
            beside: vec![
                ("profile.csv", read(common::fixture("hotspot_log/measurement/profile.csv"))),
                (SECOND_LOG, read(common::fixture(&format!("hotspot_log/measurement/{SECOND_LOG}")))),
            ],
            entry: |file, dir| {
                let setup = k1();
                let out = dir.join("imported");
                outcome(hotspot::telemetry::import_hotspot_log(
                    &[file.to_path_buf(), dir.join(SECOND_LOG)],
                    &dir.join("profile.csv"),
                    &setup.geometry,
                    &setup.rig,
                    &out,
                ))
            },
        },
    ];
    report("detector files", started, sweep(2, targets));
}

#[test]
fn beams_and_reduction_products_never_panic() {
    use hotspot::beam::optics::field::{Placement, SampledField};
    use hotspot::beam::optics::zbf::BeamFile;
    use hotspot::beam::optics::Complex64;
    let started = Instant::now();
    let m = made();
    let dir = tempfile::tempdir().unwrap();
    let zbf = dir.path().join("beam.zbf");
    let data = ndarray::Array2::from_shape_fn((16, 16), |(iy, ix)| {
        let r2 = (ix as f64 - 7.5).powi(2) + (iy as f64 - 7.5).powi(2);
        Complex64::new((-r2 / 20.0).exp(), 0.0)
    });
    let field = SampledField { dx: 2e-3, dy: 2e-3, wavelength: 1e-3, data, placement: Placement::identity() };
    BeamFile::from_field(&field).write(&zbf).unwrap();
    let surface = "[source]\norigin_m = [0.0, 0.0, 0.0]\nrotation_deg = [0.0, 0.0, 0.0]\n\n[target]\n\
                   origin_m = [0.0, 0.0, 0.2]\nrotation_deg = [0.0, 20.0, 0.0]\nsag = { kind = \"conic\", radius = 1.2, conic = 0.0 }\n\
                   points = [8, 8]\npitch_m = [0.004, 0.004]\ncenter_m = [0.0, 0.0]\n\n[output]\nfeed = 0\npol = 0\n\
                   mirror_origin_m = [0.29, 0.23]\nmirror_rotation_deg = 0.0\nkernel = \"exact\"\n";
    let predict: fn(&Path, &Path) -> Outcome = |_, dir| {
        let out = dir.join("predicted.csv");
        let source = dir.join("beam.zbf");
        let surface = dir.join("surface.toml");
        outcome(hotspot::beam::optics::predict::predict(
            &[source],
            &[],
            &surface,
            &out,
            false,
            &hotspot::progress::Silent,
        ))
    };
    let reduced = |name: &str| read(m.reduced.join(name));
    let mut gridded = String::from("feed,pol,x_m,y_m,intensity\n");
    for row in 0..9 {
        for col in 0..9 {
            let (x, y) = (0.25 + 0.01 * f64::from(col), 0.19 + 0.01 * f64::from(row));
            // An elliptical beam: a circular one leaves its axis angle undetermined.
            let r2 = ((x - 0.29f64) / 0.015).powi(2) + ((y - 0.23f64) / 0.011).powi(2);
            gridded.push_str(&format!("0,0,{x:.3},{y:.3},{:.6}\n", (-r2 / 2.0).exp()));
        }
    }
    let targets = vec![
        Target {
            name: "ZBF",
            original: read(&zbf),
            shape: Shape::Binary,
            cases: 200,
            file: "beam.zbf",
            beside: vec![("surface.toml", surface.as_bytes().to_vec())],
            entry: predict,
        },
        Target {
            name: "predict surface TOML",
            original: surface.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 300,
            file: "surface.toml",
            beside: vec![("beam.zbf", read(&zbf))],
            entry: predict,
        },
        Target {
            name: "predicted beams (Gaussian table)",
            original: BEAMS.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "beams.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::predicted::read_predicted(file)),
        },
        Target {
            name: "predicted beams (gridded)",
            original: gridded.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "predicted.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::predicted::read_predicted(file)),
        },
        Target {
            name: "maps.parquet",
            original: reduced("maps.parquet"),
            shape: Shape::Binary,
            cases: 150,
            file: "maps.parquet",
            beside: vec![],
            entry: |file, dir| {
                let maps = hotspot::reduce::products::Maps::read(file).map_err(|e| e.to_string())?;
                let results = hotspot::beam::results::fit_all(&maps.samples(), &[], &maps.weights, 5.0).results;
                for image in maps.images() {
                    let result = results.iter().find(|r| r.feed == image.feed && r.pol == image.pol);
                    let _ = hotspot::publish::maps::plot_map(&dir.join("map.png"), &image, result, "K1", Some(0.0185));
                }
                Ok(())
            },
        },
        Target {
            name: "lockin.parquet",
            original: reduced("lockin.parquet"),
            shape: Shape::Binary,
            cases: 150,
            file: "lockin.parquet",
            beside: vec![],
            entry: |file, _| outcome(hotspot::reduce::products::read_lockin(file)),
        },
        Target {
            name: "fits.csv",
            original: reduced("fits.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "fits.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::results::read_fits(file)),
        },
        Target {
            name: "provenance.json",
            original: reduced("provenance.json"),
            shape: Shape::Text,
            cases: 300,
            file: "provenance.json",
            beside: vec![],
            entry: |file, _| outcome(hotspot::reduce::products::Provenance::read(file)),
        },
    ];
    report("beams and reduction products", started, sweep(3, targets));
}

#[test]
fn photographs_and_camera_files_never_panic() {
    use hotspot::photo::board::BoardSpec;
    use hotspot::photo::calibrate::observe_board;
    use hotspot::photo::charuco::BoardGeometry;
    use hotspot::photo::detect::CodeBook;
    use hotspot::photo::dictionary::Dictionary;
    use hotspot::photo::raster::Raster;
    let started = Instant::now();
    let camera = "[camera]\nwidth = 4032\nheight = 3024\nfx = 3050.0\nfy = 3046.0\ncx = 2015.5\ncy = 1511.5\n\
                  distortion = [0.11, -0.24, 0.0006, -0.0004, 0.09, 0.03, -0.02, 0.04]\n\n[calibration]\nrms_px = 0.1\n";
    let board = toml::to_string(&BoardSpec::default()).unwrap();
    // Mutated photographs are decoded and, when they decode, searched for the board: the
    // detector must survive whatever pixels a damaged file still yields.
    let photograph: fn(&Path, &Path) -> Outcome = |file, _| {
        let image = Raster::load(file).map_err(|e| e.to_string())?;
        let view = observe_board(
            &image,
            &CodeBook::new(&Dictionary::dict_4x4_1000()),
            &BoardGeometry::new(&BoardSpec::default()),
        );
        let _ = view.corners.ids.len();
        Ok(())
    };
    let targets = vec![
        Target {
            name: "photograph (PNG)",
            original: read(common::fixture("opencv/marker_998_240px.png")),
            shape: Shape::Binary,
            cases: 150,
            file: "IMG_0001.png",
            beside: vec![],
            entry: photograph,
        },
        Target {
            name: "photograph (JPEG with EXIF)",
            original: read(common::fixture("exif/phone_offset.jpg")),
            shape: Shape::Binary,
            cases: 200,
            file: "IMG_0002.jpg",
            beside: vec![],
            entry: |file, _| {
                // Its capture time (for `photo measure --run`) and its pixels.
                let _ = hotspot::photo::capture_time::capture_time(file, Some(0.0));
                outcome(Raster::load(file))
            },
        },
        Target {
            name: "camera.toml",
            original: camera.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "camera.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::photo::camera::Camera::read(file)),
        },
        Target {
            name: "board.toml",
            original: board.into_bytes(),
            shape: Shape::Text,
            cases: 200,
            file: "board.toml",
            beside: vec![],
            entry: |file, _| {
                let spec = BoardSpec::read(file).map_err(|e| e.to_string())?;
                // What a board file is used for: its geometry, and drawing it small.
                let _ = BoardGeometry::new(&spec);
                outcome(hotspot::photo::board::render_board(&spec, 0.5))
            },
        },
    ];
    report("photographs and camera files", started, sweep(4, targets));
}
