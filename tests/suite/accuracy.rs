//! Positioning accuracy, requirements and error-field correction: the analysis against
//! an independent computation on a measured file built like the paper's test, the
//! paper's requirement figures, and the correct → run loop on the simulator with sag.

use crate::common;

use std::path::Path;

use crate::common::{hotspot, path_str, stderr, stdout};
use hotspot::accuracy::field::{ErrorField, ErrorSamples};
use hotspot::accuracy::requirements::{RequirementInputs, Requirements};
use hotspot::accuracy::{analyse, read_measured};
use hotspot::geometry::Point;
use hotspot::plan::io::read_plan;
use hotspot::plan::Role;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// The paper's test plan: 100 grid points each followed by a visit to the centre, on the
/// 25-inch breadboard. The paper covered a 400 mm square; with the 20 N tension limit
/// this model's statics refuse the outer 20 mm on this frame, so the square is 360 mm.
fn paper_test_plan(dir: &Path) -> std::path::PathBuf {
    let args = [
        "snake",
        "--geometry",
        "breadboard25",
        "--nx",
        "10",
        "--ny",
        "10",
        "--span",
        "0.36,0.36",
        "--center",
        "0.3054,0.3",
        "--tie",
        "0.3054,0.3",
        "--tie-every",
        "1",
    ];
    common::plan_file(dir, "paper_test.csv", &args)
}

/// Synthetic measurements with known errors: a gravity sag growing toward the north and
/// the edges, a tilted and bowed surface out of plane, tie-point scatter of the paper's size.
fn write_measured(plan_path: &Path, out: &Path) {
    let plan = read_plan(plan_path).unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
    let noise = Normal::new(0.0, 1.0).unwrap();
    let mut text = String::from("point_id,x_m,y_m,z_m\n");
    for p in &plan.points {
        let (x, y) = (p.position.x - 0.3054, p.position.y - 0.3);
        let (ex, ey, ez) = match p.role {
            Role::Grid => (
                0.8e-3 * x / 0.2 + 0.3e-3 * noise.sample(&mut rng),
                -1.5e-3 - 3.5e-3 * (y / 0.2).max(0.0).powi(2) - 1.0e-3 * (x / 0.2).powi(2),
                0.004 * x + 0.002 * y - 5.0e-3 * ((x * x + y * y) / 0.08) + 0.3e-3 * noise.sample(&mut rng),
            ),
            Role::Tie => (
                0.41e-3 * noise.sample(&mut rng),
                0.30e-3 * noise.sample(&mut rng),
                0.85e-3 * noise.sample(&mut rng) + rng.random_range(-1e-5..1e-5),
            ),
        };
        // The metrology frame's origin sits at (1, 2, 3) m in the photogrammetry frame.
        let (mx, my, mz) = (p.position.x + ex + 1.0, p.position.y + ey + 2.0, ez + 3.0);
        text.push_str(&format!("{},{mx},{my},{mz}\n", p.id));
    }
    std::fs::write(out, text).unwrap();
}

/// numpy-style percentile (linear interpolation between order statistics).
fn independent_percentile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let rank = p / 100.0 * (v.len() as f64 - 1.0);
    let below = rank.floor() as usize;
    let frac = rank - below as f64;
    if below + 1 < v.len() {
        v[below] * (1.0 - frac) + v[below + 1] * frac
    } else {
        v[below]
    }
}

/// Plane z = a + b x + c y by Cramer's rule on the normal equations.
fn independent_plane(points: &[(f64, f64, f64)]) -> (f64, f64, f64) {
    let n = points.len() as f64;
    let (mut sx, mut sy, mut sz, mut sxx, mut syy, mut sxy, mut sxz, mut syz) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, z) in points {
        sx += x;
        sy += y;
        sz += z;
        sxx += x * x;
        syy += y * y;
        sxy += x * y;
        sxz += x * z;
        syz += y * z;
    }
    let det3 = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let a = [[n, sx, sy], [sx, sxx, sxy], [sy, sxy, syy]];
    let r = [sz, sxz, syz];
    let with = |col: usize| {
        let mut m = a;
        for row in 0..3 {
            m[row][col] = r[row];
        }
        det3(m) / det3(a)
    };
    (with(0), with(1), with(2))
}

