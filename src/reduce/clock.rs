//! Clock alignment: the offset between the mapper's log and the detector clock.
//!
//! Coarse: the demodulated power of the dwells against the offset of their windows. Each
//! window starts with the sequence's initial OFF half-period, so the power is flat while
//! the window slides later by up to that half-period and falls off on either side: a
//! trapezoid whose left corner is the offset. A least-squares trapezoid through a coarse
//! scan places it to a fraction of the scan step.
//!
//! Fine: a clock offset d and a single-pole detector lag τ both rotate the fundamental
//! (φ₁ = −ωd − atan ωτ) but differ at the third harmonic (φ₃ = −3ωd − atan 3ωτ), so
//! φ₃ − 3φ₁ = 3 atan ωτ − atan 3ωτ gives τ, and then φ₁ gives d, without the lag biasing
//! the offset. Phases are vector means over the brightest dwells of the brightest channels.
//!
//! Honest limits: 3 atan x − atan 3x ≈ 8x³ for small x = ωτ, so for a fast detector a lag
//! and a clock offset are nearly the same thing and the data constrain their sum far
//! better than the offset alone (τ ≥ 0 is then what bounds the offset). The estimate
//! therefore carries a 68 % interval from resampling the channels, which widens accordingly.
//! Maps still depend on it: each channel's own phase absorbs whatever delay is left, but as
//! detector lag, so the single-pole amplitude correction moves with the offset (about ω²τ per
//! second; −0.8 % of every peak per ms on the 5 Hz bench mirror). Not yet in the peaks' σ.

use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::reduce::block::ChannelBlock;
use crate::reduce::lockin::LockIn;
use crate::reduce::DwellWindow;

/// Lock-ins of every channel (inner) at every window (outer) placed at `offset`.
fn lockins(block: &ChannelBlock, windows: &[DwellWindow], offset: f64) -> Vec<Vec<Option<LockIn>>> {
    let rate = block.sample_rate();
    windows.par_iter().map(|w| block.lockin(w, offset, 1, rate)).collect()
}

/// Summed |Z|² over the block's channels and the windows at each offset.
///
/// Window by window: one window's samples (tens of kB) stay in cache while it is fitted at
/// every offset, where sweeping all windows per offset streamed the whole block from memory
/// once per offset. Each offset's sum still runs over windows, then channels, in order.
fn power_scan(block: &ChannelBlock, windows: &[DwellWindow], offsets: &[f64]) -> Vec<f64> {
    let rate = block.sample_rate();
    // [window][offset][channel] |Z|², None where a channel had no fit.
    let squares: Vec<Vec<Vec<Option<f64>>>> = windows
        .par_iter()
        .map(|w| {
            offsets
                .iter()
                .map(|&x| block.lockin(w, x, 1, rate).iter().map(|l| l.map(|l| l.amplitude().powi(2))).collect())
                .collect()
        })
        .collect();
    (0..offsets.len()).map(|k| squares.iter().flat_map(|w| w[k].iter().flatten()).sum()).collect()
}

