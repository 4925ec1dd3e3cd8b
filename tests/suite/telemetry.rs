//! The reference executive's HDF5 telemetry, as written by h5py (fixtures in
//! `tests/fixtures/hotspot_log/`, made by `tests/independent/hotspot_log.py` for the
//! archive measurement of `tests/fixtures/netcdf/`): imported as a run directory it
//! reduces with the archive to the true beams; mismatches and old logs are refused.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{fixture, hotspot, path_str, stderr};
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

#[test]
fn an_import_goes_into_an_empty_folder_or_over_an_earlier_import_of_the_same_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    common::assert_exit(&import(&logs(), &profile(), &out), 0, "");
    let dwells = std::fs::read(out.join("dwells.csv")).unwrap();
    // Again, the same inputs: the import is redone (an interrupted one is finished so),
    // the same run, and a file of the user's beside it stays.
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    std::fs::write(out.join("dwells.csv"), &dwells[..dwells.len() / 2]).unwrap();
    common::assert_exit(&import(&logs(), &profile(), &out), 0, "");
    assert_eq!(std::fs::read(out.join("dwells.csv")).unwrap(), dwells);
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    // Other inputs (one log of the two: a shorter profile to match it) are refused and
    // change nothing; so is a folder holding anything but an import.
    let text = std::fs::read_to_string(profile()).unwrap();
    let first_half: Vec<&str> = text.lines().take(16).collect();
    let half = dir.path().join("half.csv");
    std::fs::write(&half, first_half.join("\n") + "\n").unwrap();
    let output = import(&logs()[..1], &half, &out);
    common::assert_exit(&output, 2, "not empty and holds no earlier import of these logs");
    assert!(stderr(&output).contains(path_str(&out)), "{}", stderr(&output));
    assert_eq!(std::fs::read(out.join("dwells.csv")).unwrap(), dwells, "the earlier import is untouched");
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), b"mine").unwrap();
    common::assert_exit(&import(&logs(), &profile(), &other), 2, "not empty");
    assert_eq!(std::fs::read_dir(&other).unwrap().count(), 1, "nothing written beside the notes");
    // An empty folder is as good as a new one.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    common::assert_exit(&import(&logs(), &profile(), &empty), 0, "");
    assert_eq!(std::fs::read(empty.join("dwells.csv")).unwrap(), dwells);
}

#[test]
fn non_finite_telemetry_is_refused_naming_the_dataset_and_row() {
    let dir = tempfile::tempdir().unwrap();
    let first = &logs()[0];
    let file = hdf5_reader::Hdf5File::open(first).unwrap();
    let positions: Vec<f64> =
        file.dataset("algorithm/Position Command (m)").unwrap().read_array::<f64>().unwrap().iter().copied().collect();
    let bytes = std::fs::read(first).unwrap();
    for (row, bad) in [(0usize, f64::NAN), (3, f64::INFINITY)] {
        // The dataset's stored bytes (little-endian f64, contiguous, as h5py writes a
        // small dataset): its row `row` found by value, its x replaced.
        let pattern: Vec<u8> = positions[2 * row..2 * row + 4].iter().flat_map(|v| v.to_le_bytes()).collect();
        let at = bytes.windows(pattern.len()).position(|w| w == pattern).expect("the positions are stored as written");
        let mut edited = bytes.clone();
        edited[at..at + 8].copy_from_slice(&bad.to_le_bytes());
        let log = dir.path().join(first.file_name().unwrap());
        std::fs::write(&log, &edited).unwrap();
        let out = dir.path().join(format!("run{row}"));
        let output = import(&[log.clone(), logs()[1].clone()], &profile(), &out);
        common::assert_exit(
            &output,
            2,
            &format!("column algorithm/Position Command (m): row {row}: {bad} is not a finite number"),
        );
        assert!(stderr(&output).contains(path_str(&log)), "{}", stderr(&output));
        assert!(!out.exists(), "nothing written");
    }
}

/// The commands of the README's "Reducing an existing observation" recipe, as written
/// (continuation lines joined), each split into its words.
fn readme_recipe() -> Vec<Vec<String>> {
    let readme = std::fs::read_to_string(common::repo_file("README.md")).unwrap();
    let section = readme.split("## Reducing an existing observation").nth(1).expect("the README's recipe section");
    let block = section.split("```sh\n").nth(1).and_then(|b| b.split("```").next()).expect("its sh block");
    let joined = block.replace("\\\n", " ");
    joined
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect()
}

