//! Photogrammetry: the printable board and targets are OpenCV's, pixel for pixel (up to
//! the rounding of cell edges), and print at their true size.

mod common;

use common::{assert_exit, hotspot, path_str, stderr, stdout};
use hotspot::photo::board::{render_board, render_target, BoardSpec};

fn grey(path: &std::path::Path) -> image::GrayImage {
    image::open(path).unwrap().to_luma8()
}

/// Fraction of pixels whose black/white differs between a drawing and OpenCV's.
fn mismatch(mine: &hotspot::photo::raster::Raster, reference: &image::GrayImage) -> f64 {
    assert_eq!((mine.width as u32, mine.height as u32), reference.dimensions());
    let differ = mine.pixels.iter().zip(reference.pixels()).filter(|(a, b)| (**a > 127) != (b[0] > 127)).count();
    differ as f64 / mine.pixels.len() as f64
}

#[test]
fn the_default_board_and_targets_are_opencvs() {
    let spec = BoardSpec::default();
    let reference = grey(&common::fixture("opencv/charuco_15x20_12mm_8.82mm_750x1000.png"));
    let board = render_board(&spec, 50.0 / 12.0).unwrap();
    // Cell edges may land a pixel apart (OpenCV resizes each marker to whole pixels, 36.75 px
    // here), so the pixels are compared where it matters: at the centre of every square and
    // of every cell of every marker, which must all agree; overall only edges may differ.
    let px = 50.0 / 12.0;
    let at = |image: &dyn Fn(usize, usize) -> u8, x_mm: f64, y_mm: f64| {
        image((x_mm * px) as usize, (y_mm * px) as usize) > 127
    };
    let mine = |x: usize, y: usize| board.pixels[y * board.width + x];
    let theirs = |x: usize, y: usize| reference.get_pixel(x as u32, y as u32)[0];
    let cell = spec.marker_mm / 6.0;
    let mut checked = 0;
    for row in 0..20 {
        for column in 0..15 {
            let (x0, y0) = (f64::from(column) * 12.0, f64::from(row) * 12.0);
            let mut centres = vec![(x0 + 0.6, y0 + 0.6)];
            if BoardSpec::white(column, row) {
                let m = (12.0 - spec.marker_mm) / 2.0;
                centres.extend(
                    (0..36)
                        .map(|k| (x0 + m + (f64::from(k % 6) + 0.5) * cell, y0 + m + (f64::from(k / 6) + 0.5) * cell)),
                );
            }
            for (x, y) in centres {
                assert_eq!(at(&mine, x, y), at(&theirs, x, y), "square ({column}, {row}) at ({x:.2}, {y:.2}) mm");
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 300 + 150 * 36);
    let board_mismatch = mismatch(&board, &reference);
    assert!(board_mismatch < 0.04, "{:.2} % of the board differs from OpenCV's", 100.0 * board_mismatch);
    // The top-left square is black and marker 0 sits in the second square of the top row.
    assert_eq!(board.pixels[board.width * 25 + 25], 0);
    assert_eq!(board.pixels[board.width * 2 + 52], 255, "the white margin of square (1, 0)");
    for (target, file) in spec.targets.iter().zip(["opencv/marker_998_240px.png", "opencv/marker_999_240px.png"]) {
        // The target's marker without the quiet zone: 6 cells of 40 px.
        let drawn = render_target(&spec, target, 240.0 / target.size_mm).unwrap();
        let cell = drawn.width / 8;
        let inner: Vec<u8> = (cell..7 * cell)
            .flat_map(|y| (cell..7 * cell).map(move |x| (x, y)))
            .map(|(x, y)| drawn.pixels[y * drawn.width + x])
            .collect();
        let inner = hotspot::photo::raster::Raster { width: 6 * cell, height: 6 * cell, pixels: inner };
        let reference = grey(&common::fixture(file));
        assert!(mismatch(&inner, &reference) < 0.01, "target {}", target.id);
    }
}

#[test]
fn photo_board_writes_true_size_pngs_and_refuses_impossible_boards() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("board");
    let output = hotspot(&["photo", "board", "--out", path_str(&out), "--dpi", "300"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let board = out.join("charuco_15x20_square12.00mm_marker8.82mm_180x240mm.png");
    // 180 × 240 mm at 300 dpi, and the file says so: pHYs of 11811 px per metre.
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&board).unwrap()));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    assert_eq!((info.width, info.height), (2126, 2835));
    let dims = info.pixel_dims.unwrap();
    assert_eq!((dims.xppu, dims.unit), (11811, png::Unit::Meter));
    for name in ["marker_998_origin_24.93mm.png", "marker_999_raft_24.93mm.png", "board.toml"] {
        assert!(out.join(name).exists(), "{name}");
    }
    // The board file written reads back as the default.
    assert_eq!(BoardSpec::read(&out.join("board.toml")).unwrap(), BoardSpec::default());

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "dictionary = \"DICT_4X4_1000\"\nsquares = [15, 20]\nsquare_mm = 12.0\nmarker_mm = 14.0\n")
        .unwrap();
    assert_exit(&hotspot(&["photo", "board", "--board", path_str(&bad), "--out", path_str(&out)]), 2, "marker_mm 14");
    std::fs::write(
        &bad,
        "dictionary = \"DICT_4X4_1000\"\nsquares = [15, 20]\nsquare_mm = 12.0\nmarker_mm = 8.0\nfirst_id = 900\n",
    )
    .unwrap();
    assert_exit(
        &hotspot(&["photo", "board", "--board", path_str(&bad), "--out", path_str(&out)]),
        2,
        "ids 900 to 1049",
    );
    assert_exit(&hotspot(&["photo", "board", "--out", path_str(&out), "--dpi", "1e6"]), 2, "--dpi");
}

