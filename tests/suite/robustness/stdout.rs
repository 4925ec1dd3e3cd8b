//! A closed standard output (`| head -1`) is not a crash.

use super::*;

/// Runs hotspot with its stdout a pipe whose reading end is already closed (`| head -1`
/// after the first line, from the first byte).
fn with_closed_stdout(args: &[&str]) -> std::process::Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    std::process::Command::new(env!("CARGO_BIN_EXE_hotspot"))
        .args(args)
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap()
}

#[test]
fn a_closed_stdout_is_not_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let plan = common::plan_file(dir.path(), "p.csv", &["point", "--geometry", "K1", "--at", "0.3,0.23"]);
    let inspect = common::fixture("netcdf/hk_only");
    // A success stays a success, a refusal keeps its code: the pipe's reader has gone.
    for (args, code) in [
        (vec!["plan", "check", "--geometry", "K1", "--plan", path_str(&plan)], 0),
        (vec!["requirements"], 0),
        (vec!["inspect", path_str(&inspect)], 0),
        (vec!["inspect", path_str(&dir.path().join("absent.nc"))], 2),
    ] {
        let output = with_closed_stdout(&args);
        assert_eq!(output.status.code(), Some(code), "{args:?}: {}", stderr(&output));
        assert!(!stderr(&output).contains("panicked"), "{args:?}: {}", stderr(&output));
    }
    // Output that could not be written for another reason is a failure, said on stderr.
    if Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_hotspot"))
            .arg("requirements")
            .stdout(full)
            .output()
            .unwrap();
        assert_eq!(output.status.code(), Some(1), "{}", stderr(&output));
        assert!(stderr(&output).contains("writing to standard output"), "{}", stderr(&output));
    }
}
