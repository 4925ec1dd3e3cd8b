//! TIME timestreams: the real runfile, MCE flat files against an independent writer and
//! reader (modes 1, 2, 10), bad-frame reporting, the TIME channel map from the real
//! layout, and Parquet conversion.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{fixture, hotspot, path_str, repo_file, stderr, stdout};
use hotspot::instrument::channels::ChannelMap;
use hotspot::instrument::mce::{data_mode_fields, FlatFile, FlatWriter, Layout};
use hotspot::instrument::parquet::read_parquet;
use hotspot::instrument::runfile::Runfile;
use hotspot::instrument::{read_mce, FrameTiming};

/// Runs the independent MCE tool; None (the test skips) where python3 is missing.
fn python(test: &str, args: &[&str]) -> Option<String> {
    let output = common::python3(test)?.arg(repo_file("tests/independent/mce_tool.py")).args(args).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    Some(String::from_utf8(output.stdout).unwrap())
}

/// The fixture runfile with every card switched to `mode`, written next to `data`.
fn runfile_for(data: &Path, mode: i64) -> PathBuf {
    let text = std::fs::read_to_string(fixture("mce/time_iteration_1.run")).unwrap();
    let text = (1..=4).fold(text, |t, rc| {
        t.replace(&format!("<RB rc{rc} data_mode> 00000001"), &format!("<RB rc{rc} data_mode> {mode:08}"))
    });
    let path = PathBuf::from(format!("{}.run", data.display()));
    std::fs::write(&path, text).unwrap();
    path
}

fn parse_rows(text: &str) -> Vec<(u32, usize, f64)> {
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (v[0].parse().unwrap(), v[1].parse().unwrap(), v[2].parse().unwrap())
        })
        .collect()
}

#[test]
fn the_real_time_runfile_parses() {
    let runfile = Runfile::read(&fixture("mce/time_iteration_1.run")).unwrap();
    assert_eq!(runfile.rb_value("cc", "num_rows"), Some(33));
    assert_eq!(runfile.rb_value("cc", "row_len"), Some(92));
    assert_eq!(runfile.rb_value("cc", "data_rate"), Some(45));
    assert_eq!(runfile.data_mode(1).unwrap(), 1);
    assert!((runfile.sample_rate().unwrap() - 50e6 / (33.0 * 92.0 * 45.0)).abs() < 1e-9);
    // Zero-padded negatives.
    let gaini0 = runfile.rb("rc1", "gaini0").unwrap();
    assert_eq!(gaini0[9], -20);
    assert_eq!(gaini0.len(), 41);
    assert_eq!(runfile.frameacq::<i64>("CTIME"), Some(1641089247));
    assert_eq!(runfile.frameacq::<u64>("DATA_FRAMECOUNT"), Some(1001));
    assert_eq!(runfile.item("FRAMEACQ", "HOSTNAME"), Some("time-mce-0"));
    assert_eq!(runfile.readout_cards(), vec![1, 2, 3, 4]);
}

#[test]
fn a_data_mode_10_runfile_parses() {
    let dir = tempfile::tempdir().unwrap();
    let path = runfile_for(&dir.path().join("x"), 10);
    let runfile = Runfile::read(&path).unwrap();
    assert!((1..=4).all(|rc| runfile.data_mode(rc).unwrap() == 10));
}

#[test]
fn malformed_runfiles_name_the_line() {
    let cases = [
        ("<HEADER>\n<RB cc num_rows> 0000003x\n</HEADER>\n", "line 2", "expected integers"),
        ("<HEADER>\n<RB cc num_rows 33\n</HEADER>\n", "line 2", "unterminated tag"),
        ("<HEADER>\n</FRAMEACQ>\n", "line 2", "closes block <HEADER>"),
        ("<CTIME> 12\n", "line 1", "outside of any block"),
        ("<HEADER>\n<RB cc num_rows> 33\n", "", "never closed"),
    ];
    for (text, line, message) in cases {
        let err = Runfile::parse(Path::new("bad.run"), text).unwrap_err().to_string();
        assert!(err.contains(line) && err.contains(message), "{text:?}: {err}");
    }
}

