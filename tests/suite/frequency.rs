//! Predictions per frequency, compared like for like: beams that grow with wavelength
//! reduced in spectral bands against a prediction given at several frequencies (each band
//! against its own frequency, the co-add against the prediction co-added with the co-add's
//! channel weights), the `freq_ghz` column's refusals, and `hotspot predict --freqs`
//! against the analytic Gaussian beam.

use crate::common;

use std::collections::BTreeMap;

use crate::common::{assert_exit, hotspot, path_str, stderr};
use hotspot::beam::optics::field::Placement;
use hotspot::beam::optics::gaussian::GaussianMode;
use hotspot::beam::optics::zbf::BeamFile;
use hotspot::beam::predicted::read_predicted;

/// Predicted FWHM (m) at 255 GHz; the prediction scales as 1/ν from it.
const PREDICTED_AT_255: f64 = 0.05;
/// The truth is this much smaller than the prediction at every frequency.
const TRUE_RATIO: f64 = 0.92;

fn number(row: &BTreeMap<String, String>, name: &str) -> f64 {
    row[name].parse().unwrap_or_else(|_| panic!("{name} in {row:?}"))
}

/// A fit's size √(FWHM_maj·FWHM_min) and its 1σ, from the fit's own errors.
fn size(row: &BTreeMap<String, String>) -> (f64, f64) {
    let (a, b) = (number(row, "fwhm_major_m"), number(row, "fwhm_minor_m"));
    let (ea, eb) = (number(row, "fwhm_major_m_err"), number(row, "fwhm_minor_m_err"));
    let s = (a * b).sqrt();
    (s, 0.5 * s * ((ea / a).powi(2) + (eb / b).powi(2)).sqrt())
}

/// The table synth draws from (its widths are the 255 GHz ones; `--fwhm-scaling` makes
/// them ∝ 1/ν) and the prediction at five frequencies, FWHM ∝ 1/ν, TRUE_RATIO larger.
fn tables(d: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let centres = [(3, 0.27, 0.22), (5, 0.31, 0.24)];
    let mut truth = String::from("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n");
    let mut predicted = String::from("feed,pol,freq_ghz,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n");
    for (feed, x, y) in centres {
        let w = TRUE_RATIO * PREDICTED_AT_255;
        truth.push_str(&format!("{feed},*,{x},{y},{w},{w},0\n"));
        for ghz in [186.0, 220.0, 255.0, 290.0, 324.0] {
            let w = PREDICTED_AT_255 * 255.0 / ghz;
            predicted.push_str(&format!("{feed},*,{ghz},{x},{y},{w},{w},0\n"));
        }
    }
    let (t, p) = (d.join("beams.csv"), d.join("predicted.csv"));
    std::fs::write(&t, truth).unwrap();
    std::fs::write(&p, predicted).unwrap();
    (t, p)
}

