//! The synthetic TIME instrument: detector timestreams for a run directory, from known
//! beams, so the reduction can be tested against truth.
//!
//! Physics per detector (feed f, polarisation p, spectral channel s):
//! - the raft's emitters: 13 IR-50s in three groups — centre (bit 0), an inner ring of 6
//!   at 9.25 mm (bit 1; radius assumed, not given by the paper) and an outer ring of 6 at
//!   18.5 mm (bit 2); the source term is the beam summed over the lit emitters;
//! - the beam: the (f, p) row of the beam table; with `fwhm_scaling` its FWHM ∝ 1/ν over
//!   the 186–324 GHz band (the table's width applies at the band centre);
//! - the source is seen only while ON (chop edges, mapper clock, shifted by the clock
//!   offset = detector − mapper), through a single-pole response with time constant τ,
//!   integrated exactly between samples (the detector sees the source continuously; its
//!   output is sampled);
//! - per-channel gains (±10 % log-normal), a linear gain drift over the run, white noise
//!   set by the per-sample SNR at the beam peak, optional 1/f noise above a knee, spikes,
//!   dropped frames and dead (flat) channels.
//!
//! Output: `channels.csv`, the timestreams (MCE flat files `mce{p}.dat` + `.run` for both
//! polarisations, and/or one wide `timestreams.parquet`), and `truth.csv` (the beams in
//! the predicted-beam format, plus `channel_truth.csv`: `channel,gain,dead`). Deterministic for a
//! seed; MCE output streams frame by frame, so memory stays bounded.

use std::collections::BTreeSet;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use ndarray::Array2;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::beam::{beam_for, read_beam_table, BeamEntry, GaussianBeam};
use crate::csvio::{fmt_f64, write_atomically, write_csv};
use crate::error::{Error, Result};
use crate::hardware::emitter::lit_emitters;
use crate::instrument::channels::{nominal_frequency_hz as frequency, ChannelInfo, ChannelMap, TIME_BAND_HZ as BAND};
use crate::instrument::mce::{FlatWriter, Layout, MCE_CLOCK_HZ};
use crate::instrument::parquet::ChunkedParquetWriter;
use crate::instrument::Timestreams;
use crate::rundir::{read_run_log, RunLog};

/// MCE timing of the synthetic data: 33 rows × 92 × data_rate 165 ≈ 99.8 Hz.
pub const SYNTH_ROWS: i32 = 33;
pub const SYNTH_ROW_LEN: i32 = 92;
pub const SYNTH_DATA_RATE: i32 = 165;

/// Output formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SynthFormat {
    Mce,
    Parquet,
    Both,
}

impl std::str::FromStr for SynthFormat {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mce" => Ok(SynthFormat::Mce),
            "parquet" => Ok(SynthFormat::Parquet),
            "both" => Ok(SynthFormat::Both),
            _ => Err(format!("expected mce, parquet or both, found {s:?}")),
        }
    }
}

/// Every knob of the synthetic instrument.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    pub feeds: Vec<u32>,
    pub pols: Vec<u32>,
    pub specs: Vec<u32>,
    /// Per-sample SNR at the beam peak (with the lit emitters); infinite = noiseless.
    pub snr: f64,
    /// Detector time constant (s).
    pub tau: f64,
    /// 1/f knee frequency (Hz); 0 = white noise only.
    pub knee: f64,
    /// Fractional gain change from the start to the end of the run.
    pub drift: f64,
    /// Spike probability per sample (amplitude 100 σ).
    pub spikes: f64,
    /// Frames to drop at random.
    pub dropped_frames: usize,
    /// Channels to make dead (flat).
    pub dead: usize,
    /// Detector clock minus mapper clock (s).
    pub clock_offset: f64,
    /// Scale FWHM ∝ 1/ν across the band.
    pub fwhm_scaling: bool,
    /// Source amplitude at the beam peak (detector units).
    pub amplitude: f64,
    pub format: SynthFormat,
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            feeds: (0..16).collect(),
            pols: vec![0, 1],
            specs: (0..60).collect(),
            snr: 1.0,
            tau: 0.01,
            knee: 0.0,
            drift: 0.0,
            spikes: 0.0,
            dropped_frames: 0,
            dead: 0,
            clock_offset: 0.0,
            fwhm_scaling: false,
            amplitude: 1000.0,
            format: SynthFormat::Both,
            seed: 1,
        }
    }
}

