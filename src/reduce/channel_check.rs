//! Channel-map consistency: does each channel see its beam where its feed's other channels
//! see theirs?
//!
//! A channel written under the wrong feed in `channels.csv` would be co-added into a map
//! whose beam it does not see, pulling the fit toward its own beam. Each channel's own
//! response over the grid dwells is reduced to where it peaks (the centroid of the dwells
//! above half its brightest, weighted by value) and how clearly (its brightest dwell's SNR).
//! The feed's position is the median of its clearly-seeing channels' (robust while most of
//! them are right); a clearly-seeing channel whose centroid lies further from it than the
//! beam's half-maximum radius (and two pixels) is flagged. A faint channel cannot be judged
//! and is left alone, so correct data are not flagged at any SNR.

use std::collections::BTreeMap;

use rayon::prelude::*;

use crate::geometry::Point;
use crate::instrument::channels::ChannelInfo;
use crate::reduce::coadd::ChannelValues;
use crate::reduce::DwellWindow;

/// A channel must peak at this many σ in one dwell for its position to be judged.
pub const SNR_MIN: f64 = 10.0;

/// Where one channel sees its beam.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelBeam {
    pub centroid: Point,
    /// Radius of the dwells above half its brightest (as a disc of that many pixels).
    pub half_max_radius: f64,
    pub peak_snr: f64,
}

/// The channel's beam from its values (value, σ) at the grid dwells' `positions`; `pixel`
/// is the area one dwell stands for. None without a dwell above [`SNR_MIN`].
pub fn channel_beam(values: &[Option<(f64, f64)>], positions: &[Point], pixel: f64) -> Option<ChannelBeam> {
    let (peak, peak_snr) = values
        .iter()
        .filter_map(|v| v.filter(|v| v.1 > 0.0 && v.0.is_finite()))
        .fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |(p, s), (v, sigma)| (p.max(v), s.max(v / sigma)));
    if peak_snr.is_nan() || peak_snr < SNR_MIN {
        return None;
    }
    let (mut sum, mut weight, mut count) = (Point::new(0.0, 0.0), 0.0, 0usize);
    for (v, p) in values.iter().zip(positions) {
        if let Some((value, _)) = v.filter(|v| v.0 >= 0.5 * peak) {
            sum += p * value;
            weight += value;
            count += 1;
        }
    }
    (weight > 0.0).then(|| ChannelBeam {
        centroid: sum / weight,
        half_max_radius: (count as f64 * pixel / std::f64::consts::PI).sqrt(),
        peak_snr,
    })
}

/// A channel whose beam lies elsewhere: how far from its feed's (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Misplaced {
    /// Index into the channels given.
    pub channel: usize,
    pub distance: f64,
}

/// The channels of one feed/pol whose beams lie away from the feed's; `beams[k]` is channel
/// k's beam (None: too faint to judge), `pixel_pitch` the grid's spacing (m).
pub fn misplaced(beams: &[Option<ChannelBeam>], pixel_pitch: f64) -> Vec<Misplaced> {
    let seen: Vec<(usize, ChannelBeam)> = beams.iter().enumerate().filter_map(|(k, b)| b.map(|b| (k, b))).collect();
    // A position needs a majority to stand on.
    if seen.len() < 3 {
        return Vec::new();
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let radius = median(seen.iter().map(|(_, b)| b.half_max_radius).collect()).max(2.0 * pixel_pitch);
    // The feed's position: where most of its channels agree (the channel with the most
    // others within the radius, then the median of that cluster), so channels of other
    // feeds, even several from different ones, do not drag it.
    let near = |a: &ChannelBeam| seen.iter().filter(|(_, b)| (b.centroid - a.centroid).norm() <= radius).count();
    let Some(&(_, seed)) = seen.iter().max_by_key(|(_, b)| near(b)) else { return Vec::new() };
    let cluster: Vec<&ChannelBeam> =
        seen.iter().map(|(_, b)| b).filter(|b| (b.centroid - seed.centroid).norm() <= radius).collect();
    // Without a majority there is nothing to stand on.
    if cluster.len() * 2 <= seen.len() {
        return Vec::new();
    }
    let centre = Point::new(
        median(cluster.iter().map(|b| b.centroid.x).collect()),
        median(cluster.iter().map(|b| b.centroid.y).collect()),
    );
    seen.iter()
        .map(|&(channel, b)| Misplaced { channel, distance: (b.centroid - centre).norm() })
        .filter(|m| m.distance > radius)
        .collect()
}

/// The grid's pitch: the median distance from each position to its nearest neighbour.
pub fn pitch(positions: &[Point]) -> f64 {
    let mut nearest: Vec<f64> = positions
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            positions
                .iter()
                .enumerate()
                .filter(|&(j, q)| j != i && (q - p).norm() > 0.0)
                .map(|(_, q)| (q - p).norm())
                .min_by(f64::total_cmp)
        })
        .collect();
    if nearest.is_empty() {
        return f64::NAN;
    }
    let middle = nearest.len() / 2;
    *nearest.select_nth_unstable_by(middle, f64::total_cmp).1
}