/// A profile as the reference writes its profiles: the three columns only.
fn three_column_profile(from: &Path, to: &Path) {
    let text = std::fs::read_to_string(from).unwrap();
    let lines: Vec<String> = text.lines().map(|l| l.split(',').take(3).collect::<Vec<_>>().join(",")).collect();
    std::fs::write(to, lines.join("\n") + "\n").unwrap();
}

/// Lays out a measurement under the names the README's recipe uses — the telemetry logs,
/// the profile they ran cut to the reference's three columns, TIME's archive folder, the
/// channel map and a prediction — runs the recipe's commands as written in `dir`, and
/// checks that the imported run has the roles and cells of the run that made the data and
/// that every beam is recovered.
fn run_readme_recipe(dir: &Path, logs: &[PathBuf], profile: &Path, measurement: &Path) {
    let recipe = readme_recipe();
    assert_eq!(recipe.len(), 2, "{recipe:?}");
    let names: Vec<&String> = recipe[0].iter().filter(|w| w.ends_with(".hdf5")).collect();
    assert_eq!(names.len(), logs.len(), "{recipe:?}");
    for (name, log) in names.into_iter().zip(logs) {
        std::fs::copy(log, dir.join(name)).unwrap();
    }
    let word_after = |command: &[String], flag: &str| {
        command.iter().position(|w| w == flag).map(|k| command[k + 1].clone()).unwrap_or_else(|| panic!("{flag}"))
    };
    three_column_profile(profile, &dir.join(word_after(&recipe[0], "--profile")));
    let archive = dir.join(word_after(&recipe[1], "--timestreams"));
    std::fs::create_dir_all(&archive).unwrap();
    for entry in std::fs::read_dir(measurement.join("archive")).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, archive.join(path.file_name().unwrap())).unwrap();
    }
    std::fs::copy(measurement.join("channels.csv"), dir.join(word_after(&recipe[1], "--channels"))).unwrap();
    std::fs::copy(measurement.join("truth.csv"), dir.join(word_after(&recipe[1], "--predicted"))).unwrap();
    for command in &recipe {
        assert_eq!(command[0], "hotspot");
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_hotspot"))
            .args(&command[1..])
            .current_dir(dir)
            .output()
            .unwrap();
        assert!(output.status.success(), "{}: {}", command.join(" "), stderr(&output));
    }
    let cells = |log: &hotspot::rundir::RunLog| -> Vec<(u32, String, i32, i32)> {
        log.dwells.iter().map(|d| (d.point_id, d.role.clone(), d.row, d.col)).collect()
    };
    let imported = read_run_log(&dir.join(word_after(&recipe[0], "--out"))).unwrap();
    assert_eq!(cells(&imported), cells(&read_run_log(&measurement.join("run")).unwrap()));
    // Every beam recovered: the cell under the tie point is a map pixel, not a hole.
    let out = dir.join(word_after(&recipe[1], "--out"));
    let fits = hotspot::beam::results::read_coadd_fits(&out.join("fits.csv")).unwrap();
    assert_eq!(fits.len(), 4);
    for fit in &fits {
        let c = fit.comparison().expect("a prediction");
        assert_eq!(fit.fit.status, hotspot::beam::fit::FitStatus::Converged, "{fit:?}");
        assert!(c.offset.norm() < 1e-3 && (c.fwhm_major_ratio - 1.0).abs() < 0.03, "{fit:?}");
    }
}

#[test]
fn the_readmes_recipe_runs_verbatim_on_the_committed_reference_run() {
    // The committed measurement's profile visits its tie point after every row, on the
    // grid's centre cell, which the raster also visits as a grid point.
    let dir = tempfile::tempdir().unwrap();
    run_readme_recipe(dir.path(), &logs(), &profile(), &fixture("netcdf/measurement"));
    let run = read_run_log(&dir.path().join("runs/K1")).unwrap();
    assert_eq!(run.dwells.iter().filter(|d| d.role == "tie").count(), 5);
    assert!(run.dwells.iter().any(|d| d.role == "grid" && (d.row, d.col) == (2, 2)));
}

