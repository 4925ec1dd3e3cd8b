//! The reduction's settings, their defaults (the one place the CLI and batch jobs take them
//! from) and the checks that refuse settings no reduction can use.

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::reduce::bands::SpecBinning;

/// Where the clock offset comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClockOffset {
    /// Search ±`range` s for the offset that maximises the demodulated power.
    Auto {
        range: f64,
    },
    Fixed(f64),
}

impl ClockOffset {
    /// The default search: ±60 s covers an NTP slip of seconds and a run directory logged
    /// on a clock a minute off; beyond it the run and the timestreams rarely overlap at all.
    pub const AUTO_RANGE: f64 = 60.0;
    /// How far either side of the wide search's answer the fine search looks (s): a few
    /// wide-grid steps and the chop's flat-topped power peak (a half-period) with room.
    pub const FINE_RANGE: f64 = 0.5;
    /// How many σ the best offset's power must stand above every competing offset.
    pub const SIGNIFICANCE_MIN: f64 = 5.0;

    pub fn auto() -> ClockOffset {
        ClockOffset::Auto { range: Self::AUTO_RANGE }
    }

    /// The reach the fine search (and the blocks' overlap) needs.
    pub(crate) fn fine_range(&self) -> f64 {
        match *self {
            ClockOffset::Auto { range } => range.min(Self::FINE_RANGE),
            ClockOffset::Fixed(_) => 0.0,
        }
    }
}

/// Every parameter of the reduction.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceConfig {
    pub specs: Option<Vec<u32>>,
    /// Spectral bands to map on their own beside the co-add of every spectral channel.
    pub spec_bands: Option<SpecBinning>,
    pub pols: Option<Vec<u32>>,
    pub spike_threshold: f64,
    pub spike_dilate: usize,
    pub baseline_order: usize,
    /// Largest fraction of a dwell's window that may be masked before the dwell is flagged.
    pub max_masked_fraction: f64,
    pub clock_offset: ClockOffset,
    pub drift: bool,
    /// Per-dwell SNR above which a dwell pins a channel's phase.
    pub phase_snr_min: f64,
    /// Pixel size for plans without a grid.
    pub pixel: Option<Point>,
    /// Co-add a feed's polarisations into one map labelled [`COMBINED_POL`].
    pub combine_pols: bool,
    /// Memory (MB) a block of samples may take; the run is streamed in such blocks.
    pub memory_mb: f64,
}

impl Default for ReduceConfig {
    fn default() -> Self {
        ReduceConfig {
            specs: None,
            spec_bands: None,
            pols: None,
            spike_threshold: 6.0,
            spike_dilate: 2,
            baseline_order: 1,
            max_masked_fraction: 0.2,
            clock_offset: ClockOffset::auto(),
            drift: true,
            phase_snr_min: 5.0,
            pixel: None,
            combine_pols: false,
            memory_mb: 1024.0,
        }
    }
}

impl ReduceConfig {
    /// The first setting no reduction can use, as (its name, what is wrong). Names are
    /// the fields' (as batch files spell them); a front end may map them to its own.
    pub fn invalid_setting(&self) -> Option<(&'static str, &'static str)> {
        let checks = [
            (
                // Below 1σ most of every timestream is "a spike" and nothing is left to map.
                (1.0..=1e6).contains(&self.spike_threshold),
                "spike_threshold",
                "must lie in 1 .. 1e6 σ",
            ),
            ((0.0..=1.0).contains(&self.max_masked_fraction), "max_masked_fraction", "must lie in [0, 1]"),
            (
                self.phase_snr_min.is_finite() && self.phase_snr_min >= 0.0,
                "phase_snr_min",
                "must be a non-negative SNR",
            ),
            (self.memory_mb.is_finite() && self.memory_mb > 0.0, "memory_mb", "must be a positive size"),
            (self.baseline_order <= 5, "baseline_order", "must be 0 to 5"),
            (
                self.pixel.is_none_or(|p| p.x > 0.0 && p.y > 0.0 && p.x < 10.0 && p.y < 10.0),
                "pixel",
                "must be two positive sizes below 10 m",
            ),
            (
                match self.clock_offset {
                    ClockOffset::Fixed(s) => s.is_finite() && s.abs() < 1e6,
                    ClockOffset::Auto { range } => range.is_finite() && range > 0.0 && range <= 3600.0,
                },
                "clock_offset",
                "must be a finite offset in seconds (or an automatic search of at most an hour)",
            ),
        ];
        checks.into_iter().find(|(ok, _, _)| !ok).map(|(_, name, problem)| (name, problem))
    }

    /// Refuses settings no reduction can use, naming the setting.
    pub fn validate(&self) -> Result<()> {
        if let Some(problem) = self.spec_bands.as_ref().and_then(SpecBinning::problem) {
            return Err(Error::Rejected(format!("the reduction setting spec_bands {problem}")));
        }
        match self.invalid_setting() {
            Some((name, problem)) => Err(Error::Rejected(format!("the reduction setting {name} {problem}"))),
            None => Ok(()),
        }
    }
}