/// A channel whose beam lies away from its feed's (flagged `beam_elsewhere`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MisassignedChannel {
    pub channel: String,
    pub feed: u32,
    pub pol: u32,
    /// Distance from its centroid to the feed's (m).
    pub distance_m: f64,
    #[serde(skip)]
    pub(crate) index: usize,
}

impl MisassignedChannel {
    /// The warning printed and reported for it.
    pub fn warning(&self) -> String {
        format!(
            "{} sees its beam {:.0} mm from feed {}'s: is the channel map right? (left out of the co-add)",
            self.channel,
            self.distance_m * 1e3,
            self.feed
        )
    }
}

/// Every good channel's beam against its feed's (both polarisations together: one feed
/// horn, one place on the mirror), over the grid dwells.
pub(crate) fn check_channel_map(
    values: &[ChannelValues],
    good: &[usize],
    channels: &[ChannelInfo],
    windows: &[DwellWindow],
) -> Vec<MisassignedChannel> {
    let grid_dwells: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role != "tie").collect();
    let positions: Vec<Point> = grid_dwells.iter().map(|&d| windows[d].position).collect();
    let pitch = pitch(&positions);
    if pitch.is_nan() || pitch <= 0.0 {
        return Vec::new();
    }
    let mut feeds: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for &k in good {
        feeds.entry(channels[k].feed).or_default().push(k);
    }
    let mut found = Vec::new();
    for members in feeds.values() {
        let beams: Vec<Option<ChannelBeam>> = members
            .par_iter()
            .map(|&k| {
                let own: Vec<Option<(f64, f64)>> = grid_dwells.iter().map(|&d| values[k][d]).collect();
                channel_beam(&own, &positions, pitch * pitch)
            })
            .collect();
        for m in misplaced(&beams, pitch) {
            let c = &channels[members[m.channel]];
            found.push(MisassignedChannel {
                channel: c.channel.clone(),
                feed: c.feed,
                pol: c.pol,
                distance_m: m.distance,
                index: members[m.channel],
            });
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<Point> {
        (0..15).flat_map(|r| (0..15).map(move |c| Point::new(0.01 * c as f64, 0.01 * r as f64))).collect()
    }

    fn beam_at(centre: Point, snr: f64, positions: &[Point]) -> Vec<Option<(f64, f64)>> {
        positions
            .iter()
            .map(|p| Some((snr * (-(p - centre).norm_squared() / (2.0 * 0.02f64.powi(2))).exp(), 1.0)))
            .collect()
    }

    #[test]
    fn a_channel_of_another_feed_is_found_and_the_right_ones_are_not() {
        let positions = grid();
        let pitch = pitch(&positions);
        assert!((pitch - 0.01).abs() < 1e-12);
        let here = Point::new(0.05, 0.06);
        let mut beams: Vec<Option<ChannelBeam>> = (0..6)
            .map(|k| {
                channel_beam(
                    &beam_at(here + Point::new(0.001 * k as f64, 0.0), 50.0, &positions),
                    &positions,
                    pitch * pitch,
                )
            })
            .collect();
        beams.push(channel_beam(&beam_at(Point::new(0.11, 0.12), 50.0, &positions), &positions, pitch * pitch));
        // Too faint to judge, wherever it is.
        beams.push(channel_beam(&beam_at(Point::new(0.11, 0.02), 5.0, &positions), &positions, pitch * pitch));
        assert!(beams[7].is_none());
        let found = misplaced(&beams, pitch);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].channel, 6);
        assert!((found[0].distance - 0.06f64.hypot(0.06)).abs() < 0.005, "{found:?}");
    }
}
