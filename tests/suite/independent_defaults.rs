//! The reduction's defaults judged on measurements from an independent generator
//! (`tests/independent/measurement`: its own mapper, detector and fault models, none of
//! hotspot's code): the tie-point drift correction, glitch masking, the automatic clock
//! offset and the channel-map check, each against that generator's truth. Every test prints
//! its numbers to stderr (which the harness does not capture) before it asserts, so a
//! failing run still shows every cell.
//!
//! The automatic clock search costs about a minute per dev-profile reduction, so only the
//! clock test uses it; the others give the true offset (`--clock-offset`) and leave every
//! other setting at its default. `HOTSPOT_INDEPENDENT_AUTO_CLOCK=1` makes every reduction
//! use the automatic offset; `HOTSPOT_INDEPENDENT_KEEP=1` keeps the realisations (their
//! folder is printed).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use crate::common::reduction::{f64s, fit_rows, read_frame};
use hotspot_measurement::write::Written;
use hotspot_measurement::{Config, GainDrift, Glitches, Measurement, Role, Tie};

/// Fixed, so a failure reproduces.
const SEED: u64 = 20_261_221;

fn say(text: impl AsRef<str>) {
    let _ = writeln!(std::io::stderr(), "{}", text.as_ref());
}

/// A folder for one test's realisations (kept, and named, with HOTSPOT_INDEPENDENT_KEEP=1).
fn workdir(test: &str) -> (Option<tempfile::TempDir>, PathBuf) {
    let dir = tempfile::Builder::new().prefix(&format!("indep-{test}-")).tempdir().unwrap();
    if std::env::var_os("HOTSPOT_INDEPENDENT_KEEP").is_some() {
        let path = dir.keep();
        say(format!("{test}: realisations kept in {}", path.display()));
        (None, path)
    } else {
        let path = dir.path().to_path_buf();
        (Some(dir), path)
    }
}

/// Runs `f` on every item, two at a time (the machine has two cores; each reduction is
/// partly serial), returning the results in item order.
fn in_parallel<I: Sync, T: Send>(items: &[I], f: impl Fn(&I) -> T + Sync) -> Vec<T> {
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some(item) = items.get(k) else { break };
                let value = f(item);
                results.lock().unwrap().push((k, value));
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, v)| v).collect()
}

fn generate(cfg: &Config, dir: &Path) -> (Measurement, Written) {
    let measurement = Measurement::generate(cfg);
    let written = measurement.write(dir).unwrap();
    (measurement, written)
}

