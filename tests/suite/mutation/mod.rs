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

mod detectors;
mod photos;
mod products;
mod runs;
mod setup;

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
