//! Marker and corner detection: everything on OpenCV's own board image is found, hotspot finds
//! as much as OpenCV in rendered photographs and places it as well, and `photo detect` lists
//! it.

use super::*;

#[test]
fn every_marker_and_corner_of_opencvs_own_board_image_is_found() {
    // OpenCV's drawing of the board (no blur, no perspective), with a white frame around it.
    let reference = grey(&common::fixture("opencv/charuco_15x20_12mm_8.82mm_750x1000.png"));
    let (w, h) = (reference.width() as usize + 80, reference.height() as usize + 80);
    let mut pixels = vec![255u8; w * h];
    for (x, y, p) in reference.enumerate_pixels() {
        pixels[(y as usize + 40) * w + x as usize + 40] = p[0];
    }
    let image = Raster { width: w, height: h, pixels };
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let board = BoardGeometry::new(&BoardSpec::default());
    let view = observe_board(&image, &book, &board);
    assert_eq!(view.markers.len(), 150, "markers");
    let ids: Vec<u32> = view.markers.iter().map(|m| m.id).collect();
    assert_eq!(ids, (0..150).collect::<Vec<u32>>());
    assert_eq!(view.corners.ids.len(), 266, "corners");
    // 50 px squares: corner (i, j) sits at 40 + 50·(i, j) − ½ px (pixel centres at integers).
    let worst = view
        .corners
        .ids
        .iter()
        .zip(&view.corners.image)
        .map(|(&id, q)| {
            let (i, j) = ((id % 14 + 1) as f64, (id / 14 + 1) as f64);
            (q - Vector2::new(40.0 + 50.0 * i - 0.5, 40.0 + 50.0 * j - 0.5)).norm()
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "worst corner {worst:.3} px off");
}

/// One row of OpenCV's side of the comparison (tests/fixtures/opencv/comparison.csv).
struct OpencvRow {
    image: String,
    board_markers: usize,
    targets: usize,
    corners: usize,
    corner_rms_fixed_px: f64,
    target_corner_rms_fixed_px: f64,
    position_errors_mm: [f64; 2],
}

fn opencv_comparison() -> Vec<OpencvRow> {
    let text = std::fs::read_to_string(common::fixture("opencv/comparison.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let f = |name: &str| c[col(name)].parse::<f64>().unwrap();
            OpencvRow {
                image: c[col("image")].to_string(),
                board_markers: c[col("board_markers")].parse().unwrap(),
                targets: c[col("targets")].parse().unwrap(),
                corners: c[col("corners")].parse().unwrap(),
                corner_rms_fixed_px: f("corner_rms_fixed_px"),
                target_corner_rms_fixed_px: f("target_corner_rms_fixed_px"),
                position_errors_mm: [f("origin_error_mm"), f("raft_error_mm")],
            }
        })
        .collect()
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

#[test]
fn hotspot_finds_as_much_as_opencv_and_places_it_as_well() {
    use hotspot::photo::pose::{planar_pose, square_corners};
    use rayon::prelude::*;
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let board = BoardGeometry::new(&BoardSpec::default());
    let camera = camera_of(&lens);
    let opencv = opencv_comparison();
    assert_eq!(opencv.len(), scene::COMPARISON_VIEWS);
    // Per photograph: markers on the board, targets, corners, corner errors (px), target
    // corner errors (px), in-plane target position errors (mm).
    type Side = (usize, usize, usize, Vec<f64>, Vec<f64>, Vec<f64>);
    let ours: Vec<Side> = (0..scene::COMPARISON_VIEWS)
        .into_par_iter()
        .map(|k| {
            let view = scene::comparison_view(k, &lens, &bits);
            let image = raster_of(&view.image);
            let seen = observe_board(&image, &book, &board);
            let truth: std::collections::HashMap<usize, Vector2<f64>> = view.corners.iter().copied().collect();
            let corner_errors: Vec<f64> = seen
                .corners
                .ids
                .iter()
                .zip(&seen.corners.image)
                .filter_map(|(id, q)| truth.get(id).map(|t| (q - t).norm()))
                .collect();
            let object: Vec<Vector3<f64>> = seen.corners.ids.iter().map(|&id| board.corners[id]).collect();
            let board_pose = planar_pose(&camera, &object, &seen.corners.image, false).unwrap().pose;
            let (mut target_corner_errors, mut position_errors) = (vec![], vec![]);
            for (id, centre) in &view.targets {
                let Some(marker) = seen.markers.iter().find(|m| m.id == *id) else { continue };
                let quad = view.target_corners.iter().find(|(t, _)| t == id).unwrap().1;
                let corners = hotspot::photo::refine::refine_with_camera(&image, &marker.corners, &camera);
                target_corner_errors.extend(corners.iter().zip(&quad).map(|(a, b)| (a - b).norm()));
                let fit = planar_pose(&camera, &square_corners(24.93), &corners, true).unwrap();
                let in_board = board_pose.rotation.inverse() * (fit.pose.translation - board_pose.translation);
                position_errors.push((in_board - centre).xy().norm());
            }
            let board_markers = seen.markers.iter().filter(|m| m.id < 150).count();
            let targets = seen.markers.iter().filter(|m| m.id >= 998).count();
            (board_markers, targets, seen.corners.ids.len(), corner_errors, target_corner_errors, position_errors)
        })
        .collect();
    let mut table = String::from("image           markers (hs/cv)  targets  corners (hs/cv)  corner RMS px (hs/cv)  target-corner RMS px  position error mm (hs/cv)\n");
    for (row, (markers, targets, corners, ce, te, pe)) in opencv.iter().zip(&ours) {
        table.push_str(&format!(
            "{:<15} {markers:>4} / {:<4}      {targets} / {}   {corners:>4} / {:<4}      {:.3} / {:.3}          {:.3} / {:.3}          {} / {:.3} {:.3}\n",
            row.image,
            row.board_markers,
            row.targets,
            row.corners,
            rms(ce),
            row.corner_rms_fixed_px,
            rms(te),
            row.target_corner_rms_fixed_px,
            pe.iter().map(|e| format!("{e:.3}")).collect::<Vec<_>>().join(" "),
            row.position_errors_mm[0],
            row.position_errors_mm[1],
        ));
    }
    eprintln!("{table}");
    for (row, (markers, targets, corners, ..)) in opencv.iter().zip(&ours) {
        assert!(*markers >= row.board_markers, "{}: {markers} markers, OpenCV {}", row.image, row.board_markers);
        assert!(*targets >= row.targets, "{}: {targets} targets, OpenCV {}", row.image, row.targets);
        assert!(*corners >= row.corners, "{}: {corners} corners, OpenCV {}", row.image, row.corners);
    }
    // Errors over the whole set (a single photograph's few numbers are mostly noise).
    let pooled =
        |pick: &dyn Fn(&Side) -> &Vec<f64>| rms(&ours.iter().flat_map(|s| pick(s).iter().copied()).collect::<Vec<_>>());
    let theirs = |pick: &dyn Fn(&OpencvRow) -> Vec<f64>| rms(&opencv.iter().flat_map(pick).collect::<Vec<_>>());
    let (corner_ours, corner_theirs) = (pooled(&|s| &s.3), theirs(&|r| vec![r.corner_rms_fixed_px]));
    let (target_ours, target_theirs) = (pooled(&|s| &s.4), theirs(&|r| vec![r.target_corner_rms_fixed_px]));
    let (position_ours, position_theirs) = (pooled(&|s| &s.5), theirs(&|r| r.position_errors_mm.to_vec()));
    eprintln!(
        "pooled RMS: chessboard corners {corner_ours:.3} / {corner_theirs:.3} px, target corners {target_ours:.3} / {target_theirs:.3} px, \
         target positions {position_ours:.3} / {position_theirs:.3} mm (hotspot / OpenCV with its half pixel removed)"
    );
    assert!(corner_ours <= 1.1 * corner_theirs);
    assert!(target_ours <= 1.1 * target_theirs);
    assert!(position_ours <= 1.1 * position_theirs);
    // At 500 mm every target lands within 0.3 mm of the truth in the board's plane.
    let worst = ours.iter().flat_map(|s| s.5.iter().copied()).fold(0.0, f64::max);
    assert!(worst < 0.3, "worst target position error {worst:.3} mm");
}

#[test]
fn photo_detect_lists_every_marker_and_corner_and_measure_explains_a_missing_origin() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // OpenCV's drawing of the board with a white frame: every marker and corner known.
    let reference = grey(&common::fixture("opencv/charuco_15x20_12mm_8.82mm_750x1000.png"));
    let (w, h) = (reference.width() + 80, reference.height() + 80);
    let mut framed = image::GrayImage::from_pixel(w, h, image::Luma([255]));
    image::imageops::overlay(&mut framed, &reference, 40, 40);
    let photos = d.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    framed.save(photos.join("board.png")).unwrap();
    let out = d.join("detected");
    let output = hotspot(&["photo", "detect", "--images", path_str(&photos), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = common::stdout(&output);
    assert!(text.contains("board.png: 150 markers (150 of the board's 150), 266 ChArUco corners"), "{text}");
    assert!(text.contains("target 998 missing"), "{text}");
    let markers = std::fs::read_to_string(out.join("markers.csv")).unwrap();
    let mut lines = markers.lines();
    assert_eq!(lines.next(), Some("image,id,corner,x_px,y_px,residual_px"));
    let rows: Vec<Vec<String>> = lines.map(|l| l.split(',').map(String::from).collect()).collect();
    assert_eq!(rows.len(), 150 * 4);
    // Marker 0 sits in the board's first white square's place: squares alternate from a black
    // one at the top-left, so the first marker is in square (1, 0); its corners (OpenCV's
    // order: top-left, top-right, bottom-right, bottom-left) lie (50 − 8.82/12·50)/2 px inside.
    let inset = (50.0 - 8.82 / 12.0 * 50.0) / 2.0;
    let expected = [
        (90.0 + inset, 40.0 + inset),
        (140.0 - inset, 40.0 + inset),
        (140.0 - inset, 90.0 - inset),
        (90.0 + inset, 90.0 - inset),
    ];
    for (k, (x, y)) in expected.iter().enumerate() {
        let row = rows.iter().find(|r| r[1] == "0" && r[2] == k.to_string()).unwrap();
        let (px, py): (f64, f64) = (row[3].parse().unwrap(), row[4].parse().unwrap());
        // Pixel centres at integer coordinates: an edge between pixels lies at a half
        // integer, and OpenCV's drawing rounds the marker's edges to whole pixels.
        assert!(
            (px - (x - 0.5)).abs() <= 0.7 && (py - (y - 0.5)).abs() <= 0.7,
            "corner {k}: ({px}, {py}) vs ({x}, {y}) − ½"
        );
        assert!((px.fract() - 0.5).abs() < 0.05 && (py.fract() - 0.5).abs() < 0.05, "on a pixel edge: ({px}, {py})");
        assert!(row[5].is_empty(), "no camera, no residual");
    }
    let charuco = std::fs::read_to_string(out.join("charuco.csv")).unwrap();
    assert_eq!(charuco.lines().next(), Some("image,corner_id,x_px,y_px"));
    assert_eq!(charuco.lines().count(), 1 + 266);

    // measure on the same photograph: no origin target, so it refuses — but images.csv says
    // what each photograph held, and no measured.csv is left behind.
    let plan = common::plan_file(d, "plan.csv", &["point", "--geometry", "K1", "--at", "0.29,0.23"]);
    let camera = d.join("camera.toml");
    hotspot::photo::camera::Camera::pinhole(w, h, 2000.0, 2000.0).write(&camera, "").unwrap();
    let measured = d.join("measured");
    std::fs::create_dir_all(&measured).unwrap();
    std::fs::write(measured.join("measured.csv"), "stale").unwrap();
    let output = hotspot(&[
        "photo",
        "measure",
        "--images",
        path_str(&photos),
        "--camera",
        path_str(&camera),
        "--plan",
        path_str(&plan),
        "--out",
        path_str(&measured),
    ]);
    common::assert_exit(&output, 2, "images.csv");
    let listing = std::fs::read_to_string(measured.join("images.csv")).unwrap();
    assert!(listing.lines().nth(1).unwrap().starts_with("board.png,"), "{listing}");
    assert!(listing.contains(",false,"), "origin_found false: {listing}");
    assert!(!measured.join("measured.csv").exists(), "a stale measured.csv is not left to be mistaken for this one");
}
