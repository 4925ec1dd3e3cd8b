//! Predictions across frequency: the beam a (feed, pol) is predicted to have at a frequency
//! (exact at a predicted frequency, else interpolated between the two that bracket it), and
//! the prediction of a co-added map, built with the co-add's own channel weights, so that a
//! map of many spectral channels is compared like for like.
//!
//! Interpolation: FWHMs are linear in log–log (a beam limited by diffraction is a power law
//! in ν, which this reproduces exactly), the centroid and the axis angle linear in ν.

use std::collections::BTreeMap;

use crate::beam::fit::{fit_map, FitStatus, Sample};
use crate::beam::predicted::fit_intensity;
use crate::beam::{BeamEntry, GaussianBeam, COMBINED_POL};
use crate::geometry::Point;

/// Frequencies (GHz) closer than this are the same frequency: a map at a predicted
/// frequency is compared with that prediction itself.
pub const SAME_FREQUENCY_GHZ: f64 = 0.5;

/// How far (as a fraction) beyond the predicted frequencies a map may lie and still be
/// compared (the end segment's law carried on): TIME's band edges rounded in a table.
pub const RANGE_TOLERANCE: f64 = 0.01;

/// One spectral channel's share of a co-added map: its nominal frequency and its effective
/// weight (the mean over the map's dwells of gain²/σ², as the co-add weighs it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelWeight {
    pub spec: u32,
    pub freq_ghz: f64,
    pub weight: f64,
}

/// A co-added map: feed, pol and band (None: the co-add of every spectral channel).
pub type MapKey = (u32, u32, Option<u32>);

/// The channel weights of every co-added map of a reduction.
pub type MapWeights = BTreeMap<MapKey, Vec<ChannelWeight>>;

/// What one (feed, pol) is predicted as.
#[derive(Debug, Clone, PartialEq)]
pub enum Prediction {
    /// The same beam at every frequency (a table without `freq_ghz`).
    Independent(GaussianBeam),
    /// Beams at distinct frequencies (GHz), in increasing order.
    Spectral(Vec<(f64, GaussianBeam)>),
}

impl Prediction {
    /// The predicted frequencies' range (GHz), for a spectral prediction.
    pub fn range(&self) -> Option<(f64, f64)> {
        match self {
            Prediction::Independent(_) => None,
            Prediction::Spectral(nodes) => Some((nodes.first()?.0, nodes.last()?.0)),
        }
    }
}

/// The rows of `entries` that predict (feed, pol): its own pol's, else the `*` rows; for a
/// combined map ([`COMBINED_POL`]), the feed's rows when every polarisation predicts the same.
fn rows_for(entries: &[BeamEntry], feed: u32, pol: u32) -> Vec<BeamEntry> {
    let of = |p: Option<u32>| entries.iter().filter(|e| e.feed == feed && e.pol == p).copied().collect::<Vec<_>>();
    let exact = of(Some(pol));
    if !exact.is_empty() {
        return exact;
    }
    let any = of(None);
    if !any.is_empty() || pol != COMBINED_POL {
        return any;
    }
    let mut pols: Vec<Option<u32>> = entries.iter().filter(|e| e.feed == feed).map(|e| e.pol).collect();
    pols.sort_unstable();
    pols.dedup();
    let strip = |rows: Vec<BeamEntry>| -> Vec<(Option<u64>, GaussianBeam)> {
        let mut rows: Vec<_> = rows.into_iter().map(|e| (e.freq_ghz.map(f64::to_bits), e.beam)).collect();
        rows.sort_by_key(|r| r.0);
        rows
    };
    let Some(&first) = pols.first() else { return Vec::new() };
    let shared = pols.iter().all(|&p| strip(of(p)) == strip(of(first)));
    if shared {
        of(first)
    } else {
        Vec::new()
    }
}

/// The prediction of (feed, pol), if `entries` has one.
pub fn prediction_for(entries: &[BeamEntry], feed: u32, pol: u32) -> Option<Prediction> {
    let rows = rows_for(entries, feed, pol);
    if let Some(row) = rows.iter().find(|e| e.freq_ghz.is_none()) {
        return Some(Prediction::Independent(row.beam));
    }
    let mut nodes: Vec<(f64, GaussianBeam)> = rows.iter().filter_map(|e| Some((e.freq_ghz?, e.beam))).collect();
    nodes.sort_by(|a, b| a.0.total_cmp(&b.0));
    (!nodes.is_empty()).then_some(Prediction::Spectral(nodes))
}

