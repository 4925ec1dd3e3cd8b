//! TIME's netCDF archives, as written by netCDF4-python (fixtures in
//! `tests/fixtures/netcdf/`, made by `tests/independent/time_netcdf.py`): a beam-map
//! measurement in the archive reduces to its true beams with its dropped record reported
//! and masked, gives the same lock-ins as the same measurement as an MCE flat file, and
//! inspect/convert/bad input behave as for the other sources.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::common::reduction::{assert_pulls_are_honest, fit_rows, pixel_pulls, read_frame, reduce_measurement};
use crate::common::{fixture, hotspot, path_str, stderr, stdout};
use hotspot::beam::read_beam_table;
use hotspot::instrument::netcdf::{Archive, TimeSource};
use hotspot::reduce::products::{read_lockin, LockinRow};

fn measurement() -> PathBuf {
    fixture("netcdf/measurement")
}

fn reduce(timestreams: &[&Path], out: &Path, extra: &[&str]) -> std::process::Output {
    let m = measurement();
    let mut args = vec!["reduce"];
    for t in timestreams {
        args.extend(["--timestreams", path_str(t)]);
    }
    let (channels, run, truth) = (m.join("channels.csv"), m.join("run"), m.join("truth.csv"));
    args.extend(["--channels", path_str(&channels), "--run", path_str(&run), "--predicted", path_str(&truth)]);
    args.extend(["--out", path_str(out)]);
    args.extend_from_slice(extra);
    hotspot(&args)
}

#[test]
fn an_archive_measurement_reduces_to_its_true_beams_with_the_dropped_record_masked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("reduced");
    let output = reduce(&[&measurement().join("archive")], &out, &[]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(text.contains("timestream gaps (masked, 1)") && text.contains("record 42: record of all zeros"), "{text}");
    let rows = fit_rows(&out);
    assert_eq!(rows.len(), 4);
    for r in &rows {
        let v = |k: &str| r[k].parse::<f64>().unwrap();
        assert_eq!(r["status"], "converged");
        assert!(v("dx_m").hypot(v("dy_m")) < 1e-3, "centroid within 1 mm: {r:?}");
        assert!((v("fwhm_major_ratio") - 1.0).abs() < 0.03 && (v("fwhm_minor_ratio") - 1.0).abs() < 0.03, "{r:?}");
    }
    // The clock offset the generator put in (detector − mapper 0.37 s) is recovered.
    let provenance = hotspot::reduce::products::Provenance::read(&out.join("provenance.json")).unwrap();
    assert!((provenance.results.clock_offset_s - 0.37).abs() < 0.005, "{}", provenance.results.clock_offset_s);
    assert_eq!(provenance.results.timestream_gaps.len(), 1);
    assert_eq!(provenance.inputs.iter().filter(|i| i.path.ends_with(".nc")).count(), 2, "both files hashed");
    // Masked, not interpolated: the dwells whose windows cross the lost second have fewer
    // samples than the full 2 s × 100 Hz.
    let lockins = read_lockin(&out.join("lockin.parquet")).unwrap();
    let short: Vec<u32> = lockins.iter().filter(|l| l.n_used + l.n_masked < 150).map(|l| l.point_id).collect();
    let full = lockins.iter().filter(|l| l.n_used + l.n_masked >= 190).count();
    assert!(!short.is_empty() && full > lockins.len() / 2, "{} short, {full} full", short.len());
    let archive = Archive::open(&[measurement().join("archive")], None).unwrap();
    let lost = 1_780_000_000.0 + 42.0..1_780_000_000.0 + 43.0;
    assert!(archive.times.iter().all(|t| !lost.contains(t)), "no frame of the lost record has a time");
}

