//! The beam fitter: recovery of known parameters, honest uncertainties (pulls over 200
//! noisy maps), the orientation convention, no-detection maps, agreement with an
//! independent fitter, and the fits.csv contract.

use crate::common;

use std::f64::consts::PI;

use crate::common::{hotspot, path_str, repo_file, stderr};
use hotspot::beam::fit::{fit_map, FitStatus, Sample};
use hotspot::beam::GaussianBeam;
use hotspot::geometry::Point;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// A 25 × 25 map with 16 × 9 mm pixels around (0.3, 0.23), like the paper's K1 maps.
fn map(beam: &GaussianBeam, peak: f64, offset: f64, noise: f64, rng: &mut impl Rng) -> Vec<Sample> {
    let gauss = Normal::new(0.0, 1.0).unwrap();
    let mut samples = Vec::new();
    for row in 0..25 {
        for col in 0..25 {
            let position = Point::new(0.3 + (f64::from(col) - 12.0) * 0.016, 0.23 + (f64::from(row) - 12.0) * 0.009);
            let value = peak * beam.response(position) + offset + noise * gauss.sample(rng);
            samples.push(Sample { position, value, sigma: noise.max(1e-9) });
        }
    }
    samples
}

/// A 25 × 25 map as the `maps.parquet` contract, for one feed/pol.
fn write_maps_parquet(path: &std::path::Path, samples: &[Sample], feed: u32, pol: u32) {
    write_many_maps_parquet(path, &[(feed, pol, samples)]);
}

/// 25 × 25 maps of several feeds/pols in one `maps.parquet`.
fn write_many_maps_parquet(path: &std::path::Path, maps: &[(u32, u32, &[Sample])]) {
    use polars::prelude::*;
    let all = || maps.iter().flat_map(|(f, p, s)| s.iter().enumerate().map(move |(k, s)| (*f, *p, k as i32, s)));
    let mut frame = DataFrame::new_infer_height(vec![
        Column::new("feed".into(), all().map(|m| m.0).collect::<Vec<_>>()),
        Column::new("pol".into(), all().map(|m| m.1).collect::<Vec<_>>()),
        Column::new("row".into(), all().map(|m| m.2 / 25).collect::<Vec<_>>()),
        Column::new("col".into(), all().map(|m| m.2 % 25).collect::<Vec<_>>()),
        Column::new("x_m".into(), all().map(|m| m.3.position.x).collect::<Vec<_>>()),
        Column::new("y_m".into(), all().map(|m| m.3.position.y).collect::<Vec<_>>()),
        Column::new("value".into(), all().map(|m| m.3.value).collect::<Vec<_>>()),
        Column::new("sigma".into(), all().map(|m| m.3.sigma).collect::<Vec<_>>()),
        Column::new("n_channels".into(), all().map(|_| 60u32).collect::<Vec<_>>()),
    ])
    .unwrap();
    ParquetWriter::new(std::fs::File::create(path).unwrap()).finish(&mut frame).unwrap();
}

fn beam(x0: f64, y0: f64, major: f64, minor: f64, theta: f64) -> GaussianBeam {
    GaussianBeam { center: Point::new(x0, y0), fwhm_major: major, fwhm_minor: minor, theta }
}

#[test]
fn noiseless_maps_give_back_their_parameters() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    for truth in
        [beam(0.31, 0.22, 0.09, 0.06, 0.5), beam(0.28, 0.25, 0.12, 0.05, 2.6), beam(0.3, 0.23, 0.07, 0.065, 1.4)]
    {
        let fit = fit_map(&map(&truth, 3.0, 0.2, 1e-6, &mut rng), 5.0);
        assert_eq!(fit.status, FitStatus::Converged);
        assert!((fit.beam.center - truth.center).norm() < 1e-6);
        assert!((fit.beam.fwhm_major / truth.fwhm_major - 1.0).abs() < 1e-5);
        assert!((fit.beam.fwhm_minor / truth.fwhm_minor - 1.0).abs() < 1e-5);
        assert!((fit.beam.theta - truth.theta).abs() < 1e-4, "theta {} vs {}", fit.beam.theta, truth.theta);
        assert!((fit.peak - 3.0).abs() < 1e-5 && (fit.offset - 0.2).abs() < 1e-5);
    }
}

