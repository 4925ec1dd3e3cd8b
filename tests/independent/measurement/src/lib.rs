//! Whole TIME beam-map measurements — the mapper's run directory, the channel map, wide
//! Parquet timestreams and the truth behind them — built from this crate's own model of the
//! mapper and the instrument, written from `docs/formats.md` alone and sharing no code with
//! hotspot, so that hotspot's reduction can be judged on data it was not tuned on.
//!
//! The model (each piece a parameter in [`Config`]): a snaking raster from the NW corner with
//! a tie point visited first and after every row (on a beam or at the dark mirror centre);
//! dwells of whole 5 Hz chop periods starting OFF, with irregular moves between them;
//! feeds × pols × spectral channels seeing elliptical Gaussian beams of a point source, with
//! per-channel gains (mean 1 per feed/pol), a single-pole lag, DC offsets, a slow baseline,
//! white + 1/f noise and dead channels; a common multiplicative gain drift; positive glitches
//! with exponential tails; a detector − mapper clock offset; channels written under the wrong
//! feed. Every random piece draws from its own stream of the seed, so two measurements that
//! differ in one fault (say, glitches on or off) share every other sample exactly.

pub mod config;
pub mod detector;
pub mod schedule;
pub mod write;

pub use config::{four_feed_beams, Beam, Config, GainDrift, Glitches, Tie};
pub use detector::{Channel, GlitchEvent};
pub use schedule::{Dwell, Role};

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// A standard normal variate (rand_distr's ziggurat: tens of millions are drawn per realisation).
pub(crate) fn gauss(rng: &mut impl Rng) -> f64 {
    rng.sample(rand_distr::StandardNormal)
}

/// An independent random stream for (seed, what it is for, which one).
fn stream(seed: u64, purpose: u64, index: u64) -> SmallRng {
    // splitmix64 of the three, so neighbouring seeds or indices give unrelated streams.
    let mut z = seed ^ purpose.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    SmallRng::seed_from_u64(z ^ (z >> 31))
}

const SCHEDULE: u64 = 1;
const CHANNELS: u64 = 2;
const NOISE: u64 = 3;
const GLITCHES: u64 = 4;
const TIMEBASE: u64 = 5;

pub(crate) fn beam_of<'a>(cfg: &'a Config, channel: &Channel) -> &'a Beam {
    cfg.beams.iter().find(|b| b.feed == channel.feed && b.pol == channel.pol).expect("every channel has a beam")
}

/// A generated measurement: the samples and everything true about them.
#[derive(Clone, Debug)]
pub struct Measurement {
    pub config: Config,
    pub dwells: Vec<Dwell>,
    pub channels: Vec<Channel>,
    /// Sample times on the detector clock (UNIX s).
    pub t: Vec<f64>,
    /// One timestream per channel (adu, integers as an MCE would give them).
    pub data: Vec<Vec<f32>>,
    pub glitches: Vec<GlitchEvent>,
    /// The gain drift seen by each dwell (mean over its pulses).
    pub dwell_gain: Vec<f64>,
}

