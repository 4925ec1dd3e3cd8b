//! Channel QA: flag channels that must not enter a co-add — dead or constant, railed,
//! NaN-bearing, absurdly noisy (robust outliers of σ across the array), flux-jumping.

use std::fmt;

use crate::reduce::despike::per_sample_sigma;

/// Why a channel is not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Flag {
    Dead,
    Railed,
    NanBearing,
    Noisy,
    FluxJumps,
    NotMapped,
    /// The channel sees its beam away from its feed's: the channel map is likely wrong.
    BeamElsewhere,
}

impl fmt::Display for Flag {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Flag::Dead => "dead",
            Flag::Railed => "railed",
            Flag::NanBearing => "nan",
            Flag::Noisy => "noisy",
            Flag::FluxJumps => "flux_jumps",
            Flag::NotMapped => "not_good_in_map",
            Flag::BeamElsewhere => "beam_elsewhere",
        })
    }
}

/// Per-channel QA numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelQa {
    pub sigma: f64,
    pub nan_fraction: f64,
    pub railed_fraction: f64,
    pub jumps: usize,
    pub flag: Option<Flag>,
}

/// Samples per side of the level comparison used to find flux jumps: 3 s at 100 Hz,
/// longer than a whole chop sequence, so a dwell's chopped source cannot pass for a
/// persistent step.
pub const JUMP_WINDOW: usize = 300;

/// QA numbers gathered block by block over a streamed channel. Each block contributes
/// its core samples once; the context around the core (at least [`JUMP_WINDOW`] samples
/// either side where the run has them) lets a flux jump near a block edge be judged.
/// The noise σ is the median of the blocks' σ (robust to a block with a glitch).
#[derive(Debug, Clone, Default)]
pub struct QaAccumulator {
    samples: usize,
    nan: usize,
    block_sigmas: Vec<f64>,
    /// Lowest and highest finite values with how often each occurred.
    extremes: Option<((f32, usize), (f32, usize))>,
    jumps: usize,
}

impl QaAccumulator {
    /// Adds the samples `core` of `series`, whose per-sample noise is `sigma` (from the
    /// whole block); the rest of `series` is context.
    pub fn add(&mut self, series: &[f32], core: std::ops::Range<usize>, sigma: f64) {
        let block = &series[core.clone()];
        self.samples += block.len();
        let (nan, lo, hi) = finite_extremes(block);
        let (n_lo, n_hi) = occurrences(block, lo, hi);
        self.nan += nan;
        if sigma.is_finite() {
            self.block_sigmas.push(sigma);
        }
        if lo <= hi {
            self.extremes = Some(match self.extremes {
                None => ((lo, n_lo), (hi, n_hi)),
                Some(((l, nl), (h, nh))) => {
                    (merge_extreme(l, nl, lo, n_lo, f32::lt), merge_extreme(h, nh, hi, n_hi, f32::gt))
                }
            });
        }
        self.jumps += flux_jumps(series, core, sigma);
    }

    pub fn finish(&self) -> ChannelQa {
        let n = self.samples.max(1);
        let mut sigmas = self.block_sigmas.clone();
        sigmas.sort_by(f64::total_cmp);
        let sigma = sigmas.get(sigmas.len() / 2).copied().unwrap_or(f64::NAN);
        let ((lo, n_lo), (hi, n_hi)) = self.extremes.unwrap_or(((0.0, 0), (0.0, 0)));
        let at_rail = if lo == hi { n_lo } else { n_lo + n_hi };
        let railed_fraction = at_rail as f64 / n as f64;
        let flag = if self.extremes.is_none() || hi == lo || sigma == 0.0 || sigma.is_nan() {
            Some(Flag::Dead)
        } else if self.nan > 0 {
            Some(Flag::NanBearing)
        } else if railed_fraction > 0.2 {
            Some(Flag::Railed)
        } else if self.jumps > 0 {
            Some(Flag::FluxJumps)
        } else {
            None
        };
        ChannelQa { sigma, nan_fraction: self.nan as f64 / n as f64, railed_fraction, jumps: self.jumps, flag }
    }
}

/// Non-finite samples counted, and the lowest and highest finite values (±∞ when there
/// are none), in one pass written lane by lane so that it vectorises: QA reads every
/// sample of every channel, so this loop is a visible share of the reduction.
fn finite_extremes(values: &[f32]) -> (usize, f32, f32) {
    const LANES: usize = 16;
    let (mut lo, mut hi, mut bad) = ([f32::INFINITY; LANES], [f32::NEG_INFINITY; LANES], [0u32; LANES]);
    let mut visit = |j: usize, v: f32| {
        // False for NaN and ±∞ alike.
        let finite = v.abs() < f32::INFINITY;
        bad[j] += u32::from(!finite);
        let (low, high) = if finite { (v, v) } else { (f32::INFINITY, f32::NEG_INFINITY) };
        lo[j] = if low < lo[j] { low } else { lo[j] };
        hi[j] = if high > hi[j] { high } else { hi[j] };
    };
    let chunks = values.chunks_exact(LANES);
    let tail = chunks.remainder();
    for chunk in chunks {
        for (j, &v) in chunk.iter().enumerate() {
            visit(j, v);
        }
    }
    for (j, &v) in tail.iter().enumerate() {
        visit(j, v);
    }
    let nan = bad.iter().map(|&n| n as usize).sum();
    (nan, lo.iter().copied().fold(f32::INFINITY, f32::min), hi.iter().copied().fold(f32::NEG_INFINITY, f32::max))
}

