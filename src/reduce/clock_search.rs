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

use std::collections::BTreeMap;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::reduce::block::ChannelBlock;
use crate::reduce::{ClockOffset, DwellWindow};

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

/// One channel's prefix sums of its sub-block sums and sample counts, and its noise σ.
type Prefixed = (Vec<(f64, f64)>, Vec<u64>, f64);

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
    /// Where power alone left rivals: how far (√χ², ≈ σ) the chosen offset's two scan
    /// directions disagree on the beams (small: they agree), the rivals' disagreeing more.
    pub by_direction: Option<f64>,
    /// Whether the best offset lies within a window's length of the search's edge.
    pub at_edge: bool,
    /// Peak excess power in units of the noise (Σ over windows and channels of |Z|²/σ² − 1).
    pub peak_power: f64,
    pub terms: usize,
}

/// Searches offsets within ±`range` s for the one whose windows hold the most chop power.
pub fn search(demodulated: &Demodulated, windows: &[DwellWindow], range: f64) -> Option<WideSearch> {
    let step = demodulated.step;
    let windows: Vec<DwellWindow> =
        windows.iter().filter(|w| (w.omega - demodulated.omega).abs() <= 1e-9 * demodulated.omega).cloned().collect();
    let windows = windows.as_slice();
    if windows.is_empty() {
        return None;
    }
    let directions = ScanDirections::of(windows);
    let reach = (range / step).floor() as i64;
    // Per channel: prefix sums of the sub-block sums and counts, and its noise σ.
    let channels: Vec<Prefixed> = demodulated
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
    // Each window's (excess power, variance, terms) with the windows shifted by j steps.
    let window_terms = |j: i64| -> Vec<(f64, f64, usize)> {
        bounds
            .iter()
            .map(|&(a, b)| {
                let (a, b) = ((a + j).clamp(0, cells) as usize, (b + j).clamp(0, cells) as usize);
                let (mut power, mut variance, mut terms) = (0.0, 0.0, 0usize);
                for (prefix, count, sigma) in channels.iter().filter(|_| b > a) {
                    let n = (count[b] - count[a]) as f64;
                    if n < 1.0 {
                        continue;
                    }
                    let z = (prefix[b].0 - prefix[a].0, prefix[b].1 - prefix[a].1);
                    let s = (z.0 * z.0 + z.1 * z.1) / (n * sigma * sigma);
                    // In noise units: noise alone gives 1 ± 1; |signal + noise|² has
                    // variance 1 + 2·(signal power).
                    power += s - 1.0;
                    variance += 1.0 + 2.0 * (s - 1.0).max(0.0);
                    terms += 1;
                }
                (power, variance, terms)
            })
            .collect()
    };
    let scan: Vec<(f64, f64, usize)> = (-reach..=reach)
        .into_par_iter()
        .map(|j| window_terms(j).iter().fold((0.0, 0.0, 0), |a, w| (a.0 + w.0, a.1 + w.1, a.2 + w.2)))
        .collect();
    let best = (0..scan.len()).max_by(|&a, &b| scan[a].0.total_cmp(&scan[b].0))?;
    let offset_of = |k: usize| (k as i64 - reach) as f64 * step;
    let longest = windows.iter().map(|w| w.end - w.start).fold(0.0, f64::max);
    // The main lobe: windows overlap their own chop while shifted by less than their length.
    let lobe = longest + 2.0 * step;
    let lobe_steps = (lobe / step).ceil() as usize;
    // How many σ of power separate offset k from offset i.
    let power_gap = |i: usize, k: usize| (scan[i].0 - scan[k].0) / (scan[i].1 + scan[k].1).max(1e-300).sqrt();
    // Peaks (the highest within a lobe either side) that power alone cannot rule out.
    let mut rivals: Vec<usize> = (0..scan.len())
        .filter(|&k| {
            let (lo, hi) = (k.saturating_sub(lobe_steps), (k + lobe_steps + 1).min(scan.len()));
            (offset_of(k) - offset_of(best)).abs() > lobe
                && (lo..hi).all(|i| scan[i].0 <= scan[k].0)
                && power_gap(best, k) < RIVAL_SIGMA
        })
        .collect();
    rivals.sort_by(|&a, &b| scan[b].0.total_cmp(&scan[a].0));
    rivals.truncate(MAX_RIVALS);
    let runner = (0..scan.len())
        .filter(|&k| (offset_of(k) - offset_of(best)).abs() > lobe)
        .max_by(|&a, &b| scan[a].0.total_cmp(&scan[b].0));
    let mut chosen = best;
    let mut significance = runner.map(|k| power_gap(best, k));
    let mut runner_up = runner;
    let mut by_direction = None;
    if !rivals.is_empty() {
        // Offsets a dwell apart catch nearly the same chop power; on a raster scanned both
        // ways they still disagree on where the beams are — rows run one way shift them
        // one way, rows run the other way the other — which the true offset does not. So
        // the rivals are told apart by how well the two directions' beam profiles agree.
        let profile =
            |k: usize| directions.as_ref().and_then(|d| d.disagreement(windows, &window_terms(k as i64 - reach)));
        let candidates: Vec<(usize, f64)> =
            std::iter::once(best).chain(rivals.iter().copied()).filter_map(|k| profile(k).map(|z| (k, z))).collect();
        let agreeing = candidates.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1));
        match agreeing {
            Some((k, z)) if candidates.len() == rivals.len() + 1 => {
                chosen = k;
                by_direction = Some(z);
                // Against each other candidate: the stronger of its power gap and its extra
                // disagreement between directions (both in σ); the weakest is the margin,
                // and every offset power rules out is further still.
                let margin = candidates
                    .iter()
                    .filter(|c| c.0 != k)
                    .map(|&(i, zi)| (i, power_gap(k, i).max(zi - z)))
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                significance = margin.map(|m| m.1);
                runner_up = margin.map(|m| m.0);
            }
            _ => {
                significance = Some(power_gap(best, rivals[0]));
                runner_up = Some(rivals[0]);
            }
        }
    }
    Some(WideSearch {
        offset: offset_of(chosen),
        range,
        step,
        runner_up: runner_up.map(offset_of),
        significance,
        by_direction,
        at_edge: offset_of(chosen).abs() > range - longest.max(step),
        peak_power: scan[chosen].0,
        terms: scan[chosen].2,
    })
}

