//! Maps follow the true beams through spikes, 1/f, drift, lag, dropped frames and dead
//! channels; tie points correct drift to 2 %; noise-only dwells average to zero in phase and
//! bright chops are not spikes.

use super::*;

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
