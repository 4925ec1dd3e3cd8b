//! Spike and glitch masking: the residual of a running median of five samples (a high-pass
//! that keeps chop steps and detector-lag ramps intact, so a bright chopped source is not
//! mistaken for spikes) compared with k × the per-sample noise σ (MAD of the first
//! differences / √2); samples beyond it are masked and the mask dilated.
//!
//! The five samples are taken at a stride s as well as side by side: a median of five
//! consecutive samples follows any glitch wider than two samples (TES/MCE glitches are 1–10
//! samples with a decaying tail), but five samples s apart hold at most two of a glitch up
//! to 2s wide, so its median stays on the signal. The stride is chosen per dwell so the
//! 4s + 1 samples spanned fit inside one chop half-period: the span then crosses at most
//! one chop edge, where the signal (step plus lag ramp) is monotone and a median of it is
//! the sample itself, so the chop's own steps are never masked.
//!
//! A median filter cannot see a glitch that lands just before a rising edge or just after a
//! falling one and is no taller than the step: it reads as an early rise or a late fall. So
//! inside a dwell's chop window each sample is also compared with the median of the samples
//! one and two chop periods either side — the same chop phase, so the chop cancels and a
//! glitch narrower than a period is in at most one of them. Those samples are only nearest
//! in time (up to half a sample off in phase), so the test tolerates what the signal changes
//! over one sample either side (|x₊₁ − x₋₁|): chop edges, however steep, pass; a glitch's
//! flat top does not (its ends are the other tests' and the dilation's).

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
    residual_strided(series, 1)
}

/// Sample minus the median of the five samples `stride` apart centred on it (shortened
/// at the ends to the samples that exist).
pub fn residual_strided(series: &[f32], stride: usize) -> Vec<f32> {
    let n = series.len();
    let s = stride.max(1);
    let reach = HALF * s;
    let mut out = vec![0f32; n];
    let mut window = [0f32; 2 * HALF + 1];
    let mut edge = |i: usize| {
        // Side by side, the samples that exist (as the plain running median always had).
        // Strided, a symmetric window of the samples that exist on both sides: a one-sided
        // window would reach across a chop edge and call the step a glitch.
        let (before, after) = if s == 1 {
            (i.min(HALF), (n - 1 - i).min(HALF))
        } else {
            let k = (i / s).min((n - 1 - i) / s).min(HALF);
            (k, k)
        };
        let mut len = 0;
        for j in (i - before * s..=i + after * s).step_by(s) {
            window[len] = series[j];
            len += 1;
        }
        series[i] - median(&mut window[..len])
    };
    for i in (0..reach.min(n)).chain(n.saturating_sub(reach).max(reach.min(n))..n) {
        out[i] = edge(i);
    }
    if n > 2 * reach {
        // Five shifted views rather than `windows(5)`, so the loop body has no bounds
        // checks and vectorises.
        let m = n - 2 * reach;
        let view = |k: usize| &series[k * s..k * s + m];
        let (a, b, c, d, e) = (view(0), view(1), view(2), view(3), view(4));
        let inner = a.iter().zip(b).zip(c).zip(d).zip(e);
        for (slot, ((((&a, &b), &c), &d), &e)) in out[reach..n - reach].iter_mut().zip(inner) {
            *slot = c - median5(&[a, b, c, d, e]);
        }
    }
    out
}

/// Widest stride whose five samples (4s + 1 in all) fit inside a chop half-period of
/// `half_period` samples, capped so the median stays local against 1/f wander (s = 8
/// catches glitches up to 16 samples wide).
pub fn glitch_stride(half_period: f64) -> usize {
    const MAX_STRIDE: usize = 8;
    if !half_period.is_finite() || half_period < 5.0 {
        return 1;
    }
    (((half_period - 1.0) / (2 * HALF) as f64).floor() as usize).clamp(1, MAX_STRIDE)
}

/// A stretch of samples to mask, the glitch stride that suits its chop, and the chop period
/// in samples where the stretch is one dwell's chop window (so same-phase samples compare).
#[derive(Debug, Clone, PartialEq)]
pub struct MaskSpan {
    pub range: std::ops::Range<usize>,
    pub stride: usize,
    pub period: Option<f64>,
}