/// Left corner c of the least-squares trapezoid A − B·max(0, c − x, x − c − width).
fn trapezoid_corner(points: &[(f64, f64)], width: f64, step: f64) -> f64 {
    let (lo, hi) = (points[0].0, points[points.len() - 1].0);
    let mut best = (f64::INFINITY, lo);
    let mut c = lo;
    while c <= hi {
        let shape = |x: f64| -(c - x).max(x - c - width).max(0.0);
        let (mut s1, mut sx, mut sxx, mut sy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(x, y) in points {
            let u = shape(x);
            s1 += 1.0;
            sx += u;
            sxx += u * u;
            sy += y;
            sxy += u * y;
        }
        let det = s1 * sxx - sx * sx;
        if det.abs() > 1e-300 {
            let b = (s1 * sxy - sx * sy) / det;
            let a = (sy - b * sx) / s1;
            let rss: f64 = points.iter().map(|&(x, y)| (y - a - b * shape(x)).powi(2)).sum();
            if rss < best.0 {
                best = (rss, c);
            }
        }
        c += step;
    }
    best.1
}

/// The smallest of `misfit` over `lags`, in four independent lanes: a single running
/// minimum chains every lag to the one before, where lanes let the loop vectorise. The
/// minimum of non-NaN values does not depend on the order taken; a NaN misfit is skipped,
/// as `f64::min` skips it.
#[inline(always)]
fn lowest_misfit(lags: &[(f64, f64)], misfit: impl Fn(&(f64, f64)) -> f64) -> f64 {
    const LANES: usize = 4;
    let mut lowest = [f64::INFINITY; LANES];
    let chunks = lags.chunks_exact(LANES);
    let tail = chunks.remainder();
    for chunk in chunks {
        for k in 0..LANES {
            lowest[k] = lowest[k].min(misfit(&chunk[k]));
        }
    }
    for lag in tail {
        lowest[0] = lowest[0].min(misfit(lag));
    }
    lowest.into_iter().fold(f64::INFINITY, f64::min)
}

const TWO_PI: f64 = 2.0 * std::f64::consts::PI;
const TURNS_PER_RADIAN: f64 = 1.0 / TWO_PI;

/// The angle brought into [−π, π]. Multiplies by 1/(2π) rather than dividing: the offset
/// grid wraps twice in each of its ~200 000 evaluations per channel, and a division
/// costs several multiplications' time.
fn wrap(angle: f64) -> f64 {
    angle - TWO_PI * round_half_away(angle * TURNS_PER_RADIAN)
}

/// [`wrap`] for angles of fewer than 2⁵¹ turns (and not NaN), through
/// [`round_half_away_below_2_51`]: the offset grid's angles, checked once per channel.
#[inline(always)]
fn wrap_below_2_51(angle: f64) -> f64 {
    angle - TWO_PI * round_half_away_below_2_51(angle * TURNS_PER_RADIAN)
}

/// `x.round()` (halves away from zero): on baseline x86-64 `f64::round` is a libm call,
/// one value at a time.
fn round_half_away(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= BELOW_2_51 {
        return x.round();
    }
    round_half_away_below_2_51(x)
}

/// 2⁵¹: below it, adding and subtracting 1.5 · 2⁵² rounds a double to a whole number.
const BELOW_2_51: f64 = 2_251_799_813_685_248.0;

/// [`round_half_away`] for |x| < 2⁵¹ (not NaN), without the check, in plain arithmetic
/// (no conversion to integers, so a loop of these vectorises at every SIMD width).
/// Exact: x + 1.5 · 2⁵² lies where doubles are one apart, so the sum rounds x to the
/// nearest whole number (ties to even) and the subtraction is exact; so is x − r. Only a
/// tie that went to the even number nearer zero differs from `round`, and is stepped
/// away from zero.
#[inline(always)]
fn round_half_away_below_2_51(x: f64) -> f64 {
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let nearest = (x + SHIFT) - SHIFT;
    let left = x - nearest;
    let step = f64::from(u8::from(left == 0.5 && x > 0.0)) - f64::from(u8::from(left == -0.5 && x < 0.0));
    // −0.3 rounds to −0, as `round` has it.
    (nearest + step).copysign(x)
}

/// One channel's misfit at each offset of `grid` (s, about the windows' placement), its
/// lag profiled out over `lags` (the atan ωτ and atan 3ωτ of each lag tried): the least
/// σ-weighted squared wrapped residual of its fundamental and third-harmonic `phases`
/// (each with its σ).
fn misfit_along(grid: &[f64], lags: &[(f64, f64)], omega: f64, phases: &[(f64, f64); 2]) -> Vec<f64> {
    let [(p1, s1), (p3, s3)] = *phases;
    let (w1, w3) = (1.0 / s1.max(1e-6), 1.0 / s3.max(1e-6));
    // Phases (from atan2) within ±π, offsets of a quarter period and lags below π/2: a
    // few turns at most, so the grid can skip `wrap`'s range check. Both branches give
    // the same misfits there (and for NaN); the checked one keeps the function right for
    // any phase it is given.
    let reach = grid.iter().fold(0.0, |m: f64, d| m.max((3.0 * omega * d).abs()));
    let small = |a: f64| a.abs() <= 4.0 * std::f64::consts::PI;
    let checked = !(small(p1) && small(p3) && small(reach));
    grid.iter()
        .map(|d| {
            // The lag-free parts, once per offset (the same sums, in the same order).
            let lag_free = (p1 + omega * d, p3 + 3.0 * omega * d);
            if checked {
                profiled_misfit(lags, lag_free, (w1, w3), wrap)
            } else {
                profiled_misfit(lags, lag_free, (w1, w3), wrap_below_2_51)
            }
        })
        .collect()
}

/// One offset's misfit, its lag profiled out: the least over `lags` of the squared
/// residuals of the lag-free phase parts plus each lag's, wrapped by `wrap` (either build
/// of it) and scaled by the weights (1/σ of each phase).
#[inline(always)]
fn profiled_misfit(lags: &[(f64, f64)], (a1, a3): (f64, f64), (w1, w3): (f64, f64), wrap: impl Fn(f64) -> f64) -> f64 {
    lowest_misfit(lags, |(lag1, lag3)| {
        let (r1, r3) = (wrap(a1 + lag1) * w1, wrap(a3 + lag3) * w3);
        r1 * r1 + r3 * r3
    })
}

/// The lag's phase terms (atan ωτ, atan 3ωτ) for τ from 0 to 100 ms in 0.5 ms steps: the
/// same for every offset and channel, so computed once per refinement.
fn lag_terms(omega: f64) -> Vec<(f64, f64)> {
    (0..=200)
        .map(|k| {
            let x = omega * 0.0005 * f64::from(k);
            (x.atan(), (3.0 * x).atan())
        })
        .collect()
}

/// The offset corrections tried (s): a quarter period either side, in 1001 steps.
fn offset_grid(period: f64) -> Vec<f64> {
    let half = period / 4.0;
    (0..=1000).map(|k| -half + 2.0 * half * f64::from(k) / 1000.0).collect()
}

/// The estimated offset (detector − mapper, s) and its 68 % interval (16th–84th
/// percentiles of the estimate over channel resamples), where the phases gave one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetEstimate {
    pub offset: f64,
    pub interval: Option<(f64, f64)>,
}

