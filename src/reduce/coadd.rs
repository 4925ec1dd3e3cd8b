//! Co-adding spectral channels per (feed, pol) and gridding the maps.
//!
//! Per-channel gains are found by least squares against the group's mean map (three
//! passes, starting from the plain mean), normalised to a mean of 1; values divided by
//! their gain are combined with one inverse-variance weight per channel, g²/σ̃² with σ̃ the
//! channel's median lock-in σ over the dwells, and each co-added value's σ is propagated
//! from the dwells' own σ. One weight per channel, not per dwell: a lock-in's σ grows with
//! the signal at high SNR (the square wave's harmonics the lock-in does not model), so
//! per-dwell weights would down-weight each channel where its beam is bright — the wide
//! low-frequency beams off centre — and make the co-add narrower than the weighted sum of
//! its channels' beams that the prediction is co-added as (at SNR 50 per sample, beams
//! ∝ 1/ν with a true ratio 0.92 read 0.895 that way, 0.920 ± 0.002 this way). Grid plans
//! place each dwell at its row/col; plans without a grid are binned to a regular grid of
//! `pixel` size.

use std::collections::BTreeMap;

use crate::geometry::Point;

/// One channel's calibrated values per dwell: (value, σ), None where unusable.
pub type ChannelValues = Vec<Option<(f64, f64)>>;

/// One co-added dwell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coadded {
    pub value: f64,
    pub sigma: f64,
    pub n_channels: usize,
}

/// Peak SNR of the unit-gain co-add below which per-channel gains are not fitted.
const MIN_GAIN_SNR: f64 = 5.0;

/// A channel's typical lock-in σ: the median over its dwells (None without any value).
fn typical_sigma(channel: &ChannelValues) -> Option<f64> {
    let mut sigmas: Vec<f64> = channel.iter().flatten().map(|v| v.1).filter(|s| s.is_finite() && *s > 0.0).collect();
    if sigmas.is_empty() {
        return None;
    }
    sigmas.sort_by(f64::total_cmp);
    Some(sigmas[sigmas.len() / 2])
}

/// Least-squares gain of a channel against a reference map (its dwells weighted alike:
/// the channel's noise is one level, see the module's note).
fn gain_against(channel: &ChannelValues, reference: &[f64]) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for (v, r) in channel.iter().zip(reference) {
        if let Some((value, _)) = v {
            num += value * r;
            den += r * r;
        }
    }
    (den > 0.0).then(|| num / den)
}

/// A channel's weight in the co-add with `gain`: g²/σ̃² (None without a usable gain or σ).
fn channel_weight(typical: Option<f64>, gain: Option<f64>) -> Option<f64> {
    let (sigma, g) = (typical?, gain?);
    (g.abs() > 0.0 && sigma > 0.0).then(|| (g / sigma).powi(2))
}

/// Each channel's effective weight in a co-add made with `gains`: its weight g²/σ̃² times the
/// fraction of the `dwells` it has a value at (0 without), so a channel's share of the
/// co-added beam is its weight over their sum.
pub fn channel_weights(channels: &[ChannelValues], gains: &[Option<f64>], dwells: usize) -> Vec<f64> {
    channels
        .iter()
        .zip(gains)
        .map(|(channel, &gain)| {
            let present = channel.iter().filter(|v| v.is_some()).count();
            match (channel_weight(typical_sigma(channel), gain), dwells) {
                (Some(w), d) if d > 0 => w * present as f64 / d as f64,
                _ => 0.0,
            }
        })
        .collect()
}

