//! The instrument's side: the channels (gain, noise, lag, DC, dead or not), the optical
//! signal through a single-pole lag, white + 1/f noise, baseline drift and glitches.

use rand::Rng;

use crate::config::{Beam, Config};
use crate::schedule::Dwell;

/// One detector channel and everything true about it.
#[derive(Clone, Debug)]
pub struct Channel {
    pub name: String,
    pub mce: u32,
    pub mux_row: u32,
    pub mux_col: u32,
    pub feed: u32,
    pub pol: u32,
    pub spec: u32,
    /// The feed `channels.csv` claims (≠ `feed` for a misassigned channel).
    pub written_feed: u32,
    /// Relative optical gain; the live channels of a feed/pol average to 1.
    pub gain: f64,
    /// White-noise σ per sample (adu).
    pub sigma: f64,
    pub knee_hz: f64,
    pub tau_s: f64,
    pub dc: f64,
    /// Baseline change over the run (adu) and a slow sinusoid (amplitude adu, period s, phase).
    pub baseline_slope_total: f64,
    pub baseline_sine: (f64, f64, f64),
    pub dead: bool,
}

/// One glitch event in one channel.
#[derive(Clone, Debug, PartialEq)]
pub struct GlitchEvent {
    pub channel: usize,
    pub first_sample: usize,
    pub width: usize,
    pub amplitude_adu: f64,
    pub amplitude_sigma: f64,
    pub tail_samples: f64,
}

impl GlitchEvent {
    /// (sample, added adu) of every sample the glitch adds at least `floor` adu to.
    pub fn samples(&self, n_samples: usize, floor: f64) -> Vec<(usize, f64)> {
        let mut out = Vec::new();
        for k in 0.. {
            let value = if k < self.width {
                self.amplitude_adu
            } else {
                self.amplitude_adu * (-((k - self.width + 1) as f64) / self.tail_samples).exp()
            };
            let sample = self.first_sample + k;
            if (k >= self.width && value < floor) || sample >= n_samples {
                break;
            }
            out.push((sample, value));
        }
        out
    }
}

/// The channels: every feed/pol of the beams × every spectral channel, channel names
/// `m{pol}r{row:02}c{col:02}` with the feed along the columns and spectral channels along
/// the rows (this generator's own layout).
pub fn channels(cfg: &Config, rng: &mut impl Rng) -> Vec<Channel> {
    let mut feeds: Vec<u32> = cfg.beams.iter().map(|b| b.feed).collect();
    feeds.sort_unstable();
    feeds.dedup();
    let mut out = Vec::new();
    for beam in &cfg.beams {
        let column = feeds.iter().position(|&f| f == beam.feed).unwrap() as u32;
        for (k, &spec) in cfg.specs.iter().enumerate() {
            let mux_row = 2 + k as u32;
            let mux_col = 1 + 3 * column;
            out.push(Channel {
                name: format!("m{}r{:02}c{:02}", beam.pol, mux_row, mux_col),
                mce: beam.pol,
                mux_row,
                mux_col,
                feed: beam.feed,
                pol: beam.pol,
                spec,
                written_feed: beam.feed,
                gain: rng.random_range(0.6..1.4),
                sigma: 0.0,
                knee_hz: rng.random_range(cfg.knee_hz.0..=cfg.knee_hz.1),
                tau_s: rng.random_range(cfg.tau_s.0..=cfg.tau_s.1),
                dc: rng.random_range(-cfg.dc_adu..=cfg.dc_adu),
                baseline_slope_total: rng.random_range(-cfg.baseline_drift_adu..=cfg.baseline_drift_adu),
                baseline_sine: (
                    rng.random_range(0.0..=0.2 * cfg.baseline_drift_adu),
                    rng.random_range(60.0..300.0),
                    rng.random_range(0.0..std::f64::consts::TAU),
                ),
                dead: false,
            });
        }
    }
    // Dead channels: spread over the array, never two in one feed/pol.
    let per_beam = cfg.specs.len();
    for d in 0..cfg.dead_channels.min(cfg.beams.len()) {
        let beam = (d * 5 + 3) % cfg.beams.len();
        let k = beam * per_beam + rng.random_range(0..per_beam);
        out[k].dead = true;
    }
    // Gains average to 1 over each feed/pol's live channels, and every live channel gets the
    // white noise that gives the configured per-sample SNR at its beam's peak.
    for (b, beam) in cfg.beams.iter().enumerate() {
        let group = &mut out[b * per_beam..(b + 1) * per_beam];
        let live: Vec<f64> = group.iter().filter(|c| !c.dead).map(|c| c.gain).collect();
        let mean = live.iter().sum::<f64>() / live.len() as f64;
        for channel in group.iter_mut() {
            channel.gain /= mean;
            channel.sigma = beam.amplitude * channel.gain / cfg.snr;
        }
    }
    choose_misassigned(cfg, &mut out, rng);
    out
}

