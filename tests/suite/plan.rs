//! Planner: the reference mapper's K1 profiles reproduced point for point, three-column
//! profiles loaded with inferred roles and grid indices, refusals with reasons, and the
//! committed plans passing `plan check`.

use crate::common;

use crate::common::{fixture, hotspot, path_str, repo_file, stderr, stdout};
use hotspot::geometry::Point;
use hotspot::plan::io::{read_plan, write_plan};
use hotspot::plan::patterns::{snake, GridSpec, TieEvery};
use hotspot::plan::{Plan, Role};

/// Column x values of the reference's `K1_raster_20x20_0.20mx0.20m.csv` (its first row).
const REF_XS: [f64; 20] = [
    0.19999939999999997,
    0.21052571578947366,
    0.22105203157894732,
    0.23157834736842103,
    0.2421046631578947,
    0.2526309789473684,
    0.2631572947368421,
    0.27368361052631573,
    0.28420992631578945,
    0.2947362421052631,
    0.3052625578947368,
    0.3157888736842105,
    0.3263151894736842,
    0.33684150526315787,
    0.34736782105263153,
    0.35789413684210525,
    0.3684204526315789,
    0.37894676842105257,
    0.3894730842105263,
    0.3999994,
];

/// Row y values of the same file, in visiting order (north first).
const REF_YS: [f64; 20] = [
    0.329997,
    0.31947068421052627,
    0.3089443684210526,
    0.29841805263157895,
    0.28789173684210523,
    0.2773654210526315,
    0.2668391052631579,
    0.2563127894736842,
    0.2457864736842105,
    0.2352601578947368,
    0.22473384210526315,
    0.21420752631578943,
    0.20368121052631577,
    0.19315489473684208,
    0.1826285789473684,
    0.1721022631578947,
    0.161575947368421,
    0.15104963157894735,
    0.14052331578947366,
    0.12999699999999997,
];

/// The reference's tie point as written in `K1_raster_tie_point_20x20_0.20mx0.20m.csv`.
const REF_TIE: (f64, f64) = (0.29999939999999997, 0.22999699999999998);

/// The reference profile: rows north to south, even rows toward +x, odd rows toward −x,
/// optionally the tie point first and after every row.
fn reference_profile(with_tie: bool) -> Vec<(f64, f64)> {
    let mut points = Vec::new();
    if with_tie {
        points.push(REF_TIE);
    }
    for (k, &y) in REF_YS.iter().enumerate() {
        let mut xs = REF_XS.to_vec();
        if k % 2 == 1 {
            xs.reverse();
        }
        points.extend(xs.into_iter().map(|x| (x, y)));
        if with_tie {
            points.push(REF_TIE);
        }
    }
    points
}

/// Plans into a temporary directory and reads the plan back.
fn plan_cli(args: &[&str]) -> (tempfile::TempDir, std::path::PathBuf, Plan) {
    let dir = tempfile::tempdir().unwrap();
    let out = common::plan_file(dir.path(), "plan.csv", args);
    let plan = read_plan(&out).unwrap();
    (dir, out, plan)
}

fn positions(plan: &Plan) -> Vec<(f64, f64)> {
    plan.points.iter().map(|p| (p.position.x, p.position.y)).collect()
}

fn assert_same_positions(actual: &[(f64, f64)], expected: &[(f64, f64)], tolerance: f64) {
    assert_eq!(actual.len(), expected.len());
    for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
        assert!((a.0 - e.0).abs() <= tolerance && (a.1 - e.1).abs() <= tolerance, "point {i}: {a:?} vs {e:?}");
    }
}

fn run_k1_snake(extra: &[&str]) -> Plan {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("k1.csv");
    let geometry = fixture("hotspot/geometry_K1.csv");
    let mut args = vec![
        "plan",
        "snake",
        "--geometry",
        path_str(&geometry),
        "--nx",
        "20",
        "--ny",
        "20",
        "--span",
        "0.2,0.2",
        "--center",
        "0.2999994,0.229997",
        "--sources",
        "1",
        "--out",
        path_str(&out),
    ];
    args.extend_from_slice(extra);
    let output = hotspot(&args);
    assert!(output.status.success(), "{}", stderr(&output));
    read_plan(&out).unwrap()
}

