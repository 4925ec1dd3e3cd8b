//! Bad inputs refused with exit code 2, a run directory from another measurement never taken
//! for a result, and a channel selection that keeps nothing refused naming the flag.

use super::*;

#[test]
fn bad_inputs_are_refused_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = synth(dir.path(), &run, "synth", &["--snr", "10"]);
    // Timestreams of another time: shift the run's log by a day.
    let shifted = dir.path().join("shifted");
    std::fs::create_dir_all(&shifted).unwrap();
    for name in ["dwells.csv", "chop_edges.csv"] {
        let text = std::fs::read_to_string(run.join(name)).unwrap();
        let moved: Vec<String> = text
            .lines()
            .enumerate()
            .map(|(k, line)| {
                if k == 0 {
                    return line.to_string();
                }
                let mut fields: Vec<String> = line.split(',').map(str::to_string).collect();
                let columns: &[usize] = if name == "dwells.csv" { &[7, 8] } else { &[1] };
                for &c in columns {
                    fields[c] = (fields[c].parse::<f64>().unwrap() + 86400.0).to_string();
                }
                fields.join(",")
            })
            .collect();
        std::fs::write(shifted.join(name), moved.join("\n") + "\n").unwrap();
    }
    common::assert_exit(&reduce(&shifted, &data, &dir.path().join("r1"), &[]), 2, "only 0 of the run's");
    // A channel map naming absent channels.
    let map = dir.path().join("map.csv");
    std::fs::write(&map, "channel,mce,mux_row,mux_col,feed,pol,spec,good\nm0r05c31,0,5,31,0,0,0,1\n").unwrap();
    let ts = data.join("timestreams.parquet");
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&ts),
        "--channels",
        path_str(&map),
        "--run",
        path_str(&run),
        "--out",
        path_str(&dir.path().join("r2")),
    ]);
    common::assert_exit(&output, 2, "mapped channels are not in");
    // Non-monotonic times.
    let mut streams = hotspot::instrument::parquet::read_parquet(&ts).unwrap();
    streams.times.swap(10, 11);
    let bad = dir.path().join("bad.parquet");
    hotspot::instrument::parquet::write_parquet(&bad, &streams).unwrap();
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&bad),
        "--channels",
        path_str(&data.join("channels.csv")),
        "--run",
        path_str(&run),
        "--out",
        path_str(&dir.path().join("r3")),
    ]);
    common::assert_exit(&output, 2, "sample times must increase");
    // Settings no reduction can use name their option, and nothing is written.
    for (option, value) in [("--max-masked-fraction", "1.5"), ("--memory-mb", "0"), ("--spike-threshold", "0")] {
        let out = dir.path().join("r4");
        common::assert_exit(&reduce(&run, &data, &out, &[option, value]), 2, option);
        assert!(!out.exists());
    }
}

/// Timestreams reduced against a run directory from another measurement over the same
/// time span (another plan: its chop windows fall elsewhere) fail loudly — a non-zero exit
/// saying no map detected the source, or a warning that most maps did not — and never
/// print an absurd number as if it were a measurement.
#[test]
fn a_run_directory_from_another_measurement_is_not_a_result() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = run_dir(d);
    let data = synth(d, &run, "synth", &["--snr", "5"]);
    let other_dir = d.join("other");
    std::fs::create_dir_all(&other_dir).unwrap();
    let other = common::simulated_run(
        &other_dir,
        &["raster", "--geometry", "K1", "--nx", "6", "--ny", "6", "--span", "0.2,0.14", "--center", "0.3,0.22"],
    );
    let out = d.join("wrong");
    let output = reduce(&other, &data, &out, &[]);
    let (printed, errors) = (common::stdout(&output), stderr(&output));
    match output.status.code() {
        // The clock search finds no offset at which these windows catch the chop: refused
        // before anything is written.
        Some(2) if errors.contains("the clock offset is not determined") => {
            assert!(errors.contains("not these timestreams'"), "{errors}");
            assert!(!out.join("summary.json").exists() && !out.join("maps.parquet").exists());
            return;
        }
        Some(2) => {
            assert!(errors.contains("no map detected the source") && errors.contains("does not belong"), "{errors}")
        }
        Some(0) => assert!(printed.contains("warning: only"), "{printed}"),
        other => panic!("exit {other:?}: {errors}"),
    }
    // Nothing printed looks like a measurement of a beam the size of a galaxy.
    for token in printed.split_whitespace().chain(errors.split_whitespace()) {
        if let Ok(v) =
            token.trim_matches(|c: char| !c.is_ascii_digit() && c != '.' && c != '-' && c != '+').parse::<f64>()
        {
            assert!(v.abs() < 1e7, "absurd number {token} in:\n{printed}\n{errors}");
        }
    }
    // The files stay for inspection; the summary says why.
    let summary = hotspot::publish::summary::Summary::read(&out.join("summary.json")).unwrap();
    assert!(summary.warnings.iter().any(|w| w.contains("does not belong")), "{:?}", summary.warnings);
    assert!(summary.beams.iter().all(|b| b.status != "converged" || b.x0_m.is_some()));
}

#[test]
fn a_selection_that_keeps_no_channel_is_refused_naming_the_flag_and_what_the_map_holds() {
    use hotspot::instrument::channels::{index_ranges, ChannelMap};
    let dir = tempfile::tempdir().unwrap();
    let run = common::simulated_run(dir.path(), &["point", "--geometry", "K1", "--at", "0.29,0.23"]);
    let beams = dir.path().join("beams.csv");
    std::fs::write(&beams, "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.29,0.23,0.1,0.08,0.4\n")
        .unwrap();
    let synth = dir.path().join("synth");
    common::synthesize(&run, &beams, &synth, &["--feeds", "0", "--specs", "0-3", "--format", "parquet"]);
    let channels = synth.join("channels.csv");
    let reduce = |selection: &[&str]| {
        let out = dir.path().join("reduced");
        let timestreams = synth.join("timestreams.parquet");
        let mut args = vec!["reduce", "--timestreams", path_str(&timestreams), "--channels", path_str(&channels)];
        args.extend(["--run", path_str(&run), "--out", path_str(&out)]);
        args.extend_from_slice(selection);
        let output = common::hotspot(&args);
        assert!(!out.exists(), "{selection:?}: nothing written");
        output
    };
    let holds = "the channel map holds specs 0-3 and pols 0-1";
    for (selection, said) in [
        (vec!["--specs", "60-70"], format!("--specs 60-70 selects no channel: {holds}")),
        (vec!["--pols", "2-3"], format!("--pols 2-3 selects no channel: {holds}")),
        (vec!["--specs", "2-5,9", "--pols", "7"], format!("--pols 7 selects no channel: {holds}")),
    ] {
        let output = reduce(&selection);
        common::assert_exit(&output, 2, &said);
        assert!(stderr(&output).contains(path_str(&channels)), "{}", stderr(&output));
    }
    // The library (batch jobs) refuses it too, naming the map's column.
    let map = ChannelMap::read(&channels).unwrap();
    let (key, problem) = map.selection_problem(Some(&[60, 61]), None).unwrap();
    assert_eq!((key, problem.as_str()), ("specs", format!("60-61 selects no channel: {holds}").as_str()));
    assert!(map.selection_problem(Some(&[3, 60]), Some(&[1])).is_none(), "spec 3 of pol 1 is there");
    assert_eq!(index_ranges([9, 0, 1, 2, 5, 6, 2].into_iter()), "0-2,5-6,9");
}