#[test]
fn files_are_ordered_by_sync_number_not_by_the_order_given() {
    let files: Vec<PathBuf> = {
        let mut f: Vec<PathBuf> =
            std::fs::read_dir(measurement().join("archive")).unwrap().map(|e| e.unwrap().path()).collect();
        f.sort();
        f
    };
    let forward = Archive::open(&files, None).unwrap();
    let reversed: Vec<PathBuf> = files.iter().rev().cloned().collect();
    let backward = Archive::open(&reversed, None).unwrap();
    assert_eq!(forward.times, backward.times);
    assert_eq!(forward.channels, backward.channels);
    assert_eq!(forward.channels.len(), 32, "4 rows × 8 columns reported; the absent MCE adds none");
    assert_eq!(forward.mces, vec![0]);
    assert_eq!(forward.times.len(), 107 * 100);
    assert!(forward.time_sources().iter().all(|s| *s == TimeSource::Time));
    // Overlapping sets are refused: the same file twice.
    let twice = vec![files[0].clone(), files[0].clone()];
    let error = Archive::open(&twice, None).err().unwrap().to_string();
    assert!(error.contains("overlaps the previous file"), "{error}");
}

/// Lock-ins keyed by (dwell, channel).
fn keyed(rows: Vec<LockinRow>) -> BTreeMap<(u32, String), LockinRow> {
    rows.into_iter().map(|r| ((r.point_id, r.channel.clone()), r)).collect()
}

#[test]
fn the_same_measurement_as_an_mce_flat_file_gives_identical_lockins() {
    let dir = tempfile::tempdir().unwrap();
    let generated = dir.path().join("flat");
    // The committed archive was written by this generator with these arguments (and
    // --netcdf); without --netcdf it writes the same frames as an MCE flat file.
    let Some(mut python) = common::python3("the_same_measurement_as_an_mce_flat_file_gives_identical_lockins") else {
        return;
    };
    let output = python
        .current_dir(common::repo_file("tests/independent"))
        .arg("beam_map_truth.py")
        .arg(fixture("mce/time_iteration_1.run"))
        .arg(&generated)
        .args(["--snr", "20", "--seed", "3", "--side", "5", "--no-drops", "--drop-record", "42"])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let (from_archive, from_flat) = (dir.path().join("nc"), dir.path().join("mce"));
    let a = reduce(&[&measurement().join("archive")], &from_archive, &["--clock-offset", "0.37"]);
    assert!(a.status.success(), "{}", stderr(&a));
    let b = reduce(&[&generated.join("mce0.dat")], &from_flat, &["--clock-offset", "0.37"]);
    assert!(b.status.success(), "{}", stderr(&b));
    // The provenance hashes (taken in the background while the files were read) are the files'.
    let test = "the_same_measurement_as_an_mce_flat_file_gives_identical_lockins";
    common::assert_provenance_hashes(&from_archive.join("provenance.json"), test);
    common::assert_provenance_hashes(&from_flat.join("provenance.json"), test);
    let (a, b) = (
        keyed(read_lockin(&from_archive.join("lockin.parquet")).unwrap()),
        keyed(read_lockin(&from_flat.join("lockin.parquet")).unwrap()),
    );
    assert_eq!(a.len(), b.len());
    assert!(a.len() > 500);
    for (key, x) in &a {
        let y = &b[key];
        assert_eq!((x.n_used, x.n_masked), (y.n_used, y.n_masked), "{key:?}");
        for (p, q) in [(x.i, y.i), (x.q, y.q), (x.sigma, y.sigma)] {
            assert!((p - q).abs() <= 1e-9 * (1.0 + q.abs()), "{key:?}: {p} vs {q}");
        }
    }
}

