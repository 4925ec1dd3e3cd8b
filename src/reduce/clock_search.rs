//! The wide clock-offset search: where, within ±range (a minute or more: an NTP slip, a run
//! directory of another start), the dwells' chop windows catch the chop, and how sure that is.
//!
//! Each channel's samples are high-passed (less their running mean over one chop period,
//! which removes the baseline and passes the chop) and demodulated against e^{−iωt} on the
//! detector's own clock, summed into sub-blocks of an eighth of a period: then a window's
//! complex amplitude at any offset on that grid is a difference of two prefix sums, and the
//! whole search costs a few operations per window, channel and offset. The power summed over
//! windows and channels (each term in units of its noise) peaks where every window holds its
//! own dwell's chop.
//!
//! Why a significance and not only a peak: a raster's dwells follow one another at a nearly
//! regular cadence, so windows shifted by one cadence land on their neighbours' chops and
//! catch nearly as much power; only the irregular moves (row ends, tie visits) and the run's
//! ends tell the true offset from its neighbours. The search therefore reports the best
//! peak's excess over the best competitor outside its main lobe, in units of the noise on the
//! difference (treated as independent, which is conservative where the two share data), and
//! the caller refuses an offset the chop does not single out.

use rayon::prelude::*;

use crate::reduce::block::ChannelBlock;
use crate::reduce::DwellWindow;

/// Sub-blocks per chop period: the search grid (25 ms at 5 Hz), fine enough for the narrow
/// search that follows to start within its reach.
const SUBBLOCKS_PER_PERIOD: f64 = 8.0;

/// Each candidate channel's demodulated sub-block sums on one grid of the detector's clock.
#[derive(Debug, Clone)]
pub struct Demodulated {
    omega: f64,
    /// Time of sub-block 0's start and the sub-block length (s).
    t0: f64,
    step: f64,
    /// [channel][sub-block] Σ (x − running mean)·e^{−iωt} and the samples in it.
    sums: Vec<Vec<(f64, f64)>>,
    counts: Vec<Vec<u32>>,
    /// Each channel's per-sample white-noise σ (median over blocks).
    sigmas: Vec<Vec<f64>>,
}

impl Demodulated {
    /// An empty grid covering `[t_first, t_last]` for `channels` channels at chop `omega`.
    pub fn new(channels: usize, omega: f64, t_first: f64, t_last: f64) -> Demodulated {
        let step = std::f64::consts::TAU / omega / SUBBLOCKS_PER_PERIOD;
        let n = (((t_last - t_first) / step).ceil().max(0.0) as usize).saturating_add(1);
        Demodulated {
            omega,
            t0: t_first,
            step,
            sums: vec![vec![(0.0, 0.0); n]; channels],
            counts: vec![vec![0; n]; channels],
            sigmas: vec![Vec::new(); channels],
        }
    }

    /// Adds the samples of `block` whose indices lie in `core` (the rest is context for the
    /// running mean).
    pub fn add(&mut self, block: &ChannelBlock, core: std::ops::Range<usize>) {
        let rate = block.sample_rate();
        let period_samples = (std::f64::consts::TAU / self.omega * rate).round().max(1.0) as usize;
        let half = period_samples / 2;
        let times = &block.times;
        let (omega, t0, step) = (self.omega, self.t0, self.step);
        let n_sub = self.sums.first().map_or(0, Vec::len);
        let cells: Vec<usize> =
            times.iter().map(|&t| (((t - t0) / step).floor().max(0.0) as usize).min(n_sub - 1)).collect();
        let phasors: Vec<(f64, f64)> =
            times.iter().map(|&t| ((omega * (t - t0)).cos(), -(omega * (t - t0)).sin())).collect();
        self.sums
            .par_iter_mut()
            .zip(self.counts.par_iter_mut())
            .zip(self.sigmas.par_iter_mut())
            .zip(block.channel_rows())
            .zip(&block.sigma)
            .for_each(|((((sums, counts), sigmas), row), &sigma)| {
                if sigma.is_finite() && sigma > 0.0 {
                    sigmas.push(sigma);
                }
                // Running mean over one period, from prefix sums (finite samples only).
                let mut prefix = Vec::with_capacity(row.len() + 1);
                let mut finite = Vec::with_capacity(row.len() + 1);
                let (mut s, mut c) = (0.0f64, 0u32);
                prefix.push(0.0);
                finite.push(0);
                for &x in row {
                    if x.is_finite() {
                        s += f64::from(x);
                        c += 1;
                    }
                    prefix.push(s);
                    finite.push(c);
                }
                for i in core.clone() {
                    let x = row[i];
                    if !x.is_finite() {
                        continue;
                    }
                    let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(row.len()));
                    let n = finite[hi] - finite[lo];
                    let mean = (prefix[hi] - prefix[lo]) / f64::from(n.max(1));
                    let v = f64::from(x) - mean;
                    let cell = cells[i];
                    sums[cell].0 += v * phasors[i].0;
                    sums[cell].1 += v * phasors[i].1;
                    counts[cell] += 1;
                }
            });
    }
}

