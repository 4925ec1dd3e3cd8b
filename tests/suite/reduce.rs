//! The reduction against synthetic TIME data with known truth: maps follow the true
//! beams through spikes, 1/f, drift, detector lag, dropped frames and dead channels; the
//! clock offset is recovered; noise-only dwells average to zero in phase; a bright source
//! is not a spike; bad inputs are refused.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::reduction::{assert_pulls_are_honest, f64s, pixel_pulls, read_frame};
use crate::common::{hotspot, path_str, stderr};
use hotspot::beam::{read_beam_table, GaussianBeam};
use hotspot::hardware::emitter::lit_emitters;
use polars::prelude::*;

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n9,*,0.60,0.60,0.05,0.05,0\n";

/// A 7 × 5 K1 snake with a tie point after every row, run on the simulator.
fn run_dir(dir: &Path) -> PathBuf {
    let args = [
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "7",
        "--ny",
        "5",
        "--span",
        "0.24,0.16",
        "--center",
        "0.29,0.23",
        "--tie",
        "0.29,0.23",
        "--tie-every",
        "row",
    ];
    let run = common::simulated_run(dir, &args);
    std::fs::write(dir.join("beams.csv"), BEAMS).unwrap();
    run
}

fn synth(dir: &Path, run: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec!["--feeds", "0,5,9", "--specs", "0-2", "--pols", "0", "--format", "parquet"];
    args.extend_from_slice(extra);
    common::synthesize(run, &dir.join("beams.csv"), &out, &args);
    out
}

fn reduce(run: &Path, synth: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let ts = synth.join("timestreams.parquet");
    let channels = synth.join("channels.csv");
    let mut args =
        vec!["reduce", "--timestreams", path_str(&ts), "--channels", path_str(&channels), "--run", path_str(run)];
    args.extend_from_slice(&["--out", path_str(out)]);
    args.extend_from_slice(extra);
    hotspot(&args)
}

/// The map of one feed against the true beam (summed over the lit emitters): the best
/// scale and the rms residual relative to the peak.
fn map_vs_truth(maps: &DataFrame, feed: u32, beam: &GaussianBeam) -> (f64, f64) {
    let feeds = f64s(maps, "feed");
    let (x, y, v) = (f64s(maps, "x_m"), f64s(maps, "y_m"), f64s(maps, "value"));
    let peak: f64 = lit_emitters(1).iter().map(|o| beam.response(beam.center + o)).sum();
    let pairs: Vec<(f64, f64)> = (0..feeds.len())
        .filter(|&k| feeds[k] as u32 == feed)
        .map(|k| {
            (
                v[k],
                lit_emitters(1)
                    .iter()
                    .map(|o| beam.response(hotspot::geometry::Point::new(x[k], y[k]) + o))
                    .sum::<f64>()
                    / peak,
            )
        })
        .collect();
    assert_eq!(pairs.len(), 35);
    let scale = pairs.iter().map(|(m, t)| m * t).sum::<f64>() / pairs.iter().map(|(_, t)| t * t).sum::<f64>();
    let rms = (pairs.iter().map(|(m, t)| (m - scale * t).powi(2)).sum::<f64>() / pairs.len() as f64).sqrt();
    (scale, rms / scale)
}

