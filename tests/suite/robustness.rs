//! Run logs and settings no run can have are refused where they are read, naming the file,
//! line and value, with nothing written — instead of panicking, hanging or "succeeding"
//! (reproductions from the input-mutation sweep of issue 15).

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{hotspot, path_str, stderr};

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

#[test]
fn impossible_run_logs_are_refused_naming_file_line_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let (run, synth) = measurement(dir.path());
    // (what, the edit, the words the error must hold)
    type Edit = Box<dyn Fn(&str, usize, &mut Vec<String>)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "duty 1",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[11] = "1".into()
                }
            }),
            "duty cycle 1 lies outside",
        ),
        (
            "duty 0",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[11] = "0".into()
                }
            }),
            "duty cycle 0 lies outside",
        ),
        (
            "duty −0.5",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[11] = "-0.5".into()
                }
            }),
            "duty cycle -0.5",
        ),
        (
            "chop 0 Hz",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[9] = "0".into()
                }
            }),
            "chop frequency (Hz) 0",
        ),
        (
            "chop 1e-300 Hz",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[9] = "1e-300".into()
                }
            }),
            "chop frequency",
        ),
        (
            "t_end 1e308",
            Box::new(|n, _, f| {
                if n == "dwells.csv" {
                    f[8] = "1e308".into()
                }
            }),
            "time 1",
        ),
        (
            "row 1e6",
            Box::new(|n, l, f| {
                if n == "dwells.csv" && l == 2 {
                    f[2] = "1000000".into()
                }
            }),
            "grid row 1000000",
        ),
        (
            "x 1e300",
            Box::new(|n, l, f| {
                if n == "dwells.csv" && l == 3 {
                    f[4] = "1e300".into()
                }
            }),
            "position (m)",
        ),
        (
            "two dwells in one cell",
            Box::new(|n, l, f| {
                if n == "dwells.csv" && l == 3 {
                    f[2] = "0".into();
                    f[3] = "0".into();
                }
            }),
            "already taken by dwell",
        ),
        (
            "edges out of order",
            Box::new(|n, l, f| {
                if n == "chop_edges.csv" && l == 5 {
                    f[1] = "1780000000.5".into()
                }
            }),
            "edges must be in time order",
        ),
    ];
    for (k, (what, edit, needle)) in cases.into_iter().enumerate() {
        let bad = edited(&run, &dir.path().join(format!("bad{k}")), edit);
        let out = dir.path().join(format!("out{k}"));
        let output = reduce(&bad, &synth, &out, &[]);
        assert_eq!(output.status.code(), Some(2), "{what}: {}", stderr(&output));
        let message = stderr(&output);
        assert!(message.contains(needle), "{what}: expected {needle:?} in {message}");
        assert!(message.contains(".csv") && message.contains("line"), "{what}: names file and line: {message}");
        assert!(!out.exists(), "{what}: nothing written");
    }
}

#[test]
fn impossible_settings_are_refused_before_anything_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let (run, synth) = measurement(dir.path());
    for (args, needle) in [
        (vec!["--clock-offset", "nan"], "--clock-offset must be"),
        (vec!["--clock-offset", "inf"], "--clock-offset must be"),
        (vec!["--specs", "0-4294967295"], "more than 10000 indices"),
        (vec!["--pixel", "1e308,1e308"], "--pixel must be"),
    ] {
        let out = dir.path().join("out");
        let output = reduce(&run, &synth, &out, &args);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {}", stderr(&output));
        assert!(stderr(&output).contains(needle), "{args:?}: {}", stderr(&output));
        assert!(!out.exists());
    }
    // The untouched run reduces: the checks refuse only what no run can have.
    assert!(reduce(&run, &synth, &dir.path().join("good"), &[]).status.success());
}

#[test]
fn a_report_on_maps_with_no_finite_value_finishes_and_says_no_detection() {
    use hotspot::geometry::Point;
    use hotspot::reduce::coadd::Pixel;
    use hotspot::reduce::products::{MapRow, Maps};
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::default();
    for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let position = Point::new(0.28 + 0.01 * f64::from(col), 0.22 + 0.01 * f64::from(row));
        let pixel = Pixel { row, col, position, value: f64::NAN, sigma: f64::NAN, n_channels: 0 };
        maps.rows.push(MapRow { feed: 3, pol: 0, band: None, pixel });
    }
    maps.write(&dir.path().join("maps.parquet")).unwrap();
    common::record_reduced(dir.path(), &[dir.path().join("maps.parquet")]);
    let output = hotspot(&["report", "--reduced", path_str(dir.path())]);
    assert!(output.status.success(), "{}", stderr(&output));
    let fits = std::fs::read_to_string(dir.path().join("fits.csv")).unwrap();
    assert!(fits.lines().nth(1).unwrap().contains("no_detection") || fits.contains("failed"), "{fits}");
    assert!(dir.path().join("maps/feed03_pol0.png").exists());
}