struct Reduced {
    out: PathBuf,
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Reduced {
    fn expect_ok(&self) -> &Reduced {
        assert_eq!(self.code, Some(0), "reduce into {} failed:\n{}\n{}", self.out.display(), self.stdout, self.stderr);
        self
    }
}

enum Clock {
    /// `--clock-offset` the generator's truth (unless HOTSPOT_INDEPENDENT_AUTO_CLOCK is set).
    Truth,
    /// The default: the automatic offset.
    Default,
}

/// `hotspot reduce` of a written measurement through `channels` into `DIR/name`, the true
/// beams as the prediction, every option at its default but the clock (see [`Clock`]) and `extra`.
fn reduce(m: &Measurement, w: &Written, channels: &Path, name: &str, clock: Clock, extra: &[&str]) -> Reduced {
    let out = w.dir.join(name);
    let offset = m.config.clock_offset_s.to_string();
    let mut args: Vec<&str> = vec!["reduce"];
    for (flag, path) in [
        ("--timestreams", w.timestreams.as_path()),
        ("--channels", channels),
        ("--run", &w.run),
        ("--predicted", &w.truth),
        ("--out", &out),
    ] {
        args.extend([flag, path.to_str().unwrap()]);
    }
    if matches!(clock, Clock::Truth) && std::env::var_os("HOTSPOT_INDEPENDENT_AUTO_CLOCK").is_none() {
        args.extend(["--clock-offset", &offset]);
    }
    args.extend_from_slice(extra);
    let output = Command::new(env!("CARGO_BIN_EXE_hotspot")).args(&args).output().expect("run hotspot");
    Reduced {
        out,
        code: output.status.code(),
        stdout: String::from_utf8_lossy(&output.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
    }
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The co-added fits (band −1) of pols 0 and 1, keyed by (feed, pol).
fn coadd_fits(out: &Path) -> BTreeMap<(u32, u32), BTreeMap<String, String>> {
    fit_rows(out)
        .into_iter()
        .filter(|r| r["band"] == "-1" && (r["pol"] == "0" || r["pol"] == "1"))
        .map(|r| ((r["feed"].parse().unwrap(), r["pol"].parse().unwrap()), r))
        .collect()
}

fn num(row: &BTreeMap<String, String>, key: &str) -> f64 {
    row.get(key).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)
}

const FIT_PARAMETERS: [&str; 4] = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m"];

/// A reduction against the truth.
#[derive(Debug, Default)]
struct Score {
    /// (fitted − true)/σ of x0, y0 and both FWHMs of every converged co-add.
    fit_pulls: Vec<f64>,
    /// fitted − true (m), the same parameters.
    fit_errors: Vec<f64>,
    /// fitted/true − 1 of each FWHM.
    fwhm_major: Vec<f64>,
    fwhm_minor: Vec<f64>,
    /// fitted peak / truth amplitude.
    peak_ratio: Vec<f64>,
    /// (map − truth)/σ of every co-add pixel; truth = run-mean-gain amplitude × beam.
    pixel_pulls: Vec<f64>,
    unconverged: Vec<String>,
}

impl Score {
    fn of(m: &Measurement, out: &Path) -> Score {
        let mut score = Score::default();
        for beam in &m.config.beams {
            let Some(row) = coadd_fits(out).remove(&(beam.feed, beam.pol)) else {
                score.unconverged.push(format!("feed {} pol {}: no fit", beam.feed, beam.pol));
                continue;
            };
            if row["status"] != "converged" {
                score.unconverged.push(format!("feed {} pol {}: {}", beam.feed, beam.pol, row["status"]));
                continue;
            }
            let truth = [beam.x0, beam.y0, beam.fwhm_major, beam.fwhm_minor];
            for (name, t) in FIT_PARAMETERS.iter().zip(truth) {
                let (value, err) = (num(&row, name), num(&row, &format!("{name}_err")));
                score.fit_pulls.push((value - t) / err);
                score.fit_errors.push(value - t);
            }
            score.fwhm_major.push(num(&row, "fwhm_major_m") / beam.fwhm_major - 1.0);
            score.fwhm_minor.push(num(&row, "fwhm_minor_m") / beam.fwhm_minor - 1.0);
            score.peak_ratio.push(num(&row, "peak") / m.map_amplitude(beam.feed, beam.pol));
        }
        let maps = read_frame(&out.join("maps.parquet"));
        let (feed, pol, band) = (f64s(&maps, "feed"), f64s(&maps, "pol"), f64s(&maps, "band"));
        let (x, y, value, sigma) = (f64s(&maps, "x_m"), f64s(&maps, "y_m"), f64s(&maps, "value"), f64s(&maps, "sigma"));
        for k in 0..feed.len() {
            if band[k] != -1.0 || pol[k] > 1.0 {
                continue;
            }
            let (f, p) = (feed[k] as u32, pol[k] as u32);
            let beam = m.config.beams.iter().find(|b| b.feed == f && b.pol == p).expect("a map of a true beam");
            let truth = m.map_amplitude(f, p) * beam.response(x[k], y[k]);
            score.pixel_pulls.push((value[k] - truth) / sigma[k]);
        }
        score
    }

    fn fit_pull_rms(&self) -> f64 {
        rms(&self.fit_pulls)
    }
    fn pixel_pull_rms(&self) -> f64 {
        rms(&self.pixel_pulls)
    }
    fn fit_error_rms(&self) -> f64 {
        rms(&self.fit_errors)
    }

    fn line(&self) -> String {
        format!(
            "fit pull {:5.2}  pixel pull {:5.2}  fit err {:6.3} mm  FWHM bias {:+6.2}/{:+6.2} %  peak/truth {:.4}{}",
            self.fit_pull_rms(),
            self.pixel_pull_rms(),
            1e3 * self.fit_error_rms(),
            100.0 * mean(&self.fwhm_major),
            100.0 * mean(&self.fwhm_minor),
            mean(&self.peak_ratio),
            if self.unconverged.is_empty() { String::new() } else { format!("  UNCONVERGED {:?}", self.unconverged) }
        )
    }
}

fn tie_name(tie: Tie) -> &'static str {
    match tie {
        Tie::OnBeam { .. } => "on a beam",
        Tie::MirrorCentre => "off beams",
        Tie::At { .. } => "faint (15 %)",
    }
}

// ------------------------------------------------------------------------------------------
// The generator against itself.

/// Welch estimate of a one-sided PSD at frequency `f` (Hann segments of `len`, half overlap).
fn psd_at(samples: &[f64], fs: f64, f: f64, len: usize) -> f64 {
    let window: Vec<f64> =
        (0..len).map(|k| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / len as f64).cos()).collect();
    let norm: f64 = window.iter().map(|w| w * w).sum();
    let (mut total, mut segments) = (0.0, 0);
    let mut start = 0;
    while start + len <= samples.len() {
        let seg = &samples[start..start + len];
        let m = mean(seg);
        let (mut re, mut im) = (0.0, 0.0);
        for (k, (v, w)) in seg.iter().zip(&window).enumerate() {
            let phase = std::f64::consts::TAU * f * k as f64 / fs;
            re += (v - m) * w * phase.cos();
            im -= (v - m) * w * phase.sin();
        }
        total += 2.0 * (re * re + im * im) / (fs * norm);
        segments += 1;
        start += len / 2;
    }
    total / segments as f64
}

