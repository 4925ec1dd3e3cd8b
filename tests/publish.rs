//! Rerun publishing: the recording decodes and holds the documented entity paths with
//! images, scalars, points, line strips and the report text.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use common::{hotspot, path_str, stderr};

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
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&ts),
        "--channels",
        path_str(&channels),
        "--run",
        path_str(&run),
        "--out",
        path_str(&out),
        "--predicted",
        path_str(&beams),
        "--clock-offset",
        "0",
    ]);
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
    assert!(found.keys().any(|k| k.contains("timestreams/feed00/")), "a timestream channel: {:?}", found.keys());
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
    let output = hotspot(&["publish", "--reduced", path_str(&out), "--channels", "m9r99c99"]);
    common::assert_exit(&output, 2, "channel m9r99c99 is not in");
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
