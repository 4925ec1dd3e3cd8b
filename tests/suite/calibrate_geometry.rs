//! Kinematic calibration (issue 32) on the simulator: a robot whose true eyelets, cable
//! lengths at encoder zero and drum radius differ from the nominal K1 geometry it is
//! commanded with. Measured positions are the simulator's truth plus Gaussian noise drawn
//! here. Checked: the uncorrected error, the cross-validated and the end-to-end error after
//! calibration (re-planned with the calibrated geometry and rig, run again), parameters
//! against the truth the simulator was given (pulls over 8 noise realisations), the
//! thin-plate spline beaten on poses outside the measured ones, and refused inputs.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{assert_exit, hotspot, path_str, stderr};
use hotspot::accuracy::field::{ErrorField, ErrorSamples};
use hotspot::calibration::{calibrate, CalibrationPose, Mechanism, Prior, N_PARAMETERS, PARAMETER_NAMES};
use hotspot::geometry::{Geometry, Point};
use hotspot::plan::io::read_plan;
use hotspot::rig::Rig;
use hotspot::rundir::read_truth;
use rand::rngs::SmallRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The true mechanism: eyelets off by up to ±3 mm, raft attachments by up to 1 mm, cable
/// lengths at encoder zero ±3 mm, drum radius +0.5 %.
const TRUTH: &str = "\
base_geometry = \"K1\"
eyelet_shift_m = { sw = [0.0021, -0.0028], nw = [-0.0013, 0.0025], ne = [0.0029, 0.0008], se = [-0.0024, -0.0017] }
raft_shift_m = { nw = [0.0006, 0.0], se = [0.0, -0.0004] }
cable_offset_m = { sw = 0.0019, nw = -0.0027, ne = 0.0014, se = -0.0009 }
drum_radius_scale = 1.005
";

/// The truth as the calibration's parameters: effective eyelets (eyelet − attachment
/// shift, as the simulator folds them), homed lengths, drum scale − 1.
fn true_parameters() -> [f64; N_PARAMETERS] {
    [
        0.0021,
        -0.0028,
        -0.0013 - 0.0006,
        0.0025,
        0.0029,
        0.0008,
        -0.0024,
        -0.0017 + 0.0004,
        0.0019,
        -0.0027,
        0.0014,
        -0.0009,
        0.005,
    ]
}

const NOISE_M: f64 = 3e-4;

fn run_sim(dir: &Path, name: &str, plan: &Path, geometry: &str, rig: Option<&Path>, truth: &Path) -> PathBuf {
    let run = dir.join(name);
    let mut args = vec!["run", "--geometry", geometry, "--plan", path_str(plan), "--sim", "--sim-start", "1780000000"];
    if let Some(rig) = rig {
        args.extend(["--rig", path_str(rig)]);
    }
    args.extend(["--sim-truth-geometry", path_str(truth), "--out", path_str(&run)]);
    let output = hotspot(&args);
    assert!(output.status.success(), "{}", stderr(&output));
    run
}

/// (point id, true position) of a run and the commanded position of each, in plan order.
fn truth_of(run: &Path, plan: &Path) -> Vec<(u32, Point, Point)> {
    let plan = read_plan(plan).unwrap();
    let truth = read_truth(run).unwrap();
    plan.points
        .iter()
        .map(|p| {
            let t = truth.iter().find(|(id, _)| *id == p.id).expect("every dwell has its truth").1;
            (p.id, p.position, t)
        })
        .collect()
}

/// Writes `measured.csv` (truth + N(0, 0.3 mm) per coordinate).
fn write_measured(path: &Path, truth: &[(u32, Point, Point)], seed: u64) -> Vec<Point> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, NOISE_M).unwrap();
    let mut text = String::from("point_id,x_m,y_m,z_m\n");
    let mut measured = Vec::new();
    for (id, _, t) in truth {
        let m = t + Point::new(noise.sample(&mut rng), noise.sample(&mut rng));
        text.push_str(&format!("{id},{:.8},{:.8},0.0\n", m.x, m.y));
        measured.push(m);
    }
    std::fs::write(path, text).unwrap();
    measured
}