#[test]
fn generator_truth_is_self_consistent() {
    let (_keep, dir) = workdir("generator");
    let cfg = Config::small(SEED, 20.0, Tie::OnBeam { feed: 2 });
    let m = Measurement::generate(&cfg);
    let fs = cfg.sample_rate_hz;
    let n = m.t.len();

    // Geometry: the mirror centre is dark for every beam, the on-beam tie sits on feed 2's
    // centre, the raster is a 9 × 9 snake from the NW corner with a tie visit before each row.
    for beam in &cfg.beams {
        let dark = beam.response(cfg.mirror_centre.0, cfg.mirror_centre.1);
        assert!(dark < 1e-3, "feed {} pol {} sees the mirror centre at {dark:.1e}", beam.feed, beam.pol);
    }
    let grid: Vec<_> = m.dwells.iter().filter(|d| d.role == Role::Grid).collect();
    let ties: Vec<_> = m.dwells.iter().filter(|d| d.role == Role::Tie).collect();
    assert_eq!((grid.len(), ties.len()), (81, 10));
    assert_eq!((grid[0].row, grid[0].col, grid[8].col, grid[9].col, grid[9].row), (8, 0, 8, 8, 7));
    assert_eq!((ties[0].x, ties[0].y), cfg.tie_position());
    assert!(m.dwells[0].role == Role::Tie && m.dwells[10].role == Role::Tie && m.dwells[90].role == Role::Tie);
    // Dwells: 8 whole periods starting OFF; moves irregular, longer to and from the tie.
    let gaps: Vec<f64> = m.dwells.windows(2).map(|p| p[1].window().0 - p[0].window().1).collect();
    let touches_tie = |k: usize| m.dwells[k].role == Role::Tie || m.dwells[k + 1].role == Role::Tie;
    let grid_gaps: Vec<f64> = gaps.iter().enumerate().filter(|(k, _)| !touches_tie(*k)).map(|(_, g)| *g).collect();
    let tie_gaps: Vec<f64> = gaps.iter().enumerate().filter(|(k, _)| touches_tie(*k)).map(|(_, g)| *g).collect();
    let spread =
        grid_gaps.iter().cloned().fold(f64::MIN, f64::max) - grid_gaps.iter().cloned().fold(f64::MAX, f64::min);
    say(format!(
        "generator: {} samples at {fs:.2} Hz × {} channels; moves between grid points {:.2} s (spread {spread:.2} s), to/from the tie {:.2} s",
        n,
        m.channels.len(),
        mean(&grid_gaps),
        mean(&tie_gaps)
    ));
    assert!(spread > 0.1 && mean(&tie_gaps) > mean(&grid_gaps) + 1.0);
    for d in &m.dwells {
        assert_eq!(d.edges.len(), 1 + 2 * cfg.periods_per_dwell);
        assert_eq!(d.edges[0].1, 0);
        assert!(((d.t_end() - d.window().0) - cfg.periods_per_dwell as f64 / cfg.chop_hz).abs() < 1e-3);
    }

    // Noise: white σ from first differences off source (outside every chop window), and the
    // 1/f spectrum of the model itself against its knee.
    let mut off = vec![true; n];
    for d in 0..m.dwells.len() {
        let (a, b) = m.window_samples(d);
        off[a.saturating_sub(2)..(b + 10).min(n)].iter_mut().for_each(|v| *v = false);
    }
    let mut worst: f64 = 0.0;
    for (c, channel) in m.channels.iter().enumerate() {
        let data = &m.data[c];
        if channel.dead {
            assert!(data.iter().all(|&v| v == data[0]), "{} is dead but not constant", channel.name);
            continue;
        }
        let diffs: Vec<f64> =
            (1..n).filter(|&k| off[k] && off[k - 1]).map(|k| f64::from(data[k] - data[k - 1])).collect();
        let sigma = rms(&diffs) / 2f64.sqrt();
        worst = worst.max((sigma / channel.sigma - 1.0).abs());
    }
    say(format!("generator: white σ from off-source first differences within {:.2} % of the truth", 100.0 * worst));
    assert!(worst < 0.03);
    let mut probe = m.channels[1].clone();
    probe.knee_hz = 1.0;
    let mut rng = <rand::rngs::SmallRng as rand::SeedableRng>::seed_from_u64(3);
    let noise = hotspot_measurement::detector::noise(&probe, fs, 1 << 17, &mut rng);
    let white_psd = 2.0 * probe.sigma * probe.sigma / fs;
    for f in [0.1, 0.3, 1.0, 30.0] {
        let measured = psd_at(&noise, fs, f, 8192) / white_psd;
        let expected = 1.0 + probe.knee_hz / f;
        say(format!("generator: noise PSD at {f} Hz = {measured:.2} × white (model 1 + f_knee/f = {expected:.2})"));
        assert!((measured / expected - 1.0).abs() < 0.25, "PSD at {f} Hz");
    }

    // Signal: per dwell, the settled ON − OFF difference is amplitude × gain × drift × beam.
    let half = 0.5 / cfg.chop_hz;
    let settle = 8; // samples (≥ 6 τ at the slowest lag)
                    // The least-squares scale of the measured steps on the modelled ones, per channel, and
                    // its error from the white noise alone (1/f adds a little at 5 Hz).
    let (mut slopes, mut pulls) = (Vec::new(), Vec::new());
    for (c, channel) in m.channels.iter().enumerate().filter(|(_, c)| !c.dead) {
        let beam = cfg.beams.iter().find(|b| b.feed == channel.feed && b.pol == channel.pol).unwrap();
        let (mut sxy, mut sxx, mut var) = (0.0, 0.0, 0.0);
        for (d, dwell) in m.dwells.iter().enumerate() {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for (t_edge, state) in &dwell.edges[..dwell.edges.len() - 1] {
                let first = ((t_edge + cfg.clock_offset_s - m.t[0]) * fs).ceil() as usize + settle;
                let last = ((t_edge + half + cfg.clock_offset_s - m.t[0]) * fs).floor() as usize;
                let target = if *state == 1 { &mut on } else { &mut off };
                target.extend((first..last).map(|k| f64::from(m.data[c][k])));
            }
            let step = mean(&on) - mean(&off);
            let model = beam.amplitude * channel.gain * m.dwell_gain[d] * beam.response(dwell.x, dwell.y);
            sxy += step * model;
            sxx += model * model;
            var += model * model * channel.sigma.powi(2) * (1.0 / on.len() as f64 + 1.0 / off.len() as f64);
        }
        slopes.push(sxy / sxx);
        pulls.push((sxy / sxx - 1.0) / (var.sqrt() / sxx));
    }
    let worst = pulls.iter().map(|p| p.abs()).fold(0.0, f64::max);
    say(format!(
        "generator: ON − OFF steps / modelled steps over {} live channels: mean {:.5}, pulls rms {:.2}, worst {worst:.2}",
        slopes.len(),
        mean(&slopes),
        rms(&pulls)
    ));
    assert!((mean(&slopes) - 1.0).abs() < 0.002 && rms(&pulls) < 1.5 && worst < 4.5);

    // Gain drift: 10 % linear, run mean 1, and the same samples otherwise.
    let drifting = Measurement::generate(&Config { gain_drift: GainDrift::Linear { total: 0.10 }, ..cfg.clone() });
    let (g0, g1) = (drifting.dwell_gain[0], drifting.dwell_gain[drifting.dwell_gain.len() - 1]);
    say(format!("generator: 10 % drift from {g0:.4} to {g1:.4}, run mean {:.5}", drifting.run_mean_gain()));
    assert!((g0 - 0.95).abs() < 0.002 && (g1 - 1.05).abs() < 0.002 && (drifting.run_mean_gain() - 1.0).abs() < 0.005);

    // Glitches: the glitched samples differ from the clean realisation by what the truth
    // says (±1 adu of rounding), and nowhere else.
    let glitchy = Measurement::generate(&Config { glitches: Some(Glitches::of_width(3, (10.0, 50.0))), ..cfg.clone() });
    let mut expected = vec![vec![0.0f64; n]; m.channels.len()];
    for g in &glitchy.glitches {
        for (k, added) in g.samples(n, 0.0) {
            expected[g.channel][k] += added;
        }
    }
    let mut worst: f64 = 0.0;
    for ((glitched, clean), added) in glitchy.data.iter().zip(&m.data).zip(&expected) {
        for ((g, c), a) in glitched.iter().zip(clean).zip(added) {
            worst = worst.max((f64::from(g - c) - a).abs());
        }
    }
    let bright = glitchy.glitches_in_windows().iter().filter(|(g, d)| glitchy.response(g.channel, *d) > 0.5).count();
    say(format!(
        "generator: {} glitch events ({} in chop windows, {bright} in dwells at > 50 % of a beam's peak); glitched − clean samples match the truth within {worst} adu",
        glitchy.glitches.len(),
        glitchy.glitches_in_windows().len()
    ));
    assert!(worst <= 1.0 && bright >= 46);

    // Clock offset: a pure shift of the detector's time axis; the run directory is unchanged.
    let shifted = Measurement::generate(&Config { clock_offset_s: 25.6, ..cfg.clone() });
    assert_eq!(shifted.data, m.data);
    assert!(shifted.t.iter().zip(&m.t).all(|(a, b)| (a - b - 25.6).abs() < 1e-6));
    assert_eq!(
        shifted.dwells.iter().map(|d| d.edges.clone()).collect::<Vec<_>>(),
        m.dwells.iter().map(|d| d.edges.clone()).collect::<Vec<_>>()
    );

    // Channel map: K live channels under another feed, the rest under their own.
    let wrong = Measurement::generate(&Config { misassigned: 8, ..cfg.clone() });
    let moved: Vec<_> = wrong.channels.iter().filter(|c| c.written_feed != c.feed).collect();
    assert_eq!(moved.len(), 8);
    assert!(moved.iter().all(|c| !c.dead));
    assert_eq!(wrong.data, m.data);

    // And through hotspot, without the drift correction, at SNR 20: every beam where the
    // truth puts it (this checks the generator's conventions: positions, angles, FWHM, units).
    let written = m.write(&dir).unwrap();
    let reduced = reduce(&m, &written, &written.channels, "reduced", Clock::Truth, &["--no-drift"]);
    reduced.expect_ok();
    let score = Score::of(&m, &reduced.out);
    say(format!("generator: SNR 20, --no-drift: {}", score.line()));
    assert!(score.unconverged.is_empty());
    assert!(score.fit_errors.iter().all(|e| e.abs() < 1.0e-3), "{:?}", score.fit_errors);
    assert!(score.fit_pulls.iter().all(|p| p.abs() < 5.0), "{:?}", score.fit_pulls);
    assert!(score.peak_ratio.iter().all(|r| (r - 1.0).abs() < 0.02), "{:?}", score.peak_ratio);
}