#[test]
fn uncertainties_are_honest_over_200_noisy_maps() {
    let truth = beam(0.305, 0.226, 0.09, 0.06, 0.7);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
    let mut pulls: [Vec<f64>; 4] = Default::default();
    for _ in 0..200 {
        let fit = fit_map(&map(&truth, 1.0, 0.05, 0.08, &mut rng), 5.0);
        assert_eq!(fit.status, FitStatus::Converged);
        pulls[0].push((fit.beam.center.x - truth.center.x) / fit.x0_err);
        pulls[1].push((fit.beam.center.y - truth.center.y) / fit.y0_err);
        pulls[2].push((fit.beam.fwhm_major - truth.fwhm_major) / fit.fwhm_major_err);
        pulls[3].push((fit.beam.fwhm_minor - truth.fwhm_minor) / fit.fwhm_minor_err);
    }
    for (name, p) in ["x0", "y0", "fwhm_major", "fwhm_minor"].iter().zip(&pulls) {
        let n = p.len() as f64;
        let mean = p.iter().sum::<f64>() / n;
        let spread = (p.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!((0.8..1.25).contains(&spread), "{name}: pull spread {spread}");
        assert!(mean.abs() < 3.0 * spread / n.sqrt() + 0.1, "{name}: pull mean {mean}");
    }
}

#[test]
fn an_exactly_round_noise_free_beam_is_fitted_with_its_angle_undefined() {
    // A noise-free model of an axisymmetric beam: the axis angle has no effect at all, so
    // JᵀJ is singular. The beam is still measured; only its angle is undefined.
    let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
    let truth = beam(0.3, 0.23, 0.08, 0.08, 0.0);
    let fit = fit_map(&map(&truth, 2.0, 0.1, 0.0, &mut rng), 5.0);
    assert_eq!(fit.status, FitStatus::Converged);
    assert!(fit.round && fit.beam.theta.is_nan());
    assert!((fit.beam.fwhm_major / 0.08 - 1.0).abs() < 1e-6 && (fit.beam.fwhm_minor / 0.08 - 1.0).abs() < 1e-6);
    assert!((fit.beam.center - truth.center).norm() < 1e-9);
}

#[test]
fn orientation_convention_round_beams_and_theta_near_zero_and_pi() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
    let round = fit_map(&map(&beam(0.3, 0.23, 0.08, 0.08, 0.0), 1.0, 0.0, 0.01, &mut rng), 5.0);
    assert_eq!(round.status, FitStatus::Converged);
    assert!(round.round && round.beam.theta.is_nan(), "a round beam has no defined theta");
    assert!(round.beam.fwhm_major >= round.beam.fwhm_minor);
    for theta in [0.002, PI - 0.002, 0.0] {
        let fit = fit_map(&map(&beam(0.3, 0.23, 0.10, 0.05, theta), 1.0, 0.0, 0.005, &mut rng), 5.0);
        assert!(fit.beam.fwhm_major >= fit.beam.fwhm_minor);
        assert!((0.0..PI).contains(&fit.beam.theta), "theta {} must lie in [0, pi)", fit.beam.theta);
        let distance = (fit.beam.theta - theta).abs().min(PI - (fit.beam.theta - theta).abs());
        assert!(distance < 0.01, "theta {} for truth {theta}", fit.beam.theta);
    }
}

#[test]
fn a_map_without_a_source_is_no_detection() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
    let empty = map(&beam(0.3, 0.23, 0.08, 0.06, 0.3), 0.0, 0.1, 0.05, &mut rng);
    assert_eq!(fit_map(&empty, 5.0).status, FitStatus::NoDetection);
}

