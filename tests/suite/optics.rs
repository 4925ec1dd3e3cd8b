//! Physical optics against independent truth: ZBF files byte by byte, Gaussian beams by
//! Rayleigh–Sommerfeld and angular spectrum against the analytic w(z) and Gouy phase,
//! energy conservation, the paper's plane-parallel aperture case against POPPY, the
//! geometric shift on tilted planes, and `hotspot predict` through to the fitted beam.

use std::f64::consts::PI;

use crate::common::{assert_exit, hotspot, path_str, repo_file, stderr};
use hotspot::beam::optics::angular;
use hotspot::beam::optics::field::{Placement, SampledField};
use hotspot::beam::optics::gaussian::GaussianMode;
use hotspot::beam::optics::rs::{propagate, Kernel};
use hotspot::beam::optics::zbf::{BeamFile, LengthUnit};
use hotspot::beam::optics::Complex64;
use hotspot::progress::Silent;
use nalgebra::Vector3;
use ndarray::Array2;

const LAMBDA: f64 = 922e-6;

/// A beam file built by hand, byte by byte from the format description.
fn hand_built(polarised: bool) -> Vec<u8> {
    let mut bytes = Vec::new();
    for v in [1i32, 3, 2, i32::from(polarised), 0, 0, 0, 0, 0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let doubles: [f64; 12] = [0.5, 0.25, 10.0, 300.0, 5.0, 11.0, 310.0, 6.0, 0.922, 1.0, 0.0, 0.0];
    for d in doubles.iter().chain(&[0.0f64; 8]) {
        bytes.extend_from_slice(&d.to_le_bytes());
    }
    bytes.extend(field_bytes(polarised));
    bytes
}

/// The 3 × 2 field (and a second component when polarised) in file order, x fastest:
/// (ix, iy) = (0,0), (1,0), (2,0), (0,1), …; sample (ix, iy) of component c is
/// (10 iy + ix + 100 c) − i ix.
fn field_bytes(polarised: bool) -> Vec<u8> {
    let mut bytes = Vec::new();
    for component in 0..if polarised { 2 } else { 1 } {
        for iy in 0..2 {
            for ix in 0..3 {
                let (re, im) = (f64::from(10 * iy + ix) + 100.0 * f64::from(component), -f64::from(ix));
                bytes.extend_from_slice(&re.to_le_bytes());
                bytes.extend_from_slice(&im.to_le_bytes());
            }
        }
    }
    bytes
}

#[test]
fn beam_files_read_byte_by_byte_and_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hand.zbf");
    std::fs::write(&path, hand_built(true)).unwrap();
    let beam = BeamFile::read(&path).unwrap();
    assert_eq!((beam.unit, beam.ex.dim()), (LengthUnit::Millimetre, (2, 3)));
    assert_eq!((beam.pilot[0].z_position, beam.pilot[0].rayleigh, beam.pilot[0].waist), (10.0, 300.0, 5.0));
    assert_eq!((beam.pilot[1].z_position, beam.pilot[1].rayleigh, beam.pilot[1].waist), (11.0, 310.0, 6.0));
    for iy in 0..2 {
        for ix in 0..3 {
            assert_eq!(beam.ex[[iy, ix]], Complex64::new((10 * iy + ix) as f64, -(ix as f64)));
            assert_eq!(beam.ey.as_ref().unwrap()[[iy, ix]].re, (10 * iy + ix) as f64 + 100.0);
        }
    }
    let fields = beam.fields(Placement::identity());
    assert_eq!(fields.len(), 2);
    assert!((fields[0].dx - 0.5e-3).abs() < 1e-18 && (fields[0].dy - 0.25e-3).abs() < 1e-18);
    assert!((fields[0].wavelength - 922e-6).abs() < 1e-18);
    // Written back, the bytes are the same; a second round trip is the identity.
    let copy = dir.path().join("copy.zbf");
    beam.write(&copy).unwrap();
    assert_eq!(std::fs::read(&copy).unwrap(), hand_built(true));
    assert_eq!(BeamFile::read(&copy).unwrap(), beam);
    std::fs::write(&path, hand_built(false)).unwrap();
    assert!(BeamFile::read(&path).unwrap().ey.is_none());
}