#[test]
fn cli_reproduces_reference_k1_snake() {
    let plan = run_k1_snake(&[]);
    // The CLI centre 0.2999994 is one ulp from the reference's computed centre.
    assert_same_positions(&positions(&plan), &reference_profile(false), 1e-15);
    assert!(plan.points.iter().all(|p| p.sources == 1 && p.role == Role::Grid));
    let first = plan.points[0];
    assert_eq!((first.row, first.col), (19, 0), "snake starts at the north-west corner");
}

#[test]
fn cli_reproduces_reference_k1_snake_with_tie_points() {
    let plan = run_k1_snake(&["--tie", "0.2999994,0.229997", "--tie-every", "row"]);
    assert_eq!(plan.len(), 421);
    assert_same_positions(&positions(&plan), &reference_profile(true), 1e-15);
    let ties: Vec<usize> =
        plan.points.iter().enumerate().filter(|(_, p)| p.role == Role::Tie).map(|(i, _)| i).collect();
    assert_eq!(ties, (0..21).map(|k| k * 21).collect::<Vec<_>>());
}

#[test]
fn library_snake_is_bit_exact_for_the_reference_centre() {
    let spec = GridSpec { center: Point::new(REF_TIE.0, REF_TIE.1), span: Point::new(0.2, 0.2), nx: 20, ny: 20 };
    let plan = snake(&spec, 1, Some((Point::new(REF_TIE.0, REF_TIE.1), TieEvery::Row))).unwrap();
    assert_eq!(positions(&plan), reference_profile(true));
}

#[test]
fn three_column_reference_profile_infers_ties_and_grid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("profile.csv");
    let mut text = String::from("flasher_cmds,pos_cmd_0s,pos_cmd_1s\n");
    for (x, y) in reference_profile(true) {
        text.push_str(&format!("1,{x},{y}\n"));
    }
    std::fs::write(&path, text).unwrap();
    let plan = read_plan(&path).unwrap();
    assert_eq!(plan.count(Role::Tie), 21);
    assert_eq!(plan.count(Role::Grid), 400);
    assert_eq!(plan.grid_shape(), Some((20, 20)));
    assert!(plan.points.iter().enumerate().all(|(i, p)| p.id == i as u32));
    // Second point: the north-west grid corner.
    assert_eq!((plan.points[1].row, plan.points[1].col), (19, 0));
    // Last grid point: south-west corner (row 0 runs toward −x on a 20-row snake).
    assert_eq!((plan.points[419].row, plan.points[419].col), (0, 0));
}

#[test]
fn fixture_profiles_load() {
    let circle = read_plan(&fixture("hotspot/profile_circle_frame.csv")).unwrap();
    assert_eq!(circle.len(), 200);
    assert!(circle.points.iter().all(|p| p.sources == 7 && p.row == -1 && p.col == -1));
    // The circle closes on its first point: that position is visited twice, so both visits are ties.
    assert_eq!(circle.count(Role::Tie), 2);
    assert_eq!((circle.points[0].role, circle.points[199].role), (Role::Tie, Role::Tie));
    let point = read_plan(&fixture("hotspot/profile_point.csv")).unwrap();
    assert_eq!(point.len(), 1);
    assert_eq!(point.points[0].position, Point::new(0.3048, 0.3048));
}