/// The wide search's offset, or why the chop does not single one out: no chop power found,
/// a competing offset too close in power, or the best offset at the search's edge.
pub fn judge(found: Option<&WideSearch>, range: f64) -> Result<f64> {
    let Some(found) = found else {
        return Err(Error::Rejected(
            "no usable channel or dwell to search the clock offset with: give a fixed clock offset".into(),
        ));
    };
    if found.at_edge {
        return Err(Error::Rejected(format!(
            "the clock offset is not determined: the chop power peaks at {:+.3} s, at the edge of the ±{range} s \
             search (the true offset may lie beyond it); give a fixed clock offset, or a wider search",
            found.offset
        )));
    }
    match (found.significance, found.runner_up) {
        (Some(z), Some(other)) if z.is_nan() || z < ClockOffset::SIGNIFICANCE_MIN => Err(Error::Rejected(format!(
            "the clock offset is not determined: the chop power at {:+.3} s stands only {z:.1}σ above that at {other:+.3} s \
             (at least {}σ needed within the ±{range} s search): a regular dwell cadence or a faint source makes \
             offsets a dwell apart look alike, or the run directory is not these timestreams'; give a fixed clock offset",
            found.offset,
            ClockOffset::SIGNIFICANCE_MIN
        ))),
        _ => Ok(found.offset),
    }
}

/// Peaks within this many σ of the best one's power are rivals the power cannot rule out.
const RIVAL_SIGMA: f64 = 5.0;
/// Rivals examined by their scan directions (the strongest).
const MAX_RIVALS: usize = 8;