/// Channel resamples for the offset's interval.
const BOOTSTRAP_RESAMPLES: usize = 200;

/// One refinement of the offset from the fundamental and third-harmonic phases, with
/// windows placed at `offset`; returns the corrected offset.
fn refine(block: &ChannelBlock, windows: &[DwellWindow], offset: f64) -> OffsetEstimate {
    let omega = windows[0].omega;
    let period = 2.0 * std::f64::consts::PI / omega;
    // The brightest dwells at this offset.
    let results = lockins(block, windows, offset);
    let mut dwell_power: Vec<(usize, f64)> =
        results.iter().enumerate().map(|(k, l)| (k, l.iter().flatten().map(|z| z.amplitude().powi(2)).sum())).collect();
    dwell_power.sort_by(|a, b| b.1.total_cmp(&a.1));
    let bright: Vec<usize> = dwell_power.iter().take(40).map(|d| d.0).collect();
    // Per channel: fundamental and third-harmonic phases with their σ.
    let phases: Vec<[(f64, f64); 2]> = (0..block.data.nrows())
        .filter_map(|c| {
            let (mut z1, mut z3, mut variance) = ((0.0, 0.0), (0.0, 0.0), 0.0);
            for l in bright.iter().filter_map(|&k| results[k][c]) {
                let (i3, q3) = l.third?;
                let a = l.amplitude();
                z1 = (z1.0 + a * l.i, z1.1 + a * l.q);
                z3 = (z3.0 + a * i3, z3.1 + a * q3);
                variance += (a * l.sigma).powi(2);
            }
            let (m1, m3) = (z1.0.hypot(z1.1), z3.0.hypot(z3.1));
            (m1 > 0.0 && m3 > 0.0)
                .then(|| [(z1.1.atan2(z1.0), variance.sqrt() / m1), (z3.1.atan2(z3.0), variance.sqrt() / m3)])
        })
        .collect();
    if phases.is_empty() {
        return OffsetEstimate { offset, interval: None };
    }
    // Joint least squares: one offset correction d, one lag τ_c ≥ 0 per channel, with
    // φ1 = −ωd − atan ωτ and φ3 = −3ωd − atan 3ωτ. Grid over d; τ_c minimised per channel.
    let (lags, grid) = (lag_terms(omega), offset_grid(period));
    // Each channel's misfit along the offset grid, its lag profiled out.
    let costs: Vec<Vec<f64>> = phases.par_iter().map(|p| misfit_along(&grid, &lags, omega, p)).collect();
    // The offset minimising the misfit summed over channels drawn with these weights
    // (the first of equal minima).
    let best_offset = |weights: &[u32]| -> f64 {
        let total = |k: usize| costs.iter().zip(weights).map(|(c, &w)| f64::from(w) * c[k]).sum::<f64>();
        let (mut best, mut at) = (f64::INFINITY, 0);
        for k in 0..grid.len() {
            let m = total(k);
            if m < best {
                (best, at) = (m, k);
            }
        }
        grid[at]
    };
    let best = best_offset(&vec![1; costs.len()]);
    // Interval: bootstrap over the channels (each resample draws as many channels with
    // replacement), rather than Δχ² = 1, which would trust the phases' σ to be Gaussian
    // and complete; at low SNR they are neither, and the lag bound τ ≥ 0 skews the curve.
    // What it cannot see is scatter common to all channels (the windows' placement, the
    // choice of bright dwells): at per-sample SNR 1 it is about 1.5× too narrow.
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x5eed);
    let mut resampled: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            let mut weights = vec![0u32; costs.len()];
            for _ in 0..costs.len() {
                weights[rng.random_range(0..costs.len())] += 1;
            }
            weights
        })
        .collect::<Vec<_>>()
        .par_iter()
        .map(|w| best_offset(w))
        .collect();
    resampled.sort_by(f64::total_cmp);
    let quantile = |q: f64| resampled[((q * (resampled.len() - 1) as f64).round() as usize).min(resampled.len() - 1)];
    let (low, high) = (quantile(0.16).min(best), quantile(0.84).max(best));
    OffsetEstimate { offset: offset + best, interval: Some((offset + low, offset + high)) }
}