/// Writes `cfg.misassigned` live channels under another feed: one per feed/pol in turn, so
/// every feed both loses a channel and gains a stranger.
fn choose_misassigned(cfg: &Config, channels: &mut [Channel], rng: &mut impl Rng) {
    let mut feeds: Vec<u32> = cfg.beams.iter().map(|b| b.feed).collect();
    feeds.sort_unstable();
    feeds.dedup();
    let per_beam = cfg.specs.len();
    let mut chosen = 0;
    let mut round = 0;
    while chosen < cfg.misassigned && round < per_beam {
        for b in 0..cfg.beams.len() {
            if chosen == cfg.misassigned {
                break;
            }
            let candidates: Vec<usize> = (b * per_beam..(b + 1) * per_beam)
                .filter(|&k| !channels[k].dead && channels[k].written_feed == channels[k].feed)
                .collect();
            if candidates.is_empty() {
                continue;
            }
            let k = candidates[rng.random_range(0..candidates.len())];
            let own = feeds.iter().position(|&f| f == channels[k].feed).unwrap();
            let other = (own + 1 + rng.random_range(0..feeds.len() - 1)) % feeds.len();
            channels[k].written_feed = feeds[other];
            chosen += 1;
        }
        round += 1;
    }
    assert_eq!(chosen, cfg.misassigned, "not enough live channels to misassign");
}

/// One ON pulse on the detector clock with the gain drift it is seen with.
#[derive(Clone, Copy, Debug)]
pub struct Pulse {
    pub t_on: f64,
    pub t_off: f64,
    pub dwell: usize,
    pub gain: f64,
}

/// Every ON pulse of the run, on the detector clock.
pub fn pulses(cfg: &Config, dwells: &[Dwell]) -> Vec<Pulse> {
    let (first, last) = (dwells[0].window().0, dwells[dwells.len() - 1].window().1);
    let mut out = Vec::new();
    for (d, dwell) in dwells.iter().enumerate() {
        for pair in dwell.edges[1..].chunks(2) {
            let (t_on, t_off) = (pair[0].0, pair[1].0);
            let u = 2.0 * (0.5 * (t_on + t_off) - first) / (last - first) - 1.0;
            out.push(Pulse {
                t_on: t_on + cfg.clock_offset_s,
                t_off: t_off + cfg.clock_offset_s,
                dwell: d,
                gain: cfg.gain_drift.at(u),
            });
        }
    }
    out
}

/// The optical signal of one channel after its single-pole lag, at the sample times `t`:
/// the input is piecewise constant (the source is on or off), so the lag is integrated
/// exactly across every edge, wherever it falls between samples.
pub fn lagged_signal(channel: &Channel, beam: &Beam, dwells: &[Dwell], pulses: &[Pulse], t: &[f64]) -> Vec<f64> {
    let level =
        |p: &Pulse| beam.amplitude * channel.gain * p.gain * beam.response(dwells[p.dwell].x, dwells[p.dwell].y);
    // Edges in time order: (time, input level after the edge).
    let mut edges = Vec::with_capacity(2 * pulses.len());
    for p in pulses {
        edges.push((p.t_on, level(p)));
        edges.push((p.t_off, 0.0));
    }
    let tau = channel.tau_s;
    let (mut y, mut input, mut now) = (0.0, 0.0, t[0]);
    let mut next = edges.partition_point(|e| e.0 <= now);
    if next > 0 {
        input = edges[next - 1].1;
        y = input;
    }
    let mut out = Vec::with_capacity(t.len());
    for &ts in t {
        while next < edges.len() && edges[next].0 <= ts {
            y = input + (y - input) * (-(edges[next].0 - now) / tau).exp();
            now = edges[next].0;
            input = edges[next].1;
            next += 1;
        }
        y = input + (y - input) * (-(ts - now) / tau).exp();
        now = ts;
        out.push(y);
    }
    out
}