/// What the wide search found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WideSearch {
    /// The offset of the highest power (s) on the search grid.
    pub offset: f64,
    /// The search's reach (± s) and grid step (s).
    pub range: f64,
    pub step: f64,
    /// The best competing offset outside the peak's main lobe, and how many σ the peak's
    /// power exceeds it by (None: nothing to compete, e.g. a search narrower than a window).
    pub runner_up: Option<f64>,
    pub significance: Option<f64>,
    /// Whether the best offset lies within a window's length of the search's edge.
    pub at_edge: bool,
    /// Peak power in units of the noise (Σ over windows and channels; ~1 per term for noise).
    pub peak_power: f64,
    pub terms: usize,
}

/// Searches offsets within ±`range` s for the one whose windows hold the most chop power.
pub fn search(demodulated: &Demodulated, windows: &[DwellWindow], range: f64) -> Option<WideSearch> {
    let step = demodulated.step;
    let windows: Vec<&DwellWindow> =
        windows.iter().filter(|w| (w.omega - demodulated.omega).abs() <= 1e-9 * demodulated.omega).collect();
    if windows.is_empty() {
        return None;
    }
    let reach = (range / step).floor() as i64;
    // Per channel: prefix sums of the sub-block sums and counts, and its noise σ.
    let channels: Vec<(Vec<(f64, f64)>, Vec<u64>, f64)> = demodulated
        .sums
        .par_iter()
        .zip(&demodulated.counts)
        .zip(&demodulated.sigmas)
        .filter_map(|((sums, counts), sigmas)| {
            let mut sorted = sigmas.clone();
            sorted.sort_by(f64::total_cmp);
            let sigma = *sorted.get(sorted.len() / 2)?;
            let mut prefix = Vec::with_capacity(sums.len() + 1);
            let mut count = Vec::with_capacity(sums.len() + 1);
            let (mut acc, mut n) = ((0.0, 0.0), 0u64);
            prefix.push(acc);
            count.push(0);
            for (s, &c) in sums.iter().zip(counts) {
                acc = (acc.0 + s.0, acc.1 + s.1);
                n += u64::from(c);
                prefix.push(acc);
                count.push(n);
            }
            Some((prefix, count, sigma))
        })
        .collect();
    if channels.is_empty() {
        return None;
    }
    let cells = demodulated.sums.first().map_or(0, Vec::len) as i64;
    let cell_of = |t: f64| ((t - demodulated.t0) / step).round() as i64;
    let bounds: Vec<(i64, i64)> = windows.iter().map(|w| (cell_of(w.start), cell_of(w.end))).collect();
    // (power, variance, terms) per offset on the grid.
    let scan: Vec<(f64, f64, usize)> = (-reach..=reach)
        .into_par_iter()
        .map(|j| {
            let (mut power, mut variance, mut terms) = (0.0, 0.0, 0usize);
            for &(a, b) in &bounds {
                let (a, b) = ((a + j).clamp(0, cells), (b + j).clamp(0, cells));
                if b - a < 1 {
                    continue;
                }
                let (a, b) = (a as usize, b as usize);
                for (prefix, count, sigma) in &channels {
                    let n = (count[b] - count[a]) as f64;
                    if n < 1.0 {
                        continue;
                    }
                    let z = (prefix[b].0 - prefix[a].0, prefix[b].1 - prefix[a].1);
                    let s = (z.0 * z.0 + z.1 * z.1) / (n * sigma * sigma);
                    power += s;
                    // |signal + noise|² in noise units: variance 1 + 2·(signal power).
                    variance += 1.0 + 2.0 * (s - 1.0).max(0.0);
                    terms += 1;
                }
            }
            (power, variance, terms)
        })
        .collect();
    let best = (0..scan.len()).max_by(|&a, &b| scan[a].0.total_cmp(&scan[b].0))?;
    let offset_of = |k: usize| (k as i64 - reach) as f64 * step;
    let longest = windows.iter().map(|w| w.end - w.start).fold(0.0, f64::max);
    // The main lobe: windows overlap their own chop while shifted by less than their length.
    let lobe = longest + 2.0 * step;
    let runner = (0..scan.len())
        .filter(|&k| (offset_of(k) - offset_of(best)).abs() > lobe)
        .max_by(|&a, &b| scan[a].0.total_cmp(&scan[b].0));
    let significance = runner.map(|k| (scan[best].0 - scan[k].0) / (scan[best].1 + scan[k].1).max(1e-300).sqrt());
    Some(WideSearch {
        offset: offset_of(best),
        range,
        step,
        runner_up: runner.map(offset_of),
        significance,
        at_edge: offset_of(best).abs() > range - longest.max(step),
        peak_power: scan[best].0,
        terms: scan[best].2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;
    use ndarray::Array2;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Dwells of 4 s at 5 Hz starting OFF, every 6 s with a longer move every 5th (a row
    /// end), chopped with `amplitude` at the true `offset` into white noise of σ 1.
    fn measurement(offset: f64, amplitude: f32, irregular: bool) -> (ChannelBlock, Vec<DwellWindow>) {
        let rate = 200.0;
        let omega = std::f64::consts::TAU * 5.0;
        let mut windows = Vec::new();
        let mut t = 10.0;
        for k in 0..30 {
            windows.push(DwellWindow {
                point_id: k,
                role: "grid".into(),
                row: 0,
                col: k as i32,
                position: Point::new(0.0, 0.0),
                start: t,
                end: t + 4.0,
                t_on: t + 0.1,
                omega,
                duty: 0.5,
            });
            t += if irregular && k % 5 == 4 { 9.3 } else { 6.0 };
        }
        // The detector records from a minute before the run to a minute after it.
        let n = ((t + 140.0) * rate) as usize;
        let times: Vec<f64> = (0..n).map(|i| i as f64 / rate - 60.0).collect();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
        let noise = Normal::new(0.0f32, 1.0).unwrap();
        let mut data = Array2::<f32>::zeros((4, n));
        for c in 0..4 {
            for (i, &time) in times.iter().enumerate() {
                let mapper = time - offset;
                let lit = windows
                    .iter()
                    .any(|w| mapper >= w.start && mapper < w.end && ((mapper - w.start) * 5.0).fract() >= 0.5);
                data[(c, i)] = 1000.0 + if lit { amplitude } else { 0.0 } + noise.sample(&mut rng);
            }
        }
        let sigma = vec![1.0; 4];
        let mask = Array2::from_elem((4, n), false);
        (ChannelBlock { times, data, mask, sigma }, windows)
    }

    fn searched(offset: f64, amplitude: f32, irregular: bool) -> WideSearch {
        let (block, windows) = measurement(offset, amplitude, irregular);
        let mut demodulated = Demodulated::new(4, windows[0].omega, block.times[0], *block.times.last().unwrap());
        demodulated.add(&block, 0..block.times.len());
        search(&demodulated, &windows, 60.0).unwrap()
    }

    #[test]
    fn offsets_of_seconds_are_found_on_the_grid_and_singled_out() {
        for truth in [0.0, 0.3, 2.5, 25.6, -40.0] {
            let found = searched(truth, 1.0, true);
            // The power is flat while the window slides later by up to its initial OFF
            // half-period (0.1 s): the fine search finds the corner.
            let late = found.offset - truth;
            assert!(late >= -found.step && late <= 0.1 + found.step, "{truth}: {found:?}");
            assert!(found.significance.unwrap() > 5.0, "{truth}: {found:?}");
            assert!(!found.at_edge);
        }
    }

    #[test]
    fn a_perfectly_regular_cadence_is_not_singled_out() {
        // Every dwell 6 s after the last: a shift by one cadence loses only the ends, so the
        // faint chop cannot tell the offset from its neighbours.
        let found = searched(2.5, 0.05, false);
        assert!(found.significance.unwrap() < 5.0, "{found:?}");
    }

    #[test]
    fn noise_alone_is_not_significant() {
        let found = searched(0.0, 0.0, true);
        assert!(found.significance.unwrap() < 5.0, "{found:?}");
    }
}