#[test]
fn a_report_refuses_predicted_beams_no_mirror_has() {
    // A centre at ±1e308 or a width of 1e-300 kept `report` drawing forever; refused as
    // the table is read, naming the file, line and column.
    use hotspot::geometry::Point;
    use hotspot::reduce::coadd::Pixel;
    use hotspot::reduce::products::{MapRow, Maps};
    let dir = tempfile::tempdir().unwrap();
    let reduced = dir.path().join("reduced");
    std::fs::create_dir(&reduced).unwrap();
    let mut maps = Maps::default();
    for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let position = Point::new(0.28 + 0.01 * f64::from(col), 0.22 + 0.01 * f64::from(row));
        let pixel = Pixel { row, col, position, value: 1.0, sigma: 0.1, n_channels: 1 };
        maps.rows.push(MapRow { feed: 0, pol: 0, band: None, pixel });
    }
    maps.write(&reduced.join("maps.parquet")).unwrap();
    common::record_reduced(&reduced, &[reduced.join("maps.parquet")]);
    let predicted = dir.path().join("predicted.csv");
    for (row, column) in [
        ("1e308,0.23,0.10,0.08", "x0_m"),
        ("0.29,-1e308,0.10,0.08", "y0_m"),
        ("0.29,0.23,1e-300,1e-300", "fwhm_major_m"),
        ("0.29,0.23,0.1,1e-300", "fwhm_minor_m"),
    ] {
        std::fs::write(&predicted, format!("{}0,*,{row},0.4\n", &BEAMS[..BEAMS.find('\n').unwrap() + 1])).unwrap();
        let output = hotspot(&["report", "--reduced", path_str(&reduced), "--predicted", path_str(&predicted)]);
        common::assert_exit(&output, 2, "predicted.csv");
        assert!(stderr(&output).contains("line 2") && stderr(&output).contains(column), "{row}: {}", stderr(&output));
        assert!(!reduced.join("fits.csv").exists(), "nothing written");
    }
}

#[test]
fn rig_values_outside_their_physical_range_are_refused_naming_the_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let plan = common::plan_file(dir.path(), "p.csv", &["point", "--geometry", "K1", "--at", "0.29,0.23"]);
    for (table, line, key) in [
        ("timing", "settle_s = inf", "settle_s"),
        ("timing", "poll_interval_s = 1e308", "poll_interval_s"),
        ("timing", "chop_hz = 1e-300", "chop_hz"),
        ("timing", "duty = 1.0", "duty"),
        ("timing", "baud = 0", "baud"),
        ("motion", "segment_length_m = 1e-300", "segment_length_m"),
        ("motion", "encoder_ticks_per_rev = 1", "encoder_ticks_per_rev"),
        ("motion", "acceleration_factor = 0", "acceleration_factor"),
        ("motion", "max_speed_ticks_per_s = 1e308", "max_speed_ticks_per_s"),
        ("workspace", "margin_m = nan", "margin_m"),
        ("workspace", "margin_m = -0.01", "margin_m"),
    ] {
        let rig = dir.path().join("rig.toml");
        std::fs::write(&rig, format!("# a rig\n[{table}]\n{line}\n")).unwrap();
        let output =
            hotspot(&["plan", "check", "--geometry", "K1", "--rig", path_str(&rig), "--plan", path_str(&plan)]);
        assert_eq!(output.status.code(), Some(2), "{line}: {}", stderr(&output));
        let message = stderr(&output);
        assert!(
            message.contains("rig.toml") && message.contains("line 3") && message.contains(key),
            "{line}: {message}"
        );
        assert!(message.contains("lies outside"), "{line}: {message}");
    }
}