/// White noise of σ plus 1/f noise with the channel's knee: a bank of AR(1) processes with
/// corner frequencies three per decade from 2 mHz to a quarter of the sample rate, each with
/// variance 2σ²·f_knee·Δ/f_s (Δ the log spacing), whose Lorentzians sum to a one-sided PSD
/// of (2σ²/f_s)·f_knee/f over that range — equal to the white level at the knee.
pub fn noise(channel: &Channel, fs: f64, n: usize, rng: &mut impl Rng) -> Vec<f64> {
    let sigma = channel.sigma;
    let spacing = std::f64::consts::LN_10 / 3.0;
    let mut bank: Vec<(f64, f64, f64)> = Vec::new(); // (a, innovation σ, state)
    let mut fc = 0.002;
    while fc <= fs / 4.0 {
        let var = 2.0 * sigma * sigma * channel.knee_hz * spacing / fs;
        let a = (-std::f64::consts::TAU * fc / fs).exp();
        bank.push((a, (var * (1.0 - a * a)).sqrt(), var.sqrt() * crate::gauss(rng)));
        fc *= spacing.exp();
    }
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let mut v = sigma * crate::gauss(rng);
        for (a, s, x) in bank.iter_mut() {
            *x = *a * *x + *s * crate::gauss(rng);
            v += *x;
        }
        out.push(v);
    }
    out
}

/// Glitch events for every live channel: Poisson-many at uniform positions, plus
/// `in_brightest_dwells` in the channel's brightest dwells; never two within 60 samples.
pub fn glitch_events(
    cfg: &Config,
    channels: &[Channel],
    dwells: &[Dwell],
    t: &[f64],
    rng: &mut impl Rng,
) -> Vec<GlitchEvent> {
    let Some(spec) = &cfg.glitches else { return Vec::new() };
    let n = t.len();
    let fs = cfg.sample_rate_hz;
    let mut out = Vec::new();
    for (c, channel) in channels.iter().enumerate() {
        if channel.dead {
            continue;
        }
        let beam = crate::beam_of(cfg, channel);
        let mut starts: Vec<usize> = Vec::new();
        let expected = spec.rate_per_sample * n as f64;
        let count = poisson(expected, rng);
        for _ in 0..count {
            starts.push(rng.random_range(0..n.saturating_sub(20)));
        }
        let mut bright: Vec<usize> = (0..dwells.len()).collect();
        bright.sort_by(|&a, &b| {
            beam.response(dwells[b].x, dwells[b].y).total_cmp(&beam.response(dwells[a].x, dwells[a].y))
        });
        for &d in bright.iter().take(spec.in_brightest_dwells) {
            let (w0, w1) = dwells[d].window();
            let first = ((w0 + cfg.clock_offset_s - t[0]) * fs).ceil() as usize;
            let last = ((w1 + cfg.clock_offset_s - t[0]) * fs).floor() as usize;
            starts.push(rng.random_range(first..last.saturating_sub(12).max(first + 1)));
        }
        starts.sort_unstable();
        let mut kept: Vec<usize> = Vec::new();
        for s in starts {
            if kept.last().is_none_or(|&k| s >= k + 60) {
                kept.push(s);
            }
        }
        for first_sample in kept {
            let width = spec.widths[rng.random_range(0..spec.widths.len())];
            let amplitude_sigma = rng.random_range(spec.amplitude_sigma.0..=spec.amplitude_sigma.1);
            out.push(GlitchEvent {
                channel: c,
                first_sample,
                width,
                amplitude_adu: amplitude_sigma * channel.sigma,
                amplitude_sigma,
                tail_samples: rng.random_range(spec.tail_samples.0..=spec.tail_samples.1),
            });
        }
    }
    out
}

/// A Poisson variate by inversion (means here are at most a few hundred).
fn poisson(mean: f64, rng: &mut impl Rng) -> usize {
    if mean <= 0.0 {
        return 0;
    }
    // Sum of exponential gaps until the unit interval × mean is passed.
    let (mut count, mut t) = (0usize, 0.0);
    loop {
        t += -(1.0 - rng.random::<f64>()).ln();
        if t > mean {
            return count;
        }
        count += 1;
    }
}
