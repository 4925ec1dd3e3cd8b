//! The synthetic TIME instrument: a noiseless dwell demodulates to the set amplitude, the
//! noise RMS follows --snr, and spikes, dropped frames and dead channels appear as asked.

use crate::common;

use std::path::{Path, PathBuf};

use crate::common::{hotspot, path_str, stderr, stdout};
use hotspot::beam::GaussianBeam;
use hotspot::geometry::Point;
use hotspot::hardware::emitter::lit_emitters;
use hotspot::instrument::parquet::read_parquet;
use hotspot::instrument::runfile::Runfile;
use hotspot::instrument::{read_mce, FrameTiming, Timestreams};
use hotspot::rundir::read_run_log;

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.26,0.25,0.07,0.05,0.4\n3,0,0.33,0.21,0.08,0.08,0\n3,1,0.34,0.22,0.08,0.07,1.0\n";

/// A small simulated run (4 × 3 K1 grid) to synthesise data for, and a beam table.
fn small_run(dir: &Path) -> (PathBuf, PathBuf) {
    let args = ["snake", "--geometry", "K1", "--nx", "4", "--ny", "3", "--span", "0.12,0.08", "--center", "0.28,0.24"];
    let plan = common::plan_file(dir, "plan.csv", &args);
    let run = dir.join("run");
    let output = hotspot(&["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--out", path_str(&run)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let beams = dir.join("beams.csv");
    std::fs::write(&beams, BEAMS).unwrap();
    (run, beams)
}

fn synth(run: &Path, beams: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["synth", "--run", path_str(run), "--beams", path_str(beams), "--out", path_str(out)];
    args.extend_from_slice(&["--feeds", "0,3", "--specs", "0-4"]);
    args.extend_from_slice(extra);
    let output = hotspot(&args);
    assert!(output.status.success(), "{}", stderr(&output));
    stdout(&output)
}

fn gains(out: &Path) -> Vec<(String, f64, bool)> {
    std::fs::read_to_string(out.join("channel_truth.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (v[0].to_string(), v[1].parse().unwrap(), v[2] == "1")
        })
        .collect()
}

/// Mean of the samples inside and outside the ON intervals of one dwell's chop window.
fn on_off_means(streams: &Timestreams, channel: usize, edges: &[(f64, bool)]) -> (f64, f64) {
    let (start, end) = (edges[0].0, edges.last().unwrap().0);
    let mut on = (0.0, 0);
    let mut off = (0.0, 0);
    for (i, &t) in streams.times.iter().enumerate() {
        if t < start || t >= end {
            continue;
        }
        let state = edges.iter().rev().find(|e| e.0 <= t).unwrap().1;
        let v = f64::from(streams.data[[i, channel]]);
        if state {
            on = (on.0 + v, on.1 + 1);
        } else {
            off = (off.0 + v, off.1 + 1);
        }
    }
    (on.0 / f64::from(on.1), off.0 / f64::from(off.1))
}

#[test]
fn a_noiseless_dwell_demodulates_to_the_set_amplitude() {
    let dir = tempfile::tempdir().unwrap();
    let (run, beams) = small_run(dir.path());
    let out = dir.path().join("synth");
    synth(&run, &beams, &out, &["--snr", "inf", "--tau", "0", "--amplitude", "500", "--format", "parquet"]);
    let streams = read_parquet(&out.join("timestreams.parquet")).unwrap();
    let log = read_run_log(&run).unwrap();
    let truth = gains(&out);
    let beam = GaussianBeam { center: Point::new(0.26, 0.25), fwhm_major: 0.07, fwhm_minor: 0.05, theta: 0.4 };
    let map = hotspot::instrument::channels::ChannelMap::read(&out.join("channels.csv")).unwrap();
    let feed0 = map.channels.iter().find(|c| c.feed == 0).unwrap();
    let gain = truth.iter().find(|t| t.0 == feed0.channel).unwrap().1;
    let channel = streams.channels.iter().position(|c| c == &feed0.channel).unwrap();
    let peak: f64 = lit_emitters(1).iter().map(|o| beam.response(beam.center + o)).sum();
    for dwell in &log.dwells {
        let edges: Vec<(f64, bool)> = log.edges.iter().filter(|e| e.0 == dwell.point_id).map(|e| (e.1, e.2)).collect();
        let (on, off) = on_off_means(&streams, channel, &edges);
        let expected = 500.0 * gain * beam.response(dwell.position) / peak;
        assert!(off.abs() < 1e-9, "nothing but the source: off level {off}");
        assert!(
            (on - off - expected).abs() < 1e-3 * expected.max(1.0),
            "dwell {}: step {} vs {expected}",
            dwell.point_id,
            on - off
        );
    }
}

#[test]
fn noise_rms_follows_the_requested_snr() {
    let dir = tempfile::tempdir().unwrap();
    let (run, beams) = small_run(dir.path());
    let out = dir.path().join("synth");
    synth(&run, &beams, &out, &["--snr", "2", "--amplitude", "1000", "--format", "parquet", "--seed", "9"]);
    let streams = read_parquet(&out.join("timestreams.parquet")).unwrap();
    let log = read_run_log(&run).unwrap();
    // Samples before the first dwell: noise only. Expected σ = amplitude / SNR = 500.
    let before = log.dwells[0].t_start - 0.5;
    for channel in 0..streams.channels.len() {
        let values: Vec<f64> = streams
            .times
            .iter()
            .enumerate()
            .filter(|(_, &t)| t < before)
            .map(|(i, _)| f64::from(streams.data[[i, channel]]))
            .collect();
        assert!(values.len() > 200);
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let rms = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        // 5 % tolerance; the estimate itself scatters by 1/√(2n) ≈ 4 % here, so test the
        // pooled value tightly and each channel loosely.
        assert!((rms / 500.0 - 1.0).abs() < 0.15, "{}: rms {rms}", streams.channels[channel]);
    }
    let pooled: Vec<f64> = (0..streams.channels.len())
        .flat_map(|c| streams.times.iter().enumerate().filter(|(_, &t)| t < before).map(move |(i, _)| (i, c)))
        .map(|(i, c)| f64::from(streams.data[[i, c]]))
        .collect();
    let n = pooled.len() as f64;
    let rms = (pooled.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    assert!((rms / 500.0 - 1.0).abs() < 0.05, "pooled rms {rms}");
}

#[test]
fn spikes_dropped_frames_and_dead_channels_appear_as_requested() {
    let dir = tempfile::tempdir().unwrap();
    let (run, beams) = small_run(dir.path());
    let out = dir.path().join("synth");
    let summary =
        synth(&run, &beams, &out, &["--snr", "5", "--spikes", "0.001", "--dropped-frames", "7", "--dead", "3"]);
    assert!(summary.contains("(7 dropped)") && summary.contains("3 dead channels"), "{summary}");
    let truth = gains(&out);
    let dead: Vec<&String> = truth.iter().filter(|t| t.2).map(|t| &t.0).collect();
    assert_eq!(dead.len(), 3);
    let streams = read_parquet(&out.join("timestreams.parquet")).unwrap();
    for name in &dead {
        let j = streams.channels.iter().position(|c| c == *name).unwrap();
        assert!(streams.data.column(j).iter().all(|v| *v == 0.0), "{name} is flat");
    }
    // Spikes: 100 σ single samples at ~1e-3 per sample.
    let sigma = 1000.0 / 5.0;
    let spikes = streams.data.iter().filter(|v| f64::from(**v) > 50.0 * sigma).count();
    let expected = 0.001 * (streams.samples() * (streams.channels.len() - 3)) as f64;
    assert!((spikes as f64 - expected).abs() < 5.0 * expected.sqrt() + 3.0, "{spikes} spikes vs {expected}");
    // Dropped frames: gaps in the MCE frame counter and in time.
    let runfile = Runfile::read(&out.join("mce0.dat.run")).unwrap();
    let decoded = read_mce(&out.join("mce0.dat"), &runfile, &FrameTiming::Ctime, 0).unwrap();
    assert_eq!(decoded.bad.dropped(), 7);
    assert_eq!(decoded.timestreams.samples(), streams.samples());
    // CTIME is the first frame's time, so both formats share one time axis.
    assert_eq!(decoded.timestreams.times[0], streams.times[0]);
    let j = decoded.timestreams.channels.iter().position(|c| c == &streams.channels[1]).unwrap();
    let (a, b) = (decoded.timestreams.data[[100, j]], streams.data[[100, 1]]);
    assert!((a - b).abs() <= 1.0 / 4096.0 + 1e-3 * b.abs(), "MCE {a} vs Parquet {b}");
}

#[test]
fn synthesis_is_deterministic_for_a_seed_and_shifts_with_the_clock_offset() {
    let dir = tempfile::tempdir().unwrap();
    let (run, beams) = small_run(dir.path());
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    synth(&run, &beams, &a, &["--seed", "4", "--format", "mce"]);
    synth(&run, &beams, &b, &["--seed", "4", "--format", "mce"]);
    assert_eq!(std::fs::read(a.join("mce1.dat")).unwrap(), std::fs::read(b.join("mce1.dat")).unwrap());
    synth(&run, &beams, &c, &["--snr", "inf", "--tau", "0", "--format", "parquet", "--clock-offset", "0.37"]);
    let streams = read_parquet(&c.join("timestreams.parquet")).unwrap();
    let log = read_run_log(&run).unwrap();
    let first_on = log.edges.iter().find(|e| e.2).unwrap().1 + 0.37;
    let dt = streams.times[1] - streams.times[0];
    let lit: Vec<f64> =
        streams.times.iter().enumerate().filter(|(i, _)| streams.data[[*i, 0]] != 0.0).map(|(_, t)| *t).collect();
    assert!((lit[0] - first_on).abs() <= dt, "first lit sample {} vs first ON edge + offset {first_on}", lit[0]);
}

#[test]
fn a_spike_probability_outside_0_to_1_is_refused_at_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let (run, beams) = small_run(dir.path());
    let out = dir.path().join("synth");
    for p in ["2", "nan", "inf", "1.0000001"] {
        let args = ["synth", "--run", path_str(&run), "--beams", path_str(&beams), "--out", path_str(&out)];
        let output = hotspot(&[&args[..], &["--spikes", p]].concat());
        common::assert_exit(&output, 2, "--spikes");
        assert!(!stderr(&output).contains("panicked") && !out.exists(), "{}", stderr(&output));
    }
}