#[test]
fn agrees_with_an_independent_fitter() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
    for (k, truth) in [beam(0.31, 0.22, 0.09, 0.06, 0.5), beam(0.29, 0.235, 0.11, 0.07, 2.2)].iter().enumerate() {
        let samples = map(truth, 1.0, 0.03, 0.05, &mut rng);
        let fit = fit_map(&samples, 5.0);
        let path = dir.path().join(format!("map{k}.csv"));
        let mut text = String::from("x,y,value,sigma\n");
        for s in &samples {
            text.push_str(&format!("{},{},{},{}\n", s.position.x, s.position.y, s.value, s.sigma));
        }
        std::fs::write(&path, text).unwrap();
        let Some(mut python) = common::python3("agrees_with_an_independent_fitter") else {
            return;
        };
        let output = python.arg(repo_file("tests/independent/gauss2d_fit.py")).arg(&path).output().unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        let theirs: Vec<f64> =
            String::from_utf8(output.stdout).unwrap().trim().split(',').map(|v| v.parse().unwrap()).collect();
        // Well within the reported uncertainties (a tenth of them).
        assert!((fit.beam.center.x - theirs[0]).abs() < 0.1 * fit.x0_err, "x0 {} vs {}", fit.beam.center.x, theirs[0]);
        assert!((fit.beam.center.y - theirs[1]).abs() < 0.1 * fit.y0_err);
        assert!((fit.beam.fwhm_major - theirs[2]).abs() < 0.1 * fit.fwhm_major_err);
        assert!((fit.beam.fwhm_minor - theirs[3]).abs() < 0.1 * fit.fwhm_minor_err);
        assert!((fit.beam.theta - theirs[4]).abs() < 0.1 * fit.theta_err);
    }
}

