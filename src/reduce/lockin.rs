//! The complex lock-in: per dwell and channel, a least-squares fit of a polynomial
//! baseline plus sin/cos at the chop frequency and its harmonics to the unmasked samples
//! inside the dwell's chop window (a whole number of periods), using the sample times
//! themselves, so dropped frames are gaps, not shifts.
//!
//! Phase reference: the middle of the first ON pulse. A square wave switching between 0
//! and A with duty d (ON for the first d of each period from t_on) has a fundamental of
//! amplitude (2/π)·sin(πd)·A in phase with cos(ω(t − t_on) − πd) — at 50 % duty that is
//! sin(ω(t − t_on)). The fitted coefficients are multiplied by π / (2 sin(πd)) (π/2 at
//! 50 %), so I (in phase) and Q (quadrature) are in units of the on–off step: a lag-free
//! detector gives I = A, Q = 0, and a lag δ gives the phase atan2(Q, I) = −ωδ. The third
//! harmonic is reported on the same footing (I₃ > 0 for a lag-free detector).
//!
//! Why harmonics: a chopped source is a square wave, whose power beyond the fundamental
//! (0.22 A rms) would otherwise sit in the residuals and inflate σ several-fold at bright
//! dwells; with gaps in the sampling it would also leak into I and Q. Every harmonic the
//! square wave carries below Nyquist (up to the 9th; at 50 % duty the odd ones) is fitted
//! as a nuisance, so σ is the noise alone.
//!
//! Speed: the samples' times are shared by every channel of a dwell, so the design matrix
//! and its normal matrix are built once per dwell; the channels' projections onto it are one
//! matrix product, and a channel with masked samples only downdates the normal matrix.

use nalgebra::DMatrix;
use ndarray::{Array2, ArrayView2};

/// One dwell's result for one channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockIn {
    pub i: f64,
    pub q: f64,
    /// In-phase and quadrature at the third harmonic (same scaling), when fitted.
    pub third: Option<(f64, f64)>,
    /// σ of I (and of Q) from the fit residuals, same units.
    pub sigma: f64,
    pub n_used: usize,
    pub n_masked: usize,
}

impl LockIn {
    pub fn amplitude(&self) -> f64 {
        self.i.hypot(self.q)
    }

    pub fn phase(&self) -> f64 {
        self.q.atan2(self.i)
    }
}

/// Fundamental-to-step factor of a square wave with the given duty cycle.
pub fn square_wave_factor(duty: f64) -> f64 {
    std::f64::consts::PI / (2.0 * (std::f64::consts::PI * duty).sin())
}

/// Highest harmonic fitted by default.
const MAX_HARMONIC: usize = 9;

/// Harmonics of the chop that lie safely below the Nyquist frequency of the sampling
/// (at most the 9th, beyond which a square wave holds < 1 % of its power).
pub fn harmonics_below_nyquist(omega: f64, sample_rate: f64) -> usize {
    let nyquist = std::f64::consts::PI * sample_rate;
    ((0.95 * nyquist / omega).floor() as usize).clamp(1, MAX_HARMONIC)
}

/// What to fit: the chop's angular frequency and first ON edge (the phase reference),
/// the baseline polynomial order, the duty cycle, and the highest harmonic fitted (the
/// third's phase, against the fundamental's, separates a detector lag from a clock
/// offset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSpec {
    pub omega: f64,
    pub t_on: f64,
    pub order: usize,
    pub duty: f64,
    pub harmonics: usize,
}

impl FitSpec {
    /// The harmonics fitted: those up to `harmonics` that the chop's square wave carries.
    /// A duty-d square wave has no power at harmonic k where sin(πkd) = 0 — at 50 % duty,
    /// none at the even ones — and the filters between emitter and samples (emitter and
    /// detector time constants, sample integration) are linear, so they add none; fitting
    /// those would only cost time and degrees of freedom. The fundamental is always fitted.
    fn fitted_harmonics(&self) -> Vec<usize> {
        (1..=self.harmonics.max(1))
            .filter(|&k| k == 1 || (std::f64::consts::PI * k as f64 * self.duty).sin().abs() > 0.1)
            .collect()
    }

    fn parameters(&self) -> usize {
        2 * self.fitted_harmonics().len() + self.order + 1
    }
}

/// Design matrix `[n, p]`: sin/cos of each fitted harmonic (by angle addition from the
/// fundamental), then the baseline powers of time scaled to [−1, 1].
fn design(times: &[f64], spec: &FitSpec) -> Array2<f64> {
    let fitted = spec.fitted_harmonics();
    let p = spec.parameters();
    let n = times.len();
    let mid = (times[0] + times[n - 1]) / 2.0;
    let half = ((times[n - 1] - times[0]) / 2.0).max(1e-9);
    let mut x = Array2::<f64>::zeros((n, p));
    let pulse_centre = std::f64::consts::PI * (0.5 - spec.duty);
    for (mut row, &t) in x.rows_mut().into_iter().zip(times) {
        let (s1, c1) = (spec.omega * (t - spec.t_on) + pulse_centre).sin_cos();
        let (mut s, mut c) = (s1, c1);
        let mut column = 0;
        for k in 1..=fitted.last().copied().unwrap_or(1) {
            if fitted.contains(&k) {
                row[column] = s;
                row[column + 1] = c;
                column += 2;
            }
            (s, c) = (s * c1 + c * s1, c * c1 - s * s1);
        }
        let u = (t - mid) / half;
        let mut power = 1.0;
        for slot in row.iter_mut().skip(column) {
            *slot = power;
            power *= u;
        }
    }
    x
}

