//! Co-adding spectral channels per (feed, pol) and gridding the maps.
//!
//! Per-channel gains are found by least squares against the group's mean map (three
//! passes, starting from the plain mean), normalised to a mean of 1; values divided by
//! their gain are combined with inverse-variance weights. Grid plans place each dwell at
//! its row/col; plans without a grid are binned to a regular grid of `pixel` size.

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

/// Least-squares gain of a channel against a reference map.
fn gain_against(channel: &ChannelValues, reference: &[f64]) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for (v, r) in channel.iter().zip(reference) {
        if let Some((value, sigma)) = v {
            let w = 1.0 / (sigma * sigma);
            num += w * value * r;
            den += w * r * r;
        }
    }
    (den > 0.0).then(|| num / den)
}

/// A channel's value at a dwell divided by its gain, with its inverse-variance weight
/// g²/σ² in the co-add; None where it has no value or no usable gain.
fn weighted(value: Option<(f64, f64)>, gain: Option<f64>) -> Option<(f64, f64)> {
    let ((value, sigma), g) = (value?, gain?);
    (g.abs() > 0.0).then(|| {
        let s = sigma / g.abs();
        (value / g, 1.0 / (s * s))
    })
}

/// Each channel's effective weight in a co-add made with `gains`: the mean over the
/// `dwells` of the inverse-variance weight g²/σ² it is combined with (0 where it has no
/// value), so a channel's share of the co-added beam is its weight over their sum.
pub fn channel_weights(channels: &[ChannelValues], gains: &[Option<f64>], dwells: usize) -> Vec<f64> {
    channels
        .iter()
        .zip(gains)
        .map(|(channel, &gain)| {
            let total: f64 = channel.iter().filter_map(|&v| weighted(v, gain)).map(|(_, w)| w).sum();
            if dwells > 0 {
                total / dwells as f64
            } else {
                0.0
            }
        })
        .collect()
}

/// Co-adds the channels of one group; returns per-dwell results and the channel gains.
pub fn coadd(channels: &[ChannelValues], dwells: usize) -> (Vec<Coadded>, Vec<Option<f64>>) {
    let combine = |gains: &[Option<f64>]| -> Vec<Coadded> {
        (0..dwells)
            .map(|k| {
                let (mut sum, mut weights, mut n) = (0.0, 0.0, 0);
                for (channel, &gain) in channels.iter().zip(gains) {
                    if let Some((v, w)) = weighted(channel[k], gain) {
                        sum += v * w;
                        weights += w;
                        n += 1;
                    }
                }
                if weights > 0.0 {
                    Coadded { value: sum / weights, sigma: weights.sqrt().recip(), n_channels: n }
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
