//! The reference executive's HDF5 telemetry, as written by h5py (fixtures in
//! `tests/fixtures/hotspot_log/`, made by `tests/independent/hotspot_log.py` for the
//! archive measurement of `tests/fixtures/netcdf/`): imported as a run directory it
//! reduces with the archive to the true beams; mismatches and old logs are refused.

mod common;

use std::path::{Path, PathBuf};

use common::{fixture, hotspot, path_str, stderr};
use hotspot::rundir::{read_run_log, RunMeta};

fn logs() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(fixture("hotspot_log/measurement"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "hdf5"))
        .collect();
    files.sort();
    files
}

fn import(logs: &[PathBuf], profile: &Path, out: &Path) -> std::process::Output {
    let mut args = vec!["import", "hotspot-log"];
    for log in logs {
        args.extend(["--log", path_str(log)]);
    }
    args.extend(["--profile", path_str(profile), "--geometry", "K1", "--out", path_str(out)]);
    hotspot(&args)
}

fn profile() -> PathBuf {
    fixture("hotspot_log/measurement/profile.csv")
}

#[test]
fn an_imported_log_reduces_with_the_archive_to_the_true_beams() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let output = import(&logs(), &profile(), &run);
    assert!(output.status.success(), "{}", stderr(&output));
    // The reconstructed schedule: 21 edges a dwell, the first ON 0.101 s after the command.
    let log = read_run_log(&run).unwrap();
    assert_eq!(log.dwells.len(), 30);
    assert_eq!(log.edges.len(), 30 * 21);
    let truth = read_run_log(&fixture("netcdf/measurement/run")).unwrap();
    for (ours, theirs) in log.dwells.iter().zip(&truth.dwells) {
        assert_eq!((ours.point_id, ours.row, ours.col), (theirs.point_id, theirs.row, theirs.col));
        assert!((ours.t_start - theirs.t_start).abs() < 1e-6 && (ours.t_end - theirs.t_end).abs() < 1e-6);
        assert!(ours.encoders.iter().all(|&e| e > 50_000), "encoders from the angle commands: {:?}", ours.encoders);
    }
    let meta = RunMeta::read(&run).unwrap();
    let toml = std::fs::read_to_string(run.join("run.toml")).unwrap();
    assert!(toml.contains("mode = \"imported\"") && toml.contains("reconstructed"), "{toml}");
    assert_eq!(meta.geometry, "K1");
    let events = std::fs::read_to_string(run.join("events.log")).unwrap();
    assert!(events.contains("hotspot_2026-05-28_20-26-37.hdf5") && events.contains("reconstructed"), "{events}");

    let m = fixture("netcdf/measurement");
    let out = dir.path().join("reduced");
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&m.join("archive")),
        "--channels",
        path_str(&m.join("channels.csv")),
        "--run",
        path_str(&run),
        "--predicted",
        path_str(&m.join("truth.csv")),
        "--out",
        path_str(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = std::fs::read_to_string(out.join("fits.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for line in text.lines().skip(1) {
        let row: Vec<&str> = line.split(',').collect();
        let v = |name: &str| row[column(name)].parse::<f64>().unwrap();
        assert_eq!(row[column("status")], "converged");
        assert!(v("dx_m").hypot(v("dy_m")) < 1e-3 && (v("fwhm_major_ratio") - 1.0).abs() < 0.03, "{line}");
    }
    // The clock alignment absorbs the schedule's offset and reports it.
    let provenance = hotspot::reduce::products::Provenance::read(&out.join("provenance.json")).unwrap();
    assert!((provenance.results.clock_offset_s - 0.37).abs() < 0.005, "{}", provenance.results.clock_offset_s);
}

#[test]
fn the_logs_of_one_sequence_join_in_time_order_whatever_order_they_are_given() {
    let dir = tempfile::tempdir().unwrap();
    let (forward, backward) = (dir.path().join("a"), dir.path().join("b"));
    assert!(import(&logs(), &profile(), &forward).status.success());
    let reversed: Vec<PathBuf> = logs().into_iter().rev().collect();
    assert!(import(&reversed, &profile(), &backward).status.success());
    for name in ["dwells.csv", "chop_edges.csv"] {
        assert_eq!(std::fs::read(forward.join(name)).unwrap(), std::fs::read(backward.join(name)).unwrap(), "{name}");
    }
    // One file alone is a sequence with dwells missing: named, not guessed.
    let output = import(&logs()[..1], &profile(), &dir.path().join("c"));
    common::assert_exit(&output, 2, "dwell 15 (point 15) is missing");
}

#[test]
fn a_profile_that_does_not_match_the_log_is_refused_naming_the_dwell() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(profile()).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // Point 3 two micrometres off.
    let moved = dir.path().join("moved.csv");
    let fields: Vec<String> = lines[4].split(',').map(str::to_string).collect();
    let x: f64 = fields[1].parse().unwrap();
    let mut changed = fields.clone();
    changed[1] = format!("{}", x + 2e-6);
    let mut edited = lines.clone();
    edited[4] = changed.join(",");
    std::fs::write(&moved, edited.join("\n") + "\n").unwrap();
    let output = import(&logs(), &moved, &dir.path().join("r1"));
    common::assert_exit(&output, 2, "dwell 3 (point 3): the last position command");
    // One point fewer in the profile: the log has an extra dwell.
    lines.pop();
    let short = dir.path().join("short.csv");
    std::fs::write(&short, lines.join("\n") + "\n").unwrap();
    common::assert_exit(&import(&logs(), &short, &dir.path().join("r2")), 2, "an extra dwell");
    assert!(!dir.path().join("r1").exists() && !dir.path().join("r2").exists(), "nothing written");
}

#[test]
fn logs_from_before_the_driver_change_and_other_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let old: Vec<PathBuf> =
        std::fs::read_dir(fixture("hotspot_log/old_schema")).unwrap().map(|e| e.unwrap().path()).collect();
    let output = import(&old, &profile(), &dir.path().join("r"));
    common::assert_exit(&output, 2, "before the 2022 driver change");
    for needle in ["Time UTC (s)", "LabJack Cmd", "Hawkeye Cmd/Local Time (s)"] {
        assert!(stderr(&output).contains(needle), "{needle}: {}", stderr(&output));
    }
    let junk = dir.path().join("hotspot_junk.hdf5");
    std::fs::write(&junk, b"\x89HDF\r\n\x1a\nthen nothing").unwrap();
    common::assert_exit(&import(&[junk], &profile(), &dir.path().join("r3")), 2, "hotspot_junk.hdf5");
}