#[test]
fn independent_writer_files_decode_to_the_same_numbers() {
    let dir = tempfile::tempdir().unwrap();
    for mode in [1, 2, 10] {
        let data = dir.path().join(format!("mode{mode}.dat"));
        let Some(_) = python(
            "independent_writer_files_decode_to_the_same_numbers",
            &["write", path_str(&data), &mode.to_string(), "12"],
        ) else {
            return;
        };
        let runfile = Runfile::read(&runfile_for(&data, mode)).unwrap();
        let file = FlatFile::open(&data, &runfile).unwrap();
        assert_eq!(file.layout.channel_count(), 33 * 32);
        let (good, bad) = file.scan();
        assert!(bad.is_clean() && good.len() == 12);
        let expected = parse_rows(&std::fs::read_to_string(format!("{}.expected.csv", data.display())).unwrap());
        assert_eq!(expected.len(), 12 * 29);
        for (counter, channel, value) in expected {
            let index = good.iter().position(|g| g.1 == counter).unwrap();
            assert_eq!(file.value(good[index].0, channel), value, "mode {mode} frame {counter} channel {channel}");
        }
        if mode == 10 {
            // The 7-bit signed flux-jump counter: frame % 64 − 32.
            assert_eq!(file.field_value(3, 0, "fj"), Some(-29.0));
        }
    }
}