/// Through the simulator: with the prediction given per frequency, the co-add is compared
/// with the prediction co-added with its own channel weights (effective frequency below
/// 255 GHz) and reads the true ratio; each band is compared at its own frequency; the
/// co-add against the 255 GHz prediction — what the comparison did before — is biased.
/// Ratios are held to 2σ of the fits' own errors: the co-add of beams 1.7× apart in size is
/// not Gaussian (χ²_red ≈ 1.6 here), and its Gaussian fit on the raster and the
/// prediction's on a full grid differ by about 0.4 % (1–1.5σ at this SNR), measured over
/// two seeds.
#[test]
fn bands_and_the_coadd_are_compared_at_their_own_frequencies() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["snake", "--geometry", "K1", "--nx", "13", "--ny", "9", "--span", "0.24,0.16", "--center", "0.29,0.23"];
    let run = common::simulated_run(d, &args);
    let (truth, predicted) = tables(d);
    let data = d.join("synth");
    let synth_args =
        ["--feeds", "3,5", "--pols", "0", "--specs", "0-59", "--snr", "5", "--fwhm-scaling", "--format", "parquet"];
    common::synthesize(&run, &truth, &data, &synth_args);
    let out = d.join("reduced");
    let (ts, channels) = (data.join("timestreams.parquet"), data.join("channels.csv"));
    let mut reduce = vec!["reduce", "--timestreams", path_str(&ts), "--channels", path_str(&channels)];
    reduce.extend(["--run", path_str(&run), "--out", path_str(&out), "--spec-bins", "4", "--clock-offset", "0"]);
    reduce.extend(["--predicted", path_str(&predicted)]);
    let output = hotspot(&reduce);
    assert!(output.status.success(), "{}", stderr(&output));

    let fits = common::reduction::fit_rows(&out);
    let coadds: Vec<_> = fits.iter().filter(|r| r["band"] == "-1").collect();
    assert_eq!(coadds.len(), 2, "feeds 3 and 5, pol 0");
    let mut ratios = Vec::new();
    for row in &coadds {
        assert_eq!(row["status"], "converged", "{row:?}");
        let (s, sigma) = size(row);
        let predicted_size = (number(row, "pred_fwhm_major_m") * number(row, "pred_fwhm_minor_m")).sqrt();
        let (ratio, ratio_sigma) = (s / predicted_size, sigma / predicted_size);
        assert!((ratio - TRUE_RATIO).abs() < 2.0 * ratio_sigma, "co-add {row:?}: ratio {ratio} ± {ratio_sigma}");
        // The effective frequency: below the band centre (wider beams at low frequency
        // dominate the co-add's size), and the interpolated prediction there has the
        // co-added prediction's size.
        let effective = number(row, "pred_freq_ghz");
        assert!(effective > 200.0 && effective < 255.0, "effective frequency {effective} GHz");
        let at_effective = PREDICTED_AT_255 * 255.0 / effective;
        assert!((at_effective / predicted_size - 1.0).abs() < 1e-6, "{at_effective} vs {predicted_size}");
        // Against the 255 GHz prediction (the comparison before this fix) the same fit is
        // biased by many σ.
        let (naive, naive_sigma) = (s / PREDICTED_AT_255, sigma / PREDICTED_AT_255);
        assert!((naive - TRUE_RATIO).abs() > 3.0 * naive_sigma, "at 255 GHz: {naive} ± {naive_sigma}");
        eprintln!(
            "feed {}: co-add ratio {ratio:.4} ± {ratio_sigma:.4} at {effective:.1} GHz; against 255 GHz {naive:.4}",
            row["feed"]
        );
        ratios.push((ratio, ratio_sigma));
    }

    // Every band compared with the prediction at its own frequency, reading the true ratio.
    let bands: Vec<_> = fits.iter().filter(|r| r["band"] != "-1").collect();
    assert_eq!(bands.len(), 8, "four bands of two feeds");
    let mut band_ratios = Vec::new();
    for row in bands {
        assert_eq!(row["status"], "converged", "{row:?}");
        // A band is a co-add of its channels: compared, like the co-add, with the prediction
        // co-added with their weights, at an effective frequency near (not at) its nominal
        // centre, where the prediction's size follows the 1/ν law it was given with.
        let (frequency, effective) = (number(row, "freq_ghz"), number(row, "pred_freq_ghz"));
        assert!((effective - frequency).abs() < 0.05 * frequency, "{row:?}");
        let predicted_size = (number(row, "pred_fwhm_major_m") * number(row, "pred_fwhm_minor_m")).sqrt();
        assert!((predicted_size / (PREDICTED_AT_255 * 255.0 / effective) - 1.0).abs() < 2e-3, "{row:?}");
        let (s, sigma) = size(row);
        let (ratio, ratio_sigma) = (s / predicted_size, sigma / predicted_size);
        // Eight bands: each within 3σ, and together within 2σ of their mean.
        assert!((ratio - TRUE_RATIO).abs() < 3.0 * ratio_sigma, "band {row:?}: {ratio} ± {ratio_sigma}");
        band_ratios.push((ratio, ratio_sigma));
    }
    let n = band_ratios.len() as f64;
    let mean = band_ratios.iter().map(|r| r.0).sum::<f64>() / n;
    let sigma = band_ratios.iter().map(|r| r.1 * r.1).sum::<f64>().sqrt() / n;
    assert!((mean - TRUE_RATIO).abs() < 2.0 * sigma, "bands' mean ratio {mean} ± {sigma}");
    eprintln!("bands' mean FWHM ratio {mean:.4} ± {sigma:.4}");

    // The headline is the co-adds' mean ratio: the truth within its σ, not ~0.978.
    let summary = hotspot::publish::summary::Summary::read(&out.join("summary.json")).unwrap();
    let headline = summary.headline.expect("a prediction was compared");
    let n = ratios.len() as f64;
    let sigma = ratios.iter().map(|r| r.1 * r.1).sum::<f64>().sqrt() / n;
    assert!(
        (headline.mean_fwhm_ratio - TRUE_RATIO).abs() < 2.0 * sigma,
        "headline {} ± {sigma}",
        headline.mean_fwhm_ratio
    );
    eprintln!("headline FWHM ratio {:.4} ± {sigma:.4}", headline.mean_fwhm_ratio);
    for beam in summary.beams.iter().chain(&summary.band_beams) {
        let p = beam.predicted.as_ref().expect("predicted");
        let at = p.freq_ghz.expect("the frequency compared at");
        assert!(at > 186.0 && at < 324.0, "{beam:?}");
    }
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(common::repo_file("docs/summary.schema.json")).unwrap()).unwrap();
    let document: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(common::schema::violations(&document, &schema), Vec::<String>::new());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("| compared at |") && report.contains(" GHz |"), "{report}");

    // The channel weights are recorded beside the maps: 60 channels in the co-add, 15 in
    // each band, per feed.
    let weights = std::fs::read_to_string(out.join("channel_weights.csv")).unwrap();
    assert_eq!(weights.lines().next(), Some("feed,pol,band,spec,freq_ghz,weight"));
    assert_eq!(weights.lines().count(), 1 + 2 * (60 + 4 * 15));
    // Band maps as FITS and PNG beside the co-add's, titled with their frequency.
    for feed in [3, 5] {
        for band in 0..4 {
            for ext in ["fits", "png"] {
                let file = out.join(format!("maps/feed{feed:02}_pol0_band{band}.{ext}"));
                assert!(file.exists(), "{}", file.display());
            }
        }
    }
    let fits_bytes = std::fs::read(out.join("maps/feed03_pol0_band1.fits")).unwrap();
    let header = String::from_utf8_lossy(&fits_bytes[..2880 * 2]);
    assert!(header.contains("BAND    =                    1") && header.contains("FREQ    ="), "{header}");

    // `hotspot report` on the directory finds the weights again: the same comparison.
    let again = hotspot(&["report", "--reduced", path_str(&out)]);
    assert!(again.status.success(), "{}", stderr(&again));
    let refitted = common::reduction::fit_rows(&out);
    for (a, b) in fits.iter().zip(&refitted) {
        assert_eq!(a.get("pred_freq_ghz"), b.get("pred_freq_ghz"));
        assert_eq!(a.get("fwhm_major_ratio"), b.get("fwhm_major_ratio"));
    }

    // Fewer bands: the band files of the earlier report are removed.
    let mut two_bands: Vec<&str> = reduce.iter().copied().filter(|a| *a != "--spec-bins" && *a != "4").collect();
    two_bands.extend(["--spec-group", "0-29", "--spec-group", "30-59"]);
    let fewer = hotspot(&two_bands);
    assert!(fewer.status.success(), "{}", stderr(&fewer));
    assert!(out.join("maps/feed03_pol0_band1.png").exists() && !out.join("maps/feed03_pol0_band2.png").exists());

    // A prediction that covers only part of the band: what lies outside it is not compared
    // (here the co-adds, whose channels reach beyond), and the report says so once.
    let narrow = d.join("narrow.csv");
    let text = std::fs::read_to_string(&predicted).unwrap();
    let kept: Vec<&str> = text.lines().filter(|l| !l.contains(",186,") && !l.contains(",324,")).collect();
    std::fs::write(&narrow, kept.join("\n") + "\n").unwrap();
    let partial = hotspot(&["report", "--reduced", path_str(&out), "--predicted", path_str(&narrow)]);
    assert!(partial.status.success(), "{}", stderr(&partial));
    let rows = common::reduction::fit_rows(&out);
    let compared: Vec<&str> =
        rows.iter().filter(|r| !r["pred_freq_ghz"].is_empty()).map(|r| r["band"].as_str()).collect();
    // The two bands (now 0–29 and 30–59) lie at 219.9 and 290.1 GHz, within 1 % of the
    // range; the co-adds reach 186 and 324 GHz.
    assert_eq!(compared, ["0", "1", "0", "1"], "the bands within 220–290 GHz (±1 %): {rows:?}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert_eq!(report.matches("outside the predicted frequencies").count(), 1, "{report}");
    let summary = hotspot::publish::summary::Summary::read(&out.join("summary.json")).unwrap();
    assert!(summary.warnings.iter().any(|w| w.contains("outside the predicted frequencies (220.0–290.0 GHz)")));
}