/// One synthesised detector.
struct Detector {
    info: ChannelInfo,
    beam: GaussianBeam,
    gain: f64,
    dead: bool,
    /// Per-dwell source term (beam summed over the lit emitters).
    dwell_signal: Vec<f64>,
    filtered: f64,
    /// 1/f noise: AR(1) components (state, coefficient, innovation σ).
    red: Vec<(f64, f64, f64)>,
}

/// The ON intervals of each dwell, on the detector clock.
fn on_intervals(log: &RunLog, offset: f64) -> Vec<Vec<(f64, f64)>> {
    log.dwells
        .iter()
        .map(|d| {
            let edges: Vec<(f64, bool)> =
                log.edges.iter().filter(|e| e.0 == d.point_id).map(|e| (e.1 + offset, e.2)).collect();
            let mut intervals = Vec::new();
            let mut start = None;
            for (t, on) in edges {
                match (on, start) {
                    (true, None) => start = Some(t),
                    (false, Some(s)) => {
                        intervals.push((s, t));
                        start = None;
                    }
                    _ => {}
                }
            }
            intervals
        })
        .collect()
}

/// Synthesises timestreams for a run directory; returns a summary.
pub fn synthesize(run: &Path, beams: &Path, out: &Path, config: &SynthConfig) -> Result<String> {
    synthesize_with(run, beams, out, config, &crate::progress::Silent)
}