#[test]
fn plan_round_trips_through_csv() {
    let spec = GridSpec { center: Point::new(0.3, 0.23), span: Point::new(0.1, 0.05), nx: 4, ny: 3 };
    let plan = snake(&spec, 5, Some((Point::new(0.3, 0.23), TieEvery::Points(5)))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.csv");
    write_plan(&path, &plan).unwrap();
    assert_eq!(read_plan(&path).unwrap(), plan);
    let header = std::fs::read_to_string(&path).unwrap();
    assert!(header.starts_with("flasher_cmds,pos_cmd_0s,pos_cmd_1s,point_id,role,row,col\n"));
}

#[test]
fn raster_starts_south_west_and_runs_every_row_toward_plus_x() {
    let (_dir, _out, plan) = plan_cli(&["raster", "--geometry", "K2", "--nx", "3", "--ny", "2", "--span", "0.1,0.1"]);
    let cells: Vec<(i32, i32)> = plan.points.iter().map(|p| (p.row, p.col)).collect();
    assert_eq!(cells, vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]);
    assert!(plan.points.iter().all(|p| p.sources == 7), "default sources are 7 off K1");
    // K2 preset: default centre is the mirror centre (325, 325) mm.
    let mean = plan.points.iter().map(|p| p.position).sum::<Point>() / plan.len() as f64;
    assert!((mean - Point::new(0.325, 0.325)).norm() < 1e-12);
    assert!((plan.points[0].position - Point::new(0.275, 0.275)).norm() < 1e-12);
}

#[test]
fn tie_every_point_interleaves_the_papers_test_plan() {
    let (_dir, _out, plan) = plan_cli(&[
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "10",
        "--ny",
        "10",
        "--span",
        "0.3,0.2",
        "--tie",
        "0.3,0.23",
        "--tie-every",
        "1",
    ]);
    assert_eq!(plan.count(Role::Grid), 100);
    assert_eq!(plan.count(Role::Tie), 101);
    assert!(plan.points.iter().enumerate().all(|(i, p)| (p.role == Role::Tie) == (i % 2 == 0)));
}

#[test]
fn pixel_size_gives_the_papers_k1_grid() {
    let (_dir, _out, plan) =
        plan_cli(&["snake", "--geometry", "K1", "--pixel", "0.0164,0.0088", "--nx", "25", "--ny", "25"]);
    assert_eq!(plan.grid_shape(), Some((25, 25)));
    let xs: Vec<f64> = plan.points.iter().map(|p| p.position.x).collect();
    let span = xs.iter().copied().fold(f64::MIN, f64::max) - xs.iter().copied().fold(f64::MAX, f64::min);
    assert!((span - 24.0 * 0.0164).abs() < 1e-12);
}

#[test]
fn unreachable_points_are_refused_with_every_offender_listed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("too_big.csv");
    let args = ["plan", "snake", "--geometry", "K1", "--nx", "3", "--ny", "3", "--span", "0.5,0.1", "--out"];
    let output = hotspot(&[&args[..], &[path_str(&out)]].concat());
    assert_eq!(output.status.code(), Some(2));
    let err = stderr(&output);
    // Columns 0 and 2 (x = 50 and 550 mm) are outside; 3 rows each.
    assert!(err.contains("6 of 9 plan points are not allowed"), "{err}");
    assert!(err.contains("sw raft eyelet") && err.contains("se raft eyelet"), "{err}");
    assert!(!out.exists(), "a refused plan must not be written");
}

#[test]
fn plan_check_reports_offences_in_a_reference_profile() {
    let profile = fixture("hotspot/profile_point.csv");
    let on_breadboard = hotspot(&["plan", "check", "--geometry", "breadboard24", "--plan", path_str(&profile)]);
    assert!(on_breadboard.status.success(), "{}", stderr(&on_breadboard));
    let circle = fixture("hotspot/profile_circle_frame.csv");
    let on_k1 = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&circle)]);
    assert!(on_k1.status.success(), "{}", stderr(&on_k1));
    // On the reference's unit-square test surface the 1 cm square raft is similar to the
    // frame: all four cable lines meet in one point and gravity would rotate the raft.
    let surface = fixture("hotspot/geometry_test_surface.csv");
    let on_surface = hotspot(&["plan", "check", "--geometry", path_str(&surface), "--plan", path_str(&circle)]);
    assert_eq!(on_surface.status.code(), Some(2));
    let report = stdout(&on_surface);
    assert!(report.contains("200 of 200 plan points are not allowed"), "{report}");
    assert!(report.contains("point 100 at (150.0, 199.2) mm: statically infeasible"), "{report}");
    assert!(report.contains("the raft would rotate"), "{report}");
    assert!(stderr(&on_surface).contains("plan points are not allowed"));
    // A hand-written three-column profile with one point too far west for K1.
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("profile.csv");
    std::fs::write(&profile, "flasher_cmds,pos_cmd_0s,pos_cmd_1s\n1,0.3,0.23\n1,0.09,0.23\n1,0.3,0.30\n").unwrap();
    let output = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&profile)]);
    assert_eq!(output.status.code(), Some(2));
    let report = stdout(&output);
    assert!(report.contains("1 of 3 plan points are not allowed"), "{report}");
    assert!(report.contains("point 1 at (90.0, 230.0) mm: sw raft eyelet -2.9 mm inside the frame"), "{report}");
}

