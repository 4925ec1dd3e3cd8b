//! The printable board and targets: OpenCV's, pixel for pixel, printed at their true size;
//! boards with marker ids beyond the dictionary, or absurd resolutions, are refused.

use super::*;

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
