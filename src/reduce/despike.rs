//! Spike masking: the residual of a 5-sample running median (a high-pass that keeps chop
//! steps and detector-lag ramps intact, so a bright chopped source is not mistaken for
//! spikes) compared with k × the per-sample noise σ (MAD of the first differences / √2);
//! samples beyond it are masked and the mask dilated.

/// Half width of the running median (5 samples).
const HALF: usize = 2;
// `median5` and the inner loop of `residual` are written for five samples.
const _: () = assert!(HALF == 2);
/// MAD → σ for a Gaussian.
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Median of a small slice (copied and sorted): the shortened windows at the ends.
fn median(values: &mut [f32]) -> f32 {
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}

fn median3(x: f32, y: f32, z: f32) -> f32 {
    x.min(y).max(x.max(y).min(z))
}

/// Median of five by min/max alone (branch-free, so the loop vectorises): the median of
/// e and the two middle candidates left after discarding each pair's extremes.
fn median5(w: &[f32; 5]) -> f32 {
    let (a, b, c, d, e) = (w[0], w[1], w[2], w[3], w[4]);
    median3(e, a.min(b).max(c.min(d)), a.max(b).min(c.max(d)))
}

/// High-passed residual: sample minus the median of its 5-sample neighbourhood.
pub fn residual(series: &[f32]) -> Vec<f32> {
    let n = series.len();
    let mut out = vec![0f32; n];
    let mut window = [0f32; 2 * HALF + 1];
    let mut edge = |i: usize| {
        let (lo, hi) = (i.saturating_sub(HALF), (i + HALF + 1).min(n));
        let w = &mut window[..hi - lo];
        w.copy_from_slice(&series[lo..hi]);
        series[i] - median(w)
    };
    for i in (0..HALF.min(n)).chain(n.saturating_sub(HALF).max(HALF.min(n))..n) {
        out[i] = edge(i);
    }
    if n > 2 * HALF {
        // Five shifted views rather than `windows(5)`, so the loop body has no bounds
        // checks and vectorises.
        let m = n - 2 * HALF;
        let (a, b, c, d, e) = (&series[..m], &series[1..m + 1], &series[2..m + 2], &series[3..m + 3], &series[4..]);
        let inner = a.iter().zip(b).zip(c).zip(d).zip(e);
        for (slot, ((((&a, &b), &c), &d), &e)) in out[HALF..n - HALF].iter_mut().zip(inner) {
            *slot = c - median5(&[a, b, c, d, e]);
        }
    }
    out
}

/// Per-sample white-noise σ: MAD of the first differences / √2 (robust to chop edges,
/// spikes and slow drifts, which are rare or small in the differences). Differences
/// touching a non-finite sample are left out.
pub fn per_sample_sigma(series: &[f32]) -> f64 {
    sigma_of_differences(series, 1)
}

/// As [`per_sample_sigma`] from every `stride`-th difference: a long block's σ to a
/// fraction of a per cent at a fraction of the cost.
fn sigma_of_differences(series: &[f32], stride: usize) -> f64 {
    // The absolute differences as bit patterns: for non-negative floats those order as
    // the values do (and every finite one lies below the pattern of +∞), so the median is
    // found by integer selection, cheaper than comparing floats.
    let stride = stride.max(1);
    let mut absolute: Vec<u32> = Vec::with_capacity(series.len() / stride + 1);
    let mut i = 0;
    while i + 1 < series.len() {
        let bits = (series[i + 1] - series[i]).abs().to_bits();
        if bits < f32::INFINITY.to_bits() {
            absolute.push(bits);
        }
        i += stride;
    }
    if absolute.is_empty() {
        return f64::NAN;
    }
    let middle = absolute.len() / 2;
    let median = f32::from_bits(*absolute.select_nth_unstable(middle).1);
    f64::from(median) * MAD_TO_SIGMA / std::f64::consts::SQRT_2
}

/// Differences sampled for a block's σ: every 4th once a block holds this many samples.
const SUBSAMPLE_ABOVE: usize = 20_000;

/// Mask (true = bad) of samples beyond `threshold` σ, dilated by `dilate` samples either
/// side; NaN samples are always masked. Returns the mask and the σ used.
pub fn spike_mask(series: &[f32], threshold: f64, dilate: usize) -> (Vec<bool>, f64) {
    let whole = 0..series.len();
    let mut mask = vec![false; series.len()];
    let sigma = spike_mask_within(series, std::slice::from_ref(&whole), threshold, dilate, &mut mask);
    (mask, sigma)
}

/// [`spike_mask`] evaluated only inside `spans` (sorted, disjoint): the samples a lock-in
/// will use; σ still comes from the whole series. Writes `mask` (same length as `series`)
/// and returns σ.
pub fn spike_mask_within(
    series: &[f32],
    spans: &[std::ops::Range<usize>],
    threshold: f64,
    dilate: usize,
    mask: &mut [bool],
) -> f64 {
    let n = series.len();
    let sigma = sigma_of_differences(series, if n > SUBSAMPLE_ABOVE { 4 } else { 1 });
    mask.fill(false);
    for span in spans {
        let r = residual(&series[span.clone()]);
        for (k, &v) in r.iter().enumerate() {
            let bad = !v.is_finite() || (sigma > 0.0 && f64::from(v).abs() > threshold * sigma);
            if bad {
                let i = span.start + k;
                for m in &mut mask[i.saturating_sub(dilate).max(span.start)..(i + dilate + 1).min(span.end)] {
                    *m = true;
                }
            }
        }
    }
    sigma
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_branch_free_median_of_five_is_the_sorted_median_for_every_ordering() {
        let values = [1.0f32, 2.0, 3.0, 4.0, 5.0];
        for p in 0..3125usize {
            let w: [f32; 5] = std::array::from_fn(|k| values[(p / 5usize.pow(k as u32)) % 5]);
            let mut sorted = w;
            sorted.sort_by(f32::total_cmp);
            assert_eq!(median5(&w), sorted[2], "{w:?}");
        }
    }

    #[test]
    fn residuals_at_the_ends_use_the_shortened_windows() {
        let series = [5.0f32, 1.0, 2.0, 9.0, 3.0, 4.0, 0.0];
        let r = residual(&series);
        // i = 0: median of [5, 1, 2] = 2; i = 3: median of [1, 2, 9, 3, 4] = 3; i = 6: [3, 4, 0] → 3.
        assert_eq!((r[0], r[3], r[6]), (3.0, 6.0, -3.0));
        assert_eq!(residual(&[1.0, 7.0]), vec![-6.0, 0.0]);
    }
}
