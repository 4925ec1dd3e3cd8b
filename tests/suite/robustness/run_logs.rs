//! Run logs and settings no run can have, refused where they are read, naming the file, line
//! and value.

use super::*;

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