#[test]
fn accuracy_matches_an_independent_computation() {
    let dir = tempfile::tempdir().unwrap();
    let plan_path = paper_test_plan(dir.path());
    let measured_path = dir.path().join("measured.csv");
    write_measured(&plan_path, &measured_path);
    let plan = read_plan(&plan_path).unwrap();
    assert_eq!((plan.count(Role::Grid), plan.count(Role::Tie)), (100, 101));
    let measured = read_measured(&measured_path, [1.0, 2.0, 3.0]).unwrap();
    let report = analyse(&plan, &measured, &measured_path).unwrap();

    // Independent: straight from the file, without the library's code paths.
    let text = std::fs::read_to_string(&measured_path).unwrap();
    let rows: Vec<Vec<f64>> =
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    let (mut sq, mut worst, mut grid, mut ties) = (0.0, 0.0f64, Vec::new(), Vec::new());
    for (row, point) in rows.iter().zip(&plan.points) {
        let (x, y, z) = (row[1] - 1.0, row[2] - 2.0, row[3] - 3.0);
        if point.role == Role::Grid {
            let e = ((x - point.position.x).powi(2) + (y - point.position.y).powi(2)).sqrt();
            sq += e * e;
            worst = worst.max(e);
            grid.push((x, y, z));
        } else {
            ties.push((x, y, z));
        }
    }
    let rmse = (sq / grid.len() as f64).sqrt();
    assert!((report.rmse_xy - rmse).abs() < 1e-12, "{} vs {rmse}", report.rmse_xy);
    assert!((report.max_xy - worst).abs() < 1e-12);
    let (a, b, c) = independent_plane(&grid);
    let deviations: Vec<f64> = grid.iter().map(|&(x, y, z)| z - (a + b * x + c * y)).collect();
    let (lowest, highest) = deviations.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &d| (lo.min(d), hi.max(d)));
    assert!((report.z_dev.min - lowest).abs() < 1e-9 && (report.z_dev.max - highest).abs() < 1e-9);
    let repeat = report.repeatability.unwrap();
    assert_eq!(repeat.visits, 101);
    for (axis, value) in repeat.half_spread.iter().enumerate() {
        let v: Vec<f64> = ties.iter().map(|t| [t.0, t.1, t.2][axis]).collect();
        let expected = (independent_percentile(&v, 84.0) - independent_percentile(&v, 16.0)) / 2.0;
        assert!((value - expected).abs() < 1e-12, "axis {axis}: {value} vs {expected}");
    }
    // The injected scatter is the paper's 0.41 / 0.30 / 0.85 mm.
    assert!((repeat.half_spread[0] - 0.41e-3).abs() < 0.12e-3, "{:?}", repeat.half_spread);
    assert!((repeat.half_spread[2] - 0.85e-3).abs() < 0.25e-3, "{:?}", repeat.half_spread);
}