/// `freq_ghz` in either prediction form: a bad value, a row mixing with rows without one,
/// or a frequency given twice is refused naming the file, the line and the column.
#[test]
fn frequency_columns_are_checked_and_located() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.csv");
    let refused = |text: &str| {
        std::fs::write(&path, text).unwrap();
        read_predicted(&path).unwrap_err().to_string()
    };
    let header = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad,freq_ghz\n";
    let row = |ghz: &str| format!("1,0,0.3,0.2,0.05,0.04,0,{ghz}\n");
    for (bad, why) in
        [("abc", "expected a frequency in GHz"), ("0.5", "from 1 to 10000 GHz"), ("NaN", "from 1"), ("2e4", "10000")]
    {
        let message = refused(&format!("{header}{}{}", row("220"), row(bad)));
        assert!(message.contains("p.csv") && message.contains("line 3") && message.contains("'freq_ghz'"), "{message}");
        assert!(message.contains(why), "{bad}: {message}");
    }
    let mixed = refused(&format!("{header}{}{}", row("220"), row("")));
    assert!(mixed.contains("line 3") && mixed.contains("with and without freq_ghz"), "{mixed}");
    let twice = refused(&format!("{header}{}{}{}", row("220"), row("290"), row("220.3")));
    assert!(twice.contains("line 4") && twice.contains("twice at 220.3 GHz"), "{twice}");
    // Rows for other feeds or pols at the same frequency are fine; so is a file without the
    // column (frequency-independent, as before).
    std::fs::write(&path, format!("{header}{}1,1,0.3,0.2,0.05,0.04,0,220\n", row("220"))).unwrap();
    assert_eq!(read_predicted(&path).unwrap().iter().map(|e| e.freq_ghz).collect::<Vec<_>>(), [Some(220.0); 2]);
    std::fs::write(&path, "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n1,0,0.3,0.2,0.05,0.04,0\n").unwrap();
    assert_eq!(read_predicted(&path).unwrap()[0].freq_ghz, None);

    // The gridded form: one fit per frequency, bad values located.
    let mut grid = String::from("feed,pol,freq_ghz,x_m,y_m,intensity\n");
    for (ghz, fwhm) in [(200.0, 0.06), (300.0, 0.04)] {
        let beam = hotspot::beam::GaussianBeam {
            center: hotspot::geometry::Point::new(0.3, 0.2),
            fwhm_major: fwhm,
            fwhm_minor: fwhm,
            theta: 0.0,
        };
        for k in 0..41 * 41 {
            let p = hotspot::geometry::Point::new(0.2 + (k % 41) as f64 * 0.005, 0.1 + (k / 41) as f64 * 0.005);
            grid.push_str(&format!("2,0,{ghz},{},{},{}\n", p.x, p.y, beam.response(p)));
        }
    }
    std::fs::write(&path, &grid).unwrap();
    let entries = read_predicted(&path).unwrap();
    assert_eq!(entries.len(), 2);
    for (e, (ghz, fwhm)) in entries.iter().zip([(200.0, 0.06), (300.0, 0.04)]) {
        assert_eq!(e.freq_ghz, Some(ghz));
        assert!((e.beam.fwhm_major / fwhm - 1.0).abs() < 1e-6, "{e:?}");
    }
    let message = refused(&grid.replacen(",300,", ",-3,", 1));
    assert!(message.contains("p.csv") && message.contains("'freq_ghz'") && message.contains("line "), "{message}");
}

