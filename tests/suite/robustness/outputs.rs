//! Outputs: written through symbolic links, left as complete sets (a killed, concurrent or
//! refused reduction never leaves a mixed one), and still found after a reduction moves with
//! its inputs.

use super::*;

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
