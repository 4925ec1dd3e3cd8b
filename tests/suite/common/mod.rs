//! Helpers shared by the integration tests: fixture paths and running the binary.

pub mod mutate;
pub mod reduction;
pub mod schema;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A real file from the field, vendored under `tests/fixtures/` (provenance in its README).
pub fn fixture(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(relative)
}

/// Says on the console that `test` did not run (or not all of it) and why, as one line
/// `SKIPPED: <test>: <why>` that `.ci/run` counts. Written to the process's standard error
/// directly: the test harness captures `eprintln!` (and shows it only for failing tests),
/// so a skip reported that way would pass unseen.
pub fn skipped(test: &str, why: &str) {
    let _ = writeln!(std::io::stderr(), "SKIPPED: {test}: {why}");
}

/// Whether the long studies run too (`HOTSPOT_LONG_TESTS=1`): hundreds of realisations and
/// full-size photographs, each the same assertion as its everyday form with more statistics.
/// `cargo test` alone runs every behavioural check at the size the assertion needs.
pub fn long_tests() -> bool {
    std::env::var_os("HOTSPOT_LONG_TESTS").is_some_and(|v| !v.is_empty() && v != "0")
}

/// A `python3` command for the independent implementations in `tests/independent/`
/// (standard library only), or None — saying which test skipped — on a machine without
/// Python, so the suite still runs there.
pub fn python3(test: &str) -> Option<Command> {
    python3_with(test, &[])
}

/// A `python3` command that can import every one of `packages`, or None — saying which
/// test skipped and what was missing — where python3 or a package is missing.
pub fn python3_with(test: &str, packages: &[&str]) -> Option<Command> {
    let runs = |args: &[&str]| Command::new("python3").args(args).output().is_ok_and(|o| o.status.success());
    if !runs(&["--version"]) {
        skipped(test, "python3 is not installed (the independent implementation needs it)");
        return None;
    }
    let missing: Vec<&str> = packages.iter().copied().filter(|p| !runs(&["-c", &format!("import {p}")])).collect();
    if !missing.is_empty() {
        skipped(
            test,
            &format!("python3 lacks the package(s) {} (pip install {})", missing.join(", "), missing.join(" ")),
        );
        return None;
    }
    Some(Command::new("python3"))
}

pub fn repo_file(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

/// Runs the `hotspot` binary with arguments.
pub fn hotspot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hotspot")).args(args).output().expect("run hotspot")
}

pub fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

pub fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

pub fn path_str(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// Runs `hotspot plan <args> --out DIR/NAME`, asserts success and returns the plan path.
pub fn plan_file(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut all = vec!["plan"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", path_str(&out)]);
    let output = hotspot(&all);
    assert!(output.status.success(), "{}", stderr(&output));
    out
}

/// Asserts the exit code and that standard error mentions `needle`.
pub fn assert_exit(output: &Output, code: i32, needle: &str) {
    assert_eq!(output.status.code(), Some(code), "{}", stderr(output));
    assert!(stderr(output).contains(needle), "expected {needle:?} in: {}", stderr(output));
}

/// Plans `plan_args` (a K1 pattern) into DIR/plan.csv and runs it on the simulator into
/// DIR/run; returns the run directory.
pub fn simulated_run(dir: &Path, plan_args: &[&str]) -> PathBuf {
    let plan = plan_file(dir, "plan.csv", plan_args);
    let run = dir.join("run");
    // A fixed simulator start keeps the run, and so every synthetic dataset made from it,
    // the same from one test run to the next.
    let run_args = ["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--sim-start", "1780000000"];
    let output = hotspot(&[&run_args[..], &["--out", path_str(&run)]].concat());
    assert!(output.status.success(), "{}", stderr(&output));
    run
}

/// Runs `hotspot synth --run RUN --beams BEAMS --out OUT <args>`, asserting success.
pub fn synthesize(run: &Path, beams: &Path, out: &Path, args: &[&str]) {
    let mut all = vec!["synth", "--run", path_str(run), "--beams", path_str(beams), "--out", path_str(out)];
    all.extend_from_slice(args);
    let output = hotspot(&all);
    assert!(output.status.success(), "{}", stderr(&output));
}

/// Records a hand-made reduction directory's reduce stage as complete (as `reduce` does
/// once its files are written), so `report` and `publish` accept it.
pub fn record_reduced(dir: &Path, files: &[PathBuf]) {
    use hotspot::reduce::output_set::{OutputSet, Stage};
    OutputSet::lock(dir).unwrap().finish(Stage::Reduce, files).unwrap();
}

/// Checks every input's `sha256` in a reduction's `provenance.json` against Python's
/// `hashlib` (an independent implementation); skips, saying so, where python3 is missing.
pub fn assert_provenance_hashes(provenance: &Path, test: &str) {
    let text = std::fs::read_to_string(provenance).unwrap();
    let record: serde_json::Value = serde_json::from_str(&text).unwrap();
    let inputs = record["inputs"].as_array().expect("an inputs list");
    assert!(!inputs.is_empty());
    let Some(mut python) = python3(test) else { return };
    let paths: Vec<&str> = inputs.iter().map(|i| i["absolute"].as_str().expect("absolute path")).collect();
    let script =
        "import hashlib, sys\nfor p in sys.argv[1:]:\n    print(hashlib.sha256(open(p, 'rb').read()).hexdigest())";
    let output = python.args(["-c", script]).args(&paths).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let expected: Vec<String> = String::from_utf8_lossy(&output.stdout).lines().map(String::from).collect();
    for (input, expected) in inputs.iter().zip(&expected) {
        assert_eq!(input["sha256"].as_str(), Some(expected.as_str()), "{}", input["absolute"]);
    }
    assert_eq!(expected.len(), inputs.len());
}
