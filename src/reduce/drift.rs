//! Gain drift from the tie-point revisits, as a model with its uncertainty.
//!
//! Each tie visit gives a common gain (the weighted mean over bright channels of value /
//! the channel's mean tie value) with its σ from the lock-ins. A polynomial in time is fitted
//! to those gains by weighted least squares; its order is chosen by a likelihood-ratio test
//! (each added order must lower χ² by more than [`SIGNIFICANCE`], with the errors scaled up
//! when the residual scatter exceeds them). A constant is "no drift": nothing is applied, so a
//! faint tie point cannot make the maps worse than not correcting. Where a drift is applied,
//! its covariance goes into every value's σ (relative to the run's mean gain, so a common
//! scale, which no tie point can tell from the source's brightness, is not counted).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::reduce::DwellWindow;

/// Δχ² (1 dof) an added order must buy: a 3σ improvement (p ≈ 0.003).
pub const SIGNIFICANCE: f64 = 9.0;
/// Highest polynomial order tried.
const MAX_ORDER: usize = 3;
/// A channel pins the tie gains when its mean tie value exceeds this many per-visit σ.
const CHANNEL_SNR_MIN: f64 = 3.0;
/// The drift a tie point must be able to see (fraction over the run).
pub const DRIFT_TO_CONSTRAIN: f64 = 0.01;

/// The common gain at each tie visit: time (s), gain (mean 1) and its σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TieGain {
    pub t: f64,
    pub gain: f64,
    pub sigma: f64,
}

/// Per-visit common gains from `values[c][k]` (value, σ) per channel c and visit k at times
/// `times[k]`; None when no channel sees the tie point clearly or a visit has no channel.
pub fn tie_gains(values: &[Vec<Option<(f64, f64)>>], times: &[f64]) -> Option<Vec<TieGain>> {
    let visits = times.len();
    // Σ w·(value/mean) and Σ w per visit, w = (mean/σ)², the inverse variance of value/mean.
    let mut sums = vec![(0.0, 0.0); visits];
    for channel in values {
        let usable: Vec<(f64, f64)> = channel.iter().flatten().copied().filter(|v| v.1 > 0.0).collect();
        if usable.len() < 2 {
            continue;
        }
        let weight_sum: f64 = usable.iter().map(|v| 1.0 / (v.1 * v.1)).sum();
        let mean = usable.iter().map(|v| v.0 / (v.1 * v.1)).sum::<f64>() / weight_sum;
        let typical_sigma = (usable.iter().map(|v| v.1 * v.1).sum::<f64>() / usable.len() as f64).sqrt();
        if !mean.is_finite() || mean.abs() <= CHANNEL_SNR_MIN * typical_sigma {
            continue;
        }
        for (k, v) in channel.iter().enumerate() {
            if let Some((value, sigma)) = v.filter(|v| v.1 > 0.0) {
                let w = (mean / sigma).powi(2);
                sums[k].0 += w * value / mean;
                sums[k].1 += w;
            }
        }
    }
    if sums.iter().any(|s| s.1 <= 0.0) {
        return None;
    }
    let raw: Vec<(f64, f64)> = sums.iter().map(|s| (s.0 / s.1, 1.0 / s.1.sqrt())).collect();
    let weights: f64 = raw.iter().map(|g| g.1.powi(-2)).sum();
    let mean = raw.iter().map(|g| g.0 * g.1.powi(-2)).sum::<f64>() / weights;
    Some(raw.iter().zip(times).map(|(&(g, s), &t)| TieGain { t, gain: g / mean, sigma: s / mean.abs() }).collect())
}

/// One weighted polynomial fit of the gains: coefficients in u = (t − centre)/half_span,
/// their covariance (scaled up by χ²/ν when that exceeds 1) and χ².
#[derive(Debug, Clone)]
struct PolyFit {
    coefficients: DVector<f64>,
    covariance: DMatrix<f64>,
    chi2: f64,
}

fn basis(u: f64, order: usize) -> DVector<f64> {
    DVector::from_iterator(order + 1, (0..=order).map(|j| u.powi(j as i32)))
}

fn fit_poly(gains: &[TieGain], order: usize, scale: (f64, f64)) -> Option<PolyFit> {
    let n = gains.len();
    let mut a = DMatrix::<f64>::zeros(n, order + 1);
    let mut b = DVector::<f64>::zeros(n);
    for (k, g) in gains.iter().enumerate() {
        let row = basis((g.t - scale.0) / scale.1, order) / g.sigma;
        a.set_row(k, &row.transpose());
        b[k] = g.gain / g.sigma;
    }
    let normal = a.transpose() * &a;
    let inverse = normal.clone().try_inverse()?;
    let coefficients = &inverse * (a.transpose() * &b);
    let chi2 = (&a * &coefficients - &b).norm_squared();
    let dof = n.saturating_sub(order + 1);
    let inflation = if dof > 0 { (chi2 / dof as f64).max(1.0) } else { 1.0 };
    Some(PolyFit { coefficients, covariance: inverse * inflation, chi2 })
}