/// How often `lo` and `hi` occur (a railed channel sits on an extreme): one pass with
/// 32-bit counters (four to a register where `usize` gives two), over a block still in
/// cache from [`finite_extremes`].
fn occurrences(values: &[f32], lo: f32, hi: f32) -> (usize, usize) {
    values.chunks(1 << 30).fold((0, 0), |(n_lo, n_hi), chunk| {
        let (mut a, mut b) = (0u32, 0u32);
        for &v in chunk {
            a += u32::from(v == lo);
            b += u32::from(v == hi);
        }
        (n_lo + a as usize, n_hi + b as usize)
    })
}

/// First `i` in `from..end` (`from` ≥ 1) where the series steps by more than `threshold`:
/// whole chunks are tested at once (vectorised; steps that large are rare) and only a
/// chunk holding one is searched.
fn next_step(series: &[f32], from: usize, end: usize, threshold: f32) -> Option<usize> {
    const CHUNK: usize = 64;
    let step = |i: usize| (series[i] - series[i - 1]).abs() > threshold;
    let mut start = from;
    while start < end {
        let stop = (start + CHUNK).min(end);
        let (before, after) = (&series[start - 1..stop - 1], &series[start..stop]);
        let large: u32 = before.iter().zip(after).map(|(a, b)| u32::from((b - a).abs() > threshold)).sum();
        if large > 0 {
            return (start..stop).find(|&i| step(i));
        }
        start = stop;
    }
    None
}

/// The more extreme of two (value, count) pairs, counts added on a tie.
fn merge_extreme(a: f32, na: usize, b: f32, nb: usize, beyond: fn(&f32, &f32) -> bool) -> (f32, usize) {
    if beyond(&b, &a) {
        (b, nb)
    } else if beyond(&a, &b) {
        (a, na)
    } else {
        (a, na + nb)
    }
}

/// Flux jumps starting inside `core`. A flux jump is a one-sample step whose new level
/// persists; a chop edge is a step too, but over a few chop periods the level averages
/// back (ratio ~0 inside a sequence, ~0.5 at its start), so the mean level must follow
/// the step.
fn flux_jumps(series: &[f32], core: std::ops::Range<usize>, sigma: f64) -> usize {
    if sigma.is_nan() || sigma <= 0.0 {
        return 0;
    }
    let mean = |slice: &[f32]| slice.iter().map(|&v| f64::from(v)).sum::<f64>() / slice.len() as f64;
    let threshold = (30.0 * sigma) as f32;
    let mut jumps = 0;
    let (mut i, end) = (core.start.max(JUMP_WINDOW + 1), core.end.min(series.len().saturating_sub(JUMP_WINDOW)));
    while i < end {
        let Some(k) = next_step(series, i, end, threshold) else { break };
        i = k;
        let step = f64::from(series[i]) - f64::from(series[i - 1]);
        let shift = mean(&series[i..i + JUMP_WINDOW]) - mean(&series[i - JUMP_WINDOW..i]);
        if (shift / step) > 0.8 {
            jumps += 1;
            i += JUMP_WINDOW;
        } else {
            i += 1;
        }
    }
    jumps
}

/// Single-channel checks of a whole series (the array-wide noise check comes after).
pub fn check_channel(series: &[f32]) -> ChannelQa {
    let mut accumulator = QaAccumulator::default();
    accumulator.add(series, 0..series.len(), per_sample_sigma(series));
    accumulator.finish()
}

/// Flags channels whose σ is a robust outlier across the array: log σ more than 5 MADs
/// above the median of the unflagged channels.
pub fn flag_noisy(qa: &mut [ChannelQa]) {
    let mut logs: Vec<f64> = qa.iter().filter(|q| q.flag.is_none()).map(|q| q.sigma.ln()).collect();
    if logs.len() < 5 {
        return;
    }
    logs.sort_by(f64::total_cmp);
    let median = logs[logs.len() / 2];
    let mut deviations: Vec<f64> = logs.iter().map(|l| (l - median).abs()).collect();
    deviations.sort_by(f64::total_cmp);
    let mad = deviations[deviations.len() / 2].max(0.05);
    for q in qa.iter_mut().filter(|q| q.flag.is_none()) {
        if q.sigma.ln() > median + 5.0 * mad * 1.4826 {
            q.flag = Some(Flag::Noisy);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Samples drawn from a few repeated values, ±∞ and NaN, so ties and rails occur.
    fn samples() -> impl Strategy<Value = Vec<f32>> {
        let value = prop_oneof![
            8 => (-4i32..4).prop_map(|v| v as f32 * 0.5),
            1 => Just(f32::NAN),
            1 => Just(f32::INFINITY),
            1 => Just(f32::NEG_INFINITY),
        ];
        proptest::collection::vec(value, 0..200)
    }

    proptest! {
        #[test]
        fn the_lane_wise_extremes_are_the_plain_ones(values in samples()) {
            let finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
            let (nan, lo, hi) = finite_extremes(&values);
            prop_assert_eq!(nan, values.len() - finite.len());
            prop_assert_eq!(lo, finite.iter().copied().fold(f32::INFINITY, f32::min));
            prop_assert_eq!(hi, finite.iter().copied().fold(f32::NEG_INFINITY, f32::max));
            let count = |x: f32| values.iter().filter(|&&v| v == x).count();
            prop_assert_eq!(occurrences(&values, lo, hi), (count(lo), count(hi)));
        }

        #[test]
        fn the_chunked_step_search_finds_the_first_large_step(values in samples(), from in 1usize..50) {
            let end = values.len();
            let expected = (from..end).find(|&i| (values[i] - values[i - 1]).abs() > 1.2);
            prop_assert_eq!(next_step(&values, from, end, 1.2), expected);
        }
    }
}