#[test]
fn bad_beam_files_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.zbf");
    let good = hand_built(false);
    std::fs::write(&path, &good[..good.len() - 8]).unwrap();
    let message = BeamFile::read(&path).unwrap_err().to_string();
    assert!(message.contains("bad.zbf") && message.contains("bytes"), "{message}");
    let mut bad_unit = good.clone();
    bad_unit[16..20].copy_from_slice(&7i32.to_le_bytes());
    std::fs::write(&path, &bad_unit).unwrap();
    let message = BeamFile::read(&path).unwrap_err().to_string();
    assert!(message.contains("units") && message.contains('7'), "{message}");
    // A version-1 body labelled version 0 has the wrong size for version 0's shorter header.
    let mut old = good.clone();
    old[0..4].copy_from_slice(&0i32.to_le_bytes());
    std::fs::write(&path, &old).unwrap();
    let message = BeamFile::read(&path).unwrap_err().to_string();
    assert!(message.contains("format version 0 has 212") && message.contains("292 bytes"), "{message}");
    let mut future = good;
    future[0..4].copy_from_slice(&2i32.to_le_bytes());
    std::fs::write(&path, &future).unwrap();
    assert!(BeamFile::read(&path).unwrap_err().to_string().contains("versions 0 and 1 are read"));
}

