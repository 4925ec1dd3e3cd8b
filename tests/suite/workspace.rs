//! Workspace and statics: equilibrium of the reported tensions, symmetry, limits, the
//! reachable region's edges, and the `workspace` command's outputs.

use crate::common;

use crate::common::{hotspot, path_str, stderr, stdout};
use hotspot::geometry::{Corner, Geometry, Point};
use hotspot::rig::Rig;
use hotspot::workspace::{check_pose, static_tensions, structure_matrix, Violation, STANDARD_GRAVITY};
use nalgebra::{Vector3, Vector4};

#[test]
fn reported_tensions_hold_the_payload() {
    let geometry = Geometry::preset("K1").unwrap();
    let rig = Rig::default();
    for &(x, y) in &[(0.3, 0.23), (0.15, 0.15), (0.45, 0.32), (0.2, 0.3)] {
        let center = Point::new(x, y);
        let t = static_tensions(&geometry, &rig.statics, center).tensions_n.expect("feasible");
        let a = structure_matrix(&geometry, center);
        let weight = 0.040 * STANDARD_GRAVITY;
        let residual = a * Vector4::from(t) + Vector3::new(0.0, -weight, 0.0);
        assert!(residual.norm() < 1e-9, "equilibrium residual {residual} at ({x}, {y})");
        assert!(t.iter().all(|&v| (0.1 - 1e-9..=20.0).contains(&v)), "{t:?}");
        // Least-norm: the slackest cable sits at the minimum tension.
        assert!((t.iter().copied().fold(f64::MAX, f64::min) - 0.1).abs() < 1e-9, "{t:?}");
    }
}

#[test]
fn symmetric_pose_gives_symmetric_tensions_and_upper_cables_carry_the_weight() {
    let geometry = Geometry::preset("K1").unwrap();
    let center = geometry.frame_center();
    let t = static_tensions(&geometry, &Rig::default().statics, center).tensions_n.unwrap();
    let [sw, nw, ne, se] = t;
    assert!((nw - ne).abs() < 1e-9 && (sw - se).abs() < 1e-9, "{t:?}");
    assert!(nw > sw);
    // Vertical balance by hand: the north cables' vertical components minus the south
    // ones' equal the weight.
    let up = |corner: Corner| {
        let d = geometry.frame_eyelet(corner) - geometry.raft_eyelet(corner, center);
        d.y / d.norm()
    };
    let lift = nw * up(Corner::Nw) + ne * up(Corner::Ne) + sw * up(Corner::Sw) + se * up(Corner::Se);
    assert!((lift - 0.040 * STANDARD_GRAVITY).abs() < 1e-12);
}

#[test]
fn heavier_payload_near_the_north_edge_exceeds_the_tension_limit() {
    let geometry = Geometry::preset("K1").unwrap();
    let mut rig = Rig::default();
    // 7 mm below the north eyelets the north cables rise at ~1/30: each carries ~15x the
    // weight. 40 g needs ~6 N per cable; 200 g would need ~30 N > 20 N.
    let near_north = Point::new(0.3, 0.345);
    let light = static_tensions(&geometry, &rig.statics, near_north).tensions_n.unwrap();
    assert!(light[1] > 3.0 && light[1] < 10.0, "{light:?}");
    rig.statics.payload_kg = 0.2;
    let result = static_tensions(&geometry, &rig.statics, near_north);
    assert!(!result.feasible());
    assert!(result.reason.unwrap().contains("no tensions within"));
}

#[test]
fn reachability_edges_follow_raft_size_and_margin() {
    let geometry = Geometry::preset("K1").unwrap();
    let rig = Rig::default();
    // West limit: raft half-width 34.75 mm + margin 5 mm inside the sw/nw eyelets at x = 58.19 mm.
    let west = 0.05819 + 0.0695 / 2.0 + 0.005;
    assert!(check_pose(&geometry, &rig, Point::new(west + 1e-6, 0.23)).reachable());
    let outside = check_pose(&geometry, &rig, Point::new(west - 1e-4, 0.23));
    assert!(!outside.reachable());
    let corners: Vec<Corner> = outside
        .geometric
        .iter()
        .filter_map(|v| match v {
            Violation::EyeletOutside { corner, .. } => Some(*corner),
            _ => None,
        })
        .collect();
    assert_eq!(corners, vec![Corner::Sw, Corner::Nw]);
}

#[test]
fn workspace_command_writes_csv_and_png() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ws");
    let output = hotspot(&["workspace", "--geometry", "K1", "--step", "0.005", "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(stdout(&output).contains("reachable and wrench-feasible"));
    let csv = std::fs::read_to_string(out.join("workspace.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "x_m,y_m,reachable,wrench_feasible,reason,t_sw_n,t_nw_n,t_ne_n,t_se_n");
    let rows: Vec<&str> = lines.collect();
    assert!(rows.iter().any(|r| r.contains(",1,1,")) && rows.iter().any(|r| r.contains(",0,")));
    let png = std::fs::read(out.join("workspace.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    assert_eq!(width, 900);
}

#[test]
fn rig_reference_file_equals_the_defaults() {
    let path = common::repo_file("data/rig/reference.toml");
    assert_eq!(Rig::from_toml_file(&path).unwrap(), Rig::default());
}

#[test]
fn rig_typos_are_rejected_with_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, "[drum]\npitch_m = 1.5e-3\nminor_diameter = 0.03\n").unwrap();
    let output = hotspot(&["workspace", "--geometry", "K1", "--rig", path_str(&path), "--out", path_str(dir.path())]);
    assert_eq!(output.status.code(), Some(2));
    let err = stderr(&output);
    assert!(err.contains("rig.toml, line 3") && err.contains("minor_diameter"), "{err}");
}