#[test]
fn bad_plan_csv_names_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad_plan.csv");
    let check = |contents: &str| {
        std::fs::write(&path, contents).unwrap();
        let output = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&path)]);
        assert_eq!(output.status.code(), Some(2));
        stderr(&output)
    };
    let err = check("flasher_cmds,pos_cmd_0s,pos_cmd_1s\n1,0.3,0.2\n1,0.3,abc\n");
    assert!(err.contains("bad_plan.csv, line 3, column 'pos_cmd_1s' (3): expected a number, found \"abc\""), "{err}");
    let err = check("flasher_cmds,pos_cmd_0s\n1,0.3\n");
    assert!(err.contains("missing column 'pos_cmd_1s'"), "{err}");
    let err = check("flasher_cmds,pos_cmd_0s,pos_cmd_1s\n9,0.3,0.2\n");
    assert!(err.contains("line 2, column 'flasher_cmds' (1): expected an emitter bitmask 0..7, found 9"), "{err}");
    let err = check("");
    assert!(err.contains("bad_plan.csv: empty file"), "{err}");
    let err = check("flasher_cmds,pos_cmd_0s,pos_cmd_1s\n1,0.3\n");
    assert!(err.contains("line 2: expected 3 fields like the header, found 2"), "{err}");
}

#[test]
fn duration_estimate_of_a_25x25_snake_is_near_the_papers_42_minutes() {
    let (_dir, out, _plan) =
        plan_cli(&["snake", "--geometry", "K1", "--pixel", "0.0164,0.0088", "--nx", "25", "--ny", "25"]);
    let check = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&out)]);
    let text = stdout(&check);
    let minutes: f64 = text
        .split("estimated duration: ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no estimate in {text}"));
    assert!((30.0..55.0).contains(&minutes), "estimate {minutes} min vs the paper's 42 min");
    assert!(text.contains("paper field figure: 42 min"), "{text}");
}

#[test]
fn committed_plans_pass_plan_check() {
    let mut checked = 0;
    for entry in std::fs::read_dir(repo_file("plans")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "csv") {
            continue;
        }
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let geometry = name.split('_').next().unwrap().to_string();
        let output = hotspot(&["plan", "check", "--geometry", &geometry, "--plan", path_str(&path)]);
        assert!(output.status.success(), "{name}: {}{}", stdout(&output), stderr(&output));
        let plan = read_plan(&path).unwrap();
        assert_eq!(plan.grid_shape(), Some((25, 25)), "{name}");
        checked += 1;
    }
    assert!(checked >= 14, "expected plans for 7 geometries with and without tie points, found {checked}");
}

#[test]
fn a_grid_far_beyond_the_workspace_is_refused_in_a_screenful_with_the_way_out() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("big.csv");
    let args = ["plan", "snake", "--geometry", "K1", "--nx", "25", "--ny", "25", "--span", "0.6,0.4"];
    let output = hotspot(&[&args[..], &["--out", path_str(&out)]].concat());
    let text = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(text.contains("377 of 625 plan points are not allowed") && text.contains("and 369 more"), "{text}");
    assert!(text.contains("--span max") && text.lines().count() < 15, "{text}");
    assert!(!out.exists());
}

