//! Batch jobs: reductions listed in a TOML file run once, are skipped while their inputs
//! are unchanged (their summary then comes from the fits.csv they left), and run again
//! when an input changes; a bad job file is refused naming its line.

use crate::common;

use crate::common::{hotspot, path_str, stderr};

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n";

#[test]
fn batch_runs_two_jobs_then_skips_both() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = common::simulated_run(
        d,
        &["snake", "--geometry", "K1", "--nx", "5", "--ny", "4", "--span", "0.16,0.1", "--center", "0.29,0.23"],
    );
    std::fs::write(d.join("beams.csv"), BEAMS).unwrap();
    let beams = d.join("beams.csv");
    common::synthesize(
        &run,
        &beams,
        &d.join("synth"),
        &["--feeds", "0,5", "--specs", "0-3", "--pols", "0", "--snr", "10", "--format", "parquet"],
    );
    let job = d.join("jobs.toml");
    let common_fields = "timestreams = [\"synth/timestreams.parquet\"]\nchannels = \"synth/channels.csv\"\nrun = \"run\"\npredicted = \"beams.csv\"\n";
    std::fs::write(
        &job,
        format!("[[job]]\nname = \"low\"\nout = \"reduced/low\"\nspecs = [0, 1]\n{common_fields}\n[[job]]\nname = \"high\"\nout = \"reduced/high\"\nspecs = [2, 3]\n{common_fields}"),
    )
    .unwrap();
    let first = hotspot(&["batch", path_str(&job)]);
    assert!(first.status.success(), "{}", stderr(&first));
    let text = String::from_utf8_lossy(&first.stdout).into_owned();
    assert!(text.contains("low: reduced") && text.contains("high: reduced"), "{text}");
    let summary = std::fs::read_to_string(d.join("batch_summary.csv")).unwrap();
    assert!(summary.starts_with("job,feed,pol,status,"));
    assert_eq!(summary.lines().filter(|l| l.starts_with("low,")).count(), 2);
    assert_eq!(summary.lines().filter(|l| l.starts_with("high,")).count(), 2);
    let second = hotspot(&["batch", path_str(&job)]);
    assert!(second.status.success(), "{}", stderr(&second));
    let text = String::from_utf8_lossy(&second.stdout).into_owned();
    assert!(text.contains("low: skipped (up to date)") && text.contains("high: skipped (up to date)"), "{text}");
    assert_eq!(std::fs::read_to_string(d.join("batch_summary.csv")).unwrap(), summary);
    // The prediction is a hashed input of the reduction (its fits depend on it), in
    // provenance.json and so in summary.json; sha256 as the independent one computes it.
    let hashed = |name: &str| {
        let provenance = hotspot::reduce::products::Provenance::read(&d.join("reduced/low/provenance.json")).unwrap();
        provenance.inputs.iter().find(|i| i.path.ends_with(name)).map(|i| i.sha256.clone())
    };
    assert!(hashed("beams.csv").is_some(), "the prediction among the inputs");
    common::assert_provenance_hashes(&d.join("reduced/low/provenance.json"), "batch_runs_two_jobs_then_skips_both");
    let summary_json = std::fs::read_to_string(d.join("reduced/low/summary.json")).unwrap();
    assert!(summary_json.contains("beams.csv"), "{summary_json}");
    // A changed prediction makes the job run again, and its new hash is recorded.
    let before = hashed("beams.csv");
    std::fs::write(&beams, BEAMS.replace("0.27,", "0.271,")).unwrap();
    let third = String::from_utf8_lossy(&hotspot(&["batch", path_str(&job)]).stdout).into_owned();
    assert!(third.contains("low: reduced"), "{third}");
    assert_ne!(hashed("beams.csv"), before);
}

#[test]
fn a_bad_job_file_is_refused_naming_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("jobs.toml");
    std::fs::write(&job, "[[job]]\nname = \"K1\"\npols = 0-1\n").unwrap();
    let output = hotspot(&["batch", path_str(&job)]);
    common::assert_exit(&output, 2, "jobs.toml");
    assert!(stderr(&output).contains("line 3"), "{}", stderr(&output));
}