/// An axis angle in [0, π) interpolated the short way round; a round beam (NaN) takes the
/// other's angle.
fn blend_angle(a: f64, b: f64, t: f64) -> f64 {
    match (a.is_finite(), b.is_finite()) {
        (true, true) => {
            let half_turn = std::f64::consts::PI;
            let d = (b - a + half_turn / 2.0).rem_euclid(half_turn) - half_turn / 2.0;
            (a + t * d).rem_euclid(half_turn)
        }
        (true, false) => a,
        (false, true) => b,
        (false, false) => f64::NAN,
    }
}

/// The predicted beam at `ghz` from beams at increasing, distinct frequencies `nodes`, with
/// the frequency it is given at: a node's own when one lies within [`SAME_FREQUENCY_GHZ`],
/// else `ghz` itself, interpolated between the bracketing nodes (or carried on from the end
/// segment up to [`RANGE_TOLERANCE`] beyond the range). None further out.
pub fn interpolate(nodes: &[(f64, GaussianBeam)], ghz: f64) -> Option<(f64, GaussianBeam)> {
    if !ghz.is_finite() {
        return None;
    }
    let nearest = nodes.iter().min_by(|a, b| (a.0 - ghz).abs().total_cmp(&(b.0 - ghz).abs()))?;
    if (nearest.0 - ghz).abs() <= SAME_FREQUENCY_GHZ {
        return Some(*nearest);
    }
    let (lo, hi) = (nodes[0].0, nodes[nodes.len() - 1].0);
    if ghz < lo * (1.0 - RANGE_TOLERANCE) || ghz > hi * (1.0 + RANGE_TOLERANCE) {
        return None;
    }
    if nodes.len() == 1 {
        return Some((ghz, nodes[0].1));
    }
    // The segment that brackets ghz, or the end segment just outside the range.
    let i = nodes.partition_point(|n| n.0 <= ghz).clamp(1, nodes.len() - 1) - 1;
    let ((fa, a), (fb, b)) = (nodes[i], nodes[i + 1]);
    let t = (ghz - fa) / (fb - fa);
    let t_log = (ghz.ln() - fa.ln()) / (fb.ln() - fa.ln());
    let power_law = |wa: f64, wb: f64| (wa.ln() + t_log * (wb.ln() - wa.ln())).exp();
    let beam = GaussianBeam {
        center: a.center + (b.center - a.center) * t,
        fwhm_major: power_law(a.fwhm_major, b.fwhm_major),
        fwhm_minor: power_law(a.fwhm_minor, b.fwhm_minor),
        theta: blend_angle(a.theta, b.theta, t),
    };
    Some((ghz, beam))
}

/// Geometric-mean FWHM: a beam's size.
fn size(beam: &GaussianBeam) -> f64 {
    (beam.fwhm_major * beam.fwhm_minor).sqrt()
}

/// The prediction of a co-added map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoaddedPrediction {
    /// The Gaussian fitted to the co-added prediction.
    pub beam: GaussianBeam,
    /// The frequency (GHz) at which the interpolated prediction has the same size.
    pub effective_ghz: f64,
}

/// Why a co-added map's prediction could not be built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoaddMiss {
    /// No channel with a positive weight is recorded for the map.
    NoWeights,
    /// A contributing channel lies outside the predicted frequencies (GHz).
    OutOfRange(f64),
    /// The weighted prediction could not be fitted.
    Unfitted(FitStatus),
}

/// Points per side of the grid the co-added prediction is sampled on: a FWHM spans about
/// eleven of them, as many as a well-sampled beam map.
const COADD_GRID: usize = 81;

/// Half-width of that grid in FWHMs of the widest channel beam: 2.5 FWHM is 5.9 σ, where
/// a Gaussian is down to 3e-8 of its peak.
const COADD_HALF_WIDTH_FWHM: f64 = 2.5;