/// [`synthesize`], reporting the frames written to `progress`.
pub fn synthesize_with(
    run: &Path,
    beams: &Path,
    out: &Path,
    config: &SynthConfig,
    progress: &dyn crate::progress::Progress,
) -> Result<String> {
    // A probability outside [0, 1] made the sampler panic mid-write.
    if !(0.0..=1.0).contains(&config.spikes) {
        return Err(Error::Rejected(format!(
            "spike probability {}: expected a probability from 0 to 1",
            config.spikes
        )));
    }
    let log = read_run_log(run)?;
    let table = read_beam_table(beams)?;
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    let mut rng = SmallRng::seed_from_u64(config.seed);
    let rate = MCE_CLOCK_HZ / f64::from(SYNTH_ROWS * SYNTH_ROW_LEN * SYNTH_DATA_RATE);
    let dt = 1.0 / rate;
    let intervals = on_intervals(&log, config.clock_offset);
    // Start on a whole second so the runfile's integer CTIME is exactly the first frame.
    let first =
        (log.dwells.iter().map(|d| d.t_start).fold(f64::INFINITY, f64::min) + config.clock_offset - 3.0).floor();
    let last = log.dwells.iter().map(|d| d.t_end).fold(f64::NEG_INFINITY, f64::max) + config.clock_offset + 3.0;
    let n_frames = ((last - first) / dt).ceil() as usize;

    let mut detectors = build_detectors(&table, config, &log, &mut rng)?;
    let dead: BTreeSet<usize> = pick_distinct(&mut rng, detectors.len(), config.dead);
    for &d in &dead {
        detectors[d].dead = true;
    }
    let dropped: BTreeSet<usize> = pick_distinct(&mut rng, n_frames, config.dropped_frames);
    let sigma = if config.snr.is_finite() && config.snr > 0.0 { config.amplitude / config.snr } else { 0.0 };
    let white = Normal::new(0.0, 1.0).expect("unit normal");
    // 1/f noise: AR(1) processes at log-spaced time constants, scaled so the PSD at the
    // knee matches the white level.
    for detector in &mut detectors {
        if config.knee > 0.0 && sigma > 0.0 {
            detector.red = (0..6)
                .map(|k| {
                    let corner = config.knee * 0.5f64.powi(k);
                    let a = (-2.0 * std::f64::consts::PI * corner * dt).exp();
                    (0.0, a, sigma * (1.0 - a * a).sqrt() * (config.knee / corner).sqrt() / 6f64.sqrt())
                })
                .collect();
        }
    }

    let map = ChannelMap { channels: detectors.iter().map(|d| d.info.clone()).collect() };
    map.write(&out.join("channels.csv"))?;
    write_truth(&out.join("truth.csv"), &detectors, config)?;
    let channel_truth =
        detectors.iter().map(|d| vec![d.info.channel.clone(), fmt_f64(d.gain), u8::from(d.dead).to_string()]);
    write_csv(&out.join("channel_truth.csv"), &["channel", "gain", "dead"], channel_truth)?;

    let want_mce = matches!(config.format, SynthFormat::Mce | SynthFormat::Both);
    let want_parquet = matches!(config.format, SynthFormat::Parquet | SynthFormat::Both);
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: SYNTH_ROWS as usize, cols: 8, data_modes: vec![1; 4] };
    let mut writers: Vec<FlatWriter<BufWriter<std::fs::File>>> = Vec::new();
    if want_mce {
        for &pol in &config.pols {
            let path = out.join(format!("mce{pol}.dat"));
            let file = std::fs::File::create(&path).map_err(|e| Error::writing(&path, e))?;
            writers.push(FlatWriter::new(
                BufWriter::new(file),
                layout.clone(),
                SYNTH_ROWS,
                SYNTH_ROW_LEN,
                SYNTH_DATA_RATE,
            ));
            write_runfile(&PathBuf::from(format!("{}.run", path.display())), first, n_frames - dropped.len())?;
        }
    }
    // Channel index within its MCE's frame: row-major over (row, 32 columns).
    let slot = |c: &ChannelInfo| c.mux_row as usize * 32 + c.mux_col as usize;
    let names: Vec<String> = map.channels.iter().map(|c| c.channel.clone()).collect();
    let mut parquet: Option<ChunkedParquetWriter> = None;
    let mut parquet_rows: Vec<f64> = Vec::new();
    let mut parquet_data: Vec<f32> = Vec::new();
    let mut dwell_cursor = 0usize;
    let mut counter = 0u32;
    let stage = progress.stage("synth frames", n_frames as u64);
    for frame in 0..n_frames {
        if (frame + 1) % 1024 == 0 || frame + 1 == n_frames {
            stage.advance((frame % 1024 + 1) as u64);
        }
        let t = first + frame as f64 * dt;
        while dwell_cursor + 1 < log.dwells.len() && intervals[dwell_cursor].last().is_some_and(|iv| t > iv.1 + 0.5) {
            dwell_cursor += 1;
        }
        // The source over (t − dt, t]: piecewise constant, split at the chop edges, so the
        // single-pole response is integrated exactly in continuous time.
        let segments = source_segments(&intervals[dwell_cursor], t - dt, t);
        let progress = (t - first) / (last - first);
        // Every detector shares τ, so each piece's decay is computed once per frame.
        let decays: Vec<(f64, bool)> = segments
            .iter()
            .map(|&(duration, lit)| (if config.tau > 0.0 { (-duration / config.tau).exp() } else { 0.0 }, lit))
            .collect();
        let mut values = vec![0.0f64; detectors.len()];
        for (value, detector) in values.iter_mut().zip(detectors.iter_mut()) {
            let level = detector.dwell_signal[dwell_cursor];
            for &(decay, lit) in &decays {
                let target = if lit { level } else { 0.0 };
                detector.filtered = target + (detector.filtered - target) * decay;
            }
            let mut noise = sigma * white.sample(&mut rng);
            for (state, a, s) in &mut detector.red {
                *state = *a * *state + *s * white.sample(&mut rng);
                noise += *state;
            }
            if config.spikes > 0.0 && rng.random_bool(config.spikes) {
                noise += 100.0 * sigma.max(config.amplitude * 1e-3);
            }
            let gain = detector.gain * (1.0 + config.drift * progress);
            *value = if detector.dead { 0.0 } else { gain * config.amplitude * detector.filtered + noise };
        }
        if dropped.contains(&frame) {
            counter += 1; // the MCE counted it; it never reached the disk
            continue;
        }
        for (writer, &pol) in writers.iter_mut().zip(&config.pols) {
            let mut frame_values = vec![0.0; layout.channel_count()];
            for (detector, value) in detectors.iter().zip(&values) {
                if detector.info.pol == pol {
                    frame_values[slot(&detector.info)] = *value;
                }
            }
            let words = writer.encode(&frame_values);
            writer.write_frame(counter, frame as i32, &words).map_err(|e| Error::writing(out, e))?;
        }
        if want_parquet {
            parquet_rows.push(t);
            parquet_data.extend(values.iter().map(|&v| v as f32));
            if parquet_rows.len() == PARQUET_CHUNK_ROWS {
                flush_chunk(out, &names, &mut parquet_rows, &mut parquet_data, &mut parquet)?;
            }
        }
        counter += 1;
    }
    for writer in writers {
        writer.into_inner().flush().map_err(|e| Error::writing(out, e))?;
    }
    if want_parquet {
        flush_chunk(out, &names, &mut parquet_rows, &mut parquet_data, &mut parquet)?;
        if let Some(writer) = parquet {
            writer.finish()?;
        }
    }
    Ok(format!(
        "wrote {}: {} channels, {} frames at {:.2} Hz ({} dropped), {} dwells, {} dead channels, SNR {} per sample",
        out.display(),
        detectors.len(),
        n_frames - dropped.len(),
        rate,
        dropped.len(),
        log.dwells.len(),
        dead.len(),
        config.snr
    ))
}