fn to_nalgebra(a: &Array2<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]])
}

fn usable(value: f32, masked: bool) -> bool {
    // `&`, not `&&`: both sides are cheap, and without the branch the loops vectorise.
    value.is_finite() & !masked
}

/// Writes each usable sample of `row` minus their mean into `out` (0 for the others) and
/// returns how many were usable and the sum of squares. Sums run in four independent
/// lanes (sample i in lane i mod 4) without branches: one running sum would chain every
/// sample to the last. The lanes are walked a chunk at a time so they stay in registers
/// and the loop vectorises; indexing them by i mod 4 kept them in memory.
fn centre_usable(row: &[f32], masked: &[bool], out: &mut [f64]) -> (usize, f64) {
    const LANES: usize = 4;
    let value = |v: f32, m: bool| if usable(v, m) { f64::from(v) } else { 0.0 };
    let (mut sums, mut counts) = ([0f64; LANES], [0usize; LANES]);
    let (rows, masks) = (row.chunks_exact(LANES), masked.chunks_exact(LANES));
    let (row_tail, mask_tail) = (rows.remainder(), masks.remainder());
    for (r, m) in rows.zip(masks) {
        for k in 0..LANES {
            sums[k] += value(r[k], m[k]);
            counts[k] += usize::from(usable(r[k], m[k]));
        }
    }
    for (k, (&v, &m)) in row_tail.iter().zip(mask_tail).enumerate() {
        sums[k] += value(v, m);
        counts[k] += usize::from(usable(v, m));
    }
    let used: usize = counts.iter().sum();
    let mean = if used > 0 { sums.iter().sum::<f64>() / used as f64 } else { 0.0 };
    let centre = |v: f32, m: bool| if usable(v, m) { f64::from(v) - mean } else { 0.0 };
    let mut squares = [0f64; LANES];
    let split = row.len() - row_tail.len();
    let (body, tail) = out[..row.len()].split_at_mut(split);
    for ((o, r), m) in body.chunks_exact_mut(LANES).zip(row.chunks_exact(LANES)).zip(masked.chunks_exact(LANES)) {
        for k in 0..LANES {
            let y = centre(r[k], m[k]);
            o[k] = y;
            squares[k] += y * y;
        }
    }
    for (k, ((o, &v), &m)) in tail.iter_mut().zip(row_tail).zip(mask_tail).enumerate() {
        let y = centre(v, m);
        *o = y;
        squares[k] += y * y;
    }
    (used, squares.iter().sum())
}