use hotspot_scene as scene;

use hotspot::photo::calibrate::{calibrate, observe_board, ViewInput};
use hotspot::photo::charuco::BoardGeometry;
use hotspot::photo::detect::CodeBook;
use hotspot::photo::dictionary::Dictionary;
use hotspot::photo::raster::Raster;
use nalgebra::{Rotation3, Vector2, Vector3};

fn raster_of(image: &image::GrayImage) -> Raster {
    Raster { width: image.width() as usize, height: image.height() as usize, pixels: image.as_raw().clone() }
}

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

/// A view of the board: tilted `tilt` rad about the in-plane axis at `azimuth`, spun
/// `spin` about its normal, its centre at `centre` (mm) in the camera frame.
fn board_pose(azimuth: f64, tilt: f64, spin: f64, centre: Vector3<f64>) -> (Rotation3<f64>, Vector3<f64>) {
    let axis = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
    let rotation = Rotation3::new(axis * tilt) * Rotation3::new(Vector3::z() * spin);
    (rotation, centre - rotation * Vector3::new(90.0, 120.0, 0.0))
}

#[test]
fn calibration_from_rendered_photographs_recovers_the_camera() {
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let board = BoardGeometry::new(&BoardSpec::default());
    let truth_corners = scene::board_corners();
    let views: usize = std::env::var("VIEWS").ok().and_then(|v| v.parse().ok()).unwrap_or(20);
    use rayon::prelude::*;
    let observed: Vec<(ViewInput, Vec<Vector2<f64>>)> = (0..views)
        .into_par_iter()
        .map(|k| {
            let f = k as f64;
            let (rotation, translation) = board_pose(
                f * 2.39996,
                0.35 + 0.25 * (f * 0.77).sin().abs(),
                0.3 * (f * 1.3).sin(),
                Vector3::new(140.0 * (f * 0.9).sin(), 70.0 * (f * 1.7).cos(), 500.0 + 40.0 * (f * 0.5).sin()),
            );
            let plane = scene::Plane {
                rotation,
                translation,
                paint: Box::new(scene::board_paint(&bits)),
                extent: [-10.0, -10.0, 190.0, 250.0],
            };
            // The raft's body hides a corner of the board in every fourth view.
            let occluders = if k % 4 == 1 {
                vec![(lens.pixel(rotation * Vector3::new(170.0, 235.0, 0.0) + translation), 60.0, 60.0)]
            } else {
                vec![]
            };
            let exposure = scene::Exposure { seed: k as u64 + 1, ..Default::default() };
            let image = raster_of(&scene::render(&lens, &[plane], &occluders, &exposure));
            let view = observe_board(&image, &book, &board);
            let errors = view
                .corners
                .ids
                .iter()
                .zip(&view.corners.image)
                .map(|(&id, q)| q - lens.pixel(rotation * truth_corners[id] + translation))
                .collect();
            (ViewInput { name: format!("view{k:02}.png"), size: (4032, 3024), view }, errors)
        })
        .collect();
    let detected_error: Vec<Vector2<f64>> = observed.iter().flat_map(|(_, e)| e.iter().copied()).collect();
    let inputs: Vec<ViewInput> = observed.into_iter().map(|(v, _)| v).collect();
    let noise = (detected_error.iter().map(|e| e.norm_squared()).sum::<f64>() / detected_error.len() as f64).sqrt();
    let fit = calibrate(&inputs, &board).unwrap();
    eprintln!(
        "views kept {} of {views}, corner noise {noise:.3} px, calibration RMS {:.3} px, fx {:.2} fy {:.2} (true {} {})",
        fit.views.len(),
        fit.rms_px,
        fit.camera.fx,
        fit.camera.fy,
        lens.fx,
        lens.fy
    );
    assert!(fit.views.len() >= 15);
    assert!((fit.camera.fx / lens.fx - 1.0).abs() < 0.005 && (fit.camera.fy / lens.fy - 1.0).abs() < 0.005);
    assert!((fit.rms_px / noise - 1.0).abs() < 0.10, "RMS {} vs corner noise {noise}", fit.rms_px);
}