#[test]
fn accuracy_command_writes_tables_figures_and_the_requirement_table() {
    let dir = tempfile::tempdir().unwrap();
    let plan_path = paper_test_plan(dir.path());
    let measured_path = dir.path().join("measured.csv");
    write_measured(&plan_path, &measured_path);
    let out = dir.path().join("acc");
    let accuracy = |extra: &[&str]| {
        let mut args = vec!["accuracy", "--plan", path_str(&plan_path), "--measured", path_str(&measured_path)];
        args.extend_from_slice(&["--origin-measured", "1,2,3", "--out", path_str(&out)]);
        args.extend_from_slice(extra);
        hotspot(&args)
    };
    let output = accuracy(&[]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    for expected in [
        "| in-plane RMSE |",
        "| worst in-plane error |",
        "| worst out-of-plane deviation |",
        "| 10.00 | pass |",
        "| 5.88 |",
        "repeatability x",
    ] {
        assert!(text.contains(expected), "missing {expected:?}:\n{text}");
    }
    if let Ok(keep) = std::env::var("HOTSPOT_KEEP_PNG") {
        std::fs::copy(out.join("z_deviation.png"), keep).unwrap();
    }
    for png in ["quiver.png", "error_magnitude.png", "z_deviation.png", "corner.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
    assert!(std::fs::read_to_string(out.join("accuracy.md")).unwrap().contains("requirement table"));
    let field = ErrorSamples::read(&out.join("error_field.csv")).unwrap();
    assert_eq!(field.positions.len(), 100);
    // A stricter requirement fails, and says so.
    let strict = accuracy(&["--fwhm-min", "0.01"]);
    assert!(stdout(&strict).contains("FAIL"));
    // A non-finite origin is refused at the flag (it made every error NaN and the figures
    // panicked in the colour map), leaving the earlier results as they were.
    let before = std::fs::read(out.join("accuracy.json")).unwrap();
    for origin in ["nan,nan,nan", "0,inf,0", "1e308,0,0"] {
        let mut args = vec!["accuracy", "--plan", path_str(&plan_path), "--measured", path_str(&measured_path)];
        args.extend_from_slice(&["--origin-measured", origin, "--out", path_str(&out)]);
        let output = hotspot(&args);
        assert_eq!(output.status.code(), Some(2), "{origin}: {}", stderr(&output));
        assert!(
            stderr(&output).contains("--origin-measured") && !stderr(&output).contains("panicked"),
            "{}",
            stderr(&output)
        );
    }
    assert_eq!(std::fs::read(out.join("accuracy.json")).unwrap(), before);
}

#[test]
fn measurements_of_unknown_points_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let plan_path = paper_test_plan(dir.path());
    let measured = dir.path().join("m.csv");
    std::fs::write(&measured, "point_id,x_m,y_m,z_m\n0,0.3,0.3,0\n999,0.3,0.3,0\n").unwrap();
    let output = hotspot(&[
        "accuracy",
        "--plan",
        path_str(&plan_path),
        "--measured",
        path_str(&measured),
        "--out",
        path_str(dir.path()),
    ]);
    common::assert_exit(&output, 2, "point_id 999 is not in the plan");
}

#[test]
fn requirements_reproduce_the_papers_figures() {
    let r = Requirements::derive(RequirementInputs::default());
    assert!((r.xy - 10e-3).abs() < 1e-12);
    assert!((r.z - 5.9e-3).abs() < 0.05e-3, "{}", r.z);
    assert!((r.repeatability_rounded - 5e-3).abs() < 1e-12);
    // Unrounded: e^{-1/2} / σ with σ = 40 mm / 2.3548.
    let sigma = 0.040 / (2.0 * (2.0 * 2f64.ln()).sqrt());
    assert!((r.repeatability - 0.2 * sigma / (-0.5f64).exp()).abs() < 1e-12);
    assert!(r.snr.0 >= 0.9 && r.snr.1 <= 1.3, "{:?}", r.snr);
    assert!((r.flux_jy - 1.8).abs() < 0.1, "{}", r.flux_jy);
    let output = hotspot(&["requirements"]);
    assert!(output.status.success());
    let text = stdout(&output);
    for expected in
        ["HWHM/2 = 10.0 mm", "= 5.9 mm", "= 5.60 mm", "0.04 mm^-1: 5.0 mm", "S = 1.80 Jy", "SNR 0.95 .. 1.20"]
    {
        assert!(text.contains(expected), "missing {expected:?}:\n{text}");
    }
}

#[test]
fn error_field_interpolates_its_samples_and_inverts() {
    let positions: Vec<Point> =
        (0..25).map(|k| Point::new(0.1 + 0.05 * (k % 5) as f64, 0.1 + 0.05 * (k / 5) as f64)).collect();
    let errors: Vec<Point> =
        positions.iter().map(|p| Point::new(1e-3 * p.y, -2e-3 * (p.x - 0.2).powi(2) * 50.0)).collect();
    let field = ErrorField::fit(&ErrorSamples { positions: positions.clone(), errors: errors.clone() }, 0.0).unwrap();
    for (p, e) in positions.iter().zip(&errors) {
        assert!((field.error_at(*p) - e).norm() < 1e-12);
    }
    let target = Point::new(0.23, 0.17);
    let command = field.command_for(target).unwrap();
    assert!((command + field.error_at(command) - target).norm() < 1e-10);
}

#[test]
fn implausible_error_fields_are_refused_naming_the_line_and_nothing_is_planned() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let header = "x_m,y_m,dx_m,dy_m\n";
    let corners = "0.15,0.12,0.001,0\n0.45,0.12,0,0.001\n0.15,0.36,-0.001,0\n0.45,0.36,0,-0.001\n";
    // (the sample added on line 6, what the message must say)
    for (added, needle) in [
        // A metre of error: the pre-distortion diverged and the duration estimate asked
        // for 5.9e14 bytes (an abort, not an error) before.
        ("0.3,0.24,1,0\n", "line 6, column 'dx_m' (3): 1 m lies outside ±0.1 m"),
        // Small, but 4 cm different from a sample 5 cm away: no command undoes that.
        ("0.2,0.12,0.041,0\n", "line 6: the error changes by 0.0400 m over 0.0500 m from line 2's"),
        ("0.15,0.12,0.002,0\n", "line 6: the error changes by 0.0010 m over 0.0000 m from line 2's"),
    ] {
        let field = d.join("error_field.csv");
        std::fs::write(&field, format!("{header}{corners}{added}")).unwrap();
        let out = d.join("plan.csv");
        let output = hotspot(&[
            "plan",
            "snake",
            "--geometry",
            "K1",
            "--nx",
            "5",
            "--ny",
            "5",
            "--span",
            "0.2,0.15",
            "--center",
            "0.3,0.24",
            "--correction",
            path_str(&field),
            "--out",
            path_str(&out),
        ]);
        common::assert_exit(&output, 2, needle);
        assert!(stderr(&output).contains(path_str(&field)), "{}", stderr(&output));
        assert!(!out.exists(), "{added}: nothing planned");
    }
    // The same corners with sub-millimetre errors correct the plan.
    std::fs::write(d.join("error_field.csv"), format!("{header}{corners}")).unwrap();
    let output = hotspot(&[
        "plan",
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "5",
        "--ny",
        "5",
        "--span",
        "0.2,0.15",
        "--center",
        "0.3,0.24",
        "--correction",
        path_str(&d.join("error_field.csv")),
        "--out",
        path_str(&d.join("plan.csv")),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    // A field fitted without those checks (from a run's samples) that is too steep for the
    // fixed-point inversion is refused rather than answered with a wandering command.
    let positions = vec![Point::new(0.2, 0.2), Point::new(0.21, 0.2), Point::new(0.2, 0.21), Point::new(0.21, 0.21)];
    let errors = vec![Point::new(0.0, 0.0), Point::new(0.05, 0.0), Point::new(0.0, 0.05), Point::new(-0.05, 0.05)];
    let steep = ErrorField::fit(&ErrorSamples { positions, errors }, 0.0).unwrap();
    let refused = steep.command_for(Point::new(0.205, 0.205)).unwrap_err().to_string();
    assert!(refused.contains("does not settle"), "{refused}");
}

#[test]
fn correcting_with_the_measured_field_reduces_the_sag_error_threefold() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let pattern = [
        "snake",
        "--geometry",
        "breadboard24",
        "--nx",
        "10",
        "--ny",
        "10",
        "--span",
        "0.3,0.3",
        "--tie",
        "0.3048,0.3048",
        "--tie-every",
        "10",
    ];
    let plan = common::plan_file(d, "plan.csv", &pattern);
    let run = |plan: &Path, out: &str| {
        let output = hotspot(&[
            "run",
            "--geometry",
            "breadboard24",
            "--plan",
            path_str(plan),
            "--sim",
            "--sim-sag",
            "--speedup",
            "1000",
            "--out",
            path_str(&d.join(out)),
        ]);
        assert!(output.status.success(), "{}", stderr(&output));
        d.join(out).join("sim_truth.csv")
    };
    let truth_before = run(&plan, "before");
    let first = hotspot(&[
        "accuracy",
        "--plan",
        path_str(&plan),
        "--measured",
        path_str(&truth_before),
        "--out",
        path_str(&d.join("a1")),
    ]);
    assert!(first.status.success(), "{}", stderr(&first));
    let field = d.join("a1/error_field.csv");
    let mut corrected_args = pattern.to_vec();
    corrected_args.extend_from_slice(&["--correction", path_str(&field)]);
    let corrected = common::plan_file(d, "corrected.csv", &corrected_args);
    assert!(std::fs::read_to_string(&corrected).unwrap().lines().next().unwrap().ends_with("x_target_m,y_target_m"));
    let truth_after = run(&corrected, "after");
    let plan_before = read_plan(&plan).unwrap();
    let plan_after = read_plan(&corrected).unwrap();
    let before = analyse(&plan_before, &read_measured(&truth_before, [0.0; 3]).unwrap(), &truth_before).unwrap();
    let after = analyse(&plan_after, &read_measured(&truth_after, [0.0; 3]).unwrap(), &truth_after).unwrap();
    assert!(before.rmse_xy > 0.3e-3, "the sag model produces a visible error ({} m)", before.rmse_xy);
    assert!(before.rmse_xy >= 3.0 * after.rmse_xy, "before {} m, after {} m", before.rmse_xy, after.rmse_xy);
    let report = hotspot(&[
        "accuracy",
        "--plan",
        path_str(&corrected),
        "--measured",
        path_str(&truth_after),
        "--before-plan",
        path_str(&plan),
        "--before-measured",
        path_str(&truth_before),
        "--out",
        path_str(&d.join("a2")),
    ]);
    assert!(stdout(&report).contains("before -> after: in-plane RMSE"), "{}", stdout(&report));
}