/// A format-version-0 file built by hand: five i32, 16 unused bytes, then ten doubles (dx,
/// dy, x position, x Rayleigh range, wavelength, y position, y Rayleigh range, y waist,
/// x waist, index) and the field straight after, at byte 116.
fn hand_built_v0(polarised: bool) -> Vec<u8> {
    let mut bytes = Vec::new();
    for v in [0i32, 3, 2, i32::from(polarised), 0, 0, 0, 0, 0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    for d in [0.5f64, 0.25, 10.0, 300.0, 0.922, 11.0, 310.0, 6.0, 5.0, 1.0] {
        bytes.extend_from_slice(&d.to_le_bytes());
    }
    assert_eq!(bytes.len(), 116);
    bytes.extend(field_bytes(polarised));
    bytes
}

#[test]
fn version_0_beam_files_read_like_version_1() {
    let dir = tempfile::tempdir().unwrap();
    let (v0, v1) = (dir.path().join("old.zbf"), dir.path().join("new.zbf"));
    std::fs::write(&v0, hand_built_v0(true)).unwrap();
    std::fs::write(&v1, hand_built(true)).unwrap();
    let (old, new) = (BeamFile::read(&v0).unwrap(), BeamFile::read(&v1).unwrap());
    // The same beam in both layouts: grid, pilot beam, wavelength and field agree; version 0
    // has no efficiencies.
    assert_eq!((old.dx, old.dy, old.wavelength, old.index), (new.dx, new.dy, new.wavelength, new.index));
    assert_eq!(old.pilot, new.pilot);
    assert_eq!(old.ex, new.ex);
    assert_eq!(old.ey, new.ey);
    assert_eq!(old.ex[[1, 2]], Complex64::new(12.0, -2.0));
    assert_eq!(old.ey.as_ref().unwrap()[[0, 1]], Complex64::new(101.0, -1.0));
    // A size that does not match the header is refused, naming both sizes.
    let short = dir.path().join("short.zbf");
    std::fs::write(&short, &hand_built_v0(true)[..200]).unwrap();
    let message = BeamFile::read(&short).unwrap_err().to_string();
    assert!(message.contains("200 bytes") && message.contains("has 308"), "{message}");
}

/// 1/e² intensity radius from the second moment of |E|² along x, and the centroid.
fn moments(values: &[Complex64], x: &[f64]) -> (f64, f64) {
    let total: f64 = values.iter().map(|v| v.norm_sqr()).sum();
    let mean = values.iter().zip(x).map(|(v, x)| v.norm_sqr() * x).sum::<f64>() / total;
    let second = values.iter().zip(x).map(|(v, x)| v.norm_sqr() * (x - mean).powi(2)).sum::<f64>() / total;
    (2.0 * second.sqrt(), mean)
}

fn wrap(angle: f64) -> f64 {
    (angle + PI).rem_euclid(2.0 * PI) - PI
}

#[test]
fn a_gaussian_beam_by_rayleigh_sommerfeld_follows_w_of_z_and_the_gouy_phase() {
    let mode = GaussianMode { waist: 0.010, wavelength: LAMBDA };
    let source = mode.sampled(64, 1e-3, 0.0, Placement::identity());
    let z = 0.3;
    let (n, pitch) = (81, 1e-3);
    let coords: Vec<(f64, f64)> =
        (0..n * n).map(|k| (((k % n) as f64 - 40.0) * pitch, ((k / n) as f64 - 40.0) * pitch)).collect();
    let targets: Vec<Vector3<f64>> = coords.iter().map(|&(x, y)| Vector3::new(x, y, z)).collect();
    let field = propagate(&source, &targets, Kernel::Exact, &Silent);
    let xs: Vec<f64> = coords.iter().map(|c| c.0).collect();
    let (w, centre) = moments(&field, &xs);
    assert!((w / mode.radius(z) - 1.0).abs() < 1e-3, "w {w} vs {}", mode.radius(z));
    assert!(centre.abs() < 1e-9);
    // On-axis phase: kz − Gouy, against the source's axial phase (0).
    let axis = field[40 * n + 40];
    let gouy = wrap(axis.arg() - 2.0 * PI / LAMBDA * z);
    assert!((gouy / -mode.gouy(z) - 1.0).abs() < 1e-3, "Gouy {gouy} vs {}", -mode.gouy(z));
    // The whole field against the analytic beam, and power conserved between the planes.
    let peak = mode.field(0.0, 0.0, z).norm();
    let worst = coords
        .iter()
        .zip(&field)
        .map(|(&(x, y), e)| (e.norm() - mode.field(x, y, z).norm()).abs() / peak)
        .fold(0.0, f64::max);
    assert!(worst < 1e-3, "|E| deviates by {worst} of the peak");
    let power: f64 = field.iter().map(|e| e.norm_sqr()).sum::<f64>() * pitch * pitch;
    assert!((power / source.power() - 1.0).abs() < 5e-3, "power {power} vs {}", source.power());
}

#[test]
fn a_gaussian_beam_by_angular_spectrum_follows_w_of_z_and_the_gouy_phase() {
    let mode = GaussianMode { waist: 0.010, wavelength: LAMBDA };
    let source = mode.sampled(128, 0.5e-3, 0.0, Placement::identity());
    let z = 0.3;
    let out = angular::propagate(&source, z, 2);
    assert!(out.warnings.is_empty(), "{:?}", out.warnings);
    let field = &out.field;
    let (p, q) = (field.nx(), field.ny());
    let values: Vec<Complex64> = field.data.iter().copied().collect();
    let xs: Vec<f64> = (0..p * q).map(|k| field.local(k % p, k / p).0).collect();
    let (w, _) = moments(&values, &xs);
    assert!((w / mode.radius(z) - 1.0).abs() < 1e-3, "w {w} vs {}", mode.radius(z));
    let axis = field.data[[q / 2, p / 2]];
    let gouy = wrap(axis.arg() - 2.0 * PI / LAMBDA * z);
    assert!((gouy / -mode.gouy(z) - 1.0).abs() < 1e-3, "Gouy {gouy} vs {}", -mode.gouy(z));
    assert!((field.power() / source.power() - 1.0).abs() < 5e-3);
    assert!((field.placement.origin.z - z).abs() < 1e-15);
}

#[test]
fn a_far_propagation_on_a_small_grid_is_flagged_as_under_sampled() {
    let mode = GaussianMode { waist: 0.002, wavelength: LAMBDA };
    let source = mode.sampled(64, 0.25e-3, 0.0, Placement::identity());
    let out = angular::propagate(&source, 2.0, 1);
    assert!(out.warnings.iter().any(|w| w.contains("under-samples")), "{:?}", out.warnings);
    assert!(out.warnings.iter().any(|w| w.contains("edge of the padded grid")), "{:?}", out.warnings);
}

/// A unit plane wave through a circular aperture of `radius`, each sample weighted by the
/// fraction of its area inside (8 × 8 sub-samples).
fn aperture(radius: f64, pitch: f64, n: usize) -> SampledField {
    let centre = (n / 2) as f64;
    let data = Array2::from_shape_fn((n, n), |(iy, ix)| {
        let (x, y) = ((ix as f64 - centre) * pitch, (iy as f64 - centre) * pitch);
        let inside = (0..64)
            .filter(|k| {
                let (a, b) = ((f64::from(k % 8) + 0.5) / 8.0 - 0.5, (f64::from(k / 8) + 0.5) / 8.0 - 0.5);
                (x + a * pitch).hypot(y + b * pitch) < radius
            })
            .count();
        Complex64::new(inside as f64 / 64.0, 0.0)
    });
    SampledField { dx: pitch, dy: pitch, wavelength: LAMBDA, data, placement: Placement::identity() }
}

#[test]
fn the_papers_aperture_case_agrees_between_rs_angular_spectrum_and_poppy() {
    // 922 µm light through a 10 cm aperture, 50 cm downstream (Fresnel number 5.4).
    let reference = std::fs::read_to_string(repo_file("tests/data/poppy_aperture_922um_50cm.csv")).unwrap();
    let poppy: Vec<(f64, f64)> = reference
        .lines()
        .skip(1)
        .step_by(4)
        .map(|l| {
            let (x, v) = l.split_once(',').unwrap();
            (x.parse().unwrap(), v.parse().unwrap())
        })
        .collect();
    // λ/2.3 sampling; halving the pitch changes the exact result by < 0.3 % of the peak.
    let source = aperture(0.05, 0.4e-3, 256);
    let targets: Vec<Vector3<f64>> = poppy.iter().map(|&(x, _)| Vector3::new(x, 0.0, 0.5)).collect();
    let rs: Vec<f64> = propagate(&source, &targets, Kernel::Exact, &Silent).iter().map(|e| e.norm_sqr()).collect();
    let fresnel: Vec<f64> =
        propagate(&source, &targets, Kernel::Fresnel, &Silent).iter().map(|e| e.norm_sqr()).collect();
    let peak = rs.iter().copied().fold(0.0, f64::max);
    assert!(peak > 2.0, "a Fresnel pattern with a bright centre ({peak})");
    let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / peak;
    let poppy_values: Vec<f64> = poppy.iter().map(|p| p.1).collect();
    // POPPY's plane-to-plane propagation uses the Fresnel (paraxial) transfer function:
    // our Fresnel kernel reproduces it; the exact kernel departs from both by the Fresnel
    // approximation's own error here (phase k ρ⁴/8z³ ≈ 0.04 rad at the aperture's rim).
    let (fresnel_poppy, exact_poppy, exact_fresnel) =
        (worst(&fresnel, &poppy_values), worst(&rs, &poppy_values), worst(&rs, &fresnel));
    println!("of peak: Fresnel vs POPPY {fresnel_poppy:.4}, exact vs POPPY {exact_poppy:.4}, exact vs Fresnel {exact_fresnel:.4}");
    assert!(fresnel_poppy < 0.01, "Fresnel vs POPPY: {fresnel_poppy}");
    assert!(exact_poppy < 0.04 && (exact_poppy - exact_fresnel).abs() < 0.01, "{exact_poppy} vs {exact_fresnel}");
    // Angular spectrum of the same samples, against the exact sum at its own grid points.
    // (A hard edge's angular spectrum falls slowly: the checks report the ~0.2 % beyond the
    // band limit and at the grid's edge, which the comparison below shows is harmless.)
    let out = angular::propagate(&source, 0.5, 4);
    let (row, centre) = (out.field.ny() / 2, out.field.nx() / 2);
    let columns: Vec<usize> =
        (0..out.field.nx()).filter(|&ix| out.field.local(ix, row).0.abs() <= 0.07).step_by(2).collect();
    let grid_targets: Vec<Vector3<f64>> =
        columns.iter().map(|&ix| Vector3::new(out.field.local(ix, row).0, 0.0, 0.5)).collect();
    let exact_on_grid = propagate(&source, &grid_targets, Kernel::Exact, &Silent);
    assert_eq!(out.field.local(centre, row), (0.0, 0.0));
    let rs_vs_as = columns
        .iter()
        .zip(&exact_on_grid)
        .map(|(&ix, e)| (out.field.data[[row, ix]].norm_sqr() - e.norm_sqr()).abs())
        .fold(0.0, f64::max)
        / peak;
    println!("of peak: exact RS vs angular spectrum {rs_vs_as:.5} over {} points", columns.len());
    assert!(rs_vs_as < 0.01, "RS vs angular spectrum: {rs_vs_as}");
}

#[test]
fn tilting_the_target_plane_moves_the_centroid_geometrically() {
    // A collimated beam offset by h along x meets a plane tilted by θ about y at u = h / cos θ.
    let mode = GaussianMode { waist: 0.010, wavelength: LAMBDA };
    let h = 0.02;
    let source = mode.sampled(64, 1e-3, 0.0, Placement::from_angles([h, 0.0, 0.0], [0.0; 3]));
    for degrees in [0.0f64, 20.0, 40.0] {
        let theta = degrees.to_radians();
        let plane = Placement::from_angles([0.0, 0.0, 0.2], [0.0, theta, 0.0]);
        let (nu, nv, pitch) = (91, 41, 1e-3);
        let local: Vec<(f64, f64)> = (0..nu * nv)
            .map(|k| (h / theta.cos() + ((k % nu) as f64 - 45.0) * pitch, ((k / nu) as f64 - 20.0) * pitch))
            .collect();
        let targets: Vec<Vector3<f64>> = local.iter().map(|&(u, v)| plane.to_global(Vector3::new(u, v, 0.0))).collect();
        let field = propagate(&source, &targets, Kernel::Exact, &Silent);
        let us: Vec<f64> = local.iter().map(|l| l.0).collect();
        let (width, centroid) = moments(&field, &us);
        assert!((centroid - h / theta.cos()).abs() < 2e-4, "θ {degrees}°: centroid {centroid} vs {}", h / theta.cos());
        // The axis meets the plane at z = 0.2 m − h tan θ.
        let expected = mode.radius(0.2 - h * theta.tan()) / theta.cos();
        assert!((width / expected - 1.0).abs() < 0.01, "θ {degrees}°: width {width} vs {expected}");
    }
}

#[test]
fn predict_writes_the_gridded_contract_that_the_fitter_reads() {
    let dir = tempfile::tempdir().unwrap();
    let mode = GaussianMode { waist: 0.010, wavelength: LAMBDA };
    let source = dir.path().join("feed3.zbf");
    BeamFile::from_field(&mode.sampled(64, 1e-3, 0.0, Placement::identity())).write(&source).unwrap();
    // The README's worked example, as users will copy it.
    let surface = repo_file("data/surfaces/tilted_plane.toml");
    let out = dir.path().join("predicted_grid.csv");
    let output = hotspot(&[
        "predict",
        "--source",
        path_str(&source),
        "--surface",
        path_str(&surface),
        "--out",
        path_str(&out),
        "--png",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    assert!(stdout.contains("pairs/s"));
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().next().unwrap(), "feed,pol,freq_ghz,x_m,y_m,intensity");
    assert_eq!(text.lines().count(), 1 + 61 * 51);
    if let Ok(keep) = std::env::var("HOTSPOT_KEEP_PNG") {
        std::fs::copy(out.with_extension("png"), keep).unwrap();
    }
    let png = image::open(out.with_extension("png")).unwrap().to_rgb8();
    assert_eq!((png.width(), png.height()), (860, 680));
    // A colour bar beside the map (viridis' top in the strip right of x = 760) and the
    // fitted ellipse in red.
    let top = hotspot::plot::colour(1.0, 0.0, 1.0);
    let near = |p: [u8; 3]| p[0].abs_diff(top.0) < 10 && p[1].abs_diff(top.1) < 10 && p[2].abs_diff(top.2) < 10;
    assert!((760..860).any(|x| (0..680).any(|y| near(png.get_pixel(x, y).0))), "a colour bar");
    assert!(png.pixels().filter(|p| p.0 == [255, 0, 0]).count() > 50, "the fitted ellipse");
    // The fitter reads the grid: centred on the mirror origin, stretched by 1/cos 30° along u.
    let entries = hotspot::beam::predicted::read_predicted(&out).unwrap();
    let beam = entries[0].beam;
    assert_eq!((entries[0].feed, entries[0].pol), (3, Some(1)));
    // At the file's own wavelength: ν = c/λ.
    let ghz = entries[0].freq_ghz.unwrap();
    assert!((ghz - hotspot::beam::optics::predict::SPEED_OF_LIGHT / LAMBDA / 1e9).abs() < 1e-9, "{ghz}");
    assert!((beam.center.x - 0.29).abs() < 2e-4 && (beam.center.y - 0.23).abs() < 2e-5, "{beam:?}");
    let fwhm = mode.radius(0.3) * (2.0 * 2f64.ln()).sqrt();
    assert!((beam.fwhm_major / (fwhm / 30f64.to_radians().cos()) - 1.0).abs() < 0.01, "{beam:?} vs {fwhm}");
    assert!((beam.fwhm_minor / fwhm - 1.0).abs() < 0.01, "{beam:?} vs {fwhm}");
    assert!(beam.theta.abs() < 1e-3 || (beam.theta - PI).abs() < 1e-3, "{beam:?}");
    // `predict` printed the same beam as the fitter reads from the file.
    let said = format!(
        "predicted beam centroid ({:.2}, {:.2}) mm, FWHM {:.2} × {:.2} mm",
        beam.center.x * 1e3,
        beam.center.y * 1e3,
        beam.fwhm_major * 1e3,
        beam.fwhm_minor * 1e3
    );
    assert!(stdout.contains(&said), "{said} in {stdout}");
}

#[test]
fn predict_refuses_bad_surfaces_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("beam.zbf");
    let mode = GaussianMode { waist: 0.01, wavelength: LAMBDA };
    BeamFile::from_field(&mode.sampled(16, 2e-3, 0.0, Placement::identity())).write(&source).unwrap();
    let surface = dir.path().join("s.toml");
    let out = dir.path().join("p.csv");
    let run = |toml: &str| {
        std::fs::write(&surface, toml).unwrap();
        hotspot(&["predict", "--source", path_str(&source), "--surface", path_str(&surface), "--out", path_str(&out)])
    };
    let base = "[source]\norigin_m = [0.0, 0.0, 0.0]\n\n[target]\norigin_m = [0.0, 0.0, 0.3]\npoints = [5, 5]\npitch_m = [0.01, 0.01]\n\n[output]\nfeed = 0\npol = 0\n";
    assert_exit(&run(&base.replace("pitch_m", "pitch_mm")), 2, "s.toml");
    assert_exit(&run(&base.replace("[0.0, 0.0, 0.3]", "[0.0, 0.0, -0.3]")), 2, "behind the source plane");
    assert_exit(&run(&base.replace("[5, 5]", "[1, 5]")), 2, "target.points");
    // A conic the grid does not lie on: a radius so small it has no aperture (its sag would
    // be NaN or 1e296 m, and 960 of 961 intensities NaN), or a sphere smaller than the grid.
    for sag in ["{ kind = \"conic\", radius = 1e-300 }", "{ kind = \"conic\", radius = 0.01 }"] {
        let curved = base.replace("pitch_m = [0.01, 0.01]\n", &format!("pitch_m = [0.01, 0.01]\nsag = {sag}\n"));
        for png in [false, true] {
            let mut args = vec!["predict", "--source", path_str(&source), "--surface", path_str(&surface)];
            args.extend(["--out", path_str(&out)]);
            if png {
                args.push("--png");
            }
            std::fs::write(&surface, &curved).unwrap();
            let output = hotspot(&args);
            assert_exit(&output, 2, "target.sag");
            assert!(
                stderr(&output).contains("s.toml") && stderr(&output).contains("not on this surface"),
                "{}",
                stderr(&output)
            );
        }
    }
    // A sphere that holds the grid is predicted.
    let sphere =
        base.replace("pitch_m = [0.01, 0.01]\n", "pitch_m = [0.01, 0.01]\nsag = { kind = \"conic\", radius = 1.0 }\n");
    assert!(run(&sphere).status.success());
    std::fs::remove_file(&out).unwrap();
    assert!(!out.exists(), "nothing written on refusal");
}

#[test]
fn on_a_mirror_matching_the_wavefront_curvature_the_phase_is_flat() {
    // A Gaussian beam's wavefront at z is a sphere of radius R(z) (centre behind it): on a
    // conic sag of that radius the propagated phase is uniform; on the plane it is not.
    use hotspot::beam::optics::field::{Sag, SurfaceGrid};
    let mode = GaussianMode { waist: 0.010, wavelength: LAMBDA };
    let source = mode.sampled(64, 1e-3, 0.0, Placement::identity());
    let z = 0.3;
    let w = mode.radius(z);
    let spread = |sag: Sag| {
        let grid = SurfaceGrid {
            placement: Placement::from_angles([0.0, 0.0, z], [0.0; 3]),
            sag,
            nu: 21,
            nv: 21,
            du: w / 10.0,
            dv: w / 10.0,
            center: (0.0, 0.0),
        };
        let field = propagate(&source, &grid.points(), Kernel::Exact, &Silent);
        let axis = field[10 * 21 + 10].arg();
        (0..21 * 21)
            .filter(|&k| {
                let (u, v) = grid.local(k % 21, k / 21);
                u.hypot(v) <= w
            })
            .map(|k| wrap(field[k].arg() - axis).abs())
            .fold(0.0, f64::max)
    };
    let curved = spread(Sag::Conic { radius: -mode.curvature_radius(z), conic: 0.0 });
    let flat = spread(Sag::Plane);
    let expected_flat = 2.0 * PI / LAMBDA * w * w / (2.0 * mode.curvature_radius(z));
    assert!(curved < 0.02, "phase spread on the matched sphere {curved} rad");
    assert!((flat / expected_flat - 1.0).abs() < 0.05, "on the plane {flat} vs k w²/2R = {expected_flat}");
}