/// Which way the raft moved along the scan axis at each window (grid dwells in rows).
#[derive(Debug, Clone)]
struct ScanDirections {
    /// 0: rows along x, 1: along y.
    axis: usize,
    sign: Vec<Option<f64>>,
    /// The smallest step along the axis between consecutive grid dwells (m).
    pitch: f64,
}

impl ScanDirections {
    /// From consecutive grid dwells that step along the same axis; None for a raster
    /// scanned one way only (then the directions cannot tell offsets apart).
    fn of(windows: &[DwellWindow]) -> Option<ScanDirections> {
        let grid: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role != "tie").collect();
        let along = |axis: usize| -> (Vec<Option<f64>>, usize, usize, f64) {
            let mut sign = vec![None; windows.len()];
            let (mut plus, mut minus, mut pitch) = (0, 0, f64::INFINITY);
            for pair in grid.windows(2) {
                let (a, b) = (windows[pair[0]].position, windows[pair[1]].position);
                let (du, dv) = (b[axis] - a[axis], b[1 - axis] - a[1 - axis]);
                if du.abs() > 0.0 && dv.abs() < 0.25 * du.abs() {
                    let s = du.signum();
                    pitch = pitch.min(du.abs());
                    sign[pair[0]].get_or_insert(s);
                    sign[pair[1]] = Some(s);
                    if s > 0.0 {
                        plus += 1;
                    } else {
                        minus += 1;
                    }
                }
            }
            (sign, plus, minus, pitch)
        };
        let (x, y) = (along(0), along(1));
        let (axis, (sign, plus, minus, pitch)) = if x.1 + x.2 >= y.1 + y.2 { (0, x) } else { (1, y) };
        (plus >= 2 && minus >= 2 && pitch.is_finite()).then_some(ScanDirections { axis, sign, pitch })
    }

    /// How badly the two scan directions disagree on the beams, as √χ² (≈ σ) of the
    /// difference of their normalised power profiles along the scan axis (summed over the
    /// rows run each way), from each window's (excess power, variance); None where a
    /// direction holds too little chop to compare.
    fn disagreement(&self, windows: &[DwellWindow], terms: &[(f64, f64, usize)]) -> Option<f64> {
        let pitch = self.pitch;
        let profile = |direction: f64| -> Option<BTreeMap<i64, (f64, f64)>> {
            let mut bins: BTreeMap<i64, (f64, f64)> = BTreeMap::new();
            for ((w, t), s) in windows.iter().zip(terms).zip(&self.sign) {
                if *s == Some(direction) {
                    let bin = bins.entry((w.position[self.axis] / pitch).round() as i64).or_default();
                    *bin = (bin.0 + t.0, bin.1 + t.1);
                }
            }
            let (total, variance) = bins.values().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
            // Too little chop in this direction to place anything.
            if total.is_nan() || total <= 5.0 * variance.sqrt() {
                return None;
            }
            Some(bins.into_iter().map(|(k, (p, v))| (k, (p / total, v / (total * total)))).collect())
        };
        let (plus, minus) = (profile(1.0)?, profile(-1.0)?);
        let chi2: f64 =
            plus.iter().filter_map(|(k, a)| minus.get(k).map(|b| (a.0 - b.0).powi(2) / (a.1 + b.1).max(1e-300))).sum();
        Some(chi2.sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;
    use ndarray::Array2;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Dwells of 4 s at 5 Hz starting OFF over a 6 × 5 raster (a snake, or every row the
    /// same way), one every 6 s — with a longer move at each row end when `irregular` —
    /// chopped at the true `offset` into white noise of σ 1 with `amplitude` times a beam
    /// narrow across the rows (at column 3.3) and long along the columns.
    fn measurement(offset: f64, amplitude: f32, irregular: bool, snake: bool) -> (ChannelBlock, Vec<DwellWindow>) {
        let rate = 200.0;
        let omega = std::f64::consts::TAU * 5.0;
        let mut windows = Vec::new();
        let mut t = 10.0;
        for k in 0..30 {
            let (row, along) = (k / 6, k % 6);
            let col = if snake && row % 2 == 1 { 5 - along } else { along };
            windows.push(DwellWindow {
                point_id: k as u32,
                role: "grid".into(),
                row,
                col,
                position: Point::new(0.01 * col as f64, 0.01 * row as f64),
                start: t,
                end: t + 4.0,
                t_on: t + 0.1,
                omega,
                duty: 0.5,
            });
            t += if irregular && along == 5 { 9.3 } else { 6.0 };
        }
        let beam: Vec<f32> = windows
            .iter()
            .map(|w| {
                // Narrow across the rows, long along the columns (as several feeds' beams in
                // a column would be): every row sees some, the row ends little.
                let (dc, dr) = (f64::from(w.col) - 3.3, f64::from(w.row) - 2.0);
                ((-(dc * dc) / 1.5).exp() * (0.6 + 0.4 * (-(dr * dr) / 8.0).exp())) as f32
            })
            .collect();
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
                    .zip(&beam)
                    .find(|(w, _)| mapper >= w.start && mapper < w.end && ((mapper - w.start) * 5.0).fract() >= 0.5);
                data[(c, i)] = 1000.0 + lit.map_or(0.0, |(_, b)| amplitude * b) + noise.sample(&mut rng);
            }
        }
        let sigma = vec![1.0; 4];
        let mask = Array2::from_elem((4, n), false);
        (ChannelBlock { times, data, mask, sigma }, windows)
    }

    fn searched(offset: f64, amplitude: f32, irregular: bool, snake: bool) -> WideSearch {
        let (block, windows) = measurement(offset, amplitude, irregular, snake);
        let mut demodulated = Demodulated::new(4, windows[0].omega, block.times[0], *block.times.last().unwrap());
        demodulated.add(&block, 0..block.times.len());
        search(&demodulated, &windows, 60.0).unwrap()
    }

    #[test]
    fn offsets_of_seconds_are_found_on_the_grid_and_singled_out() {
        for truth in [0.0, 0.3, 2.5, 25.6, -40.0] {
            let found = searched(truth, 2.0, true, true);
            // The power is flat while the window slides later by up to its initial OFF
            // half-period (0.1 s): the fine search finds the corner.
            let late = found.offset - truth;
            assert!(late >= -found.step && late <= 0.1 + found.step, "{truth}: {found:?}");
            assert!(found.significance.unwrap() > 5.0, "{truth}: {found:?}");
            assert!(!found.at_edge);
        }
    }

    #[test]
    fn a_regular_cadence_scanned_one_way_is_not_singled_out() {
        // Every dwell 6 s after the last, every row the same way: a shift by one cadence
        // loses only the ends and moves every beam by one pixel alike, so nothing in the
        // data tells the offset from its neighbours.
        let found = searched(2.5, 1.0, false, false);
        assert!(found.significance.unwrap() < 5.0, "{found:?}");
    }

    #[test]
    fn a_regular_snake_is_singled_out_by_its_two_scan_directions() {
        // The same regular cadence, rows alternating: shifted by a dwell, the +x rows place
        // the beam a pixel one way and the −x rows a pixel the other. (Shifts by whole rows
        // lose the first or last row's chop, which power sees: the beam reaches every row.)
        for truth in [2.5, -13.0] {
            let found = searched(truth, 2.0, false, true);
            let late = found.offset - truth;
            assert!(late >= -found.step && late <= 0.1 + found.step, "{truth}: {found:?}");
            assert!(found.by_direction.is_some(), "{found:?}");
            assert!(found.significance.unwrap() > 5.0, "{found:?}");
        }
    }

    #[test]
    fn noise_alone_is_not_significant() {
        let found = searched(0.0, 0.0, true, true);
        assert!(found.significance.unwrap() < 5.0, "{found:?}");
    }
}