#[test]
fn rig_values_the_boards_refuse_are_refused_as_input_naming_the_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let plan = common::plan_file(dir.path(), "p.csv", &["point", "--geometry", "K1", "--at", "0.29,0.23"]);
    // Each value is in its physical range but not an operand the EZHR17EN takes: the run
    // failed at the boards' start-up (exit 1, after the folder was made) before.
    for (lines, key, line) in [
        ("microsteps_per_rev = 1", "microsteps_per_rev", 3),
        ("encoder_ticks_per_rev = 100\nmicrosteps_per_rev = 10000000", "microsteps_per_rev", 4),
        ("acceleration_factor = 65535", "acceleration_factor", 3),
        ("max_speed_ticks_per_s = 3e6", "max_speed_ticks_per_s", 3),
    ] {
        let rig = dir.path().join("rig.toml");
        std::fs::write(&rig, format!("# a rig\n[motion]\n{lines}\n")).unwrap();
        let out = dir.path().join("run");
        let output = hotspot(&[
            "run",
            "--geometry",
            "K1",
            "--plan",
            path_str(&plan),
            "--sim",
            "--rig",
            path_str(&rig),
            "--out",
            path_str(&out),
        ]);
        assert_eq!(output.status.code(), Some(2), "{lines}: {}", stderr(&output));
        let message = stderr(&output);
        let place = format!("{}, line {line}, column {key}", rig.display());
        assert!(message.contains(&place) && message.contains("outside"), "{lines}: {message}");
        assert!(!out.exists(), "{lines}: nothing written");
    }
}

#[test]
fn huge_coordinates_and_counts_are_refused_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let plan = d.join("far.csv");
    std::fs::write(&plan, "flasher_cmds,pos_cmd_0s,pos_cmd_1s\n1,0.3,0.2\n1,1e300,0.2\n").unwrap();
    let output = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&plan)]);
    common::assert_exit(&output, 2, "far.csv");
    assert!(stderr(&output).contains("line 3") && stderr(&output).contains("lies outside"), "{}", stderr(&output));
    let geometry = d.join("g.csv");
    std::fs::write(&geometry, "sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w,h\n0,0,0,1e300,1,0,1,1,0.07,0.06\n").unwrap();
    common::assert_exit(
        &hotspot(&["workspace", "--geometry", path_str(&geometry), "--out", path_str(d)]),
        2,
        "lies outside",
    );
    let out = d.join("p.csv");
    for (args, needle) in [
        (vec!["plan", "snake", "--geometry", "K1", "--span", "1e308,1e308", "--nx", "3", "--ny", "3"], "span"),
        (vec!["plan", "snake", "--geometry", "K1", "--span", "0.2,0.2", "--pixel", "1e-9,1e-9"], "at most"),
        (
            vec!["plan", "raster", "--geometry", "K1", "--nx", "100000", "--ny", "100000", "--span", "0.1,0.1"],
            "at most",
        ),
        (vec!["plan", "circle", "--geometry", "K1", "--radius", "1e308", "--n", "4"], "radius"),
        (vec!["workspace", "--geometry", "K1", "--step", "inf"], "--step must lie in"),
        (
            vec!["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--speedup", "1e-300"],
            "--speedup must lie in",
        ),
        (vec!["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--sim-start", "1e308"], "--sim-start"),
    ] {
        let mut all = args.clone();
        all.extend(["--out", path_str(&out)]);
        let output = hotspot(&all);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {}", stderr(&output));
        assert!(stderr(&output).contains(needle), "{args:?}: {}", stderr(&output));
        assert!(!out.exists(), "{args:?}: nothing written");
    }
}