/// The plan as a reference three-column profile (positions to the last bit), read back.
fn as_three_column(plan: &Plan) -> Plan {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("profile.csv");
    let mut text = String::from("flasher_cmds,pos_cmd_0s,pos_cmd_1s\n");
    for p in &plan.points {
        text.push_str(&format!("{},{},{}\n", p.sources, p.position.x, p.position.y));
    }
    std::fs::write(&path, text).unwrap();
    read_plan(&path).unwrap()
}

/// (role, row, col) of every point in visiting order.
fn cells(plan: &Plan) -> Vec<(Role, i32, i32)> {
    plan.points.iter().map(|p| (p.role, p.row, p.col)).collect()
}

/// The same raster with x and y swapped: rows along y (row and col swap with them).
fn transposed(plan: &Plan) -> Plan {
    let mut plan = plan.clone();
    for p in &mut plan.points {
        p.position = Point::new(p.position.y, p.position.x);
        std::mem::swap(&mut p.row, &mut p.col);
    }
    plan
}

/// The same raster visited backwards (ids renumbered in the new order).
fn reversed(plan: &Plan) -> Plan {
    let mut plan = plan.clone();
    plan.points.reverse();
    for (i, p) in plan.points.iter_mut().enumerate() {
        p.id = i as u32;
    }
    plan
}

#[test]
fn three_column_profiles_get_the_planners_roles_and_cells_whatever_the_raster() {
    let spec = GridSpec { center: Point::new(0.3, 0.23), span: Point::new(0.08, 0.06), nx: 5, ny: 4 };
    let (xs, ys) = (spec.xs(), spec.ys());
    let ties = [
        ("no tie", None),
        ("tie off the grid after every row", Some((Point::new(0.3, 0.23), TieEvery::Row))),
        ("tie on an inner grid point after every row", Some((Point::new(xs[2], ys[1]), TieEvery::Row))),
        ("tie on the north-west corner after every row", Some((Point::new(xs[0], ys[3]), TieEvery::Row))),
        ("tie on an east edge point after every row", Some((Point::new(xs[4], ys[2]), TieEvery::Row))),
        ("tie off the grid after every 3 points", Some((Point::new(0.3, 0.23), TieEvery::Points(3)))),
        ("tie on an inner grid point after every point", Some((Point::new(xs[1], ys[2]), TieEvery::Points(1)))),
    ];
    let mut checked = 0;
    for (pattern, make) in [("snake", snake as fn(_, _, _) -> _), ("raster", hotspot::plan::patterns::raster)] {
        for (tie_name, tie) in ties {
            let planned = make(&spec, 1, tie).unwrap();
            for (order, truth) in [
                ("as planned", planned.clone()),
                ("rows along y", transposed(&planned)),
                ("backwards", reversed(&planned)),
                ("rows along y, backwards", reversed(&transposed(&planned))),
            ] {
                let read = as_three_column(&truth);
                assert_eq!(cells(&read), cells(&truth), "{pattern}, {tie_name}, {order}");
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 2 * 7 * 4);
}

#[test]
fn demo_raster_with_its_tie_on_the_centre_grid_point_reads_back_as_planned() {
    // `demo`'s raster: 25 × 25 as large as K1 allows, the tie at the centre, which is the
    // middle grid point of an odd grid: read as a profile it must keep that grid point.
    let (_dir, _out, plain) = plan_cli(&["snake", "--geometry", "K1", "--nx", "25", "--ny", "25", "--span", "max"]);
    let centre = plain.points.iter().find(|p| (p.row, p.col) == (12, 12)).unwrap().position;
    let tie = format!("{},{}", centre.x, centre.y);
    let (_dir, _out, planned) = plan_cli(&[
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "25",
        "--ny",
        "25",
        "--span",
        "max",
        "--tie",
        &tie,
        "--tie-every",
        "row",
    ]);
    assert_eq!((planned.count(Role::Grid), planned.count(Role::Tie)), (625, 26));
    let read = as_three_column(&planned);
    assert_eq!(cells(&read), cells(&planned));
    assert_eq!(read.grid_shape(), Some((25, 25)));
    let read_plain = as_three_column(&plain);
    assert_eq!(cells(&read_plain), cells(&plain));
}