/// The chosen drift model and the evidence for it.
#[derive(Debug, Clone)]
pub struct DriftModel {
    /// Polynomial order chosen; 0 means consistent with a constant (nothing applied).
    pub order: usize,
    pub gains: Vec<TieGain>,
    fit: PolyFit,
    scale: (f64, f64),
    /// The run's mean of the fitted gain (over the dwell times given), the correction's unit.
    mean_gain: f64,
    /// Mean basis over those times, so the variance is of g/ḡ − 1, not of the common scale.
    mean_basis: DVector<f64>,
    pub report: DriftReport,
}

/// What was tested and applied, as recorded in `provenance.json` and the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriftReport {
    /// Tie visits with a common gain.
    pub tie_visits: usize,
    /// Polynomial order chosen (0: consistent with a constant).
    pub order: usize,
    /// Whether a correction was applied to the maps.
    pub applied: bool,
    /// χ² and degrees of freedom of the constant model (the no-drift hypothesis).
    pub chi2_constant: Option<f64>,
    pub ndof_constant: usize,
    /// Δχ² (errors scaled by the residual scatter) of each order tried over the one below.
    pub delta_chi2: Vec<f64>,
    /// Largest |g/ḡ − 1| of the applied model over the run, and its σ there.
    pub amplitude: f64,
    pub amplitude_sigma: f64,
    /// σ of a linear drift end to end over the run from these tie gains: above 1 % the
    /// tie point is too faint to constrain a 1 % drift.
    /// None where no channel sees the tie point at all.
    pub linear_sigma: Option<f64>,
    /// Rms scatter of the per-visit gains about 1 (what older records called the gain scatter).
    pub scatter: Option<f64>,
    /// One sentence: what was applied and why.
    pub verdict: String,
}