#[test]
fn outputs_go_through_symbolic_links_and_never_replace_other_kinds_of_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (real, link) = (d.join("real.csv"), d.join("link.csv"));
    std::fs::write(&real, "old\n").unwrap();
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let output = hotspot(&["plan", "point", "--geometry", "K1", "--at", "0.29,0.23", "--out", path_str(&link)]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link survives");
    assert!(std::fs::read_to_string(&real).unwrap().starts_with("flasher_cmds,"), "its target holds the plan");
    // A folder in the output's place is refused, not replaced.
    let folder = d.join("folder.csv");
    std::fs::create_dir(&folder).unwrap();
    let output = hotspot(&["plan", "point", "--geometry", "K1", "--at", "0.29,0.23", "--out", path_str(&folder)]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("not a regular file"), "{}", stderr(&output));
    assert!(folder.is_dir());
    // A whole reduction leaves no temporary behind.
    let (run, synth) = measurement(d);
    let out = d.join("reduced");
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    let leftovers = || -> Vec<String> {
        [out.clone(), out.join("maps")]
            .iter()
            .flat_map(|folder| std::fs::read_dir(folder).unwrap())
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".partial"))
            .collect()
    };
    assert!(out.join("maps").read_dir().unwrap().count() > 3, "the maps are written");
    assert!(leftovers().is_empty(), "{:?}", leftovers());
    assert!(out.join("beammap.rrd").metadata().unwrap().len() > 1000);
    // A report that fails (a folder where report.md goes) leaves the earlier recording as
    // it was (the recording, which carries the report's text, is not made), and no temporary.
    let earlier = std::fs::read(out.join("beammap.rrd")).unwrap();
    std::fs::remove_file(out.join("report.md")).unwrap();
    std::fs::create_dir(out.join("report.md")).unwrap();
    let output = reduce(&run, &synth, &out, &[]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("report.md"), "{}", stderr(&output));
    assert_eq!(std::fs::read(out.join("beammap.rrd")).unwrap(), earlier, "the recording is not replaced");
    assert!(leftovers().is_empty(), "{:?}", leftovers());
}

#[test]
fn convert_refuses_to_write_what_reduce_would_refuse() {
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("stuck.dat");
    // The real runfile's layout (4 cards, 33 rows, data mode 1) beside the file.
    std::fs::copy(common::fixture("mce/time_iteration_1.run"), dir.path().join("stuck.dat.run")).unwrap();
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut writer = FlatWriter::new(std::fs::File::create(&data).unwrap(), layout.clone(), 33, 92, 45);
    // Frame counters that do not move: every frame at the same time.
    for _ in 0..5 {
        writer.write_frame(7, 0, &writer.encode(&vec![1.0; layout.channel_count()])).unwrap();
    }
    drop(writer);
    let out = dir.path().join("out.parquet");
    let output = hotspot(&["convert", path_str(&data), "--t0", "1780000000", "--to", path_str(&out)]);
    common::assert_exit(&output, 2, "sample times must increase");
    assert!(stderr(&output).contains("stuck.dat"), "{}", stderr(&output));
    assert!(!out.exists(), "nothing written");
}

/// What `report` or `publish` on a reduction directory must do: finish on a complete set,
/// or refuse (exit 2) saying the set is incomplete — never work on a mixed one.
fn assert_complete_or_refused(out: &Path, when: &str) -> bool {
    let report = hotspot(&["report", "--reduced", path_str(out)]);
    let publish = hotspot(&["publish", "--reduced", path_str(out)]);
    for (what, output) in [("report", &report), ("publish", &publish)] {
        if !output.status.success() {
            assert_eq!(output.status.code(), Some(2), "{when}, {what}: {}", stderr(output));
            assert!(stderr(output).contains("incomplete"), "{when}, {what}: {}", stderr(output));
        }
    }
    assert_eq!(report.status.success(), publish.status.success(), "{when}: {}{}", stderr(&report), stderr(&publish));
    report.status.success()
}

#[test]
fn a_rerun_removes_the_temporaries_a_killed_reduction_left_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let (run, synth) = measurement(dir.path());
    let out = dir.path().join("reduced");
    // The clock given: this test is about the outputs, not the offset search.
    let fixed = ["--clock-offset", "0"];
    let first = reduce(&run, &synth, &out, &fixed);
    assert!(first.status.success(), "{}", stderr(&first));
    // What a kill -9 leaves: temporaries named by csvio::partial_path, of a process that
    // is gone (a pid above Linux's largest, 2^22, was never alive), beside the outputs
    // and among the maps; and files of the user's that merely look alike.
    let maps = out.join("maps");
    let stale = [out.join(".maps.parquet.4194999.0.partial"), maps.join(".feed00_pol0.png.4194999.7.partial")];
    let kept = [out.join("notes.partial"), out.join(".draft.partial"), maps.join(".feed00_pol0.png.partial")];
    for file in stale.iter().chain(&kept) {
        std::fs::write(file, b"left over").unwrap();
    }
    let again = reduce(&run, &synth, &out, &fixed);
    assert!(again.status.success(), "{}", stderr(&again));
    for file in &stale {
        assert!(!file.exists(), "{} survived the rerun", file.display());
    }
    for file in &kept {
        assert_eq!(std::fs::read(file).unwrap(), b"left over", "{} is not hotspot's to remove", file.display());
    }
}