#[test]
fn inspect_prints_frames_rate_span_time_source_and_gaps() {
    let output = hotspot(&["inspect", path_str(&measurement().join("archive"))]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    for needle in [
        "TIME netCDF archive, 2 file(s)",
        "10700 frames",
        "sample rate 100 Hz",
        "times from `time`",
        "gap: ",
        "record 42: record of all zeros",
        "32 channels, 10700 samples, 107.990 s",
        "observer = \"hotspot fixture\"",
    ] {
        assert!(text.contains(needle), "{needle:?} in {text}");
    }
    // Without `time`, hk_time's NTP stamps give the times, with their spread.
    let hk = fixture("netcdf/hk_only");
    let output = hotspot(&["inspect", path_str(&hk)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(text.contains("times from `hk_time` (NTP, spread 0."), "{text}");
    let archive = Archive::open(&[hk], None).unwrap();
    // NTP jitter of ±1 ms: the median offset lands within a fraction of it.
    assert!((archive.times[0] - (1_780_000_000.0 + 5.0)).abs() < 3e-4, "{}", archive.times[0]);
}

#[test]
fn convert_writes_an_archive_as_parquet_timestreams() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ts.parquet");
    let hk = fixture("netcdf/hk_only");
    let output = hotspot(&["convert", path_str(&hk), "--to", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let streams = hotspot::instrument::parquet::read_parquet(&out).unwrap();
    assert_eq!(streams.channels, ["m0r00c00", "m0r00c01"]);
    assert_eq!(streams.samples(), 300);
    // The generator's values: 1000 sin(0.1 · sync) from sync 500, and a constant 7.
    assert!((f64::from(streams.data[[3, 0]]) - 1000.0 * (0.1f64 * 503.0).sin()).abs() < 1e-3);
    assert_eq!(streams.data[[299, 1]], 7.0);
}

#[test]
fn bad_archives_are_refused_naming_file_and_variable() {
    let dir = tempfile::tempdir().unwrap();
    // Sync numbers that repeat.
    let output = hotspot(&["inspect", path_str(&fixture("netcdf/bad_sync"))]);
    common::assert_exit(&output, 2, "sync numbers do not increase");
    // A truncated file.
    let source = std::fs::read_dir(fixture("netcdf/hk_only")).unwrap().next().unwrap().unwrap().path();
    let bytes = std::fs::read(&source).unwrap();
    let truncated = dir.path().join("raw_mce_truncated.nc");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let output = hotspot(&["inspect", path_str(&truncated)]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert!(stderr(&output).contains("raw_mce_truncated.nc"), "{}", stderr(&output));
    // Not netCDF at all.
    let junk = dir.path().join("raw_mce_junk.nc");
    std::fs::write(&junk, b"not an archive").unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&junk)]), 2, "raw_mce_junk.nc");
    // Nothing is written by a reduce that fails.
    let out = dir.path().join("reduced");
    let output = reduce(&[&junk], &out, &[]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert!(!out.exists());
}

#[test]
fn an_archive_without_times_needs_a_start_time() {
    let files = fixture("netcdf/no_time");
    let output = hotspot(&["inspect", path_str(&files)]);
    common::assert_exit(&output, 2, "neither `time` nor `hk_time` holds times");
    // With the first frame's time given, frames follow at 100 Hz from it.
    let output = hotspot(&["inspect", path_str(&files), "--t0", "1780000100"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(stdout(&output).contains("times from the given start time"), "{}", stdout(&output));
    let archive = Archive::open(&[files], Some(1_780_000_100.0)).unwrap();
    assert_eq!(archive.times[0], 1_780_000_100.0);
    assert!((archive.times[199] - (1_780_000_100.0 + 1.99)).abs() < 1e-6);
}

/// The value `time_netcdf.py two-storages` wrote at a place (exact in f32).
fn place_value(mce: usize, record: usize, row: usize, col: usize, k: usize) -> f32 {
    (mce as f64 * 100000.0 + record as f64 * 20000.0 + ((row * 32 + col) * 8) as f64 + k as f64 / 16.0) as f32
}

#[test]
fn plainly_stored_and_compressed_records_both_read_the_values_the_writer_stored() {
    // mce0's records are plain chunks, read where each channel lies; mce1's are compressed,
    // decoded whole: every sample must come back as written, in whole and partial records.
    let archive = Archive::open(&[fixture("netcdf/two_storages")], None).unwrap();
    let described = archive.describe_files().join("\n");
    assert!(described.contains("mce0 records read in place, mce1 records decoded whole"), "{described}");
    assert_eq!(archive.channels.len(), 2 * 33 * 32);
    assert_eq!(archive.times.len(), 200);
    let place = |c: usize| {
        let name = &archive.channels[c];
        let mce: usize = name[1..2].parse().unwrap();
        (mce, name[3..5].parse::<usize>().unwrap(), name[6..8].parse::<usize>().unwrap())
    };
    let all: Vec<usize> = (0..archive.channels.len()).collect();
    // A few channels spread over both MCEs, out of order (as the clock pass asks).
    let few = vec![2111, 5, 1056 + 7, 1000, 3];
    for (rows, columns) in [(0..200, all), (37..163, few)] {
        let mut out = vec![f32::NAN; rows.len() * columns.len()];
        archive.read_into(rows.clone(), &columns, &mut out).unwrap();
        for (j, &c) in columns.iter().enumerate() {
            let (mce, row, col) = place(c);
            for (i, frame) in rows.clone().enumerate() {
                let expected = place_value(mce, frame / 100, row, col, frame % 100);
                assert_eq!(out[j * rows.len() + i], expected, "{} frame {frame}", archive.channels[c]);
            }
        }
    }
}

/// Whether python3 can write netCDF (the netCDF4 and numpy packages); says so when it cannot.
fn netcdf_writer(test: &str) -> bool {
    common::python3_with(test, &["netCDF4", "numpy"]).is_some()
}

#[test]
fn at_the_papers_snr_archives_written_by_netcdf4_have_honest_errors() {
    // Needs the real writer at test time (three 9 × 9 measurements are too large to commit);
    // where it is missing, the flat-file twin of this test (tests/independent_measurement.rs)
    // and the identical-lock-in test above carry the claim.
    let test = "at_the_papers_snr_archives_written_by_netcdf4_have_honest_errors";
    if !netcdf_writer(test) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut centroid, mut pixels) = (Vec::new(), Vec::new());
    for seed in ["21", "22", "23"] {
        let data = dir.path().join(format!("measured{seed}"));
        let Some(mut python) = common::python3(test) else {
            return;
        };
        let output = python
            .current_dir(common::repo_file("tests/independent"))
            .arg("beam_map_truth.py")
            .arg(fixture("mce/time_iteration_1.run"))
            .arg(&data)
            .args(["--snr", "1", "--seed", seed, "--no-drops", "--netcdf"])
            .arg(data.join("archive"))
            .output()
            .unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        let (out, _) = reduce_measurement(&data, &data.join("archive"));
        for r in fit_rows(&out) {
            assert_eq!(r["status"], "converged", "{r:?}");
            centroid.extend(["dx_sig", "dy_sig"].map(|k| r[k].parse::<f64>().unwrap()));
        }
        let truth = read_beam_table(&data.join("truth.csv")).unwrap();
        pixels.extend(pixel_pulls(&read_frame(&out.join("maps.parquet")), &truth));
    }
    assert!(centroid.iter().all(|p| p.abs() < 4.0), "centroid pulls {centroid:?}");
    assert_pulls_are_honest(&[("map pixel", &pixels)]);
}

#[test]
fn records_whose_chunks_were_never_written_are_gaps_not_fill_values() {
    // `time_netcdf.py unallocated`: records 1 and 3 have no chunk of mce0's raw data
    // (stored plainly, read in place; record 3 past the variable's HDF5 extent), record 2
    // none of mce1's (compressed, decoded whole). HDF5 answers the fill value 9.97e36 for
    // them; none may reach the samples.
    let files = fixture("netcdf/unallocated");
    let archive = Archive::open(std::slice::from_ref(&files), None).unwrap();
    assert_eq!(archive.channels, ["m0r00c00", "m0r00c01", "m1r00c00", "m1r00c01"]);
    assert!(archive.describe_files()[0].contains("mce0 records read in place, mce1 records decoded whole"));
    // Only record 0 has both MCEs' data: sync numbers 300..400.
    assert_eq!(archive.times.len(), 100);
    assert_eq!(archive.times[99], 1_780_000_000.0 + 3.99);
    let gaps: Vec<(usize, u64, &str)> = archive.gaps.iter().map(|g| (g.record, g.frames, g.reason.as_str())).collect();
    assert_eq!(gaps.iter().map(|g| (g.0, g.1)).collect::<Vec<_>>(), [(1, 100), (2, 100), (3, 100)], "{gaps:?}");
    for (gap, mce) in gaps.iter().zip([0, 1, 0]) {
        assert!(gap.2.contains(&format!("mce{mce} raw data chunk unallocated")), "{gaps:?}");
    }
    let mut out = vec![f32::NAN; 4 * 100];
    archive.read_into(0..100, &[0, 1, 2, 3], &mut out).unwrap();
    for (j, (mce, col)) in [(0, 0), (0, 1), (1, 0), (1, 1)].into_iter().enumerate() {
        for k in 0..100 {
            assert_eq!(out[j * 100 + k], place_value(mce, 0, 0, col, k), "channel {j} frame {k}");
        }
    }
    // The reduction's list of timestream gaps is the archive's.
    let gaps = hotspot::instrument::stream::StreamSet::from_archive(archive).gaps();
    assert_eq!(gaps.len(), 3, "{gaps:?}");
    assert!(gaps[0].starts_with("raw_mce_2026-05-28T20:26:40.nc record 1: record never written"), "{gaps:?}");
    // inspect reports them, and the frames it counts are the ones with data.
    let output = hotspot(&["inspect", path_str(&files)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(text.contains("100 frames") && text.contains("100 of 100 frames present"), "{text}");
    assert!(text.contains("record 1: record never written (mce0 raw data chunk unallocated"), "{text}");
    assert!(text.contains("record 2: record never written (mce1 raw data chunk unallocated"), "{text}");
    assert!(!text.contains("e36"), "no fill value in the channel statistics: {text}");
}

#[test]
fn start_times_no_measurement_has_are_refused_at_the_flag() {
    let files = fixture("netcdf/no_time");
    // ∞ and 1e300 panicked converting to a Duration; 1e12 failed formatting the date.
    for t0 in ["inf", "1e300", "1e12", "nan", "5"] {
        let output = hotspot(&["inspect", path_str(&files), "--t0", t0]);
        common::assert_exit(&output, 2, "--t0");
        assert!(!stderr(&output).contains("panicked"), "{}", stderr(&output));
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("reduced");
    common::assert_exit(&reduce(&[&files], &out, &["--t0", "1e300"]), 2, "--t0");
    assert!(!out.exists());
    // The library refuses the same start time, naming the file.
    let error = Archive::open(&[files], Some(1e300)).err().unwrap().to_string();
    assert!(error.contains("raw_mce_") && error.contains("start time"), "{error}");
}

#[test]
fn only_regular_files_are_archive_members() {
    // A FIFO named *.nc blocked inspect and reduce forever (opening it waits for a writer).
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("archive");
    std::fs::create_dir(&folder).unwrap();
    let source = std::fs::read_dir(fixture("netcdf/hk_only")).unwrap().next().unwrap().unwrap().path();
    std::fs::copy(&source, folder.join(source.file_name().unwrap())).unwrap();
    let fifo = folder.join("raw_mce_fifo.nc");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("skipping only_regular_files_are_archive_members: mkfifo is not available");
        return;
    }
    for target in [&folder, &fifo] {
        let output = hotspot(&["inspect", path_str(target)]);
        common::assert_exit(&output, 2, "raw_mce_fifo.nc");
        assert!(stderr(&output).contains("not a regular file"), "{}", stderr(&output));
    }
    let out = dir.path().join("reduced");
    common::assert_exit(&reduce(&[&folder], &out, &[]), 2, "raw_mce_fifo.nc");
    assert!(!out.exists());
}