/// Co-adds the channels of one group; returns per-dwell results and the channel gains.
pub fn coadd(channels: &[ChannelValues], dwells: usize) -> (Vec<Coadded>, Vec<Option<f64>>) {
    let typical: Vec<Option<f64>> = channels.iter().map(typical_sigma).collect();
    let combine = |gains: &[Option<f64>]| -> Vec<Coadded> {
        let weights: Vec<Option<f64>> = typical.iter().zip(gains).map(|(&s, &g)| channel_weight(s, g)).collect();
        (0..dwells)
            .map(|k| {
                let (mut sum, mut total, mut variance, mut n) = (0.0, 0.0, 0.0, 0);
                for ((channel, &gain), &weight) in channels.iter().zip(gains).zip(&weights) {
                    if let (Some((value, sigma)), Some(g), Some(w)) = (channel[k], gain, weight) {
                        sum += w * value / g;
                        total += w;
                        variance += (w * sigma / g).powi(2);
                        n += 1;
                    }
                }
                if total > 0.0 {
                    Coadded { value: sum / total, sigma: variance.sqrt() / total, n_channels: n }
                } else {
                    Coadded { value: f64::NAN, sigma: f64::NAN, n_channels: 0 }
                }
            })
            .collect()
    };
    let mut gains: Vec<Option<f64>> = channels.iter().map(|c| c.iter().any(Option::is_some).then_some(1.0)).collect();
    let mut map = combine(&gains);
    // Without a detection there is nothing to measure gains against: keep unit gains.
    let peak_snr = map.iter().filter(|c| c.sigma > 0.0).map(|c| c.value / c.sigma).fold(f64::NEG_INFINITY, f64::max);
    if peak_snr.is_nan() || peak_snr < MIN_GAIN_SNR {
        return (map, gains);
    }
    for _ in 0..3 {
        let reference: Vec<f64> = map.iter().map(|c| if c.value.is_finite() { c.value } else { 0.0 }).collect();
        gains = channels.iter().map(|c| gain_against(c, &reference)).collect();
        let known: Vec<f64> = gains.iter().flatten().copied().filter(|g| g.is_finite() && *g > 0.0).collect();
        if known.is_empty() {
            break;
        }
        let mean = known.iter().sum::<f64>() / known.len() as f64;
        gains = gains.into_iter().map(|g| g.filter(|g| g.is_finite() && *g > 0.0).map(|g| g / mean)).collect();
        map = combine(&gains);
    }
    (map, gains)
}

/// A map pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pixel {
    pub row: i32,
    pub col: i32,
    pub position: Point,
    pub value: f64,
    pub sigma: f64,
    pub n_channels: usize,
}

/// Places grid dwells at their row/col, or bins the rest to `pixel`.
pub fn grid(dwells: &[(i32, i32, Point)], values: &[Coadded], pixel: Option<Point>) -> Vec<Pixel> {
    let gridded = dwells.iter().all(|d| d.0 >= 0 && d.1 >= 0);
    if gridded || pixel.is_none() {
        return dwells
            .iter()
            .zip(values)
            .filter(|(d, _)| d.0 >= 0 && d.1 >= 0)
            .map(|(d, v)| Pixel {
                row: d.0,
                col: d.1,
                position: d.2,
                value: v.value,
                sigma: v.sigma,
                n_channels: v.n_channels,
            })
            .collect();
    }
    let pixel = pixel.expect("checked");
    let min = dwells.iter().fold(Point::repeat(f64::INFINITY), |m, d| m.inf(&d.2));
    let mut bins: BTreeMap<(i32, i32), (f64, f64, usize)> = BTreeMap::new();
    for (d, v) in dwells.iter().zip(values) {
        if !v.value.is_finite() {
            continue;
        }
        let key = (((d.2.y - min.y) / pixel.y).round() as i32, ((d.2.x - min.x) / pixel.x).round() as i32);
        let entry = bins.entry(key).or_insert((0.0, 0.0, 0));
        let w = 1.0 / (v.sigma * v.sigma);
        entry.0 += w * v.value;
        entry.1 += w;
        entry.2 = entry.2.max(v.n_channels);
    }
    bins.into_iter()
        .map(|((row, col), (sum, w, n))| Pixel {
            row,
            col,
            position: Point::new(min.x + f64::from(col) * pixel.x, min.y + f64::from(row) * pixel.y),
            value: sum / w,
            sigma: w.sqrt().recip(),
            n_channels: n,
        })
        .collect()
}