/// `predict --freqs`: one aperture field (a Gaussian waist) propagated at two frequencies
/// gives beams of the analytic w(z) at each wavelength; the CSV carries `freq_ghz`, the
/// text each frequency; duplicates and `--freqs` with several sources are refused.
#[test]
fn predict_at_several_frequencies_scales_with_wavelength() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let c = hotspot::beam::optics::predict::SPEED_OF_LIGHT;
    let waist = 0.010;
    // The field's own wavelength is not used with --freqs: the aperture samples are.
    let mode = GaussianMode { waist, wavelength: 1e-3 };
    let source = d.join("feed.zbf");
    BeamFile::from_field(&mode.sampled(64, 1e-3, 0.0, Placement::identity())).write(&source).unwrap();
    let surface = d.join("plane.toml");
    std::fs::write(
        &surface,
        "[source]\norigin_m = [0.0, 0.0, 0.0]\n\n[target]\norigin_m = [0.0, 0.0, 0.3]\npoints = [61, 61]\npitch_m = [0.002, 0.002]\n\n[output]\nfeed = 4\npol = 0\nmirror_origin_m = [0.29, 0.23]\n",
    )
    .unwrap();
    let out = d.join("predicted_grid.csv");
    let run = |extra: &[&str]| {
        let mut args = vec!["predict", "--surface", path_str(&surface), "--out", path_str(&out)];
        args.extend_from_slice(extra);
        hotspot(&args)
    };
    let output = run(&["--source", path_str(&source), "--freqs", "186,324", "--png"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let printed = common::stdout(&output);
    assert!(printed.contains("ν = 186.000 GHz") && printed.contains("ν = 324.000 GHz"), "{printed}");
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().next(), Some("feed,pol,freq_ghz,x_m,y_m,intensity"));
    assert_eq!(text.lines().count(), 1 + 2 * 61 * 61);
    assert!(d.join("predicted_grid_186GHz.png").exists() && d.join("predicted_grid_324GHz.png").exists());
    let entries = read_predicted(&out).unwrap();
    assert_eq!(entries.iter().map(|e| e.freq_ghz).collect::<Vec<_>>(), [Some(186.0), Some(324.0)]);
    let mut sizes = Vec::new();
    for e in &entries {
        let ghz = e.freq_ghz.unwrap();
        // FWHM of the intensity = w √(2 ln 2), w the 1/e field radius at z = 0.3 m.
        let truth = GaussianMode { waist, wavelength: c / (ghz * 1e9) }.radius(0.3) * (2.0 * 2f64.ln()).sqrt();
        for fwhm in [e.beam.fwhm_major, e.beam.fwhm_minor] {
            assert!((fwhm / truth - 1.0).abs() < 0.01, "{ghz} GHz: {fwhm} vs {truth}");
        }
        assert!((e.beam.center.x - 0.29).abs() < 1e-4 && (e.beam.center.y - 0.23).abs() < 1e-4, "{e:?}");
        sizes.push(e.beam.fwhm_major);
    }
    assert!(sizes[0] > sizes[1] * 1.3, "larger at the longer wavelength: {sizes:?}");

    // Several sources: each at its own header wavelength.
    let other = d.join("feed_b.zbf");
    BeamFile::from_field(&GaussianMode { waist, wavelength: c / 290e9 }.sampled(64, 1e-3, 0.0, Placement::identity()))
        .write(&other)
        .unwrap();
    let both = run(&["--source", path_str(&source), "--source", path_str(&other)]);
    assert!(both.status.success(), "{}", stderr(&both));
    let frequencies: Vec<f64> = read_predicted(&out).unwrap().iter().filter_map(|e| e.freq_ghz).collect();
    assert_eq!(frequencies.len(), 2);
    assert!((frequencies[0] - 290.0).abs() < 1e-6 && (frequencies[1] - c / 1e-3 / 1e9).abs() < 1e-6, "{frequencies:?}");

    assert_exit(&run(&["--source", path_str(&source), "--freqs", "220,220.3"]), 2, "two predictions at one frequency");
    assert_exit(&run(&["--source", path_str(&source), "--source", path_str(&other), "--freqs", "220"]), 2, "--freqs");
    assert_exit(&run(&["--source", path_str(&source), "--freqs", "0.5"]), 2, "outside the 1 to 10000 GHz");
}

