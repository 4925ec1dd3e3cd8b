//! The reduction's statistics: lock-in amplitudes are unbiased (100 σ spikes move them below 1
//! %), errors at the paper's SNR match the reported uncertainties, and streaming in small
//! blocks reproduces the single-block reduction.

use super::*;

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