/// The prediction of a map co-added from channels with `weights`: each channel's unit-peak
/// predicted beam (by [`interpolate`]) co-added as the reduction co-adds the measured
/// channels, fitted with the measurement's fitter, and the effective frequency of the
/// result. With the measured map's `samples`, the prediction is sampled at its pixels and
/// weighted by their σ, as the measured map is fitted: the co-add of beams of many sizes is
/// not Gaussian, and its best Gaussian depends on where and how it is sampled (on a full
/// grid with equal weights it came out 0.5 % wider than on a 13 × 9 raster, 1–2σ of a
/// simulated map at SNR 5). Without usable samples it is sampled on a grid covering the
/// channel beams.
pub fn coadded(
    nodes: &[(f64, GaussianBeam)],
    weights: &[ChannelWeight],
    samples: &[Sample],
) -> Result<CoaddedPrediction, CoaddMiss> {
    let used: Vec<&ChannelWeight> = weights.iter().filter(|w| w.weight.is_finite() && w.weight > 0.0).collect();
    if used.is_empty() {
        return Err(CoaddMiss::NoWeights);
    }
    let beams: Vec<(f64, GaussianBeam)> = used
        .iter()
        .map(|w| interpolate(nodes, w.freq_ghz).map(|(_, b)| (w.weight, b)).ok_or(CoaddMiss::OutOfRange(w.freq_ghz)))
        .collect::<Result<_, _>>()?;
    let weights: Vec<f64> = beams.iter().map(|(w, _)| *w).collect();
    let co_add = |positions: &[Point]| -> Vec<f64> {
        let maps: Vec<Vec<f64>> =
            beams.iter().map(|(_, b)| positions.iter().map(|&p| b.response(p)).collect()).collect();
        coadd_like_the_measurement(&maps, &weights)
    };
    let usable: Vec<Sample> =
        samples.iter().filter(|s| s.value.is_finite() && s.sigma.is_finite() && s.sigma > 0.0).copied().collect();
    let beam = if usable.len() >= MIN_SAMPLES {
        let positions: Vec<Point> = usable.iter().map(|s| s.position).collect();
        let model = co_add(&positions);
        // Noise-free values with the map's relative weights: σ scaled far below the peak
        // keeps the detection test out of the way without changing the fit.
        let peak = model.iter().copied().fold(0.0, f64::max);
        let smallest = usable.iter().map(|s| s.sigma).fold(f64::INFINITY, f64::min);
        let scale = if peak > 0.0 { peak * 1e-6 / smallest } else { 1.0 };
        let samples: Vec<Sample> = usable
            .iter()
            .zip(model)
            .map(|(s, value)| Sample { position: s.position, value, sigma: s.sigma * scale })
            .collect();
        let fit = fit_map(&samples, 5.0);
        if fit.status != FitStatus::Converged {
            return Err(CoaddMiss::Unfitted(fit.status));
        }
        fit.beam
    } else {
        let widest = beams.iter().map(|(_, b)| b.fwhm_major).fold(0.0, f64::max);
        let (mut low, mut high) = (Point::repeat(f64::INFINITY), Point::repeat(f64::NEG_INFINITY));
        for (_, b) in &beams {
            low = low.inf(&b.center);
            high = high.sup(&b.center);
        }
        let margin = Point::repeat(COADD_HALF_WIDTH_FWHM * widest);
        let (low, high) = (low - margin, high + margin);
        let step = (high - low) / (COADD_GRID - 1) as f64;
        let positions: Vec<Point> = (0..COADD_GRID * COADD_GRID)
            .map(|k| low + Point::new((k % COADD_GRID) as f64 * step.x, (k / COADD_GRID) as f64 * step.y))
            .collect();
        let values = co_add(&positions);
        let points: Vec<(Point, f64)> = positions.into_iter().zip(values).collect();
        fit_intensity(&points).map_err(CoaddMiss::Unfitted)?
    };
    let span = used.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), w| (a.min(w.freq_ghz), b.max(w.freq_ghz)));
    Ok(CoaddedPrediction { beam, effective_ghz: effective_frequency(nodes, size(&beam), span) })
}

/// Fewest usable pixels of a measured map its prediction is sampled on (else a grid): the
/// fitter's seven parameters want several times as many.
const MIN_SAMPLES: usize = 25;

/// How many times the co-add's channel gains are re-estimated against the map they make:
/// as often as `reduce::coadd` does, and the relative gains have converged to 1e-6 by then.
const GAIN_PASSES: usize = 8;

