//! Kinematics: hand-worked lengths, the paper's 0.14 mm spool excess, synchronised
//! arrival, segmentation, FK(IK(x)) = x, and agreement with an independent Python
//! implementation of the paper's equations over whole plans.

use crate::common;

use std::f64::consts::PI;

use crate::common::{fixture, hotspot, path_str, repo_file, stderr};
use hotspot::geometry::{Geometry, Point};
use hotspot::kinematics::{segment_endpoints, synchronised_move, Kinematics};
use hotspot::rig::Rig;
use proptest::prelude::*;

fn unit_square() -> Kinematics {
    let geometry = Geometry::from_csv(&fixture("hotspot/geometry_test_surface.csv")).unwrap();
    Kinematics::new(&geometry, &Rig::default())
}

fn k1() -> Kinematics {
    Kinematics::new(&Geometry::preset("K1").unwrap(), &Rig::default())
}

#[test]
fn hand_worked_lengths_on_the_unit_square() {
    let kin = unit_square();
    // Centre: each raft eyelet is 0.495 m from its frame corner along both axes.
    let at_center = kin.cable_lengths(Point::new(0.5, 0.5));
    for length in at_center {
        assert!((length - 0.495 * 2f64.sqrt()).abs() < 1e-15);
    }
    // (0.25, 0.75): sw eyelet (0.245, 0.745), nw (0.245, 0.755) to (0, 1), ne (0.255, 0.755)
    // to (1, 1), se (0.255, 0.745) to (1, 0).
    let l = kin.cable_lengths(Point::new(0.25, 0.75));
    let expected = [
        (0.245f64 * 0.245 + 0.745 * 0.745).sqrt(),
        (0.245f64 * 0.245 + 0.245 * 0.245).sqrt(),
        (0.745f64 * 0.745 + 0.245 * 0.245).sqrt(),
        (0.745f64 * 0.745 + 0.745 * 0.745).sqrt(),
    ];
    for (a, e) in l.iter().zip(expected) {
        assert!((a - e).abs() < 1e-15, "{a} vs {e}");
    }
}

#[test]
fn drum_turn_and_tick_conversion() {
    let kin = k1().with_spool_correction(false);
    let per_rev = (1.5e-3f64 * 1.5e-3 + (PI * 30.14e-3) * (PI * 30.14e-3)).sqrt();
    assert!((kin.cable_per_rev() - per_rev).abs() < 1e-15);
    // One turn of cable is exactly one revolution = 40000 ticks without the correction.
    assert!((kin.ticks_for_theta(kin.theta_for_length(per_rev)) - 40000.0).abs() < 1e-9);
}

#[test]
fn spool_excess_is_the_papers_0_14_mm() {
    // Paper Sec. 4.1.2: s ≈ 0.5 m, Δθ = 16π (8 turns), p = 1.5 mm → ≈ 0.14 mm.
    let excess = k1().spool_excess(16.0 * PI);
    let expected = (0.494f64 * 0.494 + 0.012 * 0.012).sqrt() - 0.494;
    assert!((excess - expected).abs() < 1e-15);
    assert!((0.14e-3..0.15e-3).contains(&excess), "excess {excess} m");
}

#[test]
fn spool_correction_reduces_the_commanded_angle_by_the_excess() {
    let on = k1();
    let off = k1().with_spool_correction(false);
    let length = 0.4;
    let theta = off.theta_for_length(length);
    let delta = theta - on.theta_for_length(length);
    assert!((delta - 2.0 * PI * on.spool_excess(theta) / on.cable_per_rev()).abs() < 1e-15);
    assert!(delta > 0.0);
    // And length_for_theta inverts it.
    assert!((on.length_for_theta(on.theta_for_length(length)) - length).abs() < 1e-13);
}

#[test]
fn synchronised_axes_arrive_together() {
    let from = [1000.0, -2000.0, 500.0, 0.0];
    let to = [6000.0, -1000.0, 400.0, 0.0];
    let sync = synchronised_move(from, to, 25000.0);
    assert!((sync.duration_s - 5000.0 / 25000.0).abs() < 1e-15);
    for j in 0..4 {
        let travelled = sync.speeds_ticks_per_s[j] * sync.duration_s;
        assert!((travelled - (to[j] - from[j]).abs()).abs() < 1e-9, "axis {j}");
    }
    assert_eq!(sync.speeds_ticks_per_s[0], 25000.0, "the longest move runs at the max speed");
    assert_eq!(sync.speeds_ticks_per_s[3], 0.0);
}

#[test]
fn moves_are_cut_into_segments_of_at_most_5_mm() {
    let from = Point::new(0.1, 0.2);
    let ends = segment_endpoints(from, Point::new(0.112, 0.2), 0.005);
    assert_eq!(ends.len(), 3);
    for (k, end) in ends.iter().enumerate() {
        assert!((end - Point::new(0.1 + 0.004 * (k + 1) as f64, 0.2)).norm() < 1e-15);
    }
    // Exactly two segments' length: two segments, the last exactly the target.
    let target = Point::new(0.1 + 0.006, 0.2 + 0.008);
    let ends = segment_endpoints(from, target, 0.005);
    assert_eq!(ends.len(), 2);
    assert_eq!(*ends.last().unwrap(), target);
    assert!(segment_endpoints(from, from, 0.005).is_empty());
}

