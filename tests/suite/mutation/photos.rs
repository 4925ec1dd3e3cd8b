//! Photographs (PNG, and JPEG with EXIF), `camera.toml` and board TOML, mutated.

use super::*;

#[test]
fn photographs_and_camera_files_never_panic() {
    use hotspot::photo::board::BoardSpec;
    use hotspot::photo::calibrate::observe_board;
    use hotspot::photo::charuco::BoardGeometry;
    use hotspot::photo::detect::CodeBook;
    use hotspot::photo::dictionary::Dictionary;
    use hotspot::photo::raster::Raster;
    let started = Instant::now();
    let camera = "[camera]\nwidth = 4032\nheight = 3024\nfx = 3050.0\nfy = 3046.0\ncx = 2015.5\ncy = 1511.5\n\
                  distortion = [0.11, -0.24, 0.0006, -0.0004, 0.09, 0.03, -0.02, 0.04]\n\n[calibration]\nrms_px = 0.1\n";
    let board = toml::to_string(&BoardSpec::default()).unwrap();
    // Mutated photographs are decoded and, when they decode, searched for the board: the
    // detector must survive whatever pixels a damaged file still yields.
    let photograph: fn(&Path, &Path) -> Outcome = |file, _| {
        let image = Raster::load(file).map_err(|e| e.to_string())?;
        let view = observe_board(
            &image,
            &CodeBook::new(&Dictionary::dict_4x4_1000()),
            &BoardGeometry::new(&BoardSpec::default()),
        );
        let _ = view.corners.ids.len();
        Ok(())
    };
    let targets = vec![
        Target {
            name: "photograph (PNG)",
            original: read(common::fixture("opencv/marker_998_240px.png")),
            shape: Shape::Binary,
            cases: 150,
            file: "IMG_0001.png",
            beside: vec![],
            entry: photograph,
        },
        Target {
            name: "photograph (JPEG with EXIF)",
            original: read(common::fixture("exif/phone_offset.jpg")),
            shape: Shape::Binary,
            cases: 200,
            file: "IMG_0002.jpg",
            beside: vec![],
            entry: |file, _| {
                // Its capture time (for `photo measure --run`) and its pixels.
                let _ = hotspot::photo::capture_time::capture_time(file, Some(0.0));
                outcome(Raster::load(file))
            },
        },
        Target {
            name: "camera.toml",
            original: camera.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "camera.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::photo::camera::Camera::read(file)),
        },
        Target {
            name: "board.toml",
            original: board.into_bytes(),
            shape: Shape::Text,
            cases: 200,
            file: "board.toml",
            beside: vec![],
            entry: |file, _| {
                let spec = BoardSpec::read(file).map_err(|e| e.to_string())?;
                // What a board file is used for: its geometry, and drawing it small.
                let _ = BoardGeometry::new(&spec);
                outcome(hotspot::photo::board::render_board(&spec, 0.5))
            },
        },
    ];
    report("photographs and camera files", started, sweep(4, targets));
}