impl DriftModel {
    /// Fits and tests the drift from the tie gains; `dwell_times` are every dwell's times,
    /// over which the correction is normalised (the maps keep the run's mean gain).
    pub fn fit(gains: Vec<TieGain>, dwell_times: &[f64]) -> Option<DriftModel> {
        if gains.len() < 2 || dwell_times.is_empty() {
            return None;
        }
        let (lo, hi) = dwell_times
            .iter()
            .chain(gains.iter().map(|g| &g.t))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| (a.min(t), b.max(t)));
        let scale = (0.5 * (lo + hi), (0.5 * (hi - lo)).max(1e-9));
        let constant = fit_poly(&gains, 0, scale)?;
        let mut chosen = (0, constant.clone());
        let mut delta_chi2 = Vec::new();
        // Orders need a residual degree of freedom each to be tested.
        for order in 1..=MAX_ORDER.min(gains.len().saturating_sub(2)) {
            let Some(next) = fit_poly(&gains, order, scale) else { break };
            let dof = gains.len() - order - 1;
            let scatter = (next.chi2 / dof as f64).max(1.0);
            let gain = (chosen.1.chi2 - next.chi2) / scatter;
            delta_chi2.push(gain);
            if gain > SIGNIFICANCE {
                chosen = (order, next);
            } else {
                break;
            }
        }
        // g(u) = c0 + c1 u over u ∈ [−1, 1]: end to end 2·c1.
        let linear_sigma = fit_poly(&gains, 1, scale).map_or(f64::INFINITY, |l| 2.0 * l.covariance[(1, 1)].sqrt());
        let (order, fit) = chosen;
        let mean_basis = dwell_times
            .iter()
            .map(|&t| basis((t - scale.0) / scale.1, order))
            .fold(DVector::zeros(order + 1), |a, b| a + b)
            / dwell_times.len() as f64;
        let mean_gain = fit.coefficients.dot(&mean_basis);
        let scatter = (gains.iter().map(|g| (g.gain - 1.0).powi(2)).sum::<f64>() / gains.len() as f64).sqrt();
        let mut model = DriftModel {
            order,
            gains,
            fit,
            scale,
            mean_gain,
            mean_basis,
            report: DriftReport {
                tie_visits: 0,
                order,
                applied: order > 0,
                chi2_constant: Some(constant.chi2),
                ndof_constant: 0,
                delta_chi2,
                amplitude: 0.0,
                amplitude_sigma: 0.0,
                linear_sigma: linear_sigma.is_finite().then_some(linear_sigma),
                scatter: Some(scatter),
                verdict: String::new(),
            },
        };
        let (amplitude, amplitude_sigma) = dwell_times
            .iter()
            .map(|&t| {
                let (g, var) = model.relative_at(t);
                ((g - 1.0).abs(), var.sqrt())
            })
            .fold((0.0, 0.0), |best, p| if p.0 > best.0 { p } else { best });
        model.report.tie_visits = model.gains.len();
        model.report.ndof_constant = model.gains.len() - 1;
        model.report.amplitude = amplitude;
        model.report.amplitude_sigma = amplitude_sigma;
        model.report.verdict = model.verdict();
        Some(model)
    }

    /// g(t)/ḡ and the variance of g(t)/ḡ − 1 (first order in the coefficients' errors).
    pub fn relative_at(&self, t: f64) -> (f64, f64) {
        if self.order == 0 {
            return (1.0, 0.0);
        }
        let u = ((t - self.scale.0) / self.scale.1).clamp(-1.0, 1.0);
        let b = basis(u, self.order);
        let g = self.fit.coefficients.dot(&b);
        // d(g/ḡ) = (b ḡ − g b̄)/ḡ² · dc
        let jacobian = (&b * self.mean_gain - &self.mean_basis * g) / (self.mean_gain * self.mean_gain);
        let variance = (jacobian.transpose() * &self.fit.covariance * &jacobian)[(0, 0)];
        (g / self.mean_gain, variance.max(0.0))
    }

    /// A value and σ at time t with the drift taken out and its uncertainty added.
    pub fn correct(&self, t: f64, (value, sigma): (f64, f64)) -> (f64, f64) {
        if self.order == 0 {
            return (value, sigma);
        }
        let (g, variance) = self.relative_at(t);
        let corrected = value / g;
        (corrected, ((sigma / g).powi(2) + corrected * corrected * variance / (g * g)).sqrt())
    }

    fn verdict(&self) -> String {
        let r = &self.report;
        let test = format!(
            "constant χ² {:.1} for {} dof{}",
            r.chi2_constant.unwrap_or(f64::NAN),
            r.ndof_constant,
            r.delta_chi2.first().map_or_else(String::new, |d| format!(", a linear term Δχ² {d:.1}"))
        );
        let applied = if r.applied {
            format!(
                "order-{} gain drift applied: up to {:.2} ± {:.2} % over the run ({test}, above the 3σ threshold {SIGNIFICANCE})",
                r.order,
                100.0 * r.amplitude,
                100.0 * r.amplitude_sigma
            )
        } else {
            format!("no drift applied: the {} tie visits are consistent with a constant gain ({test})", r.tie_visits)
        };
        if self.report.too_faint() {
            format!(
                "{applied}; the tie point is too faint to constrain a {:.0} % drift (a linear drift over the run is known to ±{:.1} %)",
                100.0 * DRIFT_TO_CONSTRAIN,
                100.0 * r.linear_sigma.unwrap_or(f64::INFINITY)
            )
        } else {
            applied
        }
    }
}

impl DriftReport {
    /// The record when no model could be fitted to `visits` tie visits.
    pub fn unfitted(visits: usize) -> DriftReport {
        let verdict = if visits < 2 {
            format!("no drift applied: {visits} tie visit, at least 2 are needed")
        } else {
            format!(
                "no drift applied: no channel sees the tie point above {CHANNEL_SNR_MIN}σ per visit in all {visits} visits; \
                 the tie point is too faint to constrain a {:.0} % drift",
                100.0 * DRIFT_TO_CONSTRAIN
            )
        };
        DriftReport {
            tie_visits: visits,
            order: 0,
            applied: false,
            chi2_constant: None,
            ndof_constant: 0,
            delta_chi2: Vec::new(),
            amplitude: 0.0,
            amplitude_sigma: 0.0,
            linear_sigma: None,
            scatter: None,
            verdict,
        }
    }

    /// Whether the tie point is too faint to see a 1 % drift.
    pub fn too_faint(&self) -> bool {
        self.linear_sigma.is_none_or(|s| s.is_nan() || s > DRIFT_TO_CONSTRAIN)
    }
}