// ------------------------------------------------------------------------------------------
// Drift: SNR × tie placement × gain drift, the default against --no-drift.

/// A tie point at 15 % of feed 2's pol-0 peak, out along the beam's minor axis.
fn faint_tie() -> Tie {
    let beam = &hotspot_measurement::four_feed_beams()[0];
    let r = (-2.0 * 0.15f64.ln()).sqrt() * beam.fwhm_minor / hotspot_measurement::config::FWHM_PER_SIGMA;
    Tie::At { x: beam.x0 - r * beam.theta.sin(), y: beam.y0 + r * beam.theta.cos() }
}

#[test]
fn drift_correction_defaults() {
    let (_keep, dir) = workdir("drift");
    let mut cells = Vec::new();
    for (i, snr) in [1.0, 2.0, 5.0, 20.0].into_iter().enumerate() {
        for (j, tie) in [Tie::OnBeam { feed: 2 }, Tie::MirrorCentre].into_iter().enumerate() {
            for (k, drift) in [GainDrift::None, GainDrift::Linear { total: 0.10 }].into_iter().enumerate() {
                cells.push((snr, tie, drift, SEED + 100 * i as u64 + 10 * j as u64 + k as u64));
            }
        }
        // Beyond the two placements: a faint tie on a beam's wing (the case), where
        // a correction from a noisy reference must not cost more than it gains.
        if (2.0..=5.0).contains(&snr) {
            cells.push((snr, faint_tie(), GainDrift::None, SEED + 100 * i as u64 + 50));
        }
    }
    let results = in_parallel(&cells, |&(snr, tie, drift, seed)| {
        let cfg = Config { gain_drift: drift, ..Config::small(seed, snr, tie) };
        let cell =
            dir.join(format!("snr{snr}_{}_{}", seed % 100, if drift == GainDrift::None { "flat" } else { "drift" }));
        let (m, w) = generate(&cfg, &cell);
        let default = reduce(&m, &w, &w.channels, "default", Clock::Truth, &[]);
        let no_drift = reduce(&m, &w, &w.channels, "no_drift", Clock::Truth, &["--no-drift"]);
        default.expect_ok();
        no_drift.expect_ok();
        (Score::of(&m, &default.out), Score::of(&m, &no_drift.out))
    });

    say("drift matrix (pulls: rms over 8 beams × x0, y0, FWHMs; pixel pulls: rms over 8 maps × 81 pixels against the");
    say("run-mean-gain amplitude × the true beam; FWHM bias: mean fitted/true − 1 of the major/minor axes)");
    let mut failures = Vec::new();
    let mut pooled: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (&(snr, tie, drift, _), (default, plain)) in cells.iter().zip(&results) {
        let drifting = drift != GainDrift::None;
        let cell = format!("SNR {snr:>2}, tie {}, {}", tie_name(tie), if drifting { "10 % drift" } else { "no drift" });
        say(format!("{cell:<38} default:    {}", default.line()));
        say(format!("{:<38} --no-drift: {}", "", plain.line()));
        let mut fail = |what: String| failures.push(format!("{cell}: {what}"));
        if !default.unconverged.is_empty() {
            fail(format!("fits did not converge: {:?}", default.unconverged));
        }
        // With a drifting gain and a dark tie point nothing in the data measures the drift:
        // honest pulls are not to be had, but the correction must not make things worse.
        let recoverable = !drifting || matches!(tie, Tie::OnBeam { .. });
        if recoverable {
            let pixel = default.pixel_pull_rms();
            if !(0.85..=1.2).contains(&pixel) {
                fail(format!("pixel-pull rms {pixel:.3} outside [0.85, 1.2]"));
            }
            // 32 fit pulls give an rms that scatters by ±0.125 about 1: the band is judged on
            // each SNR's cells pooled (96 pulls); a single cell only fails far outside it.
            pooled.entry(format!("SNR {snr}")).or_default().extend(&default.fit_pulls);
            if default.fit_pull_rms() > 1.6 {
                fail(format!("fit-pull rms {:.3} (> 1.6 even for 32 pulls)", default.fit_pull_rms()));
            }
        }
        if !drifting || matches!(tie, Tie::MirrorCentre) {
            for (what, d, p) in [
                ("fit-pull rms", default.fit_pull_rms(), plain.fit_pull_rms()),
                ("pixel-pull rms", default.pixel_pull_rms(), plain.pixel_pull_rms()),
                ("rms fit error", default.fit_error_rms(), plain.fit_error_rms()),
            ] {
                if d > 1.05 * p {
                    fail(format!("default {what} {d:.4} is worse than --no-drift's {p:.4} by more than 5 %"));
                }
            }
        }
        if drifting && matches!(tie, Tie::OnBeam { .. }) && snr >= 5.0 {
            for (axis, bias) in [("major", mean(&default.fwhm_major)), ("minor", mean(&default.fwhm_minor))] {
                if bias.abs() >= 0.01 {
                    fail(format!("FWHM {axis} bias {:+.2} % (≥ 1 %)", 100.0 * bias));
                }
            }
        }
    }
    for (group, pulls) in &pooled {
        let value = rms(pulls);
        say(format!("pooled fit-pull rms, {group} (recoverable cells, {} pulls): {value:.3}", pulls.len()));
        if !(0.85..=1.2).contains(&value) {
            failures.push(format!("{group}: pooled fit-pull rms {value:.3} outside [0.85, 1.2]"));
        }
    }
    assert!(failures.is_empty(), "{} drift-matrix failures:\n{}", failures.len(), failures.join("\n"));
}