impl Measurement {
    pub fn generate(cfg: &Config) -> Measurement {
        assert!(cfg.snr > 0.0 && cfg.sample_rate_hz > 4.0 * cfg.chop_hz, "a sampled chop needs fs ≫ chop");
        let dwells = schedule::schedule(cfg, &mut stream(cfg.seed, SCHEDULE, 0));
        let channels = detector::channels(cfg, &mut stream(cfg.seed, CHANNELS, 0));
        let fs = cfg.sample_rate_hz;
        let first = dwells[0].window().0 + cfg.clock_offset_s - cfg.pad_s;
        let last = dwells[dwells.len() - 1].window().1 + cfg.clock_offset_s + cfg.pad_s;
        // The first sample falls at a random fraction of a sample period from any edge.
        let t0 = first + stream(cfg.seed, TIMEBASE, 0).random::<f64>() / fs;
        let n = ((last - t0) * fs).ceil() as usize;
        let t: Vec<f64> = (0..n).map(|k| t0 + k as f64 / fs).collect();
        let pulses = detector::pulses(cfg, &dwells);
        let glitches = detector::glitch_events(cfg, &channels, &dwells, &t, &mut stream(cfg.seed, GLITCHES, 0));
        let (span0, span1) = (t[0], t[n - 1]);
        let data = channels
            .iter()
            .enumerate()
            .map(|(c, channel)| {
                if channel.dead {
                    // One dead readout sits at its DC level, the other reads zero.
                    let value = if c % 2 == 0 { channel.dc.round() } else { 0.0 };
                    return vec![value as f32; n];
                }
                let beam = beam_of(cfg, channel);
                let signal = detector::lagged_signal(channel, beam, &dwells, &pulses, &t);
                let noise = detector::noise(channel, fs, n, &mut stream(cfg.seed, NOISE, c as u64));
                let (amp, period, phase) = channel.baseline_sine;
                let mut samples: Vec<f64> = (0..n)
                    .map(|k| {
                        let u = (t[k] - span0) / (span1 - span0) - 0.5;
                        let baseline = channel.dc
                            + channel.baseline_slope_total * u
                            + amp * (std::f64::consts::TAU * (t[k] - span0) / period + phase).sin();
                        baseline + signal[k] + noise[k]
                    })
                    .collect();
                for event in glitches.iter().filter(|g| g.channel == c) {
                    for (k, added) in event.samples(n, 1e-3 * channel.sigma) {
                        samples[k] += added;
                    }
                }
                samples.into_iter().map(|v| v.round() as f32).collect()
            })
            .collect();
        let mut dwell_gain = vec![0.0; dwells.len()];
        let mut count = vec![0usize; dwells.len()];
        for p in &pulses {
            dwell_gain[p.dwell] += p.gain;
            count[p.dwell] += 1;
        }
        dwell_gain.iter_mut().zip(&count).for_each(|(g, &c)| *g /= c as f64);
        Measurement { config: cfg.clone(), dwells, channels, t, data, glitches, dwell_gain }
    }

    /// The truth amplitude of a feed/pol's map (adu, the on–off step of a gain-1 channel at
    /// the beam's centre): the beam's amplitude × the run-mean gain drift over the dwells.
    pub fn map_amplitude(&self, feed: u32, pol: u32) -> f64 {
        let beam = self.config.beams.iter().find(|b| b.feed == feed && b.pol == pol).expect("a beam");
        beam.amplitude * self.run_mean_gain()
    }

    pub fn run_mean_gain(&self) -> f64 {
        self.dwell_gain.iter().sum::<f64>() / self.dwell_gain.len() as f64
    }

    /// Sample index range [first, last) of a dwell's chop window on the detector clock.
    pub fn window_samples(&self, dwell: usize) -> (usize, usize) {
        let (w0, w1) = self.dwells[dwell].window();
        let fs = self.config.sample_rate_hz;
        let at =
            |t: f64| (((t + self.config.clock_offset_s - self.t[0]) * fs).ceil().max(0.0) as usize).min(self.t.len());
        (at(w0), at(w1))
    }

    /// Glitch events whose core lies wholly inside some dwell's chop window: (event, dwell).
    pub fn glitches_in_windows(&self) -> Vec<(&GlitchEvent, usize)> {
        let windows: Vec<(usize, usize)> = (0..self.dwells.len()).map(|d| self.window_samples(d)).collect();
        self.glitches
            .iter()
            .filter_map(|g| {
                windows.iter().position(|&(a, b)| g.first_sample >= a && g.first_sample + g.width <= b).map(|d| (g, d))
            })
            .collect()
    }

    /// The dwell's position in the response of a channel's true beam (peak 1).
    pub fn response(&self, channel: usize, dwell: usize) -> f64 {
        beam_of(&self.config, &self.channels[channel]).response(self.dwells[dwell].x, self.dwells[dwell].y)
    }
}