#[test]
fn a_second_writer_is_refused_and_an_interrupted_reduction_says_it_is_incomplete() {
    use hotspot::reduce::output_set::{is_complete, OutputSet, Stage};
    let dir = tempfile::tempdir().unwrap();
    let (run, synth) = measurement(dir.path());
    let out = dir.path().join("reduced");
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    assert!(is_complete(&out, Stage::Publish).unwrap());
    let good_maps = std::fs::read(out.join("maps.parquet")).unwrap();

    // While another process holds the folder, a reduce, report or publish is refused and
    // changes nothing.
    let held = OutputSet::lock(&out).unwrap();
    common::assert_exit(&reduce(&run, &synth, &out, &["--pols", "1"]), 2, "another hotspot process");
    common::assert_exit(&hotspot(&["report", "--reduced", path_str(&out)]), 2, "another hotspot process");
    common::assert_exit(&hotspot(&["publish", "--reduced", path_str(&out)]), 2, "another hotspot process");
    drop(held);
    assert_eq!(std::fs::read(out.join("maps.parquet")).unwrap(), good_maps);
    assert!(is_complete(&out, Stage::Publish).unwrap());

    // Two reductions started together: one is refused or they run one after the other;
    // either way what is left is one whole reduction.
    let spawn = |pols: &str| {
        let (timestreams, channels) = (synth.join("timestreams.parquet"), synth.join("channels.csv"));
        std::process::Command::new(env!("CARGO_BIN_EXE_hotspot"))
            .args(["reduce", "--timestreams", path_str(&timestreams), "--channels", path_str(&channels)])
            .args(["--run", path_str(&run), "--out", path_str(&out), "--pols", pols, "--clock-offset", "0"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn("0"), spawn("1"));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    for output in [&a, &b] {
        if !output.status.success() {
            common::assert_exit(output, 2, "another hotspot process");
        }
    }
    assert!(a.status.success() || b.status.success());
    assert!(is_complete(&out, Stage::Publish).unwrap());
    let maps = hotspot::reduce::products::Maps::read(&out.join("maps.parquet")).unwrap();
    let lockin = hotspot::reduce::products::read_lockin(&out.join("lockin.parquet")).unwrap();
    let pols: std::collections::BTreeSet<u32> = maps.rows.iter().map(|r| r.pol).collect();
    assert_eq!(pols.len(), 1, "maps of one reduction, not a mixture: {pols:?}");
    assert!(!lockin.is_empty());
    assert!(assert_complete_or_refused(&out, "after the concurrent pair"));

    // kill -9 at moments spread over a whole reduction: report and publish then work on a
    // complete set or say it is incomplete.
    let started = std::time::Instant::now();
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    let whole = started.elapsed();
    let (mut refused, mut worked, mut report_withdrawn) = (0, 0, 0);
    for k in 0..12 {
        // Outputs are written late in a reduce: most kill moments fall in its last half.
        let fraction = 0.5 + 0.05 * f64::from(k);
        let mut child = spawn("0-1");
        std::thread::sleep(whole.mul_f64(fraction));
        let _ = child.kill();
        child.wait().unwrap();
        report_withdrawn += usize::from(!is_complete(&out, Stage::Report).unwrap());
        if assert_complete_or_refused(&out, &format!("killed at {fraction:.2} of a reduce")) {
            worked += 1;
        } else {
            refused += 1;
        }
    }
    eprintln!(
        "after kill -9: report/publish worked {worked}×, refused {refused}× as incomplete; \
         {report_withdrawn}× the report stage was left withdrawn (report rebuilt it)"
    );

    // Deterministically, the two states a kill can leave: a stage withdrawn and not yet
    // recorded, and a recorded file changed since.
    let set = OutputSet::lock(&out).unwrap();
    set.begin(Stage::Report).unwrap();
    drop(set);
    common::assert_exit(&hotspot(&["report", "--reduced", path_str(&out)]), 0, "");
    assert!(is_complete(&out, Stage::Report).unwrap(), "report completes what the interruption left");
    let set = OutputSet::lock(&out).unwrap();
    set.begin(Stage::Reduce).unwrap();
    drop(set);
    assert!(!assert_complete_or_refused(&out, "reduce stage withdrawn"));
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    let maps_file = out.join("maps.parquet");
    let bytes = std::fs::read(&maps_file).unwrap();
    std::fs::write(&maps_file, &bytes[..bytes.len() / 2]).unwrap();
    let output = hotspot(&["report", "--reduced", path_str(&out)]);
    common::assert_exit(&output, 2, "maps.parquet has");
}

#[test]
fn refused_input_leaves_an_earlier_reduction_complete_and_a_new_folder_absent() {
    use hotspot::reduce::output_set::{is_complete, Stage};
    let dir = tempfile::tempdir().unwrap();
    let (run, synth) = measurement(dir.path());
    let out = dir.path().join("reduced");
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    let bad = edited(&run, &dir.path().join("bad"), |name, line, fields| {
        if name == "dwells.csv" && line == 3 {
            fields[11] = "1".into(); // duty 1: no chop
        }
    });
    common::assert_exit(&reduce(&bad, &synth, &out, &[]), 2, "duty");
    assert!(is_complete(&out, Stage::Publish).unwrap(), "the earlier reduction is still whole");
    let fresh = dir.path().join("fresh");
    common::assert_exit(&reduce(&bad, &synth, &fresh, &[]), 2, "duty");
    assert!(!fresh.exists(), "nothing left of a refused reduction");
}

#[test]
fn more_sweep_reproductions_exit_2_naming_the_file() {
    use hotspot::beam::optics::field::{Placement, SampledField};
    use hotspot::beam::optics::zbf::BeamFile;
    use hotspot::beam::optics::Complex64;
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let file = |name: &str, text: &str| {
        let path = d.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };

    // A small flat file in the real runfile's layout, its runfile beside it.
    let data = d.join("small.dat");
    let runfile = std::fs::read_to_string(common::fixture("mce/time_iteration_1.run")).unwrap();
    std::fs::write(d.join("small.dat.run"), &runfile).unwrap();
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut writer = FlatWriter::new(std::fs::File::create(&data).unwrap(), layout.clone(), 33, 92, 45);
    for frame in 0..20 {
        writer.write_frame(frame, 100 + frame as i32, &writer.encode(&vec![1.0; layout.channel_count()])).unwrap();
    }
    drop(writer);
    for t0 in ["inf", "nan", "1e20", "-5"] {
        let output = hotspot(&["inspect", path_str(&data), &format!("--t0={t0}")]);
        common::assert_exit(&output, 2, "not a UNIX time");
    }
    // Sync tables with a repeated number, or times that are no UNIX times.
    let sync = file("sync.csv", "sync,t\n100,1780000000\n100,1780000001\n");
    common::assert_exit(&hotspot(&["inspect", path_str(&data), "--sync", path_str(&sync)]), 2, "appears twice");
    let sync = file("sync2.csv", "sync,t\n100,1780000000\n200,1e308\n");
    common::assert_exit(&hotspot(&["inspect", path_str(&data), "--sync", path_str(&sync)]), 2, "sync2.csv, line 3");
    // A runfile whose CTIME is no time.
    let ctime = runfile.lines().find(|l| l.contains("<CTIME>")).unwrap().to_string();
    std::fs::write(d.join("small.dat.run"), runfile.replace(&ctime, "  <CTIME> 1e20")).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&data)]), 2, "small.dat.run: start time");
    // Registers whose product overflows.
    let huge = runfile.replace("<RB cc row_len> 00000092", "<RB cc row_len> 9223372036854775807");
    assert_ne!(huge, runfile, "the fixture has the row_len line");
    std::fs::write(d.join("small.dat.run"), huge).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&data)]), 2, "must lie in 1 .. 1000000");

    // Parquet timestreams whose last time is infinite.
    let streams = hotspot::instrument::Timestreams {
        times: vec![1.78e9, 1.78e9 + 0.01, f64::INFINITY],
        channels: vec!["m0r00c00".into()],
        data: ndarray::Array2::zeros((3, 1)),
    };
    let parquet = d.join("inf.parquet");
    hotspot::instrument::parquet::write_parquet(&parquet, &streams).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&parquet)]), 2, "sample 2 at inf is not a UNIX time");

    // A layout with one mux position twice would give two channels one name.
    let layout = std::fs::read_to_string(common::fixture("time_channel_map_pol0.csv")).unwrap();
    let mut lines: Vec<&str> = layout.lines().collect();
    let repeated = lines[1];
    lines.push(repeated);
    let layout = file("layout.csv", &(lines.join("\n") + "\n"));
    let out = d.join("channels.csv");
    let output = hotspot(&["channels", "--layout", path_str(&layout), "--out", path_str(&out)]);
    common::assert_exit(&output, 2, "listed twice");
    assert!(!out.exists());

    // A plan with two grid points in one cell.
    let plan = file(
        "plan.csv",
        "flasher_cmds,pos_cmd_0s,pos_cmd_1s,point_id,role,row,col\n1,0.25,0.22,0,grid,0,0\n1,0.27,0.22,1,grid,0,0\n",
    );
    let output = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&plan)]);
    common::assert_exit(&output, 2, "already taken by point 0");

    // A ZBF holding a NaN, and a surface whose mirror origin is NaN.
    let mut field = SampledField {
        dx: 2e-3,
        dy: 2e-3,
        wavelength: 1e-3,
        data: ndarray::Array2::from_elem((8, 8), Complex64::new(1.0, 0.0)),
        placement: Placement::identity(),
    };
    field.data[[3, 4]] = Complex64::new(f64::NAN, 0.0);
    let zbf = d.join("nan.zbf");
    BeamFile::from_field(&field).write(&zbf).unwrap();
    let surface = "[source]\norigin_m = [0.0, 0.0, 0.0]\n\n[target]\norigin_m = [0.0, 0.0, 0.2]\npoints = [8, 8]\n\
                   pitch_m = [0.004, 0.004]\n\n[output]\nfeed = 0\npol = 0\nmirror_origin_m = [0.29, 0.23]\n";
    let surface_path = file("surface.toml", surface);
    let predicted = d.join("predicted.csv");
    let args = ["predict", "--source", path_str(&zbf), "--surface", path_str(&surface_path)];
    let output = hotspot(&[&args[..], &["--out", path_str(&predicted)]].concat());
    common::assert_exit(&output, 2, "row 3, column 4");
    field.data[[3, 4]] = Complex64::new(1.0, 0.0);
    BeamFile::from_field(&field).write(&zbf).unwrap();
    std::fs::write(&surface_path, surface.replace("[0.29, 0.23]", "[nan, 0.23]")).unwrap();
    let output = hotspot(&[&args[..], &["--out", path_str(&predicted)]].concat());
    common::assert_exit(&output, 2, "output.mirror_origin_m");
    assert!(!predicted.exists(), "nothing written");
}

