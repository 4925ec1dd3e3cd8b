//! One reduction end to end in memory: every map is fitted exactly once per `reduce`, and
//! every file it leaves reads back, through its one typed reader, to what was handed
//! along in memory. (One test in this binary: the fit counter is process-wide.)

use crate::common;

use crate::common::{path_str, stderr};
use hotspot::beam::fit::fits_performed;
use hotspot::beam::results::read_fits;
use hotspot::pipeline::reduce_report_publish;
use hotspot::progress::Silent;
use hotspot::reduce::products::{read_lockin, Maps, Provenance, ReductionPaths};
use hotspot::reduce::{ClockOffset, ReduceConfig, ReduceInputs};
use hotspot::rundir::{read_run_log, RunMeta};

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n";

#[test]
fn each_map_is_fitted_once_and_every_output_reads_back_to_the_results_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = common::simulated_run(
        d,
        &["snake", "--geometry", "K1", "--nx", "5", "--ny", "4", "--span", "0.16,0.1", "--center", "0.29,0.23"],
    );
    let beams = d.join("beams.csv");
    std::fs::write(&beams, BEAMS).unwrap();
    let synth = d.join("synth");
    common::synthesize(
        &run,
        &beams,
        &synth,
        &["--feeds", "0,5", "--specs", "0-2", "--snr", "10", "--format", "parquet"],
    );
    let out = d.join("reduced");
    let inputs = ReduceInputs {
        timestreams: vec![synth.join("timestreams.parquet")],
        runfile: None,
        archive_t0: None,
        channels: synth.join("channels.csv"),
        run: run.clone(),
        out: out.clone(),
    };
    let config = ReduceConfig { clock_offset: ClockOffset::Fixed(0.0), ..Default::default() };

    let before = fits_performed();
    // A Gaussian-table prediction needs no fit of its own, so every fit counted is a map's.
    let result = reduce_report_publish(&inputs, &config, Some(&beams), &Silent).unwrap();
    let fitted = fits_performed() - before;
    assert_eq!(result.reduction.outcome.maps, 4, "2 feeds × 2 pols");
    assert_eq!(fitted, result.reduction.outcome.maps, "each map fitted once, not once per stage");
    assert_eq!(result.fits.results.len(), 4);
    assert!(result.fits.summary.is_some(), "the prediction was compared with");

    // Every output, read back through its owner, is what the stages handed along.
    let paths = ReductionPaths::new(&out);
    assert_eq!(Maps::read(&paths.maps()).unwrap(), result.reduction.maps);
    assert_eq!(Provenance::read(&paths.provenance()).unwrap(), result.reduction.provenance);
    // NaN (the angle of a round beam) is a value here, so compare the printed forms.
    assert_eq!(format!("{:?}", read_fits(&paths.fits()).unwrap()), format!("{:?}", result.fits.results));
    // summary.json carries the same headline and per-beam numbers, null where undefined.
    let summary = hotspot::publish::summary::Summary::read(&paths.summary()).unwrap();
    let mirror = result.fits.summary.as_ref().unwrap();
    let headline = summary.headline.as_ref().unwrap();
    assert_eq!(headline.mean_offset_m, [mirror.mean_offset.x, mirror.mean_offset.y]);
    assert_eq!(headline.mean_fwhm_ratio, mirror.mean_fwhm_ratio);
    assert_eq!(
        (summary.maps, summary.dwells, summary.mirror.as_deref()),
        (4, Some(read_run_log(&run).unwrap().dwells.len()), Some("K1"))
    );
    for (record, fit) in summary.beams.iter().zip(&result.fits.results) {
        assert_eq!(
            (record.feed, record.pol, record.status.as_str()),
            (fit.feed, fit.pol, fit.fit.status.to_string().as_str())
        );
        assert_eq!(record.x0_err_m, Some(fit.fit.x0_err));
        assert_eq!(record.dx_m, fit.comparison().map(|c| c.offset.x));
        assert_eq!(record.theta_rad.is_none(), fit.fit.beam.theta.is_nan());
    }
    // Where the time went: every stage, in order (no clock pass with a fixed offset).
    let stages: Vec<&str> = result.timings.0.iter().map(|s| s.stage.as_str()).collect();
    let expected =
        ["read", "lock-in", "QA", "calibration", "channel map", "co-add", "write", "fit", "report", "publish"];
    assert_eq!(stages, expected);
    assert!(result.timings.0.iter().all(|s| s.seconds >= 0.0) && result.timings.total() > 0.0);
    let recorded: Vec<&str> = summary.stage_seconds.0.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(recorded, expected[..8], "summary.json has the stages before the report");
    let provenance = Provenance::read(&paths.provenance()).unwrap();
    assert_eq!(provenance.results.stage_seconds.0.len(), 7, "provenance.json has the reduction's");
    let text = std::fs::read_to_string(paths.summary()).unwrap();
    assert!(!text.contains("NaN") && text.contains("\"command\""), "{text}");
    // It validates against its published schema, and the check can fail.
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(common::repo_file("docs/summary.schema.json")).unwrap()).unwrap();
    let document: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(common::schema::violations(&document, &schema), Vec::<String>::new());
    let mut broken = document.clone();
    broken["beams"][0]["status"] = "fine".into();
    broken["dwells"] = (-1).into();
    broken["inputs"][0]["sha256"] = "abc".into();
    broken.as_object_mut().unwrap().remove("warnings");
    assert_eq!(
        common::schema::violations(&broken, &schema).len(),
        4,
        "{:?}",
        common::schema::violations(&broken, &schema)
    );
    // Inputs are recorded relative to the summary's folder, so the folder can move with them.
    assert!(summary.inputs.iter().flatten().any(|i| i.path == "../run/dwells.csv"), "{:?}", summary.inputs);
    let lockins = read_lockin(&paths.lockin()).unwrap();
    let dwells = read_run_log(&run).unwrap().dwells.len();
    assert_eq!(lockins.len(), dwells * result.reduction.outcome.channels_used);
    assert!(lockins.iter().all(|l| l.sigma > 0.0 && l.channel.starts_with('m')));
    let meta = RunMeta::read(&run).unwrap();
    assert_eq!(meta.geometry, "K1");
    assert_eq!(meta.frame_eyelets().unwrap()[0], [0.05819, 0.07788], "sw eyelet of the K1 preset");
    let html = std::fs::read_to_string(paths.report_html()).unwrap();
    assert_eq!(html.matches("data:image/png;base64,").count(), 2, "panel and alignment figure inside the page");
    for file in [
        paths.report_md(),
        paths.report_html(),
        paths.recording(),
        paths.panel(),
        paths.map_fits(0, 0),
        paths.alignment(),
        paths.residual_png(0, 0),
    ] {
        assert!(file.exists(), "{} missing", file.display());
    }

    // `publish` on the existing directory reads fits.csv instead of fitting again.
    let before = fits_performed();
    let output = common::hotspot(&["publish", "--reduced", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = hotspot::pipeline::publish(
        &out,
        None,
        &hotspot::publish::rerun_log::RerunTarget::Save(d.join("again.rrd")),
        &[],
    )
    .unwrap();
    assert!(text.contains("again.rrd"), "{text}");
    assert_eq!(fits_performed(), before, "publishing an existing reduction fits nothing");
}

#[test]
fn fit_json_on_a_maps_file_alone_writes_null_for_what_it_cannot_know() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = common::simulated_run(
        d,
        &["snake", "--geometry", "K1", "--nx", "4", "--ny", "3", "--span", "0.12,0.08", "--center", "0.29,0.23"],
    );
    let beams = d.join("beams.csv");
    std::fs::write(&beams, BEAMS).unwrap();
    let synth = d.join("synth");
    common::synthesize(&run, &beams, &synth, &["--feeds", "0", "--specs", "0-1", "--pols", "0", "--format", "parquet"]);
    let out = d.join("reduced");
    let inputs = ReduceInputs {
        timestreams: vec![synth.join("timestreams.parquet")],
        runfile: None,
        archive_t0: None,
        channels: synth.join("channels.csv"),
        run,
        out: out.clone(),
    };
    let config = ReduceConfig { clock_offset: ClockOffset::Fixed(0.0), ..Default::default() };
    reduce_report_publish(&inputs, &config, Some(&beams), &Silent).unwrap();
    let maps = ReductionPaths::new(&out).maps();
    let fit = d.join("fit");
    let output = common::hotspot(&[
        "fit",
        "--maps",
        path_str(&maps),
        "--predicted",
        path_str(&beams),
        "--out",
        path_str(&fit),
        "--json",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    // No run, no inputs: null, not the empty list, empty names and 0 dwells a script
    // could take for measured values; and the document is still valid.
    let fitted: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    for key in ["inputs", "mirror", "run_dir", "dwells", "run_start_utc"] {
        assert!(fitted[key].is_null(), "{key}: {}", fitted[key]);
    }
    assert_eq!(fitted["maps"], 1);
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(common::repo_file("docs/summary.schema.json")).unwrap()).unwrap();
    assert_eq!(common::schema::violations(&fitted, &schema), Vec::<String>::new());
    // The reduction's own summary knows them.
    let summary = hotspot::publish::summary::Summary::read(&ReductionPaths::new(&out).summary()).unwrap();
    assert_eq!((summary.mirror.as_deref(), summary.dwells), (Some("K1"), Some(12)));
    assert!(summary.inputs.is_some_and(|i| !i.is_empty()));
}