/// Channel maps (unit-peak beams on common points) co-added as the reduction co-adds the
/// measured ones: each channel's gain is its least-squares scale against the co-added map,
/// and the map is Σ w_c m_c/γ_c / Σ w_c with the recorded weights w_c (= g_c²/σ_c²). The
/// gains matter: a channel whose beam is narrower than the co-add's scales below 1 against
/// it, so the measured co-add carries its beam at more than unit peak; a prediction summed
/// at unit peaks would weigh the wide low-frequency beams too much.
fn coadd_like_the_measurement(channel_maps: &[Vec<f64>], weights: &[f64]) -> Vec<f64> {
    let total: f64 = weights.iter().sum();
    let points = channel_maps.first().map_or(0, Vec::len);
    let combine = |gains: &[f64]| -> Vec<f64> {
        (0..points)
            .map(|k| channel_maps.iter().zip(weights).zip(gains).map(|((m, w), g)| w * m[k] / g).sum::<f64>() / total)
            .collect()
    };
    let mut gains = vec![1.0; channel_maps.len()];
    let mut map = combine(&gains);
    for _ in 0..GAIN_PASSES {
        let norm: f64 = map.iter().map(|v| v * v).sum();
        gains = channel_maps.iter().map(|m| m.iter().zip(&map).map(|(a, b)| a * b).sum::<f64>() / norm).collect();
        let mean = gains.iter().sum::<f64>() / gains.len() as f64;
        gains.iter_mut().for_each(|g| *g /= mean);
        map = combine(&gains);
    }
    map
}