/// The camera file for the scene's lens, as `photo calibrate` writes one.
fn write_camera(lens: &scene::Lens, path: &std::path::Path) {
    let k: Vec<String> = lens.k.iter().map(|v| v.to_string()).collect();
    std::fs::write(
        path,
        format!(
            "[camera]\nwidth = {}\nheight = {}\nfx = {}\nfy = {}\ncx = {}\ncy = {}\ndistortion = [{}]\n",
            lens.width,
            lens.height,
            lens.fx,
            lens.fy,
            lens.cx,
            lens.cy,
            k.join(", ")
        ),
    )
    .unwrap();
}

#[test]
fn photographs_of_a_simulated_run_reproduce_its_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let plan = common::plan_file(
        d,
        "plan.csv",
        &[
            "snake",
            "--geometry",
            "breadboard24",
            "--nx",
            "4",
            "--ny",
            "4",
            "--span",
            "0.1,0.1",
            "--center",
            "0.305,0.305",
        ],
    );
    let run = d.join("run");
    let output = hotspot(&[
        "run",
        "--geometry",
        "breadboard24",
        "--plan",
        path_str(&plan),
        "--sim",
        "--sim-sag",
        "--speedup",
        "1000",
        "--out",
        path_str(&run),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let truth_csv = std::fs::read_to_string(run.join("sim_truth.csv")).unwrap();
    let mut lines = truth_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (xc, yc) = (col("x_true_m"), col("y_true_m"));
    let truth: Vec<(f64, f64)> = lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            (cells[xc].parse().unwrap(), cells[yc].parse().unwrap())
        })
        .collect();
    // The scene in the mapper plane: the board's top-left corner at (0, 0.45) m, the origin
    // target at (0.22, 0.24) m, the raft target at each true position; the camera 600 mm
    // away, tilted 15° about x and 8° about y.
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let rotation = Rotation3::new(Vector3::x() * 0.26) * Rotation3::new(Vector3::y() * -0.14);
    let board_of = |x: f64, y: f64| Vector3::new(1000.0 * x, -1000.0 * (y - 0.45), 0.0);
    let translation = Vector3::new(0.0, 0.0, 600.0) - rotation * board_of(0.18, 0.33);
    let images = d.join("photos");
    std::fs::create_dir_all(&images).unwrap();
    use rayon::prelude::*;
    truth.par_iter().enumerate().for_each(|(k, &(x, y))| {
        let at = |p: Vector3<f64>| rotation * p + translation;
        let planes = [
            scene::Plane {
                rotation,
                translation,
                paint: Box::new(scene::board_paint(&bits)),
                extent: [-10.0, -10.0, 190.0, 250.0],
            },
            scene::Plane {
                rotation,
                translation: at(board_of(0.22, 0.24)),
                paint: Box::new(scene::target_paint(&bits, 998, 24.93)),
                extent: [-17.0, -17.0, 17.0, 17.0],
            },
            scene::Plane {
                rotation,
                translation: at(board_of(x, y)),
                paint: Box::new(scene::target_paint(&bits, 999, 24.93)),
                extent: [-17.0, -17.0, 17.0, 17.0],
            },
        ];
        let exposure = scene::Exposure { seed: 100 + k as u64, ..Default::default() };
        scene::render(&lens, &planes, &[], &exposure).save(images.join(format!("IMG_{k:04}.png"))).unwrap();
    });
    let camera = d.join("camera.toml");
    write_camera(&lens, &camera);
    let out = d.join("measured");
    let output = hotspot(&[
        "photo",
        "measure",
        "--images",
        path_str(&images),
        "--camera",
        path_str(&camera),
        "--plan",
        path_str(&plan),
        "--out",
        path_str(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(stdout(&output).contains("16 of 16 photographs measured"), "{}", stdout(&output));
    // Each position within 0.3 mm in-plane of the truth.
    let measured = hotspot::accuracy::read_measured(&out.join("measured.csv"), [-0.22, -0.24, 0.0]).unwrap();
    assert_eq!(measured.len(), truth.len());
    let worst = measured
        .iter()
        .zip(&truth)
        .map(|(m, t)| ((m.x - t.0).powi(2) + (m.y - t.1).powi(2)).sqrt())
        .fold(0.0, f64::max);
    eprintln!("worst in-plane error of a photographed position: {:.3} mm", 1e3 * worst);
    assert!(worst < 0.3e-3, "worst in-plane error {:.3} mm", 1e3 * worst);
    // And `accuracy` on the photographs reproduces the RMSE of the truth within 0.2 mm.
    let plan_read = hotspot::plan::io::read_plan(&plan).unwrap();
    let from_truth = hotspot::accuracy::analyse(
        &plan_read,
        &hotspot::accuracy::read_measured(&run.join("sim_truth.csv"), [0.0; 3]).unwrap(),
        &plan,
    )
    .unwrap();
    let accuracy = hotspot(&[
        "accuracy",
        "--plan",
        path_str(&plan),
        "--measured",
        path_str(&out.join("measured.csv")),
        "--origin-measured=-0.22,-0.24,0",
        "--out",
        path_str(&d.join("acc")),
        "--json",
    ]);
    assert!(accuracy.status.success(), "{}", stderr(&accuracy));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("acc/accuracy.json")).unwrap()).unwrap();
    let rmse = json["rmse_xy_m"].as_f64().unwrap();
    eprintln!("RMSE from photographs {:.3} mm, from the truth {:.3} mm", 1e3 * rmse, 1e3 * from_truth.rmse_xy);
    assert!((rmse - from_truth.rmse_xy).abs() < 0.2e-3);
}