#[test]
fn forward_kinematics_reports_inconsistent_lengths() {
    let kin = k1();
    let mut lengths = kin.cable_lengths(Point::new(0.31, 0.22));
    let consistent = kin.forward(lengths);
    assert!(consistent.residual_rms_m < 1e-12);
    lengths[2] += 0.002; // a slack NE cable
    let slack = kin.forward(lengths);
    assert!(slack.residual_rms_m > 1e-4, "residual {}", slack.residual_rms_m);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    #[test]
    fn forward_inverts_inverse_over_the_k1_workspace(x in 0.10f64..0.51, y in 0.115f64..0.345, correct in any::<bool>()) {
        let kin = k1().with_spool_correction(correct);
        let target = Point::new(x, y);
        let solution = kin.forward(kin.cable_lengths(target));
        prop_assert!((solution.center - target).norm() < 1e-6);
        // Through encoder ticks too (unrounded): lengths from ticks, then FK.
        let pose = kin.inverse(target);
        let from_ticks = kin.forward(kin.lengths_for_ticks(pose.ticks_exact()));
        prop_assert!((from_ticks.center - target).norm() < 1e-6);
        for axis in pose.axes {
            prop_assert!(axis.rounding_error_ticks().abs() <= 0.5);
        }
    }
}

/// Runs `hotspot kinematics` and the independent Python implementation on the same plan.
/// Compares our kinematics table with the independent one; false (skipped, said so) where
/// python3 is missing.
fn compare_with_independent_implementation(test: &str, geometry_name: &str, plan: &str, correction: bool) -> bool {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("k.csv");
    let geometry = fixture(&format!("hotspot/geometry_{geometry_name}.csv"));
    let plan = repo_file(plan);
    let mut args =
        vec!["kinematics", "--geometry", path_str(&geometry), "--plan", path_str(&plan), "--out", path_str(&out)];
    if !correction {
        args.push("--no-spool-correction");
    }
    let output = hotspot(&args);
    assert!(output.status.success(), "{}", stderr(&output));
    let Some(mut python) = common::python3(test) else {
        return false;
    };
    python.arg(repo_file("tests/independent/kinematics_reference.py")).arg(&geometry).arg(&plan);
    if !correction {
        python.arg("--no-spool-correction");
    }
    let reference = python.output().expect("run python3");
    assert!(reference.status.success(), "{}", String::from_utf8_lossy(&reference.stderr));
    let reference = String::from_utf8(reference.stdout).unwrap();
    let ours = std::fs::read_to_string(&out).unwrap();
    let mut compared = 0;
    for (ours, theirs) in ours.lines().skip(1).zip(reference.lines().skip(1)) {
        let o: Vec<&str> = ours.split(',').collect();
        let t: Vec<f64> = theirs.split(',').skip(1).map(|v| v.parse().unwrap()).collect();
        for axis in 0..4 {
            let theta: f64 = o[7 + axis].parse().unwrap();
            let ticks: f64 = o[11 + axis].parse().unwrap();
            let unrounded = theta / (2.0 * PI) * 40000.0;
            assert!((unrounded - t[axis]).abs() < 1e-6, "point {} axis {axis}: {unrounded} vs {}", o[0], t[axis]);
            assert!((ticks - t[axis]).abs() <= 0.5, "point {} axis {axis}: {ticks} vs {}", o[0], t[axis]);
        }
        compared += 1;
    }
    assert_eq!(compared, ours.lines().count() - 1);
    assert!(compared >= 625);
    true
}

#[test]
fn agrees_with_independent_implementation_with_spool_correction() {
    let test = "agrees_with_independent_implementation_with_spool_correction";
    if compare_with_independent_implementation(test, "K1", "plans/K1_snake_25x25_tie.csv", true) {
        compare_with_independent_implementation(test, "K2", "plans/K2_snake_25x25.csv", true);
    }
}

#[test]
fn agrees_with_independent_implementation_without_spool_correction() {
    let test = "agrees_with_independent_implementation_without_spool_correction";
    if compare_with_independent_implementation(test, "K1", "plans/K1_snake_25x25_tie.csv", false) {
        compare_with_independent_implementation(test, "24in_breadboard", "plans/breadboard24_snake_25x25.csv", false);
    }
}

#[test]
fn kinematics_table_has_the_contract_columns_and_move_times() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("k.csv");
    let plan = repo_file("plans/K1_snake_25x25.csv");
    let output = hotspot(&["kinematics", "--geometry", "K1", "--plan", path_str(&plan), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "point_id,x_m,y_m,l_sw,l_nw,l_ne,l_se,theta_sw,theta_nw,theta_ne,theta_se,ticks_sw,ticks_nw,ticks_ne,ticks_se,t_move_s"
    );
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows[0][15], 0.0);
    // Along a row the step is one pixel; its move time equals the synchronised time of
    // the segments (each a fraction of a second at 25000 ticks/s).
    assert!(rows[1..].iter().all(|r| r[15] > 0.0 && r[15] < 1.0));
}