/// The frequency in `span` (GHz) at which the interpolated prediction's size is `target`:
/// the crossing found on a fine scan and refined by bisection, else the closest scanned.
fn effective_frequency(nodes: &[(f64, GaussianBeam)], target: f64, span: (f64, f64)) -> f64 {
    let miss = |ghz: f64| interpolate(nodes, ghz).map_or(f64::NAN, |(_, b)| size(&b) - target);
    const STEPS: usize = 400;
    let at = |k: usize| span.0 + (span.1 - span.0) * k as f64 / STEPS as f64;
    let mut best = (f64::INFINITY, span.0);
    for k in 0..STEPS {
        let (a, b) = (at(k), at(k + 1));
        let (ma, mb) = (miss(a), miss(b));
        if ma.abs() < best.0 {
            best = (ma.abs(), a);
        }
        if mb.abs() < best.0 {
            best = (mb.abs(), b);
        }
        if ma == 0.0 {
            return a;
        }
        if ma.signum() != mb.signum() && ma.is_finite() && mb.is_finite() {
            let (mut lo, mut hi, mut m_lo) = (a, b, ma);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                let m = miss(mid);
                if m.signum() == m_lo.signum() {
                    (lo, m_lo) = (mid, m);
                } else {
                    hi = mid;
                }
            }
            return 0.5 * (lo + hi);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(fwhm: f64, x: f64) -> GaussianBeam {
        GaussianBeam { center: Point::new(x, 0.2), fwhm_major: fwhm, fwhm_minor: fwhm * 0.9, theta: 0.3 }
    }

    /// FWHM ∝ 1/ν from 0.05 m at 255 GHz, the centroid moving 1 mm per 100 GHz.
    fn diffraction(ghz: &[f64]) -> Vec<(f64, GaussianBeam)> {
        ghz.iter().map(|&f| (f, round(0.05 * 255.0 / f, 0.3 + 1e-5 * f))).collect()
    }

    #[test]
    fn exact_at_the_nodes_and_log_log_between() {
        let nodes = diffraction(&[186.0, 220.0, 290.0, 324.0]);
        for &(f, b) in &nodes {
            assert_eq!(interpolate(&nodes, f), Some((f, b)));
            // Within half a GHz: the node itself, at its own frequency.
            assert_eq!(interpolate(&nodes, f + 0.4), Some((f, b)));
        }
        // A power law between nodes is reproduced exactly; the centroid is linear in ν.
        for f in [200.0, 241.0, 255.0, 300.0] {
            let (at, b) = interpolate(&nodes, f).unwrap();
            assert_eq!(at, f);
            assert!((b.fwhm_major / (0.05 * 255.0 / f) - 1.0).abs() < 1e-12, "{f}: {b:?}");
            assert!((b.fwhm_minor / (0.045 * 255.0 / f) - 1.0).abs() < 1e-12, "{f}: {b:?}");
            assert!((b.center.x - (0.3 + 1e-5 * f)).abs() < 1e-12 && (b.theta - 0.3).abs() < 1e-12);
        }
        // Linear in FWHM would give the arithmetic mean between 220 and 290 GHz; log–log the
        // power law's value.
        let (_, mid) = interpolate(&nodes, 255.0).unwrap();
        let linear: f64 = 0.5 * (0.05 * 255.0 / 220.0 + 0.05 * 255.0 / 290.0);
        assert!((mid.fwhm_major - 0.05).abs() < 1e-12 && (linear - 0.05).abs() > 3e-4);
    }

    #[test]
    fn refused_beyond_one_percent_outside_the_range() {
        let nodes = diffraction(&[200.0, 300.0]);
        assert!(interpolate(&nodes, 199.0).is_some() && interpolate(&nodes, 302.9).is_some());
        let (_, carried) = interpolate(&nodes, 198.5).unwrap();
        assert!((carried.fwhm_major / (0.05 * 255.0 / 198.5) - 1.0).abs() < 1e-12, "the end segment's law");
        assert_eq!(interpolate(&nodes, 197.9), None);
        assert_eq!(interpolate(&nodes, 303.1), None);
        assert_eq!(interpolate(&nodes, f64::NAN), None);
    }

    #[test]
    fn axis_angles_interpolate_the_short_way_round() {
        let pi = std::f64::consts::PI;
        let (a, b) =
            (GaussianBeam { theta: 0.1, ..round(0.05, 0.3) }, GaussianBeam { theta: pi - 0.1, ..round(0.05, 0.3) });
        let (_, mid) = interpolate(&[(200.0, a), (300.0, b)], 250.0).unwrap();
        assert!(mid.theta.abs() < 1e-12 || (mid.theta - pi).abs() < 1e-12, "{}", mid.theta);
    }

    #[test]
    fn a_coadd_is_predicted_with_its_weights_and_an_effective_frequency() {
        let nodes = diffraction(&[186.0, 220.0, 255.0, 290.0, 324.0]);
        let channel = |spec: u32, weight: f64| {
            let freq_ghz = 186.0 + 138.0 * f64::from(spec) / 59.0;
            ChannelWeight { spec, freq_ghz, weight }
        };
        // Equal weights on two channels at the ends: between them, nearer the low end's
        // (wider) beam in size than the arithmetic mean frequency suggests.
        let ends = [channel(0, 1.0), channel(59, 1.0)];
        let both = coadded(&nodes, &ends, &[]).unwrap();
        assert!(both.effective_ghz > 186.0 && both.effective_ghz < 255.0, "{both:?}");
        let (_, at) = interpolate(&nodes, both.effective_ghz).unwrap();
        assert!((size(&at) / size(&both.beam) - 1.0).abs() < 1e-9);
        // All the weight on one channel: that channel's beam and frequency.
        let one = coadded(&nodes, &[channel(20, 1.0), channel(40, 0.0)], &[]).unwrap();
        let f20 = 186.0 + 138.0 * 20.0 / 59.0;
        assert!((one.effective_ghz - f20).abs() < 1e-6, "{one:?}");
        assert!((one.beam.fwhm_major / (0.05 * 255.0 / f20) - 1.0).abs() < 1e-4, "{one:?}");
        // Heavier weights at high frequency move it up.
        let high = coadded(&nodes, &[channel(0, 1.0), channel(59, 4.0)], &[]).unwrap();
        assert!(high.effective_ghz > both.effective_ghz);
        assert_eq!(coadded(&nodes, &[channel(3, 0.0)], &[]), Err(CoaddMiss::NoWeights));
        let narrow = diffraction(&[220.0, 290.0]);
        assert!(matches!(coadded(&narrow, &ends, &[]), Err(CoaddMiss::OutOfRange(f)) if f == 186.0));
    }

    #[test]
    fn predictions_are_chosen_by_pol_and_frequency() {
        let entry = |pol: Option<u32>, freq_ghz: Option<f64>, fwhm: f64| BeamEntry {
            feed: 1,
            pol,
            beam: round(fwhm, 0.3),
            freq_ghz,
        };
        let table = [entry(Some(0), Some(300.0), 0.04), entry(Some(0), Some(200.0), 0.06), entry(None, None, 0.05)];
        let Some(Prediction::Spectral(nodes)) = prediction_for(&table, 1, 0) else { panic!() };
        assert_eq!(nodes.iter().map(|n| n.0).collect::<Vec<_>>(), [200.0, 300.0]);
        assert_eq!(prediction_for(&table, 1, 1), Some(Prediction::Independent(round(0.05, 0.3))));
        assert_eq!(prediction_for(&table, 2, 0), None);
        // Both polarisations alike: the combined map has their prediction.
        let alike = [entry(Some(0), Some(200.0), 0.06), entry(Some(1), Some(200.0), 0.06)];
        assert!(matches!(prediction_for(&alike, 1, COMBINED_POL), Some(Prediction::Spectral(n)) if n.len() == 1));
        let unlike = [entry(Some(0), Some(200.0), 0.06), entry(Some(1), Some(200.0), 0.07)];
        assert_eq!(prediction_for(&unlike, 1, COMBINED_POL), None);
    }
}