fn rms(errors: impl Iterator<Item = Point>) -> f64 {
    let (sum, n) = errors.fold((0.0, 0usize), |(s, n), e| (s + e.norm_squared(), n + 1));
    (sum / n.max(1) as f64).sqrt()
}

fn poses(mechanism: &Mechanism, truth: &[(u32, Point, Point)], measured: &[Point]) -> Vec<CalibrationPose> {
    truth
        .iter()
        .zip(measured)
        .map(|((id, c, _), m)| CalibrationPose {
            point_id: *id,
            commanded: *c,
            ticks: mechanism.commanded_ticks(*c),
            measured: Some(*m),
        })
        .collect()
}

#[test]
fn calibration_loop_on_the_simulator() {
    let dir = tempfile::tempdir().unwrap();
    let truth_toml = dir.path().join("truth.toml");
    std::fs::write(&truth_toml, TRUTH).unwrap();

    // 1. Plan identifiable poses, run them on the robot with the true mechanism.
    let plan = common::plan_file(dir.path(), "calibration.csv", &["calibration", "--geometry", "K1", "--n", "40"]);
    let run = run_sim(dir.path(), "run", &plan, "K1", None, &truth_toml);
    let truth = truth_of(&run, &plan);
    let uncorrected = rms(truth.iter().map(|(_, c, t)| t - c));
    println!("uncorrected in-plane RMSE over the calibration poses: {:.3} mm", uncorrected * 1e3);
    assert!((0.0025..0.0045).contains(&uncorrected), "uncorrected {uncorrected}");

    // 2. Measure (truth + noise) and calibrate through the binary.
    let measured_csv = dir.path().join("measured.csv");
    write_measured(&measured_csv, &truth, 1);
    let cal = dir.path().join("cal");
    let output = hotspot(&[
        "calibrate-geometry",
        "--plan",
        path_str(&plan),
        "--measured",
        path_str(&measured_csv),
        "--run",
        path_str(&run),
        "--geometry",
        "K1",
        "--out",
        path_str(&cal),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    println!("{}", common::stdout(&output));
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cal.join("calibration.json")).unwrap()).unwrap();
    let cv = &record["cross_validation"];
    let (cv_before, cv_after) = (cv["uncorrected_rmse_m"].as_f64().unwrap(), cv["geometry_rmse_m"].as_f64().unwrap());
    assert!(cv_after <= 0.8e-3, "cross-validated RMSE after calibration {cv_after}");
    assert!(cv_before > 3.0 * cv_after, "{cv_before} vs {cv_after}");
    let sigma = record["sigma_m"].as_f64().unwrap();
    assert!((0.7 * NOISE_M..1.3 * NOISE_M).contains(&sigma), "estimated σ {sigma}");
    assert!(record["condition_number"].as_f64().unwrap() < 1e3);
    // Parameters against the truth: all within 3σ here (the pulls are tested below).
    let nominal = Geometry::preset("K1").unwrap();
    let truth_parameters = true_parameters();
    for (k, p) in record["parameters"].as_array().unwrap().iter().enumerate() {
        assert_eq!(p["name"], PARAMETER_NAMES[k]);
        let change = p["fitted"].as_f64().unwrap() - p["nominal"].as_f64().unwrap();
        let pull = (change - truth_parameters[k]) / p["sigma"].as_f64().unwrap();
        assert!(
            pull.abs() < 3.0,
            "{}: fitted change {change}, truth {}, pull {pull}",
            PARAMETER_NAMES[k],
            truth_parameters[k]
        );
    }

    // 3. Re-plan a full raster with the calibrated geometry and rig and run it again:
    //    the robot now lands where it is told, across the workspace.
    let geometry_csv = cal.join("geometry.csv");
    let rig_toml = cal.join("rig.toml");
    let calibrated = Geometry::from_csv(&geometry_csv).unwrap();
    assert_ne!(calibrated.frame, nominal.frame);
    let rig = Rig::from_toml_file(&rig_toml).unwrap();
    assert!(rig.sim.truth.is_none() && rig.drum.homed_length_m != [0.0; 4]);
    let raster = common::plan_file(
        dir.path(),
        "raster.csv",
        &[
            "raster",
            "--geometry",
            path_str(&geometry_csv),
            "--rig",
            path_str(&rig_toml),
            "--nx",
            "12",
            "--ny",
            "9",
            // K1's largest span is 0.384 x 0.222 m: both geometries must reach every point.
            "--span",
            "0.38,0.22",
        ],
    );
    let after = run_sim(dir.path(), "after", &raster, path_str(&geometry_csv), Some(&rig_toml), &truth_toml);
    let landed = truth_of(&after, &raster);
    let after_rmse = rms(landed.iter().map(|(_, c, t)| t - c));
    let before_run = run_sim(dir.path(), "before", &raster, "K1", None, &truth_toml);
    let before_rmse = rms(truth_of(&before_run, &raster).iter().map(|(_, c, t)| t - c));
    println!(
        "12 x 9 raster over the whole workspace: {:.3} mm RMSE commanded with K1, {:.3} mm with the calibrated geometry",
        before_rmse * 1e3,
        after_rmse * 1e3
    );
    assert!(before_rmse > 0.0025, "{before_rmse}");
    assert!(after_rmse <= 0.8e-3, "after calibration {after_rmse}");

    // 4. Pulls over 8 realisations of the measurement noise, in-process.
    let mechanism = Mechanism::new(&nominal, &Rig::default());
    let mut pulls = Vec::new();
    for seed in 10..18 {
        let measured = write_measured(&dir.path().join("m.csv"), &truth, seed);
        let fit = calibrate(&mechanism, &poses(&mechanism, &truth, &measured), None, &Prior::default()).unwrap();
        let sigmas = fit.sigmas();
        pulls.extend((0..N_PARAMETERS).map(|k| (fit.parameters[k] - truth_parameters[k]) / sigmas[k]));
    }
    let pull_rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
    let within_2 = pulls.iter().filter(|p| p.abs() <= 2.0).count() as f64 / pulls.len() as f64;
    let mean = pulls.iter().sum::<f64>() / pulls.len() as f64;
    println!(
        "pulls over 8 realisations x 13 parameters: rms {pull_rms:.2}, mean {mean:+.2}, within 2σ {:.0} %",
        within_2 * 1e2
    );
    assert!((0.7..1.3).contains(&pull_rms), "pull rms {pull_rms}");
    assert!(within_2 >= 0.88, "only {within_2} of the pulls within 2σ");
}

