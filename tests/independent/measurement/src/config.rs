//! Every assumption the generator makes, each a parameter: the mirror and its raster, the
//! beams, the detectors, and the faults (gain drift, glitches, clock offset, channel-map
//! errors) a measurement may carry.

use std::f64::consts::PI;

/// FWHM = this × Gaussian σ.
pub const FWHM_PER_SIGMA: f64 = 2.354_820_045_030_949_4; // 2 √(2 ln 2)

/// One feed/polarisation's beam on the mirror: an elliptical Gaussian, peak `amplitude`
/// (adu, the on–off step a channel of gain 1 sees with the source on the beam's centre).
#[derive(Clone, Debug, PartialEq)]
pub struct Beam {
    pub feed: u32,
    pub pol: u32,
    pub x0: f64,
    pub y0: f64,
    pub fwhm_major: f64,
    pub fwhm_minor: f64,
    /// Major axis from +x toward +y, in [0, π).
    pub theta: f64,
    pub amplitude: f64,
}

impl Beam {
    /// Relative response (peak 1) to a point source at (x, y).
    pub fn response(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.x0, y - self.y0);
        let (s, c) = self.theta.sin_cos();
        let along = dx * c + dy * s;
        let across = -dx * s + dy * c;
        let (sa, sb) = (self.fwhm_major / FWHM_PER_SIGMA, self.fwhm_minor / FWHM_PER_SIGMA);
        (-0.5 * ((along / sa).powi(2) + (across / sb).powi(2))).exp()
    }
}

/// Where the tie point (visited first and after every row) is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tie {
    /// On the centre of this feed's pol-0 beam: a bright reference for every channel of the feed.
    OnBeam { feed: u32 },
    /// At the mirror centre, which the default beams leave dark (response < 1e-3 of every peak).
    MirrorCentre,
    /// Anywhere else (m): e.g. on a beam's wing, a faint reference.
    At { x: f64, y: f64 },
}

/// A multiplicative gain g(t) common to every channel, with mean 1 over the run's dwell span
/// (so the run-mean gain is the truth amplitude). `u` runs from −1 at the first dwell's
/// window start to +1 at the last dwell's end (mapper clock).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainDrift {
    None,
    /// g goes from 1 − total/2 to 1 + total/2 linearly.
    Linear {
        total: f64,
    },
    /// The linear drift plus `curvature` · (u² − 1/3), which averages to zero over the span.
    Quadratic {
        total: f64,
        curvature: f64,
    },
}

impl GainDrift {
    pub fn at(&self, u: f64) -> f64 {
        match *self {
            GainDrift::None => 1.0,
            GainDrift::Linear { total } => 1.0 + 0.5 * total * u,
            GainDrift::Quadratic { total, curvature } => 1.0 + 0.5 * total * u + curvature * (u * u - 1.0 / 3.0),
        }
    }
}

/// Cosmic-ray-like glitches: a flat core of `width` samples then a tail decaying by e every
/// `tail_samples`, always positive (energy deposited heats the detector).
#[derive(Clone, Debug, PartialEq)]
pub struct Glitches {
    /// Expected events per sample per channel, anywhere in the timestream.
    pub rate_per_sample: f64,
    /// Core widths (samples), drawn uniformly from this list.
    pub widths: Vec<usize>,
    /// Core amplitude in units of the channel's white-noise σ, uniform in this range.
    pub amplitude_sigma: (f64, f64),
    /// Tail e-folding (samples), uniform in this range.
    pub tail_samples: (f64, f64),
    /// Extra events placed, per live channel, at a random phase of that channel's brightest
    /// dwells (the case a despiker that skips bright dwells misses).
    pub in_brightest_dwells: usize,
}

impl Glitches {
    pub fn of_width(width: usize, amplitude_sigma: (f64, f64)) -> Glitches {
        Glitches {
            rate_per_sample: 1.0e-4,
            widths: vec![width],
            amplitude_sigma,
            tail_samples: (0.5, 2.0),
            in_brightest_dwells: 2,
        }
    }
}