#[test]
fn maps_follow_the_true_beams_through_every_nuisance() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = synth(
        dir.path(),
        &run,
        "synth",
        &[
            "--snr",
            "20",
            "--tau",
            "0.012",
            "--knee",
            "0.2",
            "--drift",
            "0.2",
            "--spikes",
            "1e-4",
            "--dropped-frames",
            "40",
            "--dead",
            "2",
            "--clock-offset",
            "0.37",
            "--seed",
            "5",
        ],
    );
    let out = dir.path().join("reduced");
    let truth_path = data.join("truth.csv");
    let output = reduce(&run, &data, &out, &["--predicted", path_str(&truth_path)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = String::from_utf8_lossy(&output.stdout).into_owned();
    let offset: f64 = text.split("clock offset ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!((offset - 0.37).abs() < 5e-3, "clock offset {offset} vs 0.37 s");
    let maps = read_frame(&out.join("maps.parquet"));
    let truth = read_beam_table(&data.join("truth.csv")).unwrap();
    for feed in [0, 5] {
        let beam = truth.iter().find(|b| b.feed == feed).unwrap().beam;
        let (_, residual) = map_vs_truth(&maps, feed, &beam);
        assert!(residual < 0.03, "feed {feed}: map deviates from the true beam by {residual} of the peak");
    }
    // Fitted beams: centroids within 1 mm and FWHMs within 3 % of truth for every feed/pol.
    let fits = std::fs::read_to_string(out.join("fits.csv")).unwrap();
    let header: Vec<&str> = fits.lines().next().unwrap().split(',').collect();
    let column =
        |row: &[&str], name: &str| -> f64 { row[header.iter().position(|h| *h == name).unwrap()].parse().unwrap() };
    let mut checked = 0;
    for line in fits.lines().skip(1) {
        let row: Vec<&str> = line.split(',').collect();
        if row[0] == "9" {
            assert_eq!(row[header.iter().position(|h| *h == "status").unwrap()], "no_detection", "feed 9 sees nothing");
            continue;
        }
        let (dx, dy) = (column(&row, "dx_m"), column(&row, "dy_m"));
        assert!(dx.hypot(dy) < 1e-3, "feed {}: centroid off by ({dx}, {dy}) m", row[0]);
        for ratio in ["fwhm_major_ratio", "fwhm_minor_ratio"] {
            assert!((column(&row, ratio) - 1.0).abs() < 0.03, "feed {}: {ratio} {}", row[0], column(&row, ratio));
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
    // Dead channels are flagged and not co-added.
    let qa = std::fs::read_to_string(out.join("qa.csv")).unwrap();
    assert_eq!(qa.lines().filter(|l| l.ends_with(",dead")).count(), 2, "{qa}");
    let n_channels = f64s(&maps, "n_channels");
    assert!(n_channels.iter().all(|&n| n <= 3.0));
    // The 20 % drift is measured at the tie points and taken out.
    let provenance = std::fs::read_to_string(out.join("provenance.json")).unwrap();
    assert!(provenance.contains("\"tie_point_gain_scatter\"") && provenance.contains("sha256"));
    common::assert_provenance_hashes(&out.join("provenance.json"), "maps_follow_the_true_beams_through_every_nuisance");
    let gains: serde_json::Value = serde_json::from_str(&provenance).unwrap();
    let scatter = gains["results"]["tie_point_gain_scatter"].as_f64().unwrap();
    assert!(scatter > 0.04, "a 20 % drift shows at the tie points ({scatter})");
    // The estimated offset comes with its 68 % interval, which brackets it.
    let interval: Vec<f64> =
        gains["results"]["clock_offset_interval_s"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(
        interval[0] <= offset + 5e-5 && offset - 5e-5 <= interval[1] && interval[1] - interval[0] < 5e-3,
        "{interval:?}"
    );
}

#[test]
fn drift_is_corrected_to_two_percent_with_tie_points() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = synth(dir.path(), &run, "synth", &["--snr", "40", "--drift", "0.2", "--seed", "2"]);
    let truth = read_beam_table(&data.join("truth.csv")).unwrap();
    let beam = truth.iter().find(|b| b.feed == 0).unwrap().beam;
    let with = dir.path().join("with");
    assert!(reduce(&run, &data, &with, &["--clock-offset", "0"]).status.success());
    let without = dir.path().join("without");
    assert!(reduce(&run, &data, &without, &["--clock-offset", "0", "--no-drift"]).status.success());
    let (_, corrected) = map_vs_truth(&read_frame(&with.join("maps.parquet")), 0, &beam);
    let (_, raw) = map_vs_truth(&read_frame(&without.join("maps.parquet")), 0, &beam);
    assert!(corrected < 0.02, "after drift correction the map is within {corrected} of the beam");
    assert!(raw > 2.0 * corrected, "without it: {raw}");
}

#[test]
fn noise_only_dwells_average_to_zero_in_phase_and_bright_chops_are_not_spikes() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    // Feed 9's beam is far off the mirror: its dwells are noise only.
    let data = synth(dir.path(), &run, "synth", &["--snr", "30", "--tau", "0", "--seed", "8"]);
    let out = dir.path().join("reduced");
    let output = reduce(&run, &data, &out, &["--clock-offset", "0"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let lockin = read_frame(&out.join("lockin.parquet"));
    let channels: Vec<String> =
        lockin.column("channel").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    let map = hotspot::instrument::channels::ChannelMap::read(&data.join("channels.csv")).unwrap();
    let feed_of = |c: &str| map.channels.iter().find(|m| m.channel == c).unwrap().feed;
    let (i, amp, sigma, masked) =
        (f64s(&lockin, "i"), f64s(&lockin, "amp"), f64s(&lockin, "sigma"), f64s(&lockin, "n_masked"));
    let noise: Vec<usize> = (0..channels.len()).filter(|&k| feed_of(&channels[k]) == 9).collect();
    let n = noise.len() as f64;
    let mean_i = noise.iter().map(|&k| i[k]).sum::<f64>() / n;
    let mean_sigma = noise.iter().map(|&k| sigma[k]).sum::<f64>() / n;
    let mean_amp = noise.iter().map(|&k| amp[k]).sum::<f64>() / n;
    assert!(mean_i.abs() < 4.0 * mean_sigma / n.sqrt(), "in-phase mean {mean_i} (σ {mean_sigma})");
    assert!(mean_amp > 0.8 * mean_sigma, "|Z| is noise-biased ({mean_amp}): it must not be the map");
    // At per-sample SNR 30 no chop sample of the bright feeds is masked.
    let bright_masked: f64 = (0..channels.len()).filter(|&k| feed_of(&channels[k]) == 0).map(|k| masked[k]).sum();
    assert_eq!(bright_masked, 0.0);
}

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

/// Mean of (in-phase value / true on–off step) over the bright dwells of one feed.
fn amplitude_ratio(dir: &Path, run: &Path, data: &Path, out: &Path, feed: u32) -> f64 {
    let lockin = read_frame(&out.join("lockin.parquet"));
    let channels: Vec<String> =
        lockin.column("channel").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    let ids = f64s(&lockin, "point_id");
    let i = f64s(&lockin, "i");
    let map = hotspot::instrument::channels::ChannelMap::read(&data.join("channels.csv")).unwrap();
    let truth = std::fs::read_to_string(data.join("channel_truth.csv")).unwrap();
    let gain = |c: &str| -> f64 {
        truth.lines().find(|l| l.starts_with(&format!("{c},"))).unwrap().split(',').nth(1).unwrap().parse().unwrap()
    };
    let beam = read_beam_table(&dir.join("beams.csv")).unwrap().into_iter().find(|b| b.feed == feed).unwrap().beam;
    let log = hotspot::rundir::read_run_log(run).unwrap();
    let peak: f64 = lit_emitters(1).iter().map(|o| beam.response(beam.center + o)).sum();
    let mut ratios = Vec::new();
    for k in 0..channels.len() {
        if map.channels.iter().find(|m| m.channel == channels[k]).unwrap().feed != feed {
            continue;
        }
        let dwell = log.dwells.iter().find(|d| f64::from(d.point_id) == ids[k]).unwrap();
        let response: f64 = lit_emitters(1).iter().map(|o| beam.response(dwell.position + o)).sum::<f64>() / peak;
        if response > 0.5 {
            ratios.push(i[k] / (1000.0 * gain(&channels[k]) * response));
        }
    }
    assert!(ratios.len() > 20);
    ratios.iter().sum::<f64>() / ratios.len() as f64
}

#[test]
fn lockin_amplitudes_are_unbiased_and_100_sigma_spikes_move_them_below_one_percent() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let clean = synth(dir.path(), &run, "clean", &["--snr", "20", "--tau", "0", "--seed", "3"]);
    let spiky = synth(dir.path(), &run, "spiky", &["--snr", "20", "--tau", "0", "--spikes", "1e-4", "--seed", "3"]);
    let (a, b) = (dir.path().join("ra"), dir.path().join("rb"));
    assert!(reduce(&run, &clean, &a, &["--clock-offset", "0"]).status.success());
    assert!(reduce(&run, &spiky, &b, &["--clock-offset", "0"]).status.success());
    let clean_ratio = amplitude_ratio(dir.path(), &run, &clean, &a, 0);
    let spiky_ratio = amplitude_ratio(dir.path(), &run, &spiky, &b, 0);
    assert!((clean_ratio - 1.0).abs() < 0.01, "amplitude bias {}", clean_ratio - 1.0);
    assert!((spiky_ratio - 1.0).abs() < 0.01, "with 100 σ spikes: bias {}", spiky_ratio - 1.0);
}

/// Eight beams inside the 7 × 5 snake's area, for statistics over many maps.
const PULL_BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.26,0.22,0.10,0.08,0.4\n1,*,0.30,0.24,0.09,0.09,0\n2,*,0.28,0.21,0.11,0.09,1.0\n3,*,0.31,0.22,0.10,0.085,2.0\n4,*,0.27,0.25,0.095,0.08,0.7\n5,*,0.29,0.23,0.12,0.10,1.4\n6,*,0.32,0.24,0.10,0.09,2.6\n7,*,0.28,0.24,0.105,0.08,0.1\n";

#[test]
fn at_the_papers_snr_the_errors_match_the_reported_uncertainties() {
    // Per-sample SNR 1 at the beam peak (the paper's regime), with 1/f noise, lag, drift,
    // spikes and dropped frames; 8 feeds × 2 pols × 8 noise realisations = 128 maps (four
    // gave a 2.1σ FWHM-pull mean on one set of realisations and +0.01 on the next four:
    // chance, so the test averages over all eight rather than choosing seeds).
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let beams = dir.path().join("pull_beams.csv");
    std::fs::write(&beams, PULL_BEAMS).unwrap();
    let (mut centroid, mut width, mut pixels) = (Vec::new(), Vec::new(), Vec::new());
    // The long tier (HOTSPOT_LONG_TESTS=1) pools 32 realisations: 512 maps.
    let realisations = if crate::common::long_tests() { 32 } else { 8 };
    for seed in 1..=realisations {
        let data = dir.path().join(format!("synth{seed}"));
        let seed = seed.to_string();
        let args = [
            "--feeds",
            "0-7",
            "--specs",
            "0-2",
            "--pols",
            "0,1",
            "--format",
            "parquet",
            "--snr",
            "1",
            "--tau",
            "0.01",
            "--knee",
            "0.1",
            "--drift",
            "0.05",
            "--spikes",
            "1e-4",
            "--dropped-frames",
            "30",
            "--seed",
            &seed,
        ];
        common::synthesize(&run, &beams, &data, &args);
        let out = data.join("reduced");
        let output =
            reduce(&run, &data, &out, &["--clock-offset", "0", "--predicted", path_str(&data.join("truth.csv"))]);
        assert!(output.status.success(), "{}", stderr(&output));
        let fits = std::fs::read_to_string(out.join("fits.csv")).unwrap();
        let header: Vec<&str> = fits.lines().next().unwrap().split(',').collect();
        let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
        for line in fits.lines().skip(1) {
            let row: Vec<&str> = line.split(',').collect();
            assert_eq!(row[at("status")], "converged", "{line}");
            centroid.extend([row[at("dx_sig")], row[at("dy_sig")]].map(|v| v.parse::<f64>().unwrap()));
            width.extend([row[at("fwhm_major_sig")], row[at("fwhm_minor_sig")]].map(|v| v.parse::<f64>().unwrap()));
        }
        let truth = read_beam_table(&data.join("truth.csv")).unwrap();
        pixels.extend(pixel_pulls(&read_frame(&out.join("maps.parquet")), &truth));
    }
    assert_pulls_are_honest(&[("centroid", &centroid), ("FWHM", &width), ("map pixel", &pixels)]);
}

#[test]
fn streaming_in_small_blocks_reproduces_the_single_block_reduction() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data =
        synth(dir.path(), &run, "synth", &["--snr", "20", "--tau", "0.01", "--clock-offset", "0.2", "--seed", "9"]);
    let whole = dir.path().join("whole");
    let output = reduce(&run, &data, &whole, &[]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains(" in 1 blocks;"));
    let blocks = dir.path().join("blocks");
    let output = reduce(&run, &data, &blocks, &["--memory-mb", "0.05"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let provenance: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(blocks.join("provenance.json")).unwrap()).unwrap();
    let count = provenance["results"]["blocks"].as_u64().unwrap();
    assert!(count >= 8, "{count} blocks");
    let offsets: Vec<f64> = [&whole, &blocks]
        .iter()
        .map(|d| {
            let p: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(d.join("provenance.json")).unwrap()).unwrap();
            p["results"]["clock_offset_s"].as_f64().unwrap()
        })
        .collect();
    assert!((offsets[0] - 0.2).abs() < 5e-3 && (offsets[1] - offsets[0]).abs() < 1e-4, "{offsets:?}");
    let (a, b) = (read_frame(&whole.join("lockin.parquet")), read_frame(&blocks.join("lockin.parquet")));
    let (ia, ib) = (f64s(&a, "i"), f64s(&b, "i"));
    assert_eq!(ia.len(), ib.len());
    let peak = ia.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = ia.iter().zip(&ib).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-3 * peak, "lock-ins differ by {worst} (peak {peak})");
    assert_eq!(f64s(&a, "n_masked"), f64s(&b, "n_masked"));
}

/// Rows of a map keyed by position (mm, rounded) → (value, σ).
fn pixels_by_position(maps: &DataFrame, feed: u32, pol: u32) -> std::collections::BTreeMap<(i64, i64), (f64, f64)> {
    let (feeds, pols) = (f64s(maps, "feed"), f64s(maps, "pol"));
    let (x, y, v, s) = (f64s(maps, "x_m"), f64s(maps, "y_m"), f64s(maps, "value"), f64s(maps, "sigma"));
    (0..feeds.len())
        .filter(|&k| feeds[k] as u32 == feed && pols[k] as u32 == pol)
        .map(|k| (((x[k] * 1e3).round() as i64, (y[k] * 1e3).round() as i64), (v[k], s[k])))
        .collect()
}

#[test]
fn plans_without_a_grid_are_binned_to_the_pixel_size() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = synth(dir.path(), &run, "synth", &["--snr", "5", "--seed", "12"]);
    let gridded = dir.path().join("gridded");
    assert!(reduce(&run, &data, &gridded, &["--clock-offset", "0", "--no-drift"]).status.success());
    // The same run with its grid indices removed (as a free-form plan would log them).
    let free = dir.path().join("free_run");
    std::fs::create_dir_all(&free).unwrap();
    std::fs::copy(run.join("chop_edges.csv"), free.join("chop_edges.csv")).unwrap();
    let dwells = std::fs::read_to_string(run.join("dwells.csv")).unwrap();
    let mut lines = dwells.lines();
    let mut text = format!("{}\n", lines.next().unwrap());
    for line in lines {
        let mut fields: Vec<&str> = line.split(',').collect();
        if fields[1] == "grid" {
            (fields[2], fields[3]) = ("-1", "-1");
        }
        text.push_str(&fields.join(","));
        text.push('\n');
    }
    std::fs::write(free.join("dwells.csv"), text).unwrap();
    // Without --pixel the grid comes back from the plan's regular pitch: the same map.
    let inferred = dir.path().join("inferred");
    let output = reduce(&free, &data, &inferred, &["--clock-offset", "0", "--no-drift"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(
        pixels_by_position(&read_frame(&inferred.join("maps.parquet")), 0, 0),
        pixels_by_position(&read_frame(&gridded.join("maps.parquet")), 0, 0)
    );
    // At the plan's own 40 mm spacing every dwell is its own pixel, as in the gridded map.
    let fine = dir.path().join("fine");
    let output = reduce(&free, &data, &fine, &["--clock-offset", "0", "--no-drift", "--pixel", "0.04,0.04"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let reference = pixels_by_position(&read_frame(&gridded.join("maps.parquet")), 0, 0);
    let fine_map = pixels_by_position(&read_frame(&fine.join("maps.parquet")), 0, 0);
    assert_eq!(fine_map.len(), reference.len());
    for (key, (v, s)) in &reference {
        let (fv, fs) = fine_map[key];
        assert!((fv - v).abs() < 1e-9 * v.abs().max(1.0) && (fs / s - 1.0).abs() < 1e-12, "{key:?}");
    }
    // At 120 mm, each pixel is the inverse-variance mean of the dwells nearest its centre.
    let coarse = dir.path().join("coarse");
    let output = reduce(&free, &data, &coarse, &["--clock-offset", "0", "--no-drift", "--pixel", "0.12,0.12"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let binned = pixels_by_position(&read_frame(&coarse.join("maps.parquet")), 0, 0);
    let (x_min, y_min) = (reference.keys().map(|k| k.0).min().unwrap(), reference.keys().map(|k| k.1).min().unwrap());
    let mut expected: std::collections::BTreeMap<(i64, i64), (f64, f64)> = std::collections::BTreeMap::new();
    for (&(x, y), &(v, s)) in &reference {
        let centre = (
            x_min + ((x - x_min) as f64 / 120.0).round() as i64 * 120,
            y_min + ((y - y_min) as f64 / 120.0).round() as i64 * 120,
        );
        let entry = expected.entry(centre).or_insert((0.0, 0.0));
        entry.0 += v / (s * s);
        entry.1 += 1.0 / (s * s);
    }
    assert_eq!(binned.len(), expected.len(), "{binned:?}");
    for (key, (sum, weight)) in expected {
        let (v, s) = binned[&key];
        assert!((v - sum / weight).abs() < 1e-9 * v.abs().max(1.0), "{key:?}: {v} vs {}", sum / weight);
        assert!((s * weight.sqrt() - 1.0).abs() < 1e-12, "{key:?}: σ {s} vs {}", weight.sqrt().recip());
    }
}

#[test]
fn combined_polarisations_add_their_information() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = dir.path().join("synth");
    let args =
        ["--feeds", "0,5", "--specs", "0-2", "--pols", "0,1", "--format", "parquet", "--snr", "10", "--seed", "4"];
    common::synthesize(&run, &dir.path().join("beams.csv"), &data, &args);
    let separate = dir.path().join("separate");
    assert!(reduce(&run, &data, &separate, &["--clock-offset", "0"]).status.success());
    let combined = dir.path().join("combined");
    let truth = data.join("truth.csv");
    let output =
        reduce(&run, &data, &combined, &["--clock-offset", "0", "--combine-pols", "--predicted", path_str(&truth)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let (maps_separate, maps_combined) =
        (read_frame(&separate.join("maps.parquet")), read_frame(&combined.join("maps.parquet")));
    assert!(f64s(&maps_combined, "pol").iter().all(|&p| p == 2.0));
    let (pol0, pol1) = (pixels_by_position(&maps_separate, 0, 0), pixels_by_position(&maps_separate, 0, 1));
    let both = pixels_by_position(&maps_combined, 0, 2);
    assert_eq!(both.len(), 35);
    for (key, (_, s)) in &both {
        let expected = (pol0[key].1.powi(-2) + pol1[key].1.powi(-2)).sqrt().recip();
        assert!((s / expected - 1.0).abs() < 0.05, "{key:?}: σ {s} vs {expected}");
    }
    let fits = std::fs::read_to_string(combined.join("fits.csv")).unwrap();
    let header: Vec<&str> = fits.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = fits.lines().nth(1).unwrap().split(',').collect();
    let value = |name: &str| -> f64 { row[header.iter().position(|h| *h == name).unwrap()].parse().unwrap() };
    assert_eq!((row[0], row[1]), ("0", "2"));
    assert!(value("dx_m").hypot(value("dy_m")) < 1e-3, "{row:?}");
}

/// `--spec-bins 4` on data whose beams scale as λ (FWHM ∝ 1/ν across 186–324 GHz, the
/// table's width at the 255 GHz band centre): each band's map is fitted, the fits grow with
/// wavelength as injected, the power law through them has α ≈ −1, and every file carries
/// the band.
#[test]
fn spectral_bands_recover_beams_that_grow_with_wavelength() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["snake", "--geometry", "K1", "--nx", "13", "--ny", "9", "--span", "0.24,0.16", "--center", "0.29,0.23"];
    let run = common::simulated_run(d, &args);
    std::fs::write(
        d.join("beams.csv"),
        "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n3,*,0.29,0.23,0.05,0.05,0\n",
    )
    .unwrap();
    let data = d.join("synth");
    let synth_args =
        ["--feeds", "3", "--pols", "0", "--specs", "0-59", "--snr", "5", "--fwhm-scaling", "--format", "parquet"];
    common::synthesize(&run, &d.join("beams.csv"), &data, &synth_args);
    let out = d.join("reduced");
    let output = reduce(&run, &data, &out, &["--spec-bins", "4", "--clock-offset", "0"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let printed = common::stdout(&output);
    assert!(printed.contains("4 spectral bands at"), "{printed}");

    let fits = common::reduction::fit_rows(&out);
    let coadd: Vec<_> = fits.iter().filter(|r| r["band"] == "-1").collect();
    assert_eq!(coadd.len(), 1, "one co-add: feed 3 pol 0");
    let mut bands: Vec<(f64, f64)> = fits
        .iter()
        .filter(|r| r["band"] != "-1")
        .map(|r| {
            assert_eq!(r["status"], "converged", "{r:?}");
            let size = (r["fwhm_major_m"].parse::<f64>().unwrap() * r["fwhm_minor_m"].parse::<f64>().unwrap()).sqrt();
            (r["freq_ghz"].parse::<f64>().unwrap(), size)
        })
        .collect();
    bands.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert_eq!(bands.len(), 4);
    // Band k co-adds channels 15k .. 15k+14: centred on channel 15k + 7.
    for (k, &(frequency, size)) in bands.iter().enumerate() {
        let expected_frequency = 186.0 + 138.0 * (15.0 * k as f64 + 7.0) / 59.0;
        assert!((frequency - expected_frequency).abs() < 1e-9, "band {k} at {frequency} GHz");
        // A band co-adds beams 1.1× wide from end to end: its fit is their mean within 2 %.
        let truth = 0.05 * 255.0 / frequency;
        assert!((size / truth - 1.0).abs() < 0.02, "band {k}: {size} m against {truth} m");
    }
    assert!(bands.windows(2).all(|w| w[1].1 < w[0].1), "larger at longer wavelength: {bands:?}");

    let summary = hotspot::publish::summary::Summary::read(&out.join("summary.json")).unwrap();
    assert_eq!(summary.band_beams.len(), 4);
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(common::repo_file("docs/summary.schema.json")).unwrap()).unwrap();
    let document: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(common::schema::violations(&document, &schema), Vec::<String>::new());
    let scaling = &summary.band_scaling[0];
    let (alpha, error) = (scaling.alpha.unwrap(), scaling.alpha_err.unwrap());
    assert!((alpha + 1.0).abs() < 0.05 && error > 0.0 && error < 0.05, "α = {alpha} ± {error}");
    let maps = read_frame(&out.join("maps.parquet"));
    let band = maps.column("band").unwrap().i32().unwrap();
    assert_eq!(band.iter().filter(|b| *b == Some(-1)).count(), 117, "the co-add's 13 × 9 pixels");
    assert_eq!(band.len(), 5 * 117, "and each band's");
    assert!(out.join("maps/band_sizes.png").exists());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Beams across the band") && report.contains("consistent with diffraction"), "{report}");

    // Impossible binnings are refused before any work, naming the flag.
    let too_many = reduce(&run, &data, &d.join("bad"), &["--spec-bins", "61"]);
    common::assert_exit(&too_many, 2, "--spec-bins asks for 61 bands");
    let outside = reduce(&run, &data, &d.join("bad"), &["--spec-group", "0-9", "--spec-group", "70-80"]);
    common::assert_exit(&outside, 2, "spectral group 2");
    assert!(!d.join("bad").exists(), "nothing left behind");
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