/// Tests the drift at the tie dwells among `windows` in the `good` channels' `values`
/// (value, σ per channel and dwell) and, where a drift is found and `apply`, divides every
/// dwell's value by it (σ with the model's uncertainty). None without tie points.
pub fn correct_from_ties(
    values: &mut [Vec<Option<(f64, f64)>>],
    good: &[usize],
    windows: &[DwellWindow],
    apply: bool,
) -> Option<DriftReport> {
    let ties: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role == "tie").collect();
    if ties.is_empty() {
        return None;
    }
    let tie_values: Vec<Vec<Option<(f64, f64)>>> =
        good.iter().map(|&c| ties.iter().map(|&k| values[c][k]).collect()).collect();
    let times: Vec<f64> = ties.iter().map(|&k| windows[k].t_on).collect();
    let dwell_times: Vec<f64> = windows.iter().map(|w| w.t_on).collect();
    let Some(model) = tie_gains(&tie_values, &times).and_then(|g| DriftModel::fit(g, &dwell_times)) else {
        return Some(DriftReport::unfitted(ties.len()));
    };
    let mut report = model.report.clone();
    if apply && model.order > 0 {
        for channel in values.iter_mut() {
            for (k, v) in channel.iter_mut().enumerate() {
                if let Some(value) = v {
                    *value = model.correct(windows[k].t_on, *value);
                }
            }
        }
    } else if model.order > 0 {
        report.applied = false;
        report.verdict = format!("drift correction turned off (the data call for one: {})", report.verdict);
    }
    Some(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn visits(drift: f64, sigma: f64, seed: u64) -> Vec<TieGain> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        (0..12)
            .map(|k| {
                let t = 100.0 * k as f64;
                TieGain { t, gain: 1.0 + drift * (t / 1100.0 - 0.5) + noise.sample(&mut rng), sigma }
            })
            .collect()
    }

    fn times() -> Vec<f64> {
        (0..=110).map(|k| 10.0 * k as f64).collect()
    }

    #[test]
    fn gains_consistent_with_a_constant_apply_nothing() {
        // Over many realisations at the 3σ threshold, a linear term is rarely accepted, and
        // never in more than a few per cent of them.
        let accepted = (0..400).filter(|&s| DriftModel::fit(visits(0.0, 0.01, s), &times()).unwrap().order > 0).count();
        assert!(accepted <= 12, "{accepted} of 400 noise-only realisations applied a drift");
        let model = DriftModel::fit(visits(0.0, 0.01, 1), &times()).unwrap();
        if model.order == 0 {
            assert_eq!(model.correct(500.0, (2.0, 0.1)), (2.0, 0.1));
            assert!(model.report.verdict.starts_with("no drift applied"), "{}", model.report.verdict);
        }
    }

    #[test]
    fn a_linear_drift_is_found_with_an_honest_error() {
        // 10 % over the run with 0.5 % per visit: slope recovered; pull of the end-to-end
        // drift over realisations has unit rms.
        let mut pulls = Vec::new();
        for seed in 0..200 {
            let model = DriftModel::fit(visits(0.1, 0.005, seed), &times()).unwrap();
            assert!(model.order >= 1);
            let (start, var_start) = model.relative_at(0.0);
            let (end, var_end) = model.relative_at(1100.0);
            // Truth relative to the run mean: ±5 %.
            pulls.push((start - 0.95) / var_start.sqrt());
            pulls.push((end - 1.05) / var_end.sqrt());
        }
        let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
        assert!((0.8..1.25).contains(&rms), "pull rms {rms}");
    }

    #[test]
    fn a_faint_tie_point_says_it_cannot_constrain_a_one_percent_drift() {
        let model = DriftModel::fit(visits(0.0, 0.2, 3), &times()).unwrap();
        assert!(model.report.too_faint(), "{:?}", model.report);
        assert!(model.report.verdict.contains("too faint"), "{}", model.report.verdict);
        let bright = DriftModel::fit(visits(0.0, 0.001, 3), &times()).unwrap();
        assert!(!bright.report.too_faint(), "{:?}", bright.report);
    }

    #[test]
    fn tie_gains_weight_channels_and_skip_those_that_do_not_see_the_tie() {
        let times = [0.0, 1.0, 2.0];
        // A bright channel whose gain rises 0 → 10 %, and one that sees nothing (mean ≈ 0).
        let bright = vec![Some((100.0, 1.0)), Some((105.0, 1.0)), Some((110.0, 1.0))];
        let dark = vec![Some((0.5, 1.0)), Some((-0.3, 1.0)), Some((0.1, 1.0))];
        let gains = tie_gains(&[bright, dark], &times).unwrap();
        let ratio = gains[2].gain / gains[0].gain;
        assert!((ratio - 1.1).abs() < 1e-9, "{ratio}");
        // Equal σ: the mean tie value is 105, so each visit's gain has σ 1/105.
        assert!((gains[0].sigma - 1.0 / 105.0).abs() < 1e-9, "{gains:?}");
        assert!(tie_gains(&[vec![Some((0.5, 1.0)), Some((0.1, 1.0))]], &[0.0, 1.0]).is_none());
    }
}
