//! Camera calibration: rendered photographs of the board recover the camera, and `photo
//! calibrate` writes it with its figures or names the file that is not an image.

use super::*;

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
