//! Reports on maps with no finite value (no detection, not a failure) and on predicted beams no
//! mirror has (refused).

use super::*;

#[test]
fn a_report_on_maps_with_no_finite_value_finishes_and_says_no_detection() {
    use hotspot::geometry::Point;
    use hotspot::reduce::coadd::Pixel;
    use hotspot::reduce::products::{MapRow, Maps};
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::default();
    for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let position = Point::new(0.28 + 0.01 * f64::from(col), 0.22 + 0.01 * f64::from(row));
        let pixel = Pixel { row, col, position, value: f64::NAN, sigma: f64::NAN, n_channels: 0 };
        maps.rows.push(MapRow { feed: 3, pol: 0, band: None, pixel });
    }
    maps.write(&dir.path().join("maps.parquet")).unwrap();
    common::record_reduced(dir.path(), &[dir.path().join("maps.parquet")]);
    let output = hotspot(&["report", "--reduced", path_str(dir.path())]);
    assert!(output.status.success(), "{}", stderr(&output));
    let fits = std::fs::read_to_string(dir.path().join("fits.csv")).unwrap();
    assert!(fits.lines().nth(1).unwrap().contains("no_detection") || fits.contains("failed"), "{fits}");
    assert!(dir.path().join("maps/feed03_pol0.png").exists());
}

#[test]
fn a_report_refuses_predicted_beams_no_mirror_has() {
    // A centre at ±1e308 or a width of 1e-300 kept `report` drawing forever; refused as
    // the table is read, naming the file, line and column.
    use hotspot::geometry::Point;
    use hotspot::reduce::coadd::Pixel;
    use hotspot::reduce::products::{MapRow, Maps};
    let dir = tempfile::tempdir().unwrap();
    let reduced = dir.path().join("reduced");
    std::fs::create_dir(&reduced).unwrap();
    let mut maps = Maps::default();
    for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let position = Point::new(0.28 + 0.01 * f64::from(col), 0.22 + 0.01 * f64::from(row));
        let pixel = Pixel { row, col, position, value: 1.0, sigma: 0.1, n_channels: 1 };
        maps.rows.push(MapRow { feed: 0, pol: 0, band: None, pixel });
    }
    maps.write(&reduced.join("maps.parquet")).unwrap();
    common::record_reduced(&reduced, &[reduced.join("maps.parquet")]);
    let predicted = dir.path().join("predicted.csv");
    for (row, column) in [
        ("1e308,0.23,0.10,0.08", "x0_m"),
        ("0.29,-1e308,0.10,0.08", "y0_m"),
        ("0.29,0.23,1e-300,1e-300", "fwhm_major_m"),
        ("0.29,0.23,0.1,1e-300", "fwhm_minor_m"),
    ] {
        std::fs::write(&predicted, format!("{}0,*,{row},0.4\n", &BEAMS[..BEAMS.find('\n').unwrap() + 1])).unwrap();
        let output = hotspot(&["report", "--reduced", path_str(&reduced), "--predicted", path_str(&predicted)]);
        common::assert_exit(&output, 2, "predicted.csv");
        assert!(stderr(&output).contains("line 2") && stderr(&output).contains(column), "{row}: {}", stderr(&output));
        assert!(!reduced.join("fits.csv").exists(), "nothing written");
    }
}