// ------------------------------------------------------------------------------------------
// Glitches.

/// lockin.parquet's (point_id, channel) → (n_used, n_masked).
fn lockin_counts(out: &Path) -> BTreeMap<(u32, String), (u32, u32)> {
    let frame = read_frame(&out.join("lockin.parquet"));
    let points = f64s(&frame, "point_id");
    let channels: Vec<String> =
        frame.column("channel").unwrap().str().unwrap().iter().map(|v| v.unwrap_or_default().to_string()).collect();
    let (used, masked) = (f64s(&frame, "n_used"), f64s(&frame, "n_masked"));
    (0..points.len()).map(|k| ((points[k] as u32, channels[k].clone()), (used[k] as u32, masked[k] as u32))).collect()
}

/// A map pixel: (feed, pol, band, row, col).
type PixelKey = (i64, i64, i64, i64, i64);

/// Every map pixel's (value, σ).
fn map_pixels(out: &Path) -> BTreeMap<PixelKey, (f64, f64)> {
    let maps = read_frame(&out.join("maps.parquet"));
    let keys: Vec<Vec<f64>> = ["feed", "pol", "band", "row", "col"].iter().map(|c| f64s(&maps, c)).collect();
    let (value, sigma) = (f64s(&maps, "value"), f64s(&maps, "sigma"));
    (0..value.len())
        .map(|k| {
            let key = (keys[0][k] as i64, keys[1][k] as i64, keys[2][k] as i64, keys[3][k] as i64, keys[4][k] as i64);
            (key, (value[k], sigma[k]))
        })
        .collect()
}