/// Fits every channel of a block over one window: `times` `[n]` and `data` `[channels,
/// n]`; `mask` (true = unusable) alongside, if any. One result per channel, None where
/// too few samples remain.
pub fn demodulate_block(
    times: &[f64],
    data: ArrayView2<f32>,
    mask: Option<ArrayView2<bool>>,
    spec: &FitSpec,
) -> Vec<Option<LockIn>> {
    let n = times.len();
    let p = spec.parameters();
    let channels = data.nrows();
    if n <= p + 2 {
        return vec![None; channels];
    }
    let x = design(times, spec);
    let third_column = spec.fitted_harmonics().iter().position(|&k| k == 3).map(|j| 2 * j);
    // sin/cos(3θ) of the fundamental's angle θ (which is π/2 past the pulse centre) are
    // −cos/+sin of three times the angle from the pulse centre; the square wave's third
    // has the sign of sin(3πd). Together: I₃ > 0 for a lag-free detector at any duty.
    let third_sign = -(3.0 * std::f64::consts::PI * spec.duty).sin().signum();
    let normal = to_nalgebra(&x.t().dot(&x));
    let Some(full_inverse) = normal.clone().cholesky().map(|c| c.inverse()) else {
        return vec![None; channels];
    };
    // Centred samples (masked ones zeroed, so they drop out of the projection); centring
    // on the window mean keeps Σy² − bᵀc free of cancellation for large DC levels.
    let mut centred = Array2::<f64>::zeros((channels, n));
    let mut sum_squares = vec![0.0; channels];
    let mut masked_lists: Vec<Vec<usize>> = vec![Vec::new(); channels];
    let none_masked = vec![false; n];
    for c in 0..channels {
        let row = data.row(c);
        let row = row.as_slice().map_or_else(|| row.to_vec().into(), std::borrow::Cow::Borrowed);
        let masks = mask.as_ref().map(|m| m.row(c));
        let masked: std::borrow::Cow<[bool]> = match &masks {
            Some(m) => m.as_slice().map_or_else(|| m.to_vec().into(), std::borrow::Cow::Borrowed),
            None => std::borrow::Cow::Borrowed(&none_masked),
        };
        let mut out = centred.row_mut(c);
        let out = out.as_slice_mut().expect("a fresh standard-layout array");
        let (used, squares) = centre_usable(&row, &masked, out);
        if used < n {
            masked_lists[c] = (0..n).filter(|&i| !usable(row[i], masked[i])).collect();
        }
        sum_squares[c] = squares;
    }
    let projections = centred.dot(&x);
    let factor = square_wave_factor(spec.duty);
    let mut coefficients = vec![0.0; p];
    (0..channels)
        .map(|c| {
            let masked = &masked_lists[c];
            let used = n - masked.len();
            if used <= p + 2 {
                return None;
            }
            // The shared inverse serves every channel without masked samples (no copy).
            let downdated;
            let inverse = if masked.is_empty() {
                &full_inverse
            } else {
                let mut normal = normal.clone();
                for &i in masked {
                    let row = x.row(i);
                    for a in 0..p {
                        for b in 0..p {
                            normal[(a, b)] -= row[a] * row[b];
                        }
                    }
                }
                downdated = normal.cholesky()?.inverse();
                &downdated
            };
            let b = projections.row(c);
            coefficients.iter_mut().enumerate().for_each(|(a, slot)| {
                *slot = (0..p).map(|j| inverse[(a, j)] * b[j]).sum();
            });
            let fitted: f64 = b.iter().zip(&coefficients).map(|(b, c)| b * c).sum();
            let rss = (sum_squares[c] - fitted).max(0.0);
            let variance = rss / (used - p) as f64;
            let sigma = (variance * (inverse[(0, 0)] + inverse[(1, 1)]) / 2.0).sqrt() * factor;
            let third = third_column
                .map(|j| (third_sign * coefficients[j] * factor, third_sign * coefficients[j + 1] * factor));
            Some(LockIn {
                i: coefficients[0] * factor,
                q: coefficients[1] * factor,
                third,
                sigma,
                n_used: used,
                n_masked: masked.len(),
            })
        })
        .collect()
}

/// Fits one channel's samples `(t, y)` (already restricted to the window and unmasked);
/// `n_masked` is recorded with the result.
pub fn demodulate(t: &[f64], y: &[f32], spec: &FitSpec, n_masked: usize) -> Option<LockIn> {
    let data = ArrayView2::from_shape((1, y.len()), y).ok()?;
    demodulate_block(t, data, None, spec)[0].map(|l| LockIn { n_masked, ..l })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_harmonics_a_square_wave_carries_are_fitted() {
        let spec = |duty| FitSpec { omega: 1.0, t_on: 0.0, order: 1, duty, harmonics: 9 };
        assert_eq!(spec(0.5).fitted_harmonics(), [1, 3, 5, 7, 9]);
        // sin(πk/4) vanishes at k = 4 and 8 only.
        assert_eq!(spec(0.25).fitted_harmonics(), [1, 2, 3, 5, 6, 7, 9]);
        assert_eq!(spec(0.5).parameters(), 12);
    }

    #[test]
    fn a_delayed_square_wave_of_any_duty_gives_step_amplitude_and_phases_minus_k_omega_delta() {
        // Sampled at 1 kHz, far above the fitted harmonics, over ten whole 5 Hz periods.
        let (omega, delay, step) = (2.0 * std::f64::consts::PI * 5.0, 0.004, 2.5);
        for duty in [0.5, 0.3, 0.7] {
            let times: Vec<f64> = (0..2000).map(|i| 0.0005 + i as f64 * 0.001).collect();
            let values: Vec<f32> = times
                .iter()
                .map(|&t| {
                    let phase = ((t - delay) * 5.0).rem_euclid(1.0);
                    (1.0 + if phase < duty { step } else { 0.0 }) as f32
                })
                .collect();
            let spec = FitSpec { omega, t_on: 0.0, order: 1, duty, harmonics: 9 };
            let fit = demodulate(&times, &values, &spec, 0).unwrap();
            // The fundamental of a shifted square wave is the shifted fundamental.
            assert!((fit.amplitude() / step - 1.0).abs() < 2e-3, "duty {duty}: |Z| {}", fit.amplitude());
            assert!((fit.phase() + omega * delay).abs() < 2e-3, "duty {duty}: phase {}", fit.phase());
            let (i3, q3) = fit.third.unwrap();
            assert!(i3 > 0.0, "duty {duty}: I₃ {i3}");
            assert!((q3.atan2(i3) + 3.0 * omega * delay).abs() < 5e-3, "duty {duty}: third phase {}", q3.atan2(i3));
        }
    }
}