/// Estimates the detector − mapper clock offset within ±`range` seconds from the
/// block's channels at the given windows (the block must hold every sample within
/// `range` of each window).
pub fn estimate_offset(block: &ChannelBlock, windows: &[DwellWindow], range: f64) -> OffsetEstimate {
    let Some(first) = windows.first() else { return OffsetEstimate { offset: 0.0, interval: None } };
    let (omega, duty) = (first.omega, first.duty);
    let period = 2.0 * std::f64::consts::PI / omega;
    let coarse_step = 0.04;
    let n = (2.0 * range / coarse_step).round() as usize;
    let offsets: Vec<f64> = (0..=n).map(|k| -range + k as f64 * coarse_step).collect();
    let scan: Vec<(f64, f64)> = offsets.iter().copied().zip(power_scan(block, windows, &offsets)).collect();
    let peak = scan.iter().copied().fold((0.0, f64::NEG_INFINITY), |best, p| if p.1 > best.1 { p } else { best }).0;
    let near: Vec<(f64, f64)> = scan.iter().copied().filter(|p| (p.0 - peak).abs() <= 3.0 * period).collect();
    let coarse = trapezoid_corner(&near, (1.0 - duty) * period, coarse_step / 20.0);

    // The windows must hold whole chop periods of the signal for the phases to be clean,
    // so refine twice: the second pass starts within a fraction of a sample.
    let once = refine(block, windows, coarse);
    refine(block, windows, once.offset)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_in_plain_arithmetic_agrees_with_the_standard_library() {
        let mut values = vec![0.5, -0.5, 1.5, -1.5, 2.5, -2.5, 0.499_999_999_999_999_94, -0.499_999_999_999_999_94];
        values.extend([0.0, -0.0, 4.5e15 + 0.5, 4.5e15 - 0.5, 1e300, -1e300, f64::INFINITY, f64::MIN_POSITIVE]);
        // Either side of 2⁵¹, where the check hands over to `f64::round`.
        let edge = BELOW_2_51;
        values.extend([edge - 0.5, edge - 1.5, -edge + 0.5, edge, -edge, edge + 1.0, 3.5, -3.5, 4.5, -4.5]);
        // A deterministic sweep across the angles the grid produces, and past them.
        let mut x = 0x9e37_79b9_7f4a_7c15_u64;
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            values.push((x as f64 / u64::MAX as f64 - 0.5) * 40.0);
        }
        for v in values {
            assert_eq!(round_half_away(v).to_bits(), v.round().to_bits(), "{v:e}");
            if v.abs() < BELOW_2_51 {
                assert_eq!(round_half_away_below_2_51(v).to_bits(), v.round().to_bits(), "{v:e}");
            }
        }
        assert!(round_half_away(f64::NAN).is_nan());
    }

    #[test]
    fn the_offset_grid_gives_the_misfits_of_the_standard_rounding() {
        let omega = 2.0 * std::f64::consts::PI * 5.0;
        let (lags, grid) = (lag_terms(omega), offset_grid(2.0 * std::f64::consts::PI / omega));
        // Second implementation: `f64::round`, a plain running minimum.
        let reference = |[(p1, s1), (p3, s3)]: [(f64, f64); 2]| -> Vec<f64> {
            let wrapped = |a: f64| a - TWO_PI * (a * TURNS_PER_RADIAN).round();
            let (w1, w3) = (1.0 / s1.max(1e-6), 1.0 / s3.max(1e-6));
            grid.iter()
                .map(|d| {
                    let (a1, a3) = (p1 + omega * d, p3 + 3.0 * omega * d);
                    lags.iter()
                        .map(|(l1, l3)| (wrapped(a1 + l1) * w1).powi(2) + (wrapped(a3 + l3) * w3).powi(2))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect()
        };
        let pi = std::f64::consts::PI;
        // Phases across the circle and at its ends; σ small (steep misfits), large, and zero.
        for phases in
            [[(0.3, 0.02), (-1.0, 0.05)], [(pi, 1e-3), (-pi, 0.4)], [(-2.9, 0.0), (2.5, 1.5)], [(0.0, 0.1), (0.0, 0.1)]]
        {
            let expected = reference(phases);
            let got = misfit_along(&grid, &lags, omega, &phases);
            assert!(got.iter().zip(&expected).all(|(a, b)| a.to_bits() == b.to_bits()), "at {phases:?}");
        }
        // A NaN phase takes the checked path: every lag's misfit is NaN, which the minimum
        // skips as `f64::min` does, so each offset's misfit stays infinite.
        let nan = misfit_along(&grid, &lags, omega, &[(f64::NAN, 0.1), (0.2, 0.1)]);
        assert!(nan.iter().all(|m| *m == f64::INFINITY));
    }
}