/// Fraction of samples masked in the chop windows no glitch comes near (all of them, and
/// those at ≥ 50 % of the channel's beam peak).
fn clean_masked_fraction(m: &Measurement, counts: &BTreeMap<(u32, String), (u32, u32)>) -> (f64, f64, u64) {
    let mut touched: BTreeSet<(usize, usize)> = BTreeSet::new();
    for g in &m.glitches {
        let tail = g.samples(m.t.len(), 0.01 * m.channels[g.channel].sigma).len();
        for d in 0..m.dwells.len() {
            let (a, b) = m.window_samples(d);
            if g.first_sample < b + 10 && g.first_sample + tail + 10 > a {
                touched.insert((g.channel, d));
            }
        }
    }
    let (mut all, mut all_masked, mut peak, mut peak_masked) = (0u64, 0u64, 0u64, 0u64);
    for (c, channel) in m.channels.iter().enumerate() {
        for (d, dwell) in m.dwells.iter().enumerate() {
            if touched.contains(&(c, d)) {
                continue;
            }
            let Some(&(used, masked)) = counts.get(&(dwell.point_id, channel.name.clone())) else { continue };
            all += u64::from(used + masked);
            all_masked += u64::from(masked);
            if m.response(c, d) >= 0.5 {
                peak += u64::from(used + masked);
                peak_masked += u64::from(masked);
            }
        }
    }
    (all_masked as f64 / all as f64, peak_masked as f64 / peak as f64, peak)
}

