//! Photogrammetry: the printable board and targets are OpenCV's, pixel for pixel (up to
//! the rounding of cell edges), and print at their true size.

use crate::common;

use crate::common::{assert_exit, hotspot, path_str, stderr, stdout};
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
use nalgebra::{Vector2, Vector3};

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

#[test]
fn calibration_from_rendered_photographs_recovers_the_camera() {
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let board = BoardGeometry::new(&BoardSpec::default());
    let truth_corners = scene::board_corners();
    let default_views = if crate::common::long_tests() { 60 } else { 20 };
    let views: usize = std::env::var("VIEWS").ok().and_then(|v| v.parse().ok()).unwrap_or(default_views);
    use rayon::prelude::*;
    let observed: Vec<(ViewInput, Vec<Vector2<f64>>)> = (0..views)
        .into_par_iter()
        .map(|k| {
            let (rotation, translation) = scene::calibration_pose(k);
            let plane = scene::board_plane(&bits, (rotation, translation));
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
/// The renderer's true lens as a hotspot camera (the same pinhole and OpenCV-ordered
/// distortion terms).
fn camera_of(lens: &scene::Lens) -> hotspot::photo::camera::Camera {
    let mut camera = hotspot::photo::camera::Camera::pinhole(lens.width as u32, lens.height as u32, lens.fx, lens.fy);
    (camera.cx, camera.cy, camera.distortion) = (lens.cx, lens.cy, lens.k);
    camera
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
    // The scene in the mapper plane (`scene::mapper_scene`): the board, the origin target at
    // (0.22, 0.24) m, the raft target at each true position.
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let images = d.join("photos");
    let timed = d.join("timed");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&timed).unwrap();
    let dwell_windows = dwell_windows(&run);
    use rayon::prelude::*;
    truth.par_iter().enumerate().for_each(|(k, &(x, y))| {
        let planes = scene::mapper_scene(&bits, (x, y));
        let exposure = scene::Exposure { seed: 100 + k as u64, ..Default::default() };
        let photo = scene::render(&lens, &planes, &[], &exposure);
        photo.save(images.join(format!("IMG_{k:04}.png"))).unwrap();
        // Every fourth photograph again, as a camera would store it with its capture time
        // (mid-dwell), for matching by time; the first also a second time, after its dwell.
        if k % 4 == 0 {
            let (start, end) = dwell_windows[k];
            write_png_with_capture_time(&photo, &timed.join(format!("DSC_{k:04}.png")), 0.5 * (start + end));
            if k == 0 {
                write_png_with_capture_time(&photo, &timed.join("DSC_9999.png"), end + 2.0);
            }
        }
    });
    let camera = d.join("camera.toml");
    camera_of(&lens).write(&camera, "").unwrap();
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

    // Matched by capture time instead: the four timed photographs land on their dwells'
    // points with the same positions; the one taken after its dwell is skipped and said so.
    let by_time = d.join("by_time");
    let output = hotspot(&[
        "photo",
        "measure",
        "--images",
        path_str(&timed),
        "--camera",
        path_str(&camera),
        "--plan",
        path_str(&plan),
        "--run",
        path_str(&run),
        "--out",
        path_str(&by_time),
        "--overlays",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = stdout(&output);
    assert!(
        text.contains("4 of 5 photographs measured")
            && text.contains("skipped DSC_9999.png: taken outside every dwell"),
        "{text}"
    );
    // What was seen, drawn over each photograph (halved: 2016 × 1512).
    let overlay = image::open(by_time.join("overlays/DSC_0000.png")).unwrap();
    assert_eq!((overlay.width(), overlay.height()), (2016, 1512));
    if let Ok(keep) = std::env::var("HOTSPOT_KEEP_FIGURES") {
        std::fs::copy(by_time.join("overlays/DSC_0000.png"), std::path::Path::new(&keep).join("overlay.png")).unwrap();
    }
    let listing = std::fs::read_to_string(by_time.join("images.csv")).unwrap();
    assert!(listing.lines().any(|l| l.starts_with("DSC_9999.png") && l.contains("outside every dwell")), "{listing}");
    let timed_points = hotspot::accuracy::read_measured(&by_time.join("measured.csv"), [0.0; 3]).unwrap();
    let ordered = hotspot::accuracy::read_measured(&out.join("measured.csv"), [0.0; 3]).unwrap();
    let ids: Vec<u32> = timed_points.iter().map(|m| m.point_id).collect();
    let expected: Vec<u32> = (0..16).step_by(4).map(|k| plan_read.points[k].id).collect();
    assert_eq!(ids, expected);
    // The same photographs give the same positions, up to the origin's median, which is
    // taken over five photographs here instead of sixteen (a few µm apart).
    for m in &timed_points {
        let same = ordered.iter().find(|o| o.point_id == m.point_id).unwrap();
        assert!((m.x - same.x).abs() < 30e-6 && (m.y - same.y).abs() < 30e-6, "{m:?} vs {same:?}");
    }
}

/// Each dwell's window (UNIX s) from the run's dwells.csv, in order.
fn dwell_windows(run: &std::path::Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(run.join("dwells.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (a, b) = (col("t_start"), col("t_end"));
    lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            (cells[a].parse().unwrap(), cells[b].parse().unwrap())
        })
        .collect()
}

/// Writes a PNG carrying an EXIF capture time (`eXIf` chunk). The EXIF block is Pillow's,
/// taken from the fixture JPEG (DateTimeOriginal at −07:00 with sub-seconds); only its
/// 19-character DateTimeOriginal and 3-digit SubSecTimeOriginal are replaced, so the
/// capture time is `utc` to the millisecond.
fn write_png_with_capture_time(photo: &image::GrayImage, path: &std::path::Path, utc: f64) {
    let jpeg = std::fs::read(common::fixture("exif/phone_offset.jpg")).unwrap();
    let at = jpeg.windows(6).position(|w| w == b"Exif\0\0").unwrap() + 6;
    let length = u16::from_be_bytes([jpeg[at - 8], jpeg[at - 7]]) as usize - 8;
    let mut tiff = jpeg[at..at + length].to_vec();
    let stamp = tiff.windows(19).position(|w| w == b"2026:03:14 09:26:53").unwrap();
    let millis = (utc * 1000.0).round() as u64;
    let local = std::time::UNIX_EPOCH + std::time::Duration::from_secs(millis / 1000 - 7 * 3600);
    let text = humantime::format_rfc3339_seconds(local).to_string(); // YYYY-MM-DDTHH:MM:SSZ
    let exif_time = format!("{}:{}:{} {}", &text[0..4], &text[5..7], &text[8..10], &text[11..19]);
    tiff[stamp..stamp + 19].copy_from_slice(exif_time.as_bytes());
    let sub = tiff.windows(4).position(|w| w == b"250\0").unwrap();
    tiff[sub..sub + 3].copy_from_slice(format!("{:03}", millis % 1000).as_bytes());
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut encoder = png::Encoder::new(file, photo.width(), photo.height());
    encoder.set_color(png::ColorType::Grayscale);
    let mut writer = encoder.write_header().unwrap();
    writer.write_chunk(png::chunk::ChunkType(*b"eXIf"), &tiff).unwrap();
    writer.write_image_data(photo.as_raw()).unwrap();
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
        let plane = scene::board_plane(&bits, scene::calibration_pose(k));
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

#[test]
fn capture_times_come_from_exif_written_by_pillow() {
    use hotspot::photo::capture_time::capture_time;
    // 2026-03-14 09:26:53.250 at −07:00 is 16:26:53.250 UTC.
    let utc = humantime::parse_rfc3339("2026-03-14T16:26:53Z").unwrap().duration_since(std::time::UNIX_EPOCH).unwrap();
    let expected = utc.as_secs_f64() + 0.25;
    let phone = common::fixture("exif/phone_offset.jpg");
    assert!((capture_time(&phone, None).unwrap() - expected).abs() < 1e-6);
    // The offset in the file wins over the one given.
    assert!((capture_time(&phone, Some(3.0)).unwrap() - expected).abs() < 1e-6);
    // A camera writing local time only: the zone must be given.
    let local = common::fixture("exif/camera_local.jpg");
    let message = capture_time(&local, None).unwrap_err().to_string();
    assert!(message.contains("camera_local.jpg") && message.contains("--camera-utc-offset"), "{message}");
    assert!((capture_time(&local, Some(0.0)).unwrap() - (expected + 0.75)).abs() < 1e-6);
    // EXIF orientation is ignored, as OpenCV's imread in the reference ignores it here: the
    // phone's "rotate 90°" tag leaves the 32 × 24 pixels as stored.
    let raster = hotspot::photo::raster::Raster::load(&phone).unwrap();
    assert_eq!((raster.width, raster.height), (32, 24));
    // A PNG from the renderer has no EXIF at all.
    let message = capture_time(&common::fixture("opencv/marker_998_240px.png"), Some(0.0)).unwrap_err().to_string();
    assert!(message.contains("no readable EXIF"), "{message}");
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