/// The source state over (from, to] as (duration, on) pieces, split at the ON intervals'
/// edges.
fn source_segments(intervals: &[(f64, f64)], from: f64, to: f64) -> Vec<(f64, bool)> {
    let mut cuts = vec![from];
    for &(a, b) in intervals {
        for edge in [a, b] {
            if edge > from && edge < to {
                cuts.push(edge);
            }
        }
    }
    cuts.sort_by(f64::total_cmp);
    cuts.push(to);
    cuts.windows(2)
        .map(|w| {
            let mid = (w[0] + w[1]) / 2.0;
            (w[1] - w[0], intervals.iter().any(|&(a, b)| mid >= a && mid < b))
        })
        .filter(|(d, _)| *d > 0.0)
        .collect()
}

/// Rows per Parquet row group while streaming.
const PARQUET_CHUNK_ROWS: usize = 4096;

/// Writes the buffered rows as one chunk of `timestreams.parquet`.
fn flush_chunk(
    out: &Path,
    names: &[String],
    rows: &mut Vec<f64>,
    data: &mut Vec<f32>,
    writer: &mut Option<ChunkedParquetWriter>,
) -> Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    let times = std::mem::take(rows);
    let values = Array2::from_shape_vec((times.len(), names.len()), std::mem::take(data)).expect("rows x channels");
    let chunk = Timestreams { times, channels: names.to_vec(), data: values };
    match writer {
        Some(w) => w.write(&chunk),
        None => {
            *writer = Some(ChunkedParquetWriter::create(&out.join("timestreams.parquet"), &chunk)?);
            Ok(())
        }
    }
}