#[test]
fn the_readmes_recipe_runs_verbatim_on_a_tie_point_profile_written_by_the_reference_tools() {
    // A reference-shaped run made by the independent tools: the tie point first and after
    // every row, on the centre cell; the archive from netCDF4, the logs from h5py.
    let test = "the_readmes_recipe_runs_verbatim_on_a_tie_point_profile_written_by_the_reference_tools";
    let Some(mut python) = common::python3_with(test, &["h5py", "numpy", "netCDF4"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let made = dir.path().join("made");
    let independent = common::repo_file("tests/independent");
    let output = python
        .current_dir(&independent)
        .arg("beam_map_truth.py")
        .arg(fixture("mce/time_iteration_1.run"))
        .arg(&made)
        .args(["--snr", "20", "--seed", "3", "--side", "5", "--no-drops", "--tie-first", "--netcdf"])
        .arg(made.join("archive"))
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    let logged = made.join("logs");
    let output = std::process::Command::new("python3")
        .current_dir(&independent)
        .arg("hotspot_log.py")
        .arg(made.join("run"))
        .arg(fixture("hotspot/geometry_K1.csv"))
        .arg(&logged)
        .args(["--split", "16"])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    let mut logs: Vec<PathBuf> = std::fs::read_dir(&logged)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "hdf5"))
        .collect();
    logs.sort();
    let recipe = dir.path().join("recipe");
    std::fs::create_dir_all(&recipe).unwrap();
    run_readme_recipe(&recipe, &logs, &logged.join("profile.csv"), &made);
    let run = read_run_log(&recipe.join("runs/K1")).unwrap();
    let ties: Vec<usize> = run.dwells.iter().enumerate().filter(|(_, d)| d.role == "tie").map(|(i, _)| i).collect();
    assert_eq!(ties, vec![0, 6, 12, 18, 24, 30]);
}

/// A copy of the archive measurement's run directory whose dwells.csv is edited row by
/// row (fields split at commas; the header left alone).
fn edited_run(dir: &Path, name: &str, edit: impl Fn(usize, &mut Vec<String>)) -> PathBuf {
    let from = fixture("netcdf/measurement/run");
    let run = dir.join(name);
    std::fs::create_dir_all(&run).unwrap();
    std::fs::copy(from.join("chop_edges.csv"), run.join("chop_edges.csv")).unwrap();
    let text = std::fs::read_to_string(from.join("dwells.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for (k, line) in lines.iter_mut().enumerate().skip(1) {
        let mut fields: Vec<String> = line.split(',').map(str::to_string).collect();
        edit(k - 1, &mut fields);
        *line = fields.join(",");
    }
    std::fs::write(run.join("dwells.csv"), lines.join("\n") + "\n").unwrap();
    run
}

fn reduce_archive(run: &Path, out: &Path) -> std::process::Output {
    let m = fixture("netcdf/measurement");
    hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&m.join("archive")),
        "--channels",
        path_str(&m.join("channels.csv")),
        "--run",
        path_str(run),
        "--clock-offset",
        "0.37",
        "--out",
        path_str(out),
    ])
}

#[test]
fn a_run_log_without_grid_indices_maps_from_its_lattice_and_scattered_points_still_need_a_pixel() {
    let dir = tempfile::tempdir().unwrap();
    // Every row/col erased: the 5 × 5 lattice (14 mm pitch) gives them back.
    let bare = edited_run(dir.path(), "bare", |_, f| {
        f[2] = "-1".into();
        f[3] = "-1".into();
    });
    let (from_bare, from_indexed) = (dir.path().join("bare_out"), dir.path().join("indexed_out"));
    let output = reduce_archive(&bare, &from_bare);
    assert!(output.status.success(), "{}", stderr(&output));
    let output = reduce_archive(&fixture("netcdf/measurement/run"), &from_indexed);
    assert!(output.status.success(), "{}", stderr(&output));
    let maps = |out: &Path| hotspot::reduce::products::Maps::read(&out.join("maps.parquet")).unwrap().rows;
    let (bare_maps, indexed_maps) = (maps(&from_bare), maps(&from_indexed));
    assert_eq!(bare_maps.len(), indexed_maps.len());
    assert!(bare_maps.len() >= 4 * 25);
    assert_eq!(bare_maps, indexed_maps, "the same cells, positions and values as with the plan's own indices");
    // One grid dwell 3 mm off the lattice: nothing to infer, so the pixel size is asked for.
    let scattered = edited_run(dir.path(), "scattered", |k, f| {
        f[2] = "-1".into();
        f[3] = "-1".into();
        if k == 7 {
            f[4] = format!("{}", f[4].parse::<f64>().unwrap() + 0.003);
        }
    });
    let output = reduce_archive(&scattered, &dir.path().join("scattered_out"));
    common::assert_exit(&output, 2, "give a pixel size");
}