/// Samples beyond `limit` from the median of the same-phase samples one and two `period`s
/// (in samples) either side, less the signal's change over a sample either side; marks them
/// in `bad` (relative to the series). Needs five periods; shorter series are left alone,
/// and so is the first quarter period (see below).
fn flag_against_period(series: &[f32], period: f64, limit: f64, mut bad: impl FnMut(usize)) {
    let n = series.len();
    let (one, two) = (period.round() as usize, (2.0 * period).round() as usize);
    if one < 2 || n <= 2 * two {
        return;
    }
    let limit = limit as f32;
    let tolerance = |i: usize| if i == 0 || i + 1 >= n { f32::INFINITY } else { (series[i + 1] - series[i - 1]).abs() };
    // Inside: two periods either side. Near the ends: the five nearest same-phase samples.
    let m = n - 2 * two;
    let (a, b, c, d, e) = (
        &series[..m],
        &series[two - one..two - one + m],
        &series[two..two + m],
        &series[two + one..two + one + m],
        &series[2 * two..],
    );
    for (k, ((((&a, &b), &c), &d), &e)) in a.iter().zip(b).zip(c).zip(d).zip(e).enumerate() {
        let i = k + two;
        let r = c - median5(&[a, b, c, d, e]);
        if r.abs() > limit + tolerance(i) {
            bad(i);
        }
    }
    // Not the first quarter period: the window opens with the source dark after a move, so
    // its first OFF stretch has no lagged fall from an ON before it, unlike every later one.
    let ends = (one / 4..two).chain(n - two..n);
    for i in ends {
        let steps = [0.0, period, 2.0 * period, 3.0 * period, 4.0 * period];
        let first = if i < two { i as f64 } else { i as f64 - 4.0 * period };
        let mut window = [0f32; 5];
        for (w, step) in window.iter_mut().zip(steps) {
            *w = series[((first + step).round().max(0.0) as usize).min(n - 1)];
        }
        let r = series[i] - median(&mut window);
        if r.abs() > limit + tolerance(i) {
            bad(i);
        }
    }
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

/// A flagged glitch's neighbours stay masked while their residual exceeds this many σ.
const TAIL_SIGMA: f64 = 2.0;

/// Differences sampled for a block's σ: every 4th once a block holds this many samples.
const SUBSAMPLE_ABOVE: usize = 20_000;

/// Mask (true = bad) of samples beyond `threshold` σ, dilated by `dilate` samples either
/// side; NaN samples are always masked. Returns the mask and the σ used.
pub fn spike_mask(series: &[f32], threshold: f64, dilate: usize) -> (Vec<bool>, f64) {
    let whole = MaskSpan { range: 0..series.len(), stride: 1, period: None };
    let mut mask = vec![false; series.len()];
    let sigma = spike_mask_within(series, std::slice::from_ref(&whole), threshold, dilate, &mut mask);
    (mask, sigma)
}

/// [`spike_mask`] evaluated only inside `spans` (sorted, disjoint): the samples a lock-in
/// will use, each at its glitch stride (and side by side); σ still comes from the whole
/// series. Writes `mask` (same length as `series`) and returns σ.
pub fn spike_mask_within(series: &[f32], spans: &[MaskSpan], threshold: f64, dilate: usize, mask: &mut [bool]) -> f64 {
    let n = series.len();
    let sigma = sigma_of_differences(series, if n > SUBSAMPLE_ABOVE { 4 } else { 1 });
    mask.fill(false);
    for MaskSpan { range: span, stride, period } in spans {
        // The running medians look past the span's ends (the source is dark either side of
        // a chop window, as in its first and last OFF stretches), so a glitch in a window's
        // first or last samples has neighbours to be judged against.
        let reach = 2 * HALF * stride + dilate;
        let context = span.start.saturating_sub(reach)..(span.end + reach).min(n);
        let mut mark = |i: usize| {
            for m in &mut mask[i.saturating_sub(dilate).max(context.start)..(i + dilate + 1).min(context.end)] {
                *m = true;
            }
        };
        let strides: &[usize] = if *stride > 1 { &[1, *stride] } else { &[1] };
        for &s in strides {
            let r = residual_strided(&series[context.clone()], s);
            let beyond = |v: f32, k: f64| !v.is_finite() || (sigma > 0.0 && f64::from(v).abs() > k * sigma);
            // Hysteresis: a glitch's decaying tail (and its rise) stays masked while it is
            // still above TAIL_SIGMA, not only while above the threshold.
            let mut held: Vec<bool> = r.iter().map(|&v| beyond(v, threshold)).collect();
            for k in 1..r.len() {
                held[k] |= held[k - 1] && beyond(r[k], TAIL_SIGMA);
            }
            for k in (0..r.len().saturating_sub(1)).rev() {
                held[k] |= held[k + 1] && beyond(r[k], TAIL_SIGMA);
            }
            for (k, _) in held.iter().enumerate().filter(|(_, &h)| h) {
                mark(context.start + k);
            }
        }
        // Same-phase samples exist only inside the chop window itself.
        if let Some(period) = period.filter(|_| sigma > 0.0) {
            flag_against_period(&series[span.clone()], period, threshold * sigma, |k| mark(span.start + k));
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

    /// A lagged 50 % square wave of `half` samples per half-period, plus a deterministic
    /// pseudo-noise of unit σ-ish amplitude.
    fn chopped(n: usize, half: usize, step: f32, lag: f32) -> Vec<f32> {
        let mut x = 0x2545_f491_4f6c_dd1d_u64;
        let mut level = 0f32;
        (0..n)
            .map(|i| {
                let target = if (i / half) % 2 == 1 { step } else { 0.0 };
                level += (target - level) * (1.0 - (-1.0 / lag).exp());
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                level + ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0
            })
            .collect()
    }

    #[test]
    fn glitches_up_to_twice_the_stride_are_masked_and_chop_steps_are_not() {
        // 36 samples per half-period (366 Hz, 5 Hz chop), a 20σ-ish step with a 4-sample lag.
        let half = 36;
        let stride = glitch_stride(half as f64);
        assert_eq!(stride, 8);
        let clean = chopped(2000, half, 40.0, 4.0);
        let span = MaskSpan { range: 0..clean.len(), stride, period: Some(2.0 * half as f64) };
        let mut mask = vec![false; clean.len()];
        spike_mask_within(&clean, std::slice::from_ref(&span), 6.0, 0, &mut mask);
        let flagged: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
        assert!(flagged.is_empty(), "the chop's own steps are not glitches: {flagged:?}");
        for width in [1usize, 2, 3, 5, 10] {
            // Mid-plateau, just after a rising edge, straddling a falling one, just before a
            // rising one, just after a falling one (where only the same-phase test sees a
            // glitch no taller than the step), in the second and last periods.
            for start in [100usize, 143, 212, 177, 1013, 80, 1975] {
                let mut glitched = clean.clone();
                for k in 0..width + 6 {
                    // Flat top of `width` samples, then a decaying tail.
                    let tail = if k < width { 1.0 } else { (-((k - width + 1) as f32) / 2.0).exp() };
                    glitched[start + k] += 30.0 * tail;
                }
                // Dilated by one sample: the same-phase test leaves a glitch's two ends to it.
                spike_mask_within(&glitched, std::slice::from_ref(&span), 6.0, 1, &mut mask);
                assert!(
                    (start..start + width).all(|i| mask[i]),
                    "width {width} at {start}: {:?}",
                    &mask[start..start + width]
                );
                // Side by side alone follows anything wider than two samples.
                let narrow = MaskSpan { range: span.range.clone(), stride: 1, period: None };
                spike_mask_within(&glitched, std::slice::from_ref(&narrow), 6.0, 0, &mut mask);
                if width >= 3 {
                    assert!(!(start..start + width).all(|i| mask[i]), "width {width}: the stride is what finds it");
                }
            }
        }
    }

    #[test]
    fn a_glitch_in_a_windows_first_samples_is_judged_against_what_lies_before_it() {
        let half = 36;
        let mut series = chopped(2000, half, 40.0, 4.0);
        // The window opens with its OFF stretch at sample 144; the glitch is its first three.
        for sample in &mut series[144..147] {
            *sample += 30.0;
        }
        let span = MaskSpan { range: 144..1872, stride: glitch_stride(half as f64), period: Some(72.0) };
        let mut mask = vec![false; series.len()];
        spike_mask_within(&series, std::slice::from_ref(&span), 6.0, 1, &mut mask);
        assert!(mask[144..147].iter().all(|&m| m), "{:?}", &mask[140..150]);
    }

    #[test]
    fn the_stride_fits_the_chop_half_period() {
        assert_eq!(glitch_stride(f64::NAN), 1);
        assert_eq!(glitch_stride(4.0), 1);
        assert_eq!(glitch_stride(9.0), 2);
        assert_eq!(glitch_stride(20.0), 4);
        assert_eq!(glitch_stride(1000.0), 8);
        for half in [5.0, 9.0, 17.0, 33.0, 36.6] {
            assert!((4 * glitch_stride(half) + 1) as f64 <= half, "{half}");
        }
    }
}