#[test]
fn corrupted_checksums_truncated_tails_and_counter_gaps_are_reported_not_decoded() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("bad.dat");
    let test = "corrupted_checksums_truncated_tails_and_counter_gaps_are_reported_not_decoded";
    let Some(_) = python(test, &["write", path_str(&data), "1", "20", "--corrupt", "5", "--gap", "8", "--truncate"])
    else {
        return;
    };
    let runfile = Runfile::read(&runfile_for(&data, 1)).unwrap();
    let decoded = read_mce(&data, &runfile, &FrameTiming::Start(1.78e9), 0).unwrap();
    assert_eq!(decoded.bad.checksum, vec![5]);
    assert_eq!(decoded.bad.counter_gaps, vec![(8, 1008, 1011)]);
    assert_eq!(decoded.bad.truncated_tail_bytes, 4 * 53);
    assert_eq!(decoded.timestreams.samples(), 19);
    // Dropped frames are gaps in time, not shifts.
    let t = &decoded.timestreams.times;
    let rate = 50e6 / (33.0 * 92.0 * 45.0);
    assert!((t[7] - t[6] - 4.0 / rate).abs() < 1e-6, "three frames missing between samples 6 and 7");
    let output = hotspot(&["inspect", path_str(&data)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(
        text.contains("1 checksum failures at [5]") && text.contains("3 frames dropped") && text.contains("212 bytes"),
        "{text}"
    );
}

#[test]
fn hotspot_files_decode_identically_in_the_reference_layout() {
    let dir = tempfile::tempdir().unwrap();
    for mode in [1, 10] {
        let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![mode; 4] };
        let path = dir.path().join(format!("ours{mode}.dat"));
        let mut writer = FlatWriter::new(std::fs::File::create(&path).unwrap(), layout.clone(), 33, 92, 45);
        let field = data_mode_fields(mode).unwrap()[0];
        let mut expected = String::from("frame_counter,channel,value\n");
        for frame in 0..6u32 {
            let values: Vec<f64> = (0..layout.channel_count())
                .map(|c| ((c as f64 * 37.0 + f64::from(frame) * 1e3) - 2e4) * field.scale)
                .collect();
            writer.write_frame(frame, 0, &writer.encode(&values)).unwrap();
            for c in (0..values.len()).step_by(37) {
                expected.push_str(&format!("{frame},{c},{}\n", values[c]));
            }
        }
        drop(writer);
        let test = "hotspot_files_decode_identically_in_the_reference_layout";
        let Some(read) = python(test, &["read", path_str(&path), &mode.to_string()]) else {
            return;
        };
        let theirs = parse_rows(&read);
        let ours = parse_rows(&expected);
        assert_eq!(theirs.len(), ours.len());
        for (a, b) in theirs.iter().zip(&ours) {
            assert_eq!((a.0, a.1), (b.0, b.1));
            assert!((a.2 - b.2).abs() < 1e-9, "mode {mode}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn time_channel_map_from_the_real_layout() {
    let map = ChannelMap::time_from_layout(&fixture("time_channel_map_pol0.csv")).unwrap();
    assert_eq!(map.channels.len(), 1920);
    assert!(map.channels.iter().all(|c| c.mux_row < 32 && c.mux_col < 30 && c.pol == c.mce));
    let groups = map.by_feed_pol();
    assert_eq!(groups.len(), 32);
    assert!(groups.values().all(|g| g.len() == 60));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("channels.csv");
    let output =
        hotspot(&["channels", "--layout", path_str(&fixture("time_channel_map_pol0.csv")), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(ChannelMap::read(&out).unwrap(), map);
    assert!(std::fs::read_to_string(&out).unwrap().starts_with("channel,mce,mux_row,mux_col,feed,pol,spec,good\n"));
}

#[test]
fn convert_writes_the_parquet_contract_and_checks_the_channel_map() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("run.dat");
    let test = "convert_writes_the_parquet_contract_and_checks_the_channel_map";
    let Some(_) = python(test, &["write", path_str(&data), "2", "30"]) else {
        return;
    };
    runfile_for(&data, 2);
    let map = dir.path().join("channels.csv");
    assert!(hotspot(&[
        "channels",
        "--layout",
        path_str(&fixture("time_channel_map_pol0.csv")),
        "--out",
        path_str(&map)
    ])
    .status
    .success());
    let out = dir.path().join("run.parquet");
    let output = hotspot(&[
        "convert",
        path_str(&data),
        "--channels",
        path_str(&map),
        "--t0",
        "1700000000",
        "--to",
        path_str(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let streams = read_parquet(&out).unwrap();
    assert_eq!(streams.channels.len(), 960, "MCE 0 carries the 960 optical channels of pol 0");
    assert_eq!(streams.samples(), 30);
    assert_eq!(streams.times[0], 1700000000.0);
    let runfile = Runfile::read(&PathBuf::from(format!("{}.run", data.display()))).unwrap();
    let decoded = read_mce(&data, &runfile, &FrameTiming::Start(1700000000.0), 0).unwrap().timestreams;
    let j = decoded.channels.iter().position(|c| c == &streams.channels[5]).unwrap();
    assert_eq!(streams.data[[7, 5]], decoded.data[[7, j]]);
    // A map naming channels the file lacks (its frames have 33 rows; an MCE can have 41).
    std::fs::write(&map, "channel,mce,mux_row,mux_col,feed,pol,spec,good\nm0r40c05,0,40,5,0,0,0,1\n").unwrap();
    let output = hotspot(&["convert", path_str(&data), "--channels", path_str(&map), "--to", path_str(&out)]);
    common::assert_exit(&output, 2, "mapped channels are not in");
    let inspect = hotspot(&["inspect", path_str(&out)]);
    assert!(stdout(&inspect).contains("30 samples"), "{}", stdout(&inspect));
}

/// What `tests/independent/make_parquet_variants.py` wrote into column `k`, row `i`.
fn variant_value(k: usize, i: usize) -> f32 {
    ((i * 37 + k * 11) % 1000) as f32 / 8.0 - 60.0
}

const VARIANT_CHANNELS: [&str; 3] = ["m0r00c00", "m0r00c01", "m0r01c00"];

/// Every layout pyarrow writes (codecs, dictionary, BYTE_STREAM_SPLIT, nulls, page v2,
/// integers, and the columns left to polars) reads back to the values the writer was given,
/// in slices that start and end inside pages and row groups; and the page decoder agrees with
/// polars' general reader value for value.
#[test]
fn parquet_files_from_pyarrow_read_back_their_values_in_any_slice() {
    use hotspot::instrument::parquet::{read_parquet_columns, ParquetFile};
    let dir = fixture("parquet");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 15, "{files:?}");
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let nullable = name.starts_with("nullable");
        let scale = if name.contains("int") { 8.0 } else { 1.0 };
        let file = ParquetFile::open(path).unwrap();
        assert_eq!((file.rows(), file.channels()), (3000, VARIANT_CHANNELS.map(String::from).to_vec()), "{name}");
        let times = file.times().unwrap();
        assert!(times.iter().enumerate().all(|(i, &t)| t == 1_780_000_000.0 + i as f64 / 100.0), "{name}");
        // Row groups hold 1100 rows and pages ~250: these cross both, or lie inside one page.
        for rows in [0..3000, 1..2999, 1099..1101, 2200..3000, 517..523, 2999..3000] {
            let (names, n) = (&VARIANT_CHANNELS[1..], rows.len());
            let mut out = vec![0f32; 2 * n];
            file.read_into(rows.clone(), names, &mut out).unwrap();
            for (j, column) in out.chunks(n).enumerate() {
                let k = j + 1;
                for (i, &v) in rows.clone().zip(column) {
                    if nullable && (i + k) % 17 == 3 {
                        assert!(v.is_nan(), "{name} column {k} row {i}: {v}");
                    } else {
                        assert_eq!(v, scale * variant_value(k, i), "{name} column {k} row {i}");
                    }
                }
            }
            let owned: Vec<String> = names.iter().map(|s| s.to_string()).collect();
            // polars as built here has no 16-bit integer type: that file is the page decoder's alone.
            if name == "int16.parquet" {
                assert!(read_parquet_columns(path, &owned, rows.start, n).is_err());
                continue;
            }
            let (polars_times, polars) = read_parquet_columns(path, &owned, rows.start, n).unwrap();
            assert_eq!(polars_times, times[rows.clone()], "{name}");
            let same = polars.iter().zip(&out).all(|(a, b)| a == b || (a.is_nan() && b.is_nan()));
            assert!(same, "{name} rows {rows:?}: the page decoder and polars disagree");
        }
    }
}

/// A page header overwritten in the middle of a file is refused naming the file, the column
/// and the row group, not read as zeros; other columns still read.
#[test]
fn a_damaged_parquet_page_is_refused_with_its_column_and_row_group() {
    use hotspot::instrument::parquet::ParquetFile;
    let file = ParquetFile::open(&fixture("parquet/damaged_page_header.parquet.bad")).unwrap();
    let mut out = vec![0f32; 3 * 3000];
    let error = file.read_into(0..3000, &VARIANT_CHANNELS, &mut out).unwrap_err().to_string();
    assert!(error.contains("damaged_page_header.parquet.bad"), "{error}");
    assert!(error.contains("m0r00c01") && error.contains("row group 1"), "{error}");
    // Row group 0 of the same column, and the other columns, are intact.
    let mut first = vec![0f32; 1100];
    file.read_into(0..1100, &["m0r00c01"], &mut first).unwrap();
    assert!(first.iter().enumerate().all(|(i, &v)| v == variant_value(1, i)));
    let mut other = vec![0f32; 3000];
    file.read_into(0..3000, &["m0r01c00"], &mut other).unwrap();
    assert!(other.iter().enumerate().all(|(i, &v)| v == variant_value(2, i)));
    // Rows beyond the file are a caller's error, said as such.
    assert!(file.read_into(0..3001, &VARIANT_CHANNELS[..1], &mut vec![0f32; 3001]).is_err());
}

#[test]
fn a_missing_flat_file_is_reported_as_itself_not_as_its_runfile() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let missing = d.join("mce2.dat");
    // A real run and channel map, so the reduction gets as far as its timestreams.
    let run = common::simulated_run(d, &["point", "--geometry", "K1", "--at", "0.29,0.23"]);
    let channels = d.join("channels.csv");
    std::fs::write(&channels, "channel,mce,mux_row,mux_col,feed,pol,spec,good\nm2r00c00,2,0,0,0,0,0,1\n").unwrap();
    let (out, to) = (d.join("reduced"), d.join("out.parquet"));
    // Neither mce2.dat nor mce2.dat.run exists: the one asked for is the one to name.
    for args in [
        vec!["inspect", path_str(&missing)],
        vec!["convert", path_str(&missing), "--t0", "1780000000", "--to", path_str(&to)],
        vec![
            "reduce",
            "--timestreams",
            path_str(&missing),
            "--channels",
            path_str(&channels),
            "--run",
            path_str(&run),
            "--out",
            path_str(&out),
        ],
    ] {
        let output = hotspot(&args);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {}", stderr(&output));
        let said = format!("{}: No such file", missing.display());
        assert!(stderr(&output).contains(&said), "{args:?}: {}", stderr(&output));
        assert!(!stderr(&output).contains("mce2.dat.run"), "{args:?}: {}", stderr(&output));
    }
}