/// Fitted on a central patch, both corrections predict a full raster: the geometry's
/// physics extrapolates, the spline's affine tail does not.
#[test]
fn geometry_beats_the_spline_outside_the_measured_poses() {
    let dir = tempfile::tempdir().unwrap();
    let truth_toml = dir.path().join("truth.toml");
    std::fs::write(&truth_toml, TRUTH).unwrap();
    let inner = common::plan_file(
        dir.path(),
        "inner.csv",
        &["raster", "--geometry", "K1", "--nx", "7", "--ny", "5", "--span", "0.30,0.20"],
    );
    let outer = common::plan_file(
        dir.path(),
        "outer.csv",
        &["raster", "--geometry", "K1", "--nx", "12", "--ny", "9", "--span", "max"],
    );
    let inner_truth = truth_of(&run_sim(dir.path(), "inner", &inner, "K1", None, &truth_toml), &inner);
    let outer_truth = truth_of(&run_sim(dir.path(), "outer", &outer, "K1", None, &truth_toml), &outer);
    let measured = write_measured(&dir.path().join("m.csv"), &inner_truth, 5);
    let mechanism = Mechanism::new(&Geometry::preset("K1").unwrap(), &Rig::default());
    let fit = calibrate(&mechanism, &poses(&mechanism, &inner_truth, &measured), None, &Prior::default()).unwrap();
    let samples = ErrorSamples {
        positions: inner_truth.iter().map(|(_, c, _)| *c).collect(),
        errors: inner_truth.iter().zip(&measured).map(|((_, c, _), m)| m - c).collect(),
    };
    let field = ErrorField::fit(&samples, 0.0).unwrap();
    let (low, high) = (Point::new(0.15, 0.13), Point::new(0.45, 0.33));
    let outside: Vec<&(u32, Point, Point)> = outer_truth
        .iter()
        .filter(|(_, c, _)| {
            !(c.x >= low.x - 1e-9 && c.x <= high.x + 1e-9 && c.y >= low.y - 1e-9 && c.y <= high.y + 1e-9)
        })
        .collect();
    assert!(outside.len() > 40, "{} outer poses outside the patch", outside.len());
    let geometry =
        rms(outside.iter().map(|(_, c, t)| t - mechanism.landing(&fit.parameters, mechanism.commanded_ticks(*c), *c)));
    let spline = rms(outside.iter().map(|(_, c, t)| t - (c + field.error_at(*c))));
    let uncorrected = rms(outside.iter().map(|(_, c, t)| t - c));
    println!(
        "{} poses outside the measured patch: uncorrected {:.3} mm, geometry {:.3} mm, thin-plate spline {:.3} mm",
        outside.len(),
        uncorrected * 1e3,
        geometry * 1e3,
        spline * 1e3
    );
    assert!(geometry <= 0.8e-3, "{geometry}");
    assert!(geometry < 0.5 * spline, "geometry {geometry} vs spline {spline}");
}

