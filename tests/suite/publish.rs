//! Rerun publishing: the recording decodes and holds the documented entity paths with
//! images, scalars, points, line strips and the report text.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::common::{hotspot, path_str, stderr};

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n";

/// Entity paths of a recording, with the archetypes logged under each.
fn entities(rrd: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let reader = std::io::BufReader::new(std::fs::File::open(rrd).unwrap());
    let mut found: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for message in re_log_encoding::DecoderApp::decode_lazy(reader) {
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = message.expect("valid rrd") {
            let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).expect("chunk");
            let archetypes =
                chunk.component_descriptors().filter_map(|d| d.archetype.map(|a| a.short_name().to_string()));
            found.entry(chunk.entity_path().to_string()).or_default().extend(archetypes);
        }
    }
    found
}

/// Every chunk of a recording logged under `entity` (with or without the leading slash).
fn chunks(rrd: &Path, entity: &str) -> Vec<rerun::log::Chunk> {
    let reader = std::io::BufReader::new(std::fs::File::open(rrd).unwrap());
    let wanted = entity.trim_start_matches('/');
    re_log_encoding::DecoderApp::decode_lazy(reader)
        .filter_map(|message| match message.expect("valid rrd") {
            rerun::log::LogMsg::ArrowMsg(_, arrow) => Some(rerun::log::Chunk::from_arrow_msg(&arrow).expect("chunk")),
            _ => None,
        })
        .filter(|chunk| chunk.entity_path().to_string().trim_start_matches('/') == wanted)
        .collect()
}

/// The values of component `C` (named by its field, e.g. "positions") logged under `entity`.
fn component_values<C: rerun::Component + Clone>(rrd: &Path, entity: &str, field: &str) -> Vec<C> {
    let mut values = Vec::new();
    for chunk in chunks(rrd, entity) {
        let descriptors: Vec<_> = chunk.component_descriptors().cloned().collect();
        for d in descriptors.iter().filter(|d| d.component.to_string().ends_with(&format!(":{field}"))) {
            for batch in chunk.iter_component::<C>(d.component) {
                values.extend(batch.iter().cloned());
            }
        }
    }
    values
}

