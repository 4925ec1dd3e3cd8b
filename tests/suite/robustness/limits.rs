//! Values beyond their physical range or what the boards accept (rig values, huge coordinates
//! and counts), refused naming the key and line before anything is allocated.

use super::*;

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