#[test]
fn fits_csv_follows_the_contract_and_dx_is_measured_minus_predicted() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(13);
    let truth = beam(0.31, 0.22, 0.09, 0.06, 0.5);
    let samples = map(&truth, 1.0, 0.0, 0.02, &mut rng);
    let maps = dir.path().join("maps.parquet");
    write_maps_parquet(&maps, &samples, 4, 1);
    let predicted = dir.path().join("predicted.csv");
    std::fs::write(
        &predicted,
        "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n4,*,0.30,0.225,0.10,0.06,0.5\n",
    )
    .unwrap();
    let out = dir.path().join("fit");
    let output =
        hotspot(&["fit", "--maps", path_str(&maps), "--predicted", path_str(&predicted), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = std::fs::read_to_string(out.join("fits.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let expected_start = [
        "feed",
        "pol",
        "band",
        "freq_ghz",
        "x0_m",
        "y0_m",
        "fwhm_major_m",
        "fwhm_minor_m",
        "theta_rad",
        "peak",
        "offset",
    ];
    assert_eq!(&header[..expected_start.len()], expected_start);
    for column in ["chi2_red", "status", "dx_m", "dy_m", "fwhm_major_ratio", "fwhm_minor_ratio"] {
        assert!(header.contains(&column), "missing {column}");
    }
    let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    let get = |name: &str| row[header.iter().position(|h| *h == name).unwrap()];
    assert_eq!(get("status"), "converged");
    let dx: f64 = get("dx_m").parse().unwrap();
    let dy: f64 = get("dy_m").parse().unwrap();
    assert!((dx - 0.01).abs() < 1e-3 && (dy + 0.005).abs() < 1e-3, "measured − predicted: ({dx}, {dy})");
    let ratio: f64 = get("fwhm_major_ratio").parse().unwrap();
    assert!((ratio - 0.9).abs() < 0.02);
}

#[test]
fn fits_files_png_maps_and_the_report() {
    use fitsrs::{Fits, Pixels, HDU};
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
    let truth = beam(0.31, 0.22, 0.09, 0.06, 0.5);
    let samples = map(&truth, 1.0, 0.0, 0.02, &mut rng);
    let reduced = dir.path().join("reduced");
    std::fs::create_dir_all(&reduced).unwrap();
    write_maps_parquet(&reduced.join("maps.parquet"), &samples, 2, 0);
    common::record_reduced(&reduced, &[reduced.join("maps.parquet")]);
    let predicted = dir.path().join("predicted.csv");
    std::fs::write(
        &predicted,
        "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n2,*,0.31,0.22,0.10,0.066,0.5\n",
    )
    .unwrap();
    let output = hotspot(&["report", "--reduced", path_str(&reduced), "--predicted", path_str(&predicted)]);
    assert!(output.status.success(), "{}", stderr(&output));
    // FITS: read back with the independent fitsrs reader, in astropy's CCDData layout (the
    // map, then `UNCERT` typed StdDevUncertainty, then a byte `MASK`, 1 = unsampled), so
    // `CCDData.read(path)` loads the uncertainty and mask with no arguments.
    let file = std::fs::File::open(reduced.join("maps/feed02_pol0.fits")).unwrap();
    let mut hdus = Fits::from_reader(std::io::BufReader::new(file));
    let (mut images, mut names, mut masks) = (Vec::new(), Vec::new(), Vec::new());
    while let Some(Ok(hdu)) = hdus.next() {
        match hdu {
            HDU::Primary(hdu) | HDU::XImage(hdu) => {
                let header = hdu.get_header();
                assert_eq!(header.get_xtension().get_naxis(), &[25, 25]);
                let card = |k: &str| format!("{:?}", header.get(k));
                assert!(card("CUNIT1").contains('m') && card("CDELT1").contains("0.016"), "{}", card("CDELT1"));
                names.push(card("EXTNAME"));
                match hdus.get_data(&hdu).pixels() {
                    Pixels::F64(it) => {
                        // A unit astropy parses (CCDData.read refuses 'relative'), the
                        // instrument, and the fit with its errors.
                        assert!(card("BUNIT").contains("\"adu\""), "{}", card("BUNIT"));
                        assert!(card("INSTRUME").contains("TIME") && card("FITSTAT").contains("converged"));
                        assert!(card("FIT_X0E").contains("Float") && card("FIT_FWJE").contains("Float"));
                        if images.len() == 1 {
                            assert!(card("UTYPE").contains("\"StdDevUncertainty\""), "{}", card("UTYPE"));
                        }
                        images.push(it.collect::<Vec<f64>>());
                    }
                    Pixels::U8(it) => masks.push(it.collect::<Vec<u8>>()),
                    _ => panic!("expected 64-bit floats or a byte mask"),
                }
            }
            _ => {}
        }
    }
    assert_eq!(images.len(), 2, "value and sigma HDUs");
    assert_eq!(masks.len(), 1, "one mask HDU");
    assert!(names[0].contains("None") && names[1].contains("\"UNCERT\"") && names[2].contains("\"MASK\""), "{names:?}");
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(images[0][k], s.value, "pixel {k} equals maps.parquet");
        assert_eq!(images[1][k], s.sigma);
        assert_eq!(masks[0][k], 0, "every pixel was sampled");
    }
    for png in ["maps/feed02_pol0.png", "maps/panel.png"] {
        let bytes = std::fs::read(reduced.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
        let (w, h) = (
            u32::from_be_bytes(bytes[16..20].try_into().unwrap()),
            u32::from_be_bytes(bytes[20..24].try_into().unwrap()),
        );
        assert!(w >= 200 && h >= 200, "{png}: {w} x {h}");
    }
    let md = std::fs::read_to_string(reduced.join("report.md")).unwrap();
    assert!(md.contains("| 2 | 0 | converged |") && md.contains("FWHM ratio"), "{md}");
    assert!(md.contains("smaller than predicted"), "a 10 % smaller beam is diagnosed: {md}");
    let html = std::fs::read_to_string(reduced.join("report.html")).unwrap();
    assert!(html.contains("<table>") && html.contains("data:image/png;base64,"), "self-contained HTML");
}

/// A gridded predicted-intensity CSV of one beam, as an optical model would write it.
fn gridded_prediction(feed: u32, beam: &GaussianBeam, grid_center: Point, half_width: f64, points: i32) -> String {
    let mut text = String::from("feed,pol,x_m,y_m,intensity\n");
    for row in 0..points {
        for col in 0..points {
            let step = 2.0 * half_width / f64::from(points - 1);
            let p = Point::new(
                grid_center.x - half_width + f64::from(col) * step,
                grid_center.y - half_width + f64::from(row) * step,
            );
            text.push_str(&format!("{feed},*,{},{},{}\n", p.x, p.y, 7.5 * beam.response(p)));
        }
    }
    text
}

#[test]
fn gridded_predictions_are_fitted_like_the_measurement_and_angles_compare_with_significance() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(21);
    let predicted_beam = beam(0.30, 0.23, 0.10, 0.06, 0.7);
    let truth = beam(0.305, 0.228, 0.092, 0.057, 0.8);
    let maps = dir.path().join("maps.parquet");
    write_maps_parquet(&maps, &map(&truth, 1.0, 0.0, 0.01, &mut rng), 3, 0);
    let grid = dir.path().join("grid.csv");
    std::fs::write(&grid, gridded_prediction(3, &predicted_beam, predicted_beam.center, 0.2, 41)).unwrap();
    let out = dir.path().join("fit");
    let output = hotspot(&["fit", "--maps", path_str(&maps), "--predicted", path_str(&grid), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = std::fs::read_to_string(out.join("fits.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    let get = |name: &str| -> f64 { row[header.iter().position(|h| *h == name).unwrap()].parse().unwrap() };
    // The model grid is noise-free: its fit is the model's beam to rounding.
    for (name, value) in [
        ("pred_x0_m", 0.30),
        ("pred_y0_m", 0.23),
        ("pred_fwhm_major_m", 0.10),
        ("pred_fwhm_minor_m", 0.06),
        ("pred_theta_rad", 0.7),
    ] {
        assert!((get(name) - value).abs() < 1e-7, "{name} = {} vs {value}", get(name));
    }
    let (diff, diff_err) = (get("theta_diff_rad"), get("theta_rad_err"));
    assert!((diff - 0.1).abs() < 4.0 * diff_err, "Δθ {diff} ± {diff_err}");
    assert!((get("theta_diff_sig") - diff / diff_err).abs() < 1e-9);
    let major_sig = (get("fwhm_major_m") - 0.10) / get("fwhm_major_m_err");
    assert!((get("fwhm_major_sig") - major_sig).abs() < 1e-9 && major_sig < -3.0, "{major_sig}");
}

#[test]
fn angle_differences_wrap_across_zero_and_vanish_for_round_beams() {
    use hotspot::beam::fit::BeamFit;
    use hotspot::beam::results::FeedResult;
    let fit = |theta: f64, round: bool| BeamFit {
        beam: beam(0.3, 0.2, 0.1, if round { 0.1 } else { 0.06 }, if round { f64::NAN } else { theta }),
        peak: 1.0,
        offset: 0.0,
        x0_err: 1e-4,
        y0_err: 1e-4,
        fwhm_major_err: 1e-3,
        fwhm_minor_err: 1e-3,
        theta_err: if round { f64::NAN } else { 0.01 },
        peak_err: 0.01,
        offset_err: 0.01,
        chi2_red: 1.0,
        status: FitStatus::Converged,
        round,
    };
    let result = |theta: f64, round: bool, predicted_theta: f64| FeedResult {
        feed: 1,
        pol: 0,
        band: None,
        fit: fit(theta, round),
        predicted: Some(beam(0.3, 0.2, 0.1, 0.06, predicted_theta)),
        predicted_freq_ghz: None,
    };
    // Axes at 0.05 rad and at π − 0.04 rad are 0.09 rad apart, not π − 0.09.
    let c = result(0.05, false, PI - 0.04).comparison().unwrap();
    assert!((c.theta_diff - 0.09).abs() < 1e-12 && (c.theta_diff_sig - 9.0).abs() < 1e-9, "{c:?}");
    let c = result(PI - 0.04, false, 0.05).comparison().unwrap();
    assert!((c.theta_diff + 0.09).abs() < 1e-12);
    let c = result(0.0, true, 0.5).comparison().unwrap();
    assert!(c.theta_diff.is_nan() && c.theta_diff_sig.is_nan() && c.fwhm_minor_ratio > 1.6);
}

#[test]
fn a_gridded_prediction_without_its_main_lobe_is_refused_naming_the_feed() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(23);
    let truth = beam(0.30, 0.23, 0.10, 0.06, 0.7);
    let maps = dir.path().join("maps.parquet");
    write_maps_parquet(&maps, &map(&truth, 1.0, 0.0, 0.01, &mut rng), 5, 0);
    // Only the far wing of the beam: a slope, no peak to fit.
    let text = gridded_prediction(5, &truth, Point::new(0.45, 0.23), 0.04, 9);
    let grid = dir.path().join("grid.csv");
    std::fs::write(&grid, text).unwrap();
    let out = dir.path().join("fit");
    let output = hotspot(&["fit", "--maps", path_str(&maps), "--predicted", path_str(&grid), "--out", path_str(&out)]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("grid.csv") && message.contains("feed 5"), "{message}");
    assert!(!out.join("fits.csv").exists(), "nothing half-written");
}

/// A beam fitted near the map's +x edge (22 mm inside the outermost dwells, a 90 mm beam)
/// is warned about in the report, summary.json and on stdout, and drawn in orange on its
/// map; a beam in the middle of the same map is not.
#[test]
fn a_beam_running_off_the_map_is_flagged_in_the_warnings_and_the_figure() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(33);
    let reduced = dir.path().join("reduced");
    std::fs::create_dir_all(&reduced).unwrap();
    let edge = map(&beam(0.470, 0.23, 0.09, 0.06, 0.0), 1.0, 0.0, 0.02, &mut rng);
    let middle = map(&beam(0.30, 0.23, 0.09, 0.06, 0.0), 1.0, 0.0, 0.02, &mut rng);
    write_many_maps_parquet(&reduced.join("maps.parquet"), &[(3, 0, &middle), (15, 0, &edge)]);
    common::record_reduced(&reduced, &[reduced.join("maps.parquet")]);
    let output = hotspot(&["report", "--reduced", path_str(&reduced)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(reduced.join("summary.json")).unwrap()).unwrap();
    let warnings: Vec<&str> = summary["warnings"].as_array().unwrap().iter().filter_map(|w| w.as_str()).collect();
    let off: Vec<&&str> = warnings.iter().filter(|w| w.contains("runs off the map")).collect();
    assert_eq!(off.len(), 1, "{warnings:?}");
    assert!(off[0].starts_with("feed 15 pol 0:") && off[0].contains("+x edge"), "{}", off[0]);
    let md = std::fs::read_to_string(reduced.join("report.md")).unwrap();
    assert!(md.contains("feed 15 pol 0: the beam runs off the map"), "{md}");
    assert!(
        stdout.contains("feed 15 pol 0: the beam runs off the map") || stderr(&output).contains("runs off"),
        "{stdout}"
    );
    // The off-edge contour is orange (255, 150, 0) on feed 15's map and absent on feed 3's.
    let orange = |png: &str| {
        let picture = image::open(reduced.join(png)).unwrap().to_rgb8();
        picture.pixels().filter(|p| p.0 == [255, 150, 0]).count()
    };
    assert!(orange("maps/feed15_pol0.png") > 50, "{}", orange("maps/feed15_pol0.png"));
    assert_eq!(orange("maps/feed03_pol0.png"), 0);
}