/// At high SNR (50 per sample) the lock-in's σ grows with the signal; a co-add weighted
/// per dwell would then down-weight each channel where its beam is bright and come out
/// narrower than the prediction co-added with the channels' weights (it read 0.895 here
/// against the true 0.92). With one weight per channel it reads the truth.
#[test]
fn the_coadd_reads_the_true_ratio_at_high_snr_too() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["snake", "--geometry", "K1", "--nx", "13", "--ny", "9", "--span", "0.24,0.16", "--center", "0.29,0.23"];
    let run = common::simulated_run(d, &args);
    let (truth, predicted) = tables(d);
    let data = d.join("synth");
    let synth_args =
        ["--feeds", "3,5", "--pols", "0", "--specs", "0-59", "--snr", "50", "--fwhm-scaling", "--format", "parquet"];
    common::synthesize(&run, &truth, &data, &synth_args);
    let out = d.join("reduced");
    let (ts, channels) = (data.join("timestreams.parquet"), data.join("channels.csv"));
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&ts),
        "--channels",
        path_str(&channels),
        "--run",
        path_str(&run),
        "--out",
        path_str(&out),
        "--clock-offset",
        "0",
        "--predicted",
        path_str(&predicted),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    for row in common::reduction::fit_rows(&out).iter().filter(|r| r["band"] == "-1") {
        let (s, sigma) = size(row);
        let predicted_size = (number(row, "pred_fwhm_major_m") * number(row, "pred_fwhm_minor_m")).sqrt();
        let (ratio, ratio_sigma) = (s / predicted_size, sigma / predicted_size);
        eprintln!("SNR 50, feed {}: co-add ratio {ratio:.4} ± {ratio_sigma:.4}", row["feed"]);
        assert!(ratio_sigma < 0.003, "a high-SNR map: {ratio_sigma}");
        assert!((ratio - TRUE_RATIO).abs() < 2.0 * ratio_sigma, "co-add {row:?}: ratio {ratio} ± {ratio_sigma}");
    }
}
