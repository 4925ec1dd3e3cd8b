//! Batch jobs: reductions listed in a TOML file run once, are skipped while their inputs
//! are unchanged (their summary then comes from the fits.csv they left), and run again
//! when an input changes; a bad job file is refused naming its line.

mod common;

use common::{hotspot, path_str, stderr};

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