#[test]
fn glitches_are_masked() {
    let (_keep, dir) = workdir("glitches");
    let base = Config::small(SEED + 7, 20.0, Tie::OnBeam { feed: 2 });
    let widths = [0usize, 1, 2, 3, 5, 10]; // 0: the glitch-free realisation
    let runs = in_parallel(&widths, |&width| {
        let glitches = (width > 0).then(|| Glitches::of_width(width, (10.0, 50.0)));
        let cfg = Config { glitches, ..base.clone() };
        let (m, w) = generate(&cfg, &dir.join(format!("width{width}")));
        let reduced = reduce(&m, &w, &w.channels, "reduced", Clock::Truth, &[]);
        reduced.expect_ok();
        (m, reduced.out)
    });
    let (clean, clean_out) = &runs[0];
    let clean_maps = map_pixels(clean_out);
    let mut failures = Vec::new();
    let (all, peak, peak_samples) = clean_masked_fraction(clean, &lockin_counts(clean_out));
    say(format!(
        "glitches: none injected, SNR 20: {:.4} % of clean window samples masked, {:.4} % of {peak_samples} at ≥ 50 % of a beam's peak",
        100.0 * all,
        100.0 * peak
    ));
    if peak >= 0.001 {
        failures
            .push(format!("no glitches: {:.3} % of clean samples masked on the beam peaks (≥ 0.1 %)", 100.0 * peak));
    }
    for ((m, out), &width) in runs.iter().zip(&widths).skip(1) {
        let counts = lockin_counts(out);
        // Core samples of the glitches in each (dwell, channel) window.
        let mut cores: BTreeMap<(u32, String), (u32, usize)> = BTreeMap::new();
        for (g, d) in m.glitches_in_windows() {
            let entry = cores.entry((m.dwells[d].point_id, m.channels[g.channel].name.clone())).or_default();
            entry.0 += g.width as u32;
            entry.1 += 1;
        }
        let (mut events, mut masked, mut bright_events, mut bright_masked) = (0, 0, 0, 0);
        let mut missed = Vec::new();
        for ((point, channel), (core, n_events)) in &cores {
            let n_masked = counts.get(&(*point, channel.clone())).map_or(0, |c| c.1);
            let c = m.channels.iter().position(|ch| &ch.name == channel).unwrap();
            let d = m.dwells.iter().position(|dw| dw.point_id == *point).unwrap();
            let bright = m.response(c, d) > 0.5;
            events += n_events;
            bright_events += if bright { *n_events } else { 0 };
            if n_masked >= *core {
                masked += n_events;
                bright_masked += if bright { *n_events } else { 0 };
            } else if missed.len() < 6 {
                missed.push(format!("{channel} at point {point} ({core} core samples, {n_masked} masked)"));
            }
        }
        let fraction = masked as f64 / events as f64;
        let (all, peak, _) = clean_masked_fraction(m, &counts);
        let glitched_maps = map_pixels(out);
        let differences: Vec<(f64, f64)> = clean_maps
            .iter()
            .filter_map(|(key, (v, s))| glitched_maps.get(key).map(|(g, _)| ((g - v).abs() / s, v / s)))
            .collect();
        let worst = differences.iter().map(|d| d.0).fold(0.0, f64::max);
        let spread = rms(&differences.iter().map(|d| d.0).collect::<Vec<_>>());
        let at = differences.iter().copied().max_by(|a, b| a.0.total_cmp(&b.0)).map_or(0.0, |d| d.1);
        say(format!(
            "glitches: width {width:>2}: map differences rms {spread:.3} σ; the worst pixel is at {at:.0} σ of signal"
        ));
        say(format!(
            "glitches: width {width:>2}, 10–50 σ: {masked}/{events} events in chop windows masked ({:.1} %; on beam peaks {bright_masked}/{bright_events}); clean samples masked {:.4} % (on peaks {:.4} %); maps differ from the glitch-free ones by ≤ {worst:.3} σ{}",
            100.0 * fraction,
            100.0 * all,
            100.0 * peak,
            if missed.is_empty() { String::new() } else { format!("; missed e.g. {}", missed.join(", ")) }
        ));
        if fraction < 0.99 {
            failures.push(format!("width {width}: {:.1} % of glitch events masked (< 99 %)", 100.0 * fraction));
        }
        // Masking k of a window's N samples discards their noise too: the lock-in moves by
        // about √(2k/N) of its σ from the glitch-free one, whatever the masking does. Here
        // every channel of a feed has glitches in the same brightest dwell (the generator
        // puts two in each channel's), so a peak pixel loses 10–27 of ~400 samples in all six
        // channels (≈ 0.27 σ each, measured −0.49 … +0.15 σ) and the peak moves with it. So
        // the fits and pixels are held to half a σ at worst (measured ≤ 0.37 and ≤ 0.38 σ,
        // at those peaks), the pixels to 0.1 σ rms (0.04–0.06 σ), not to the 0.3 σ the
        // issue names, which lies inside that floor.
        let clean_fits = coadd_fits(clean_out);
        let moved = coadd_fits(out)
            .iter()
            .flat_map(|(key, fit)| {
                let reference = &clean_fits[key];
                ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m"]
                    .map(|p| (num(fit, p) - num(reference, p)).abs() / num(reference, &format!("{p}_err")))
            })
            .fold(0.0, f64::max);
        say(format!("glitches: width {width:>2}: fits moved by ≤ {moved:.3} σ from the glitch-free ones"));
        if moved.is_nan() || moved > 0.5 {
            failures.push(format!("width {width}: a fit moved {moved:.2} σ from the glitch-free fit (> 0.5 σ)"));
        }
        if worst > 0.5 || spread > 0.1 {
            failures.push(format!(
                "width {width}: map pixels moved up to {worst:.2} σ (rms {spread:.3} σ) from the glitch-free map (> 0.5 σ, or rms > 0.1 σ)"
            ));
        }
        if peak >= 0.001 {
            failures
                .push(format!("width {width}: {:.3} % of clean samples on the peaks masked (≥ 0.1 %)", 100.0 * peak));
        }
        if glitched_maps.len() != clean_maps.len() {
            failures.push(format!(
                "width {width}: {} map pixels, the glitch-free maps have {}",
                glitched_maps.len(),
                clean_maps.len()
            ));
        }
    }
    assert!(failures.is_empty(), "{} glitch failures:\n{}", failures.len(), failures.join("\n"));
}

// ------------------------------------------------------------------------------------------
// Clock offsets, found by the default (automatic) search.

#[test]
fn clock_offsets_are_found_or_refused() {
    let (_keep, dir) = workdir("clock");
    let offsets = [0.0, 0.3, 2.5, 25.6, -40.0];
    let results = in_parallel(&offsets, |&offset| {
        // Three spectral channels a feed/pol: the automatic search's cost grows with the
        // channels it refines, and 22 live ones are plenty to find an offset.
        let cfg = Config {
            clock_offset_s: offset,
            specs: vec![5, 28, 50],
            ..Config::small(SEED + 3, 5.0, Tie::OnBeam { feed: 2 })
        };
        let (m, w) = generate(&cfg, &dir.join(format!("offset{offset}")));
        reduce(&m, &w, &w.channels, "reduced", Clock::Default, &[])
    });
    let mut failures = Vec::new();
    for (&offset, reduced) in offsets.iter().zip(&results) {
        let verdict = if reduced.code == Some(0) {
            let text = std::fs::read_to_string(reduced.out.join("provenance.json")).unwrap();
            let record: serde_json::Value = serde_json::from_str(&text).unwrap();
            let found = record["results"]["clock_offset_s"].as_f64().unwrap_or(f64::NAN);
            let error = found - offset;
            if error.abs() > 0.002 || error.is_nan() {
                failures.push(format!("offset {offset:+} s: exit 0 with {found:+.4} s ({:+.1} ms off)", 1e3 * error));
            }
            format!("exit 0, found {found:+.4} s ({:+.2} ms)", 1e3 * error)
        } else {
            // The error, not the progress lines or the summary that prints the offset found.
            let line = reduced.stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string();
            if !line.to_lowercase().contains("clock offset") {
                failures.push(format!(
                    "offset {offset:+} s: exit {:?} without naming the clock offset: {line}",
                    reduced.code
                ));
            }
            format!("exit {:?}: {line}", reduced.code)
        };
        say(format!("clock offset {offset:+6} s: {verdict}"));
    }
    assert!(failures.is_empty(), "{} clock failures:\n{}", failures.len(), failures.join("\n"));
}

// ------------------------------------------------------------------------------------------
// Channels written under the wrong feed.