#[test]
fn a_file_in_the_photo_folder_that_is_not_an_image_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("photos");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::write(images.join("IMG_0001.jpg"), b"\xFF\xD8\xFF\xE0 truncated").unwrap();
    std::fs::write(images.join("notes.txt"), b"board at 500 mm").unwrap();
    let output =
        hotspot(&["photo", "calibrate", "--images", path_str(&images), "--out", path_str(&dir.path().join("c.toml"))]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("IMG_0001.jpg") || message.contains("notes.txt"), "{message}");
    assert!(!dir.path().join("c.toml").exists(), "nothing written");
}

#[test]
fn photo_calibrate_writes_the_camera_and_its_figures() {
    // A half-size sensor (same field of view) keeps the command's test quick; the
    // full-size calibration is checked through the library above.
    let mut lens = scene::Lens::phone();
    (lens.width, lens.height, lens.fx, lens.fy, lens.cx, lens.cy) = (2016, 1512, 1525.0, 1523.0, 1007.5, 755.5);
    let bits = scene::dictionary_bits();
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("calibration");
    std::fs::create_dir_all(&images).unwrap();
    use rayon::prelude::*;
    (0..14usize).into_par_iter().for_each(|k| {
        let f = k as f64;
        let (rotation, translation) = board_pose(
            f * 2.39996,
            0.35 + 0.25 * (f * 0.77).sin().abs(),
            0.3 * (f * 1.3).sin(),
            Vector3::new(140.0 * (f * 0.9).sin(), 70.0 * (f * 1.7).cos(), 500.0 + 40.0 * (f * 0.5).sin()),
        );
        let plane = scene::Plane {
            rotation,
            translation,
            paint: Box::new(scene::board_paint(&bits)),
            extent: [-10.0, -10.0, 190.0, 250.0],
        };
        // One view is badly out of focus and must be refused as blurred.
        let blur_px = if k == 3 { 6.0 } else { 0.8 };
        let exposure = scene::Exposure { seed: 40 + k as u64, blur_px, ..Default::default() };
        scene::render(&lens, &[plane], &[], &exposure).save(images.join(format!("view_{k:02}.png"))).unwrap();
    });
    let out = dir.path().join("camera/camera.toml");
    let output = hotspot(&["photo", "calibrate", "--images", path_str(&images), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(text.contains("not used: view_03.png"), "{text}");
    let camera = hotspot::photo::camera::Camera::read(&out).unwrap();
    assert!((camera.fx / lens.fx - 1.0).abs() < 0.005 && (camera.fy / lens.fy - 1.0).abs() < 0.005, "{camera:?}");
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(written.contains("[calibration]") && written.contains("rms_px") && written.contains("[[rejected]]"));
    for figure in ["coverage.png", "residuals.png"] {
        let png = image::open(dir.path().join("camera").join(figure)).unwrap();
        assert!(png.width() >= 700, "{figure}");
    }
    // The coverage figure shows the sensor to scale: 4 : 3 plot area.
    let coverage = image::open(dir.path().join("camera/coverage.png")).unwrap();
    assert!(coverage.height() > coverage.width() / 2, "coverage is drawn at the sensor's aspect");
    if let Ok(keep) = std::env::var("HOTSPOT_KEEP_FIGURES") {
        for figure in ["coverage.png", "residuals.png"] {
            std::fs::copy(dir.path().join("camera").join(figure), std::path::Path::new(&keep).join(figure)).unwrap();
        }
    }
}