#[test]
fn bad_inputs_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let plan = common::plan_file(
        dir.path(),
        "p.csv",
        &["raster", "--geometry", "K1", "--nx", "4", "--ny", "2", "--span", "0.2,0.1"],
    );
    let measured = dir.path().join("m.csv");
    std::fs::write(&measured, "point_id,x_m,y_m,z_m\n0,0.2,0.15,0\n1,nan,0.1,0\n").unwrap();
    let args = |m: &Path| {
        hotspot(&[
            "calibrate-geometry",
            "--plan",
            path_str(&plan),
            "--measured",
            path_str(m),
            "--geometry",
            "K1",
            "--out",
            path_str(&dir.path().join("out")),
        ])
    };
    assert_exit(&args(&measured), 2, "m.csv");
    std::fs::write(&measured, "point_id,x_m,y_m,z_m\n0,0.2,0.15,0\n1,0.25,0.15,0\n").unwrap();
    assert_exit(&args(&measured), 2, "needs at least 10 poses");
    let truth = dir.path().join("truth.toml");
    std::fs::write(&truth, "drum_radius_scale = 3.0\n").unwrap();
    let output = hotspot(&[
        "run",
        "--geometry",
        "K1",
        "--plan",
        path_str(&plan),
        "--sim",
        "--sim-truth-geometry",
        path_str(&truth),
        "--out",
        path_str(&dir.path().join("r")),
    ]);
    assert_exit(&output, 2, "drum_radius_scale");
    std::fs::write(&truth, "eyelet_shift_mm = { sw = [1, 2] }\n").unwrap();
    let output = hotspot(&[
        "run",
        "--geometry",
        "K1",
        "--plan",
        path_str(&plan),
        "--sim",
        "--sim-truth-geometry",
        path_str(&truth),
        "--out",
        path_str(&dir.path().join("r")),
    ]);
    assert_exit(&output, 2, "truth.toml");
    let output =
        hotspot(&["plan", "calibration", "--geometry", "K1", "--n", "3", "--out", path_str(&dir.path().join("c.csv"))]);
    assert_exit(&output, 2, "10 .. 2000 poses");
}