/// One measurement's parameters.
#[derive(Clone, Debug)]
pub struct Config {
    pub seed: u64,
    /// Raster points along x and y (the snake starts at the NW corner, rows alternate).
    pub nx: usize,
    pub ny: usize,
    /// The raster's extent (m, mapper frame: origin at the mirror's SW corner).
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub mirror_centre: (f64, f64),
    pub tie: Tie,
    pub chop_hz: f64,
    /// Chop periods per dwell, each OFF then ON (50 % duty).
    pub periods_per_dwell: usize,
    /// Random timing error of each emitter edge (s, 1σ): logged and real edges agree, but
    /// are not on a perfect 5 Hz grid.
    pub edge_jitter_s: f64,
    pub sample_rate_hz: f64,
    pub beams: Vec<Beam>,
    /// Spectral channel indices (0–59) every feed/pol has.
    pub specs: Vec<u32>,
    /// Per-sample peak signal / white-noise σ, the same for every live channel.
    pub snr: f64,
    /// Per-channel 1/f knee (Hz), uniform in this range.
    pub knee_hz: (f64, f64),
    /// Per-channel single-pole detector time constant (s), uniform in this range.
    pub tau_s: (f64, f64),
    /// Per-channel DC level (adu), uniform in ± this.
    pub dc_adu: f64,
    /// Per-channel slow baseline change over the run (adu), uniform in ± this, plus a slow
    /// sinusoid of up to a fifth of it.
    pub baseline_drift_adu: f64,
    /// Channels that read a constant (dead readout).
    pub dead_channels: usize,
    pub gain_drift: GainDrift,
    pub glitches: Option<Glitches>,
    /// Detector clock − mapper clock (s): the run directory's times are the detector's
    /// minus this.
    pub clock_offset_s: f64,
    /// Channels written in `channels.csv` under a feed other than their own.
    pub misassigned: usize,
    /// The run's start on the mapper clock (UNIX s).
    pub run_start_unix: f64,
    /// Detector samples recorded before the first and after the last dwell (s).
    pub pad_s: f64,
}

impl Config {
    /// A small measurement: 9 × 9 raster, 4 feeds × 2 pols × 6 spectral channels at ~252 Hz,
    /// 8 chop periods a dwell; no drift, glitches, clock offset or map errors.
    pub fn small(seed: u64, snr: f64, tie: Tie) -> Config {
        Config {
            seed,
            nx: 9,
            ny: 9,
            x_range: (0.08, 0.52),
            y_range: (0.06, 0.40),
            mirror_centre: (0.30, 0.23),
            tie,
            chop_hz: 5.0,
            periods_per_dwell: 8,
            edge_jitter_s: 1.0e-4,
            // An MCE-like rate: 50 MHz / (33 rows × 100 row_len × 60 data_rate).
            sample_rate_hz: 50.0e6 / (33.0 * 100.0 * 60.0),
            beams: four_feed_beams(),
            specs: vec![3, 12, 21, 33, 44, 56],
            snr,
            knee_hz: (0.1, 1.0),
            tau_s: (0.002, 0.005),
            dc_adu: 8000.0,
            baseline_drift_adu: 400.0,
            dead_channels: 2,
            gain_drift: GainDrift::None,
            glitches: None,
            clock_offset_s: 0.0,
            misassigned: 0,
            run_start_unix: 1_790_000_000.0,
            pad_s: 4.0,
        }
    }

    /// The tie point's position.
    pub fn tie_position(&self) -> (f64, f64) {
        match self.tie {
            Tie::MirrorCentre => self.mirror_centre,
            Tie::At { x, y } => (x, y),
            Tie::OnBeam { feed } => {
                let beam = self.beams.iter().find(|b| b.feed == feed && b.pol == 0).expect("tie feed has a beam");
                (beam.x0, beam.y0)
            }
        }
    }
}

/// Four feeds (ids 2, 5, 9, 13: not 0..n, so an off-by-one in feed handling shows), one
/// beam per quadrant of the mirror, ~0.15 m from its centre so the centre is dark; pol 1 is
/// the same feed's beam a little displaced and larger, as a second detector behind the same
/// horn would see it. Centres avoid raster points and every beam has its own orientation.
pub fn four_feed_beams() -> Vec<Beam> {
    let base = [
        (2, 0.166, 0.139, 0.105, 0.086, 2.55, 2400.0),
        (5, 0.436, 0.143, 0.098, 0.090, 2.20, 1900.0),
        (9, 0.166, 0.321, 0.112, 0.085, 1.45, 2100.0),
        (13, 0.431, 0.322, 0.101, 0.079, 0.95, 2700.0),
    ];
    let mut beams = Vec::new();
    for (feed, x0, y0, major, minor, theta, amplitude) in base {
        beams.push(Beam { feed, pol: 0, x0, y0, fwhm_major: major, fwhm_minor: minor, theta, amplitude });
        beams.push(Beam {
            feed,
            pol: 1,
            x0: x0 + 0.0013,
            y0: y0 - 0.0009,
            fwhm_major: major * 1.03,
            fwhm_minor: minor * 1.02,
            theta: (theta + 0.12) % PI,
            amplitude: amplitude * 0.9,
        });
    }
    beams
}
