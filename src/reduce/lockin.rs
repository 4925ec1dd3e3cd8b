//! The complex lock-in: per dwell and channel, a least-squares fit of a polynomial
//! baseline plus sin/cos at the chop frequency and its harmonics to the unmasked samples
//! inside the dwell's chop window (a whole number of periods), using the sample times
//! themselves, so dropped frames are gaps, not shifts.
//!
//! Phase reference: the first ON edge. A square wave switching between 0 and A with 50 %
//! duty has a fundamental of amplitude (2/π)·A in phase with sin(ω(t − t_on)); the fitted
//! sin/cos coefficients are multiplied by π/2, so I (in phase) and Q (quadrature) are in
//! units of the on–off step: a lag-free detector gives I = A, Q = 0. (For other duties the
//! factor is π / (2 sin(π·duty)).)
//!
//! Why harmonics: a chopped source is a square wave, whose power beyond the fundamental
//! (0.22 A rms) would otherwise sit in the residuals and inflate σ several-fold at bright
//! dwells; with gaps in the sampling it would also leak into I and Q. Every harmonic below
//! Nyquist (up to the 9th) is fitted as a nuisance, so σ is the noise alone.
//!
//! Speed: the samples' times are shared by every channel of a dwell, so the design matrix
//! and its normal matrix are built once per dwell; the channels' projections onto it are one
//! matrix product, and a channel with masked samples only downdates the normal matrix.

use nalgebra::{DMatrix, DVector};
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
    fn parameters(&self) -> usize {
        2 * self.harmonics.max(1) + self.order + 1
    }
}

/// Design matrix `[n, p]`: sin/cos of each harmonic (by angle addition from the
/// fundamental), then the baseline powers of time scaled to [−1, 1].
fn design(times: &[f64], spec: &FitSpec) -> Array2<f64> {
    let harmonics = spec.harmonics.max(1);
    let p = spec.parameters();
    let n = times.len();
    let mid = (times[0] + times[n - 1]) / 2.0;
    let half = ((times[n - 1] - times[0]) / 2.0).max(1e-9);
    let mut x = Array2::<f64>::zeros((n, p));
    for (mut row, &t) in x.rows_mut().into_iter().zip(times) {
        let (s1, c1) = (spec.omega * (t - spec.t_on)).sin_cos();
        let (mut s, mut c) = (s1, c1);
        for k in 0..harmonics {
            row[2 * k] = s;
            row[2 * k + 1] = c;
            (s, c) = (s * c1 + c * s1, c * c1 - s * s1);
        }
        let u = (t - mid) / half;
        let mut power = 1.0;
        for slot in row.iter_mut().skip(2 * harmonics) {
            *slot = power;
            power *= u;
        }
    }
    x
}

fn to_nalgebra(a: &Array2<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]])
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
    let normal = to_nalgebra(&x.t().dot(&x));
    let Some(full_inverse) = normal.clone().cholesky().map(|c| c.inverse()) else {
        return vec![None; channels];
    };
    // Centred samples (masked ones zeroed, so they drop out of the projection); centring
    // on the window mean keeps Σy² − bᵀc free of cancellation for large DC levels.
    let mut centred = Array2::<f64>::zeros((channels, n));
    let mut sum_squares = vec![0.0; channels];
    let mut masked_lists: Vec<Vec<usize>> = vec![Vec::new(); channels];
    for c in 0..channels {
        let row = data.row(c);
        let masked = mask.as_ref().map(|m| m.row(c));
        let unusable = |i: usize, v: f32| !v.is_finite() || masked.as_ref().is_some_and(|m| m[i]);
        let (mut sum, mut count) = (0.0, 0usize);
        for (i, &v) in row.iter().enumerate() {
            if unusable(i, v) {
                masked_lists[c].push(i);
            } else {
                sum += f64::from(v);
                count += 1;
            }
        }
        let mean = if count > 0 { sum / count as f64 } else { 0.0 };
        let mut out = centred.row_mut(c);
        let mut squares = 0.0;
        if masked_lists[c].is_empty() {
            for (slot, &v) in out.iter_mut().zip(row.iter()) {
                let y = f64::from(v) - mean;
                *slot = y;
                squares += y * y;
            }
        } else {
            for (i, (slot, &v)) in out.iter_mut().zip(row.iter()).enumerate() {
                if !unusable(i, v) {
                    let y = f64::from(v) - mean;
                    *slot = y;
                    squares += y * y;
                }
            }
        }
        sum_squares[c] = squares;
    }
    let projections = centred.dot(&x);
    let factor = square_wave_factor(spec.duty);
    (0..channels)
        .map(|c| {
            let masked = &masked_lists[c];
            let used = n - masked.len();
            if used <= p + 2 {
                return None;
            }
            let inverse = if masked.is_empty() {
                full_inverse.clone()
            } else {
                let mut downdated = normal.clone();
                for &i in masked {
                    let row = x.row(i);
                    for a in 0..p {
                        for b in 0..p {
                            downdated[(a, b)] -= row[a] * row[b];
                        }
                    }
                }
                downdated.cholesky()?.inverse()
            };
            let b = DVector::from_iterator(p, projections.row(c).iter().copied());
            let coefficients = &inverse * &b;
            let rss = (sum_squares[c] - b.dot(&coefficients)).max(0.0);
            let variance = rss / (used - p) as f64;
            let sigma = (variance * (inverse[(0, 0)] + inverse[(1, 1)]) / 2.0).sqrt() * factor;
            let third = (spec.harmonics >= 3).then(|| (coefficients[4] * factor, coefficients[5] * factor));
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