#[test]
fn reduce_writes_a_recording_with_the_documented_layout() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = common::simulated_run(
        d,
        &[
            "snake",
            "--geometry",
            "K1",
            "--nx",
            "6",
            "--ny",
            "4",
            "--span",
            "0.2,0.12",
            "--center",
            "0.29,0.23",
            "--tie",
            "0.29,0.23",
            "--tie-every",
            "row",
        ],
    );
    std::fs::write(d.join("beams.csv"), BEAMS).unwrap();
    let (synth, beams) = (d.join("synth"), d.join("beams.csv"));
    common::synthesize(
        &run,
        &beams,
        &synth,
        &["--feeds", "0,5", "--specs", "0-1", "--pols", "0", "--snr", "10", "--format", "parquet"],
    );
    let out = d.join("reduced");
    let ts = synth.join("timestreams.parquet");
    let channels = synth.join("channels.csv");
    let reduce = |out: &Path, extra: &[&str]| {
        let mut args = vec!["reduce", "--timestreams", path_str(&ts), "--channels", path_str(&channels)];
        args.extend(["--run", path_str(&run), "--out", path_str(out)]);
        args.extend_from_slice(extra);
        hotspot(&args)
    };
    let output = reduce(&out, &["--predicted", path_str(&beams), "--clock-offset", "0"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let found = entities(&out.join("beammap.rrd"));
    let expect = [
        ("mirror/frame", "LineStrips2D"),
        ("mirror/frame/eyelets", "Points2D"),
        ("mirror/plan", "Points2D"),
        ("mapper/raft/commanded", "Points2D"),
        ("mapper/raft/true", "Points2D"),
        ("timestreams/chop", "Scalars"),
        ("lockin/feed00/pol0", "Scalars"),
        ("maps/feed00/pol0", "DepthImage"),
        ("maps/feed05/pol0", "Transform3D"),
        ("fits/feed00/pol0/measured", "LineStrips2D"),
        ("fits/feed00/pol0/predicted", "LineStrips2D"),
        ("fits/feed05/pol0/values", "TextDocument"),
        ("report", "TextDocument"),
    ];
    for (path, archetype) in expect {
        let logged = found
            .get(&format!("/{path}"))
            .or_else(|| found.get(path))
            .unwrap_or_else(|| panic!("no {path} in {:?}", found.keys()));
        assert!(logged.contains(archetype), "{path}: {logged:?}");
    }
    // By default one channel of each of two different fitted feeds: two different channels.
    let streams: Vec<&String> = found.keys().filter(|k| k.contains("timestreams/feed")).collect();
    assert_eq!(streams.len(), 2, "{streams:?}");
    assert!(streams[0].contains("feed00/") && streams[1].contains("feed05/"), "{streams:?}");

    // North up: every position is logged with y negated (Rerun draws +y down), so the
    // raft's logged positions are (x, −y) of the dwells in mm.
    let rrd = out.join("beammap.rrd");
    let logged: Vec<rerun::components::Position2D> = component_values(&rrd, "mapper/raft/commanded", "positions");
    let dwells = hotspot::rundir::read_run_log(&run).unwrap().dwells;
    assert_eq!(logged.len(), dwells.len());
    for (p, d) in logged.iter().zip(&dwells) {
        let [x, y] = p.0 .0;
        assert!((f64::from(x) - d.position.x * 1e3).abs() < 1e-3 && (f64::from(y) + d.position.y * 1e3).abs() < 1e-3);
    }
    // Maps are values (f32 adu), not colours: the depth image holds the map, northernmost
    // row first, and the viewer colours it.
    let maps = hotspot::reduce::products::Maps::read(&out.join("maps.parquet")).unwrap();
    let image = maps.images().into_iter().find(|m| (m.feed, m.pol) == (0, 0)).unwrap();
    let buffers: Vec<rerun::components::ImageBuffer> = component_values(&rrd, "maps/feed00/pol0", "buffer");
    let bytes: &[u8] = &buffers[0].0 .0;
    let pixels: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    assert_eq!(pixels.len(), image.rows * image.cols);
    for row in 0..image.rows {
        for col in 0..image.cols {
            let expected = image.values[(image.rows - 1 - row) * image.cols + col] as f32;
            let got = pixels[row * image.cols + col];
            assert!(
                got == expected || (got.is_nan() && expected.is_nan()),
                "pixel ({row}, {col}): {got} vs {expected}"
            );
        }
    }
    // The report's text reaches the recording whole, as report.md holds it.
    let report: Vec<rerun::components::Text> = component_values(&rrd, "report", "text");
    let written = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert_eq!(report.iter().map(|t| t.as_str()).collect::<Vec<_>>(), [written.as_str()]);
    // The recording opens with its own layout: a blueprint store rides along.
    let reader = std::io::BufReader::new(std::fs::File::open(&rrd).unwrap());
    let blueprints = re_log_encoding::DecoderApp::decode_lazy(reader)
        .filter(|m| matches!(m, Ok(rerun::log::LogMsg::BlueprintActivationCommand(c)) if c.make_default))
        .count();
    assert_eq!(blueprints, 1, "one default blueprint");

    // `publish` re-publishes from the directory alone.
    std::fs::remove_file(out.join("beammap.rrd")).unwrap();
    let output = hotspot(&["publish", "--reduced", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(entities(&out.join("beammap.rrd")).contains_key("/report"));
    // Chosen channels: exactly those timestreams are recorded; an unknown one is refused.
    let map = hotspot::instrument::channels::ChannelMap::read(&synth.join("channels.csv")).unwrap();
    let feed5: Vec<&str> = map.channels.iter().filter(|c| c.feed == 5).take(3).map(|c| c.channel.as_str()).collect();
    let output = hotspot(&["publish", "--reduced", path_str(&out), "--channels", &feed5.join(",")]);
    assert!(output.status.success(), "{}", stderr(&output));
    let recorded: Vec<String> =
        entities(&out.join("beammap.rrd")).into_keys().filter(|k| k.contains("timestreams/feed")).collect();
    assert!(feed5.len() >= 2 && recorded.len() == feed5.len(), "{recorded:?} for {feed5:?}");
    assert!(feed5.iter().all(|c| recorded.iter().any(|k| k.ends_with(&format!("feed05/{c}")))), "{recorded:?}");
    let output = hotspot(&["publish", "--reduced", path_str(&out), "--channels-to-log", "m9r99c99"]);
    common::assert_exit(&output, 2, "channel m9r99c99 is not in");
    // `reduce` takes the same choice, checked before anything is reduced.
    let refused = d.join("refused");
    let output = reduce(&refused, &["--channels-to-log", "m9r99c99"]);
    common::assert_exit(&output, 2, "channel m9r99c99 (to log) is not in the channel map");
    assert!(!refused.exists(), "nothing reduced");
}

#[test]
fn map_axes_are_widened_to_one_scale_so_beams_keep_their_shape() {
    use hotspot::plot::equal_aspect;
    // 100 × 10 mm in a 400 × 300 px area: 0.25 mm per pixel both ways, y widened about 5.
    let (x, y) = equal_aspect(0.0..100.0, 0.0..10.0, (400, 300));
    assert_eq!(x, 0.0..100.0);
    assert!((y.start + 32.5).abs() < 1e-9 && (y.end - 42.5).abs() < 1e-9, "{y:?}");
    // A tall map: x is widened instead, and the scales agree.
    let (x, y) = equal_aspect(200.0..216.4, 100.0..188.0, (500, 500));
    assert!(((x.end - x.start) / 500.0 - (y.end - y.start) / 500.0).abs() < 1e-12);
    assert_eq!(y, 100.0..188.0);
    assert!((x.start + x.end - 416.4).abs() < 1e-9, "centred: {x:?}");
}

/// The pixel aspect of a drawn map, measured: a round beam's half-maximum ellipse (red, the
/// prediction) on a grid of 16.4 × 8.8 mm pixels comes out round in the PNG within 2 %.
#[test]
fn a_round_beam_on_a_non_square_grid_is_drawn_round() {
    use hotspot::beam::fit::{BeamFit, FitStatus};
    use hotspot::beam::results::FeedResult;
    use hotspot::beam::GaussianBeam;
    use hotspot::geometry::Point;
    let (cols, rows, dx, dy) = (21usize, 31usize, 0.0164, 0.0088);
    let (x0, y0) = (0.12, 0.10);
    let beam = GaussianBeam {
        center: Point::new(x0 + 10.0 * dx, y0 + 15.0 * dy),
        fwhm_major: 0.06,
        fwhm_minor: 0.06,
        theta: f64::NAN,
    };
    // A round beam has no axis angle; its response is computed at θ = 0.
    let shape = GaussianBeam { theta: 0.0, ..beam };
    let values: Vec<f64> = (0..rows * cols)
        .map(|k| shape.response(Point::new(x0 + (k % cols) as f64 * dx, y0 + (k / cols) as f64 * dy)))
        .collect();
    assert!(values.iter().all(|v| v.is_finite()));
    let image = hotspot::reduce::products::MapImage {
        feed: 4,
        pol: 0,
        band: None,
        cols,
        rows,
        x0,
        y0,
        dx,
        dy,
        sigmas: vec![0.01; values.len()],
        values,
    };
    let fit = BeamFit {
        beam,
        peak: 1.0,
        offset: 0.0,
        x0_err: 1e-4,
        y0_err: 1e-4,
        fwhm_major_err: 1e-4,
        fwhm_minor_err: 1e-4,
        theta_err: f64::NAN,
        peak_err: 0.01,
        offset_err: 0.01,
        chi2_red: 1.0,
        status: FitStatus::Converged,
        round: true,
    };
    let result = FeedResult { feed: 4, pol: 0, band: None, fit, predicted: Some(beam), predicted_freq_ghz: None };
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("feed04_pol0.png");
    hotspot::publish::maps::plot_map(&png, &image, Some(&result), "K1", None).unwrap();
    if let Ok(keep) = std::env::var("HOTSPOT_KEEP_PNG") {
        std::fs::copy(&png, keep).unwrap();
    }
    let picture = image::open(&png).unwrap().to_rgb8();
    let red: Vec<(u32, u32)> = picture
        .enumerate_pixels()
        .filter(|(_, _, p)| p[0] > 200 && p[1] < 60 && p[2] < 60)
        .map(|(x, y, _)| (x, y))
        .collect();
    assert!(red.len() > 100, "the ellipse is drawn: {} red pixels", red.len());
    let extent = |values: Vec<u32>| (*values.iter().max().unwrap() - *values.iter().min().unwrap()) as f64;
    let (width, height) = (extent(red.iter().map(|p| p.0).collect()), extent(red.iter().map(|p| p.1).collect()));
    assert!((width / height - 1.0).abs() < 0.02, "a round beam drawn {width} × {height} px");
}