fn build_detectors(
    table: &[BeamEntry],
    config: &SynthConfig,
    log: &RunLog,
    rng: &mut SmallRng,
) -> Result<Vec<Detector>> {
    let layout = ChannelMap::time_layout();
    let gain_spread: Normal<f64> = Normal::new(0.0, 0.1).expect("valid");
    let centre_frequency = (BAND.0 + BAND.1) / 2.0;
    let mut detectors = Vec::new();
    for &pol in &config.pols {
        for &(col, row, feed, spec) in
            layout.iter().filter(|e| config.feeds.contains(&e.2) && config.specs.contains(&e.3))
        {
            let beam = beam_for(table, feed, pol)
                .ok_or_else(|| Error::Rejected(format!("the beam table has no row for feed {feed}, pol {pol}")))?;
            let beam = if config.fwhm_scaling { beam.scaled(centre_frequency / frequency(spec)) } else { beam };
            let emitters_at_peak: f64 = {
                // Normalise so the sum over the lit emitters is 1 with the raft on the beam centre.
                let sources = log.dwells.first().map_or(1, |d| d.sources);
                lit_emitters(sources).iter().map(|o| beam.response(beam.center + o)).sum()
            };
            let dwell_signal = log
                .dwells
                .iter()
                .map(|d| {
                    lit_emitters(d.sources).iter().map(|o| beam.response(d.position + o)).sum::<f64>()
                        / emitters_at_peak
                })
                .collect();
            detectors.push(Detector {
                info: ChannelInfo {
                    channel: crate::instrument::channels::channel_name(pol, row, col),
                    mce: pol,
                    mux_row: row,
                    mux_col: col,
                    feed,
                    pol,
                    spec,
                    good: true,
                },
                beam,
                gain: gain_spread.sample(rng).exp(),
                dead: false,
                dwell_signal,
                filtered: 0.0,
                red: Vec::new(),
            });
        }
    }
    if detectors.is_empty() {
        return Err(Error::Rejected("no detector matches the requested feeds, pols and specs".into()));
    }
    Ok(detectors)
}

fn pick_distinct(rng: &mut SmallRng, n: usize, k: usize) -> BTreeSet<usize> {
    let mut picked = BTreeSet::new();
    while picked.len() < k.min(n) {
        picked.insert(rng.random_range(0..n));
    }
    picked
}

/// `truth.csv`: the beams per feed/pol in the predicted-beam format (plus the gain of the
/// feed's first channel, for reference).
fn write_truth(path: &Path, detectors: &[Detector], config: &SynthConfig) -> Result<()> {
    let mut seen = BTreeSet::new();
    let mut rows = Vec::new();
    for d in detectors {
        if seen.insert((d.info.feed, d.info.pol)) {
            let b = if config.fwhm_scaling {
                d.beam.scaled(frequency(d.info.spec) / ((BAND.0 + BAND.1) / 2.0))
            } else {
                d.beam
            };
            rows.push(vec![
                d.info.feed.to_string(),
                d.info.pol.to_string(),
                fmt_f64(b.center.x),
                fmt_f64(b.center.y),
                fmt_f64(b.fwhm_major),
                fmt_f64(b.fwhm_minor),
                fmt_f64(b.theta),
            ]);
        }
    }
    write_csv(path, &crate::beam::BEAM_COLUMNS, rows)
}

/// A runfile describing the synthetic MCE files (mode 1, four cards, 33 × 8 each).
fn write_runfile(path: &Path, start: f64, frames: usize) -> Result<()> {
    let mut text = String::from("<HEADER>\n");
    for card in ["cc", "rc1", "rc2", "rc3", "rc4"] {
        text.push_str(&format!("<RB {card} row_len> {SYNTH_ROW_LEN:08}\n<RB {card} num_rows> {SYNTH_ROWS:08}\n"));
        text.push_str(&format!(
            "<RB {card} num_rows_reported> {SYNTH_ROWS:08}\n<RB {card} num_cols_reported> 00000008\n"
        ));
        if card == "cc" {
            text.push_str(&format!("<RB cc data_rate> {SYNTH_DATA_RATE:08}\n"));
        } else {
            text.push_str(&format!("<RB {card} data_mode> 00000001\n"));
        }
    }
    text.push_str("</HEADER>\n<FRAMEACQ>\n  <RUNFILE_VERSION> 2\n  <RC> 1 2 3 4\n");
    text.push_str(&format!(
        "  <DATA_FRAMECOUNT> {frames}\n  <CTIME> {}\n  <HOSTNAME> hotspot-synth\n</FRAMEACQ>\n",
        start.floor()
    ));
    write_atomically(path, |out| out.write_all(text.as_bytes()))
}