#[test]
fn a_reduction_moved_with_its_inputs_still_reports_and_publishes() {
    let dir = tempfile::tempdir().unwrap();
    let tree = dir.path().join("night1");
    std::fs::create_dir_all(&tree).unwrap();
    let (run, synth) = measurement(&tree);
    let out = tree.join("reduced");
    assert!(reduce(&run, &synth, &out, &[]).status.success());
    let text = std::fs::read_to_string(out.join("provenance.json")).unwrap();
    assert!(text.contains("\"path\": \"../run/dwells.csv\""), "stored relative to the reduction: {text}");
    assert!(text.contains("\"command\"") && text.contains("\"created_utc\""), "{text}");
    // The whole night moves (a copy to another disk, a renamed folder).
    let moved = dir.path().join("archive").join("night1");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(&tree, &moved).unwrap();
    let out = moved.join("reduced");
    let output = hotspot(&["report", "--reduced", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let new_run = std::fs::canonicalize(moved.join("run")).unwrap();
    assert!(report.contains(&format!("run directory: {}", new_run.display())), "{report}");
    assert!(report.contains("dwells: 12"), "the run log was found: {report}");
    let output = hotspot(&["publish", "--reduced", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
}

#[test]
fn wrong_kinds_of_input_are_named_for_what_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A table given as timestreams: named as such, not as an MCE file without a runfile.
    let table = d.join("channels.csv");
    std::fs::write(&table, "channel,mce\nm0r00c00,0\n").unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&table)]), 2, "a .csv file holds no timestreams");
    // A TOML value the parser calls "invalid date" is shown with its line.
    let jobs = d.join("jobs.toml");
    std::fs::write(&jobs, "[[job]]\nname = \"K1\"\ntimestreams = [\"a.parquet\"]\npols = 0-1\n").unwrap();
    common::assert_exit(&hotspot(&["batch", path_str(&jobs)]), 2, "jobs.toml, line 4: invalid date");
    common::assert_exit(&hotspot(&["batch", path_str(&jobs)]), 2, "in `pols = 0-1`");
}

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