fn qa_flags(out: &Path) -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(out.join("qa.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (name, flag) =
        (header.iter().position(|h| *h == "channel").unwrap(), header.iter().position(|h| *h == "flag").unwrap());
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| !f.get(flag).unwrap_or(&"").is_empty())
        .map(|f| (f[name].to_string(), f[flag].to_string()))
        .collect()
}

/// The largest |Δ|/σ between two reductions' co-add fits (σ of `reference`), and where.
fn fit_distance(out: &Path, reference: &Path) -> (f64, String) {
    let (a, b) = (coadd_fits(out), coadd_fits(reference));
    let mut worst = (0.0, String::new());
    for (key, row) in &b {
        for name in FIT_PARAMETERS {
            let other = a.get(key).map_or(f64::NAN, |r| num(r, name));
            let d = ((other - num(row, name)) / num(row, &format!("{name}_err"))).abs();
            if d > worst.0 || d.is_nan() {
                worst = (if d.is_nan() { f64::INFINITY } else { d }, format!("feed {} pol {} {name}", key.0, key.1));
            }
        }
    }
    worst
}

#[test]
fn misassigned_channels_are_found() {
    let (_keep, dir) = workdir("channels");
    let cfg = Config { misassigned: 8, ..Config::small(SEED + 5, 5.0, Tie::OnBeam { feed: 2 }) };
    let (m, w) = generate(&cfg, &dir.join("snr5"));
    let dropped = w.dir.join("channels_true_without_moved.csv");
    m.write_channels(&dropped, |c| c.feed, |c| c.written_feed == c.feed).unwrap();
    let moved: Vec<&str> = m.channels.iter().filter(|c| c.written_feed != c.feed).map(|c| c.name.as_str()).collect();
    let dead: BTreeSet<String> = m.channels.iter().filter(|c| c.dead).map(|c| c.name.clone()).collect();
    let low = Config::small(SEED + 6, 2.0, Tie::OnBeam { feed: 2 });
    let (m2, w2) = generate(&low, &dir.join("snr2"));
    let dead2: BTreeSet<String> = m2.channels.iter().filter(|c| c.dead).map(|c| c.name.clone()).collect();

    let jobs: Vec<(&Measurement, &Written, PathBuf, &str)> = vec![
        (&m, &w, w.channels.clone(), "wrong_map"),
        (&m, &w, w.channels_true.clone(), "true_map"),
        (&m, &w, dropped.clone(), "true_map_without_moved"),
        (&m2, &w2, w2.channels_true.clone(), "true_map"),
    ];
    let runs = in_parallel(&jobs, |(m, w, channels, name)| reduce(m, w, channels, name, Clock::Truth, &[]));
    for run in &runs {
        run.expect_ok();
    }
    let (wrong, right, without, right2) = (&runs[0], &runs[1], &runs[2], &runs[3]);

    let mut failures = Vec::new();
    let flags = qa_flags(&wrong.out);
    for name in &moved {
        let c = m.channels.iter().find(|c| c.name == *name).unwrap();
        let flag = flags.get(*name).cloned().unwrap_or_default();
        let warned: Vec<&str> =
            wrong.stdout.lines().filter(|l| l.contains(name) && l.to_lowercase().contains("channel map")).collect();
        say(format!(
            "channel map: {name} (feed {} written as {}): qa flag {flag:?}; stdout warning: {}",
            c.feed,
            c.written_feed,
            warned.first().copied().unwrap_or("none")
        ));
        if !flag.split(|ch: char| !ch.is_alphanumeric() && ch != '_').any(|f| f == "beam_elsewhere") {
            failures.push(format!("{name}: qa.csv flag {flag:?}, not beam_elsewhere"));
        }
        if warned.is_empty() {
            failures.push(format!("{name}: no stdout line names it with the words \"channel map\""));
        }
    }
    let (vs_right, where_right) = fit_distance(&wrong.out, &right.out);
    let (vs_without, where_without) = fit_distance(&wrong.out, &without.out);
    say(format!(
        "channel map: fits with the wrong map vs the correct map: ≤ {vs_right:.2} σ ({where_right}); vs the correct map without the 8 channels: ≤ {vs_without:.2} σ ({where_without})"
    ));
    // Either repair is right: moving the channels back to their feed (= the correct map) or
    // leaving them out (= the correct map without them); a mixture of wrong beams is not.
    if vs_right > 0.5 && vs_without > 0.5 {
        failures.push(format!(
            "fits {vs_right:.2} σ from the correct map's ({where_right}) and {vs_without:.2} σ from it without the moved channels"
        ));
    }
    for (label, run, dead) in [("SNR 5", right, &dead), ("SNR 2", right2, &dead2)] {
        let flags = qa_flags(&run.out);
        let flagged: BTreeSet<String> = flags.keys().cloned().collect();
        say(format!("channel map: correct map at {label}: flagged {flags:?} (dead: {dead:?})"));
        if &flagged != dead {
            failures.push(format!("correct map at {label}: flagged {flags:?}, only the dead {dead:?} should be"));
        }
        let warned: Vec<&str> = run.stdout.lines().filter(|l| l.to_lowercase().contains("channel map")).collect();
        if !warned.is_empty() {
            failures.push(format!("correct map at {label}: stdout warns {warned:?}"));
        }
    }
    assert!(failures.is_empty(), "{} channel-map failures:\n{}", failures.len(), failures.join("\n"));
}
