//! Whole beam-map measurements written by an independent generator
//! (`tests/independent/beam_map_truth.py`: a real-format MCE flat file and runfile, a run
//! directory, a channel map and the truth, sharing nothing with hotspot but the formats)
//! reduce to their true beams, with honest errors at the paper's SNR.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::reduction::{assert_pulls_are_honest, f64s, fit_rows, pixel_pulls, read_frame, reduce_measurement};
use crate::common::{path_str, stderr};
use hotspot::beam::read_beam_table;

/// Runs the independent generator (`tests/independent/beam_map_truth.py`) into `out`.
/// False (the caller skips) where python3 is missing.
fn independent_measurement(test: &str, out: &Path, snr: &str, seed: &str) -> bool {
    let script = common::repo_file("tests/independent/beam_map_truth.py");
    let runfile = common::fixture("mce/time_iteration_1.run");
    let Some(mut python) = common::python3(test) else {
        return false;
    };
    let output =
        python.arg(script).args([path_str(&runfile), path_str(out), "--snr", snr, "--seed", seed]).output().unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    true
}

fn reduce_independent(data: &Path) -> (PathBuf, String) {
    reduce_measurement(data, &data.join("mce0.dat"))
}

#[test]
fn an_independently_generated_mce_measurement_reduces_to_its_true_beams() {
    // A real-format MCE flat file written by a separate program (Python, standard library)
    // with spikes, 1/f, gain drift, detector lag, dropped frames, a 0.37 s clock offset and
    // dead, noisy and flux-jumping channels; per-sample SNR 20 at the peak.
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("measured");
    if !independent_measurement(
        "an_independently_generated_mce_measurement_reduces_to_its_true_beams",
        &data,
        "20",
        "1",
    ) {
        return;
    }
    let (out, stdout) = reduce_independent(&data);
    let truth: std::collections::BTreeMap<String, String> = std::fs::read_to_string(data.join("truth.txt"))
        .unwrap()
        .lines()
        .filter_map(|l| l.split_once('=').map(|(k, v)| (k.to_string(), v.to_string())))
        .collect();
    let offset: f64 = stdout.split("clock offset ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    let true_offset: f64 = truth["clock_offset"].parse().unwrap();
    assert!((offset - true_offset).abs() < 5e-3, "clock offset {offset} vs {true_offset}");
    let fits = fit_rows(&out);
    assert_eq!(fits.len(), 4, "two feeds × two pols");
    for fit in &fits {
        let value = |name: &str| fit[name].parse::<f64>().unwrap();
        assert_eq!(fit["status"], "converged");
        assert!(value("dx_m").hypot(value("dy_m")) < 1e-3, "feed {} pol {}: {fit:?}", fit["feed"], fit["pol"]);
        for ratio in ["fwhm_major_ratio", "fwhm_minor_ratio"] {
            assert!(
                (value(ratio) - 1.0).abs() < 0.03,
                "feed {} pol {}: {ratio} {}",
                fit["feed"],
                fit["pol"],
                value(ratio)
            );
        }
    }
    // The bad channels are flagged for what they are, and no map co-adds more than its
    // seven good spectral channels.
    let qa = std::fs::read_to_string(out.join("qa.csv")).unwrap();
    for (kind, flag) in [("dead", "dead"), ("noisy", "noisy"), ("jumps", "flux_jumps")] {
        for channel in truth[kind].split_whitespace() {
            let line = qa.lines().find(|l| l.starts_with(&format!("{channel},"))).unwrap();
            assert!(line.ends_with(&format!(",{flag}")), "{line}");
        }
    }
    assert_eq!(qa.lines().skip(1).filter(|l| !l.ends_with(',')).count(), 4, "{qa}");
    assert!(f64s(&read_frame(&out.join("maps.parquet")), "n_channels").iter().all(|&n| n <= 7.0));
}

#[test]
fn at_the_papers_snr_an_independent_measurement_has_honest_errors() {
    // Per-sample SNR 1 at the peak: the fitted errors and the map σ against the truth of
    // the independent generator, over three noise realisations (12 maps, 972 pixels).
    let dir = tempfile::tempdir().unwrap();
    let (mut centroid, mut pixels) = (Vec::new(), Vec::new());
    // The long tier (HOTSPOT_LONG_TESTS=1) pools twelve realisations.
    let seeds: Vec<String> = (11..if crate::common::long_tests() { 23 } else { 14 }).map(|s| s.to_string()).collect();
    for seed in &seeds {
        let seed = seed.as_str();
        let data = dir.path().join(format!("measured{seed}"));
        if !independent_measurement("at_the_papers_snr_an_independent_measurement_has_honest_errors", &data, "1", seed)
        {
            return;
        }
        let (out, _) = reduce_independent(&data);
        for fit in fit_rows(&out) {
            assert_eq!(fit["status"], "converged", "{fit:?}");
            centroid.extend(["dx_sig", "dy_sig"].map(|k| fit[k].parse::<f64>().unwrap()));
            assert!(fit["fwhm_major_sig"].parse::<f64>().unwrap().abs() < 4.0, "{fit:?}");
        }
        let truth = read_beam_table(&data.join("truth.csv")).unwrap();
        pixels.extend(pixel_pulls(&read_frame(&out.join("maps.parquet")), &truth));
    }
    assert!(centroid.iter().all(|p| p.abs() < 4.0), "centroid pulls {centroid:?}");
    assert_pulls_are_honest(&[("map pixel", &pixels)]);
}
