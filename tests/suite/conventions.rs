//! Every sign and orientation convention of docs/formats.md, pinned in one place: the
//! angle of a beam's major axis, measured − predicted, detector − mapper clock offset,
//! the corners rasters start from, and where a Zemax grid's centre sample lies.

use crate::common;

use crate::common::{path_str, stderr};
use hotspot::beam::fit::{fit_map, Sample};
use hotspot::beam::optics::field::{Placement, SampledField};
use hotspot::beam::optics::Complex64;
use hotspot::beam::results::FeedResult;
use hotspot::beam::GaussianBeam;
use hotspot::geometry::Point;
use hotspot::plan::patterns::{raster, snake, GridSpec};
use hotspot::plan::Role;

/// A noiseless map of `beam` on a 31 × 31 grid of 5 mm around it.
fn map_of(beam: &GaussianBeam) -> Vec<Sample> {
    let mut samples = Vec::new();
    for i in 0..31 {
        for j in 0..31 {
            let p = beam.center + Point::new((i as f64 - 15.0) * 0.005, (j as f64 - 15.0) * 0.005);
            samples.push(Sample {
                position: p,
                value: 10.0 * beam.response(p) + 0.01 * ((i * 7 + j * 3) % 5) as f64,
                sigma: 0.05,
            });
        }
    }
    samples
}

#[test]
fn theta_is_the_major_axis_from_plus_x_toward_plus_y_in_zero_to_pi() {
    // A beam wider along the direction 30° from +x toward +y (into the first quadrant).
    let truth =
        GaussianBeam { center: Point::new(0.3, 0.2), fwhm_major: 0.06, fwhm_minor: 0.03, theta: 30f64.to_radians() };
    // Independent of the model's own parametrisation: the map is wider along (cos 30°, sin 30°).
    let along = truth.response(truth.center + Point::new(30f64.to_radians().cos(), 30f64.to_radians().sin()) * 0.03);
    let across = truth.response(truth.center + Point::new(-30f64.to_radians().sin(), 30f64.to_radians().cos()) * 0.03);
    assert!(along > across, "the truth is wider along 30°");
    let fit = fit_map(&map_of(&truth), 5.0);
    assert!(fit.beam.fwhm_major >= fit.beam.fwhm_minor);
    assert!((fit.beam.theta - 30f64.to_radians()).abs() < 1e-3, "theta {}", fit.beam.theta.to_degrees());
    // 150° (an axis in the second quadrant) stays 150°, not −30°: θ ∈ [0, π).
    let second = GaussianBeam { theta: 150f64.to_radians(), ..truth };
    let fit = fit_map(&map_of(&second), 5.0);
    assert!((0.0..std::f64::consts::PI).contains(&fit.beam.theta));
    assert!((fit.beam.theta - 150f64.to_radians()).abs() < 1e-3, "theta {}", fit.beam.theta.to_degrees());
}

#[test]
fn comparisons_are_measured_minus_predicted_and_measured_over_predicted() {
    let measured = GaussianBeam { center: Point::new(0.302, 0.1985), fwhm_major: 0.046, fwhm_minor: 0.046, theta: 0.0 };
    let fit = fit_map(&map_of(&measured), 5.0);
    let predicted =
        GaussianBeam { center: Point::new(0.300, 0.2000), fwhm_major: 0.050, fwhm_minor: 0.050, theta: 0.0 };
    let result = FeedResult { feed: 0, pol: 0, band: None, fit, predicted: Some(predicted), predicted_freq_ghz: None };
    let c = result.comparison().unwrap();
    assert!((c.offset.x - 0.002).abs() < 1e-5 && (c.offset.y + 0.0015).abs() < 1e-5, "{:?}", c.offset);
    assert!((c.fwhm_major_ratio - 0.92).abs() < 1e-3, "{}", c.fwhm_major_ratio);
    assert!(c.offset_sig.x > 0.0 && c.offset_sig.y < 0.0, "significances carry the sign of the offset");
}

#[test]
fn the_clock_offset_is_detector_minus_mapper() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = common::simulated_run(
        d,
        &["snake", "--geometry", "K1", "--nx", "5", "--ny", "4", "--span", "0.16,0.1", "--center", "0.29,0.23"],
    );
    let beams = d.join("beams.csv");
    std::fs::write(&beams, "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.29,0.23,0.10,0.08,0.4\n")
        .unwrap();
    let synth = d.join("synth");
    // The detector clock runs 0.3 s ahead of the mapper's: an edge at t is seen at t + 0.3.
    common::synthesize(
        &run,
        &beams,
        &synth,
        &["--feeds", "0", "--specs", "0-3", "--snr", "10", "--clock-offset", "0.3", "--format", "parquet"],
    );
    let out = d.join("reduced");
    let output = common::hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&synth.join("timestreams.parquet")),
        "--channels",
        path_str(&synth.join("channels.csv")),
        "--run",
        path_str(&run),
        "--out",
        path_str(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let provenance = hotspot::reduce::products::Provenance::read(&out.join("provenance.json")).unwrap();
    assert!((provenance.results.clock_offset_s - 0.3).abs() < 0.01, "{}", provenance.results.clock_offset_s);
}

#[test]
fn snakes_start_north_west_stepping_south_and_rasters_start_south_west_stepping_north() {
    let spec = GridSpec { center: Point::new(0.3, 0.2), span: Point::new(0.1, 0.04), nx: 3, ny: 2 };
    let grid = |plan: &hotspot::plan::Plan| -> Vec<Point> {
        plan.points.iter().filter(|p| p.role == Role::Grid).map(|p| p.position).collect()
    };
    let near = |a: Point, b: Point| (a - b).norm() < 1e-12;
    let s = grid(&snake(&spec, 1, None).unwrap());
    // First row along +x at the north edge, the next row back along −x one step south.
    assert!(near(s[0], Point::new(0.25, 0.22)), "{s:?}");
    assert!(s[1].x > s[0].x && s[1].y == s[0].y);
    assert!(s[3].y < s[0].y && s[3].x == s[2].x, "the second row starts where the first ended: {s:?}");
    let r = grid(&raster(&spec, 1, None).unwrap());
    assert!(near(r[0], Point::new(0.25, 0.18)), "{r:?}");
    assert!(r[1].x > r[0].x && r[3].x == r[0].x && r[3].y > r[0].y, "{r:?}");
    // Rows count with y and columns with x whatever the visiting order.
    let plan = raster(&spec, 1, None).unwrap();
    let first = plan.points.iter().find(|p| p.role == Role::Grid).unwrap();
    assert_eq!((first.row, first.col), (0, 0));
}

#[test]
fn a_zemax_grid_is_centred_on_sample_n_over_2() {
    for (nx, ny) in [(8, 8), (7, 5)] {
        let field = SampledField {
            dx: 1e-3,
            dy: 2e-3,
            wavelength: 1e-3,
            data: ndarray::Array2::from_elem((ny, nx), Complex64::new(1.0, 0.0)),
            placement: Placement::identity(),
        };
        assert_eq!(field.local(nx / 2, ny / 2), (0.0, 0.0), "{nx} × {ny}");
        assert_eq!(field.local(0, 0), (-((nx / 2) as f64) * 1e-3, -((ny / 2) as f64) * 2e-3));
    }
}
