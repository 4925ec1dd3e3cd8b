//! Geometry: every field fixture loads, presets carry the paper's envelopes, and bad
//! CSV input is reported with file, line and column (exit code 2).

use crate::common::{fixture, hotspot, path_str, stderr};
use hotspot::geometry::{Corner, Geometry, Point};

const FIXTURE_GEOMETRIES: [&str; 8] = [
    "geometry_24in_breadboard.csv",
    "geometry_25in_breadboard.csv",
    "geometry_F1.csv",
    "geometry_K1.csv",
    "geometry_K2.csv",
    "geometry_K3.csv",
    "geometry_P1.csv",
    "geometry_test_surface.csv",
];

#[test]
fn every_fixture_geometry_loads() {
    for name in FIXTURE_GEOMETRIES {
        let geometry =
            Geometry::from_csv(&fixture(&format!("hotspot/{name}"))).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(geometry.raft_width > 0.0 && geometry.raft_height > 0.0, "{name}");
    }
}

#[test]
fn test_surface_without_final_newline_and_leading_dot() {
    // The file ends without a newline and writes `.01`.
    let g = Geometry::from_csv(&fixture("hotspot/geometry_test_surface.csv")).unwrap();
    assert_eq!(g.frame_eyelet(Corner::Sw), Point::new(0.0, 0.0));
    assert_eq!(g.frame_eyelet(Corner::Nw), Point::new(0.0, 1.0));
    assert_eq!(g.frame_eyelet(Corner::Ne), Point::new(1.0, 1.0));
    assert_eq!(g.frame_eyelet(Corner::Se), Point::new(1.0, 0.0));
    assert_eq!((g.raft_width, g.raft_height), (0.01, 0.01));
}

#[test]
fn k1_fixture_values_and_preset_agree() {
    let file = Geometry::from_csv(&fixture("hotspot/geometry_K1.csv")).unwrap();
    let preset = Geometry::preset("K1").unwrap();
    assert_eq!(file.frame, preset.frame);
    assert_eq!(file.frame_eyelet(Corner::Ne), Point::new(0.5526, 0.38211399999999995));
    assert_eq!((preset.raft_width, preset.raft_height), (0.0695, 0.0602));
}

#[test]
fn presets_carry_paper_table_1_envelopes() {
    let expected =
        [("K1", 0.600, 0.460), ("K2", 0.650, 0.650), ("K3", 0.750, 0.550), ("F1", 0.800, 0.460), ("P1", 0.600, 0.500)];
    for (name, w, h) in expected {
        let mirror = Geometry::preset(name).unwrap().mirror.unwrap();
        assert_eq!((mirror.width_m, mirror.height_m), (w, h), "{name}");
    }
    for name in ["breadboard24", "breadboard25"] {
        assert!(Geometry::preset(name).is_some(), "{name}");
    }
    assert_eq!(Geometry::preset("K1").unwrap().default_sources(), 1);
    assert_eq!(Geometry::preset("K2").unwrap().default_sources(), 7);
    // Frame heights of the presets are the mirror heights' frames in the fixtures.
    for (name, fixture_name) in [("K2", "K2"), ("P1", "P1"), ("breadboard24", "24in_breadboard")] {
        let file = Geometry::from_csv(&fixture(&format!("hotspot/geometry_{fixture_name}.csv"))).unwrap();
        assert_eq!(file.frame, Geometry::preset(name).unwrap().frame, "{name}");
    }
}

fn workspace_with_geometry(contents: &str) -> (std::process::Output, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad_geometry.csv");
    std::fs::write(&path, contents).unwrap();
    let out = dir.path().join("ws");
    let output = hotspot(&["workspace", "--geometry", path_str(&path), "--out", path_str(&out)]);
    (output, dir)
}

#[test]
fn text_in_a_number_names_file_line_and_column() {
    let (output, _dir) =
        workspace_with_geometry("sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w,h\n0,0,0,1,1,zero,1,1,.01,.01\n");
    assert_eq!(output.status.code(), Some(2));
    let err = stderr(&output);
    assert!(err.contains("bad_geometry.csv") && err.contains("line 2") && err.contains("'se_1' (6)"), "{err}");
    assert!(err.contains("expected a number") && err.contains("\"zero\""), "{err}");
}

#[test]
fn missing_column_is_named() {
    let (output, _dir) = workspace_with_geometry("sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w\n0,0,0,1,1,0,1,1,.01\n");
    assert_eq!(output.status.code(), Some(2));
    let err = stderr(&output);
    assert!(err.contains("bad_geometry.csv") && err.contains("missing column 'h'"), "{err}");
}

#[test]
fn empty_file_is_rejected() {
    let (output, _dir) = workspace_with_geometry("");
    assert_eq!(output.status.code(), Some(2));
    assert!(stderr(&output).contains("empty file"), "{}", stderr(&output));
}

#[test]
fn non_convex_frame_is_rejected() {
    // nw and ne swapped: the quadrilateral crosses itself.
    let (output, _dir) =
        workspace_with_geometry("sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w,h\n0,0,1,1,1,0,0,1,.01,.01\n");
    assert_eq!(output.status.code(), Some(2));
    assert!(stderr(&output).contains("convex"), "{}", stderr(&output));
}

#[test]
fn unknown_geometry_name_lists_presets() {
    let output = hotspot(&["workspace", "--geometry", "K9", "--out", "/tmp/never"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(stderr(&output).contains("presets: K1, K2"), "{}", stderr(&output));
}