#[test]
fn a_job_takes_every_reduce_setting_and_a_failing_job_leaves_the_others_running() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = common::fixture("netcdf/measurement");
    let (archive, channels, run) = (m.join("archive"), m.join("channels.csv"), m.join("run"));
    let paths = format!(
        "timestreams = [\"{}\"]\nchannels = \"{}\"\nrun = \"{}\"\n",
        path_str(&archive),
        path_str(&channels),
        path_str(&run)
    );
    // A folder of netCDF archives as the timestreams, and every setting away from its default.
    let good = format!(
        "[[job]]\nname = \"good\"\nout = \"reduced/good\"\n{paths}specs = [0, 1, 2, 3, 4, 5]\npols = [0, 1]\n\
         spec_groups = [[0, 1, 2], [3, 4, 5]]\nspike_threshold = 7.5\nspike_dilate = 3\nbaseline_order = 2\n\
         max_masked_fraction = 0.3\nclock_offset = 0.37\ndrift = false\nphase_snr_min = 4.0\npixel = [0.014, 0.014]\n\
         combine_pols = true\nmemory_mb = 256.0\nt0 = 1780000000.0\nchannels_to_log = [\"m0r00c00\"]\n"
    );
    // A run directory that does not exist, and a channel to log that the map lacks.
    let missing = format!(
        "[[job]]\nname = \"missing\"\nout = \"reduced/missing\"\ntimestreams = [\"{}\"]\nchannels = \"{}\"\nrun = \"nowhere\"\nclock_offset = 0.37\n",
        path_str(&archive),
        path_str(&channels)
    );
    let unknown = format!(
        "[[job]]\nname = \"unknown_channel\"\nout = \"reduced/unknown\"\n{paths}clock_offset = \"auto\"\nchannels_to_log = [\"m7r31c31\"]\n"
    );
    let job = d.join("jobs.toml");
    std::fs::write(&job, format!("{missing}\n{good}\n{unknown}")).unwrap();
    let output = hotspot(&["batch", path_str(&job)]);
    let err = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{err}");
    assert!(err.contains("2 of the batch's jobs failed"), "{err}");
    assert!(err.contains("job \"missing\" failed") && err.contains("nowhere"), "{err}");
    assert!(err.contains("job \"unknown_channel\" failed") && err.contains("m7r31c31"), "{err}");
    let text = common::stdout(&output);
    assert!(text.contains("good: reduced into"), "{text}");

    // The settings reached the reduction: its provenance records each as the job gave it.
    let provenance =
        hotspot::reduce::products::Provenance::read(&d.join("reduced/good/provenance.json")).unwrap().parameters;
    assert_eq!(provenance.specs, Some(vec![0, 1, 2, 3, 4, 5]));
    assert_eq!(provenance.pols, Some(vec![0, 1]));
    assert_eq!((provenance.spike_threshold_sigma, provenance.spike_dilate_samples), (7.5, 3));
    assert_eq!((provenance.baseline_order, provenance.max_masked_fraction), (2, 0.3));
    assert!(provenance.clock_offset.contains("0.37") && !provenance.clock_offset.contains("auto"));
    assert!(!provenance.drift_correction && provenance.combine_pols);
    assert_eq!((provenance.phase_snr_min, provenance.memory_mb), (4.0, 256.0));
    assert_eq!(provenance.pixel_m, Some([0.014, 0.014]));
    assert_eq!(provenance.archive_t0, Some(1780000000.0));
    assert!(provenance.spec_bands.is_some());
    let fits = std::fs::read_to_string(d.join("reduced/good/fits.csv")).unwrap();
    assert!(fits.lines().skip(1).all(|l| l.split(',').nth(1) == Some("2")), "combined pols only: {fits}");
    assert!(fits.lines().any(|l| l.split(',').nth(2) == Some("1")), "a second band: {fits}");

    // Every job has its rows: the good one its maps, each failed one a row saying why.
    let summary = std::fs::read_to_string(d.join("batch_summary.csv")).unwrap();
    assert!(summary.starts_with("job,feed,pol,status,x0_m,"), "{summary}");
    assert!(summary.lines().next().unwrap().ends_with(",error"));
    assert_eq!(summary.lines().filter(|l| l.starts_with("good,") && l.contains(",2,converged,")).count(), 2);
    for name in ["missing", "unknown_channel"] {
        let rows: Vec<&str> = summary.lines().filter(|l| l.starts_with(&format!("{name},"))).collect();
        assert_eq!(rows.len(), 1, "{summary}");
        assert!(rows[0].starts_with(&format!("{name},,,failed,")) && rows[0].len() > 30, "{}", rows[0]);
    }
}

#[test]
fn a_setting_no_reduction_can_use_is_refused_before_any_job_runs() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("jobs.toml");
    let base = "timestreams = [\"t.parquet\"]\nchannels = \"c.csv\"\nrun = \"run\"\n";
    for (setting, needle) in [
        ("spike_threshold = 0.5", "spike_threshold"),
        ("clock_offset = \"later\"", "clock_offset"),
        ("spec_bins = 2\nspec_groups = [[0]]", "spec_groups"),
        ("pixel = [0.01, -0.01]", "pixel"),
    ] {
        std::fs::write(&job, format!("[[job]]\nname = \"K1\"\nout = \"o\"\n{base}{setting}\n")).unwrap();
        let output = hotspot(&["batch", path_str(&job)]);
        common::assert_exit(&output, 2, needle);
        assert!(stderr(&output).contains("job \"K1\"") && stderr(&output).contains("jobs.toml"), "{}", stderr(&output));
        assert!(!dir.path().join("o").exists() && !dir.path().join("batch_summary.csv").exists());
    }
}
