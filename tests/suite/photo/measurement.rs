//! Raft positions from photographs: a simulated run photographed reproduces its accuracy, each
//! photograph timed by its EXIF capture time.

use super::*;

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
