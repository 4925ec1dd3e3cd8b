//! A least-squares elliptical Gaussian fit (amplitude, centre, inverse covariance, offset) of
//! intensities sampled at scattered points, by Levenberg–Marquardt from moment estimates; the
//! result in the beam conventions of `docs/formats.md` (FWHM = 2√(2 ln 2) σ, major ≥ minor,
//! θ of the major axis from +x toward +y in [0, π)).

use std::f64::consts::PI;

/// FWHM ÷ σ of a Gaussian.
pub const FWHM_PER_SIGMA: f64 = 2.354_820_045_030_949_3;

/// An elliptical Gaussian beam (metres, radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Beam {
    pub x0: f64,
    pub y0: f64,
    pub fwhm_major: f64,
    pub fwhm_minor: f64,
    pub theta: f64,
}

impl Beam {
    /// The beam's observables in the order `hotspot align` names them:
    /// `x0_m, y0_m, fwhm_major_m, fwhm_minor_m, theta_rad`.
    pub fn observables(&self) -> [f64; 5] {
        [self.x0, self.y0, self.fwhm_major, self.fwhm_minor, self.theta]
    }

    /// Its normalised profile exp(−½ dᵀ Σ⁻¹ d) at (x, y).
    pub fn profile(&self, x: f64, y: f64) -> f64 {
        let (sa, sb) = (self.fwhm_major / FWHM_PER_SIGMA, self.fwhm_minor / FWHM_PER_SIGMA);
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (x - self.x0, y - self.y0);
        let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
        (-0.5 * ((a / sa).powi(2) + (b / sb).powi(2))).exp()
    }
}

/// An angle folded into [0, π) (an ellipse's axis has no direction).
pub fn axis_angle(theta: f64) -> f64 {
    let t = theta.rem_euclid(PI);
    if t >= PI {
        0.0
    } else {
        t
    }
}

/// The difference of two axis angles, wrapped into [−π/2, π/2).
pub fn axis_difference(a: f64, b: f64) -> f64 {
    (a - b + PI / 2.0).rem_euclid(PI) - PI / 2.0
}

/// Solves the symmetric positive-definite system `a x = b` (Cholesky); None when singular.
fn solve_spd<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for j in 0..N {
        let d = a[j][j] - (0..j).map(|k| a[j][k] * a[j][k]).sum::<f64>();
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        a[j][j] = d.sqrt();
        for i in j + 1..N {
            let s = a[i][j] - (0..j).map(|k| a[i][k] * a[j][k]).sum::<f64>();
            a[i][j] = s / a[j][j];
        }
    }
    for i in 0..N {
        b[i] = (b[i] - (0..i).map(|k| a[i][k] * b[k]).sum::<f64>()) / a[i][i];
    }
    for i in (0..N).rev() {
        b[i] = (b[i] - (i + 1..N).map(|k| a[k][i] * b[k]).sum::<f64>()) / a[i][i];
    }
    Some(b)
}

/// Parameters: amplitude, x0, y0, the inverse covariance (a, b, c), offset.
type P = [f64; 7];

fn model(p: &P, x: f64, y: f64) -> (f64, [f64; 7]) {
    let (dx, dy) = (x - p[1], y - p[2]);
    let q = p[3] * dx * dx + 2.0 * p[4] * dx * dy + p[5] * dy * dy;
    let g = (-0.5 * q).exp();
    let ag = p[0] * g;
    let jac = [
        g,
        ag * (p[3] * dx + p[4] * dy),
        ag * (p[4] * dx + p[5] * dy),
        -0.5 * ag * dx * dx,
        -ag * dx * dy,
        -0.5 * ag * dy * dy,
        1.0,
    ];
    (ag + p[6], jac)
}

fn cost(p: &P, points: &[(f64, f64, f64)]) -> f64 {
    points.iter().map(|&(x, y, v)| (v - model(p, x, y).0).powi(2)).sum()
}

/// Moment estimates from the samples above a fifth of the peak (a clean start for LM).
fn start(points: &[(f64, f64, f64)]) -> Option<P> {
    let peak = points.iter().map(|p| p.2).fold(f64::NEG_INFINITY, f64::max);
    let used: Vec<_> = points.iter().filter(|p| p.2 > 0.2 * peak).collect();
    let w: f64 = used.iter().map(|p| p.2).sum();
    if used.len() < 7 || w <= 0.0 {
        return None;
    }
    let mx = used.iter().map(|p| p.2 * p.0).sum::<f64>() / w;
    let my = used.iter().map(|p| p.2 * p.1).sum::<f64>() / w;
    let sxx = used.iter().map(|p| p.2 * (p.0 - mx).powi(2)).sum::<f64>() / w;
    let syy = used.iter().map(|p| p.2 * (p.1 - my).powi(2)).sum::<f64>() / w;
    let sxy = used.iter().map(|p| p.2 * (p.0 - mx) * (p.1 - my)).sum::<f64>() / w;
    // Moments of the part above 1/5 of the peak underestimate σ² by about 2.5×.
    let (sxx, syy, sxy) = (2.5 * sxx, 2.5 * syy, 2.5 * sxy);
    let det = sxx * syy - sxy * sxy;
    if det <= 0.0 {
        return None;
    }
    Some([peak, mx, my, syy / det, -sxy / det, sxx / det, 0.0])
}

/// The least-squares Gaussian of `points` = (x, y, intensity); None when it does not converge.
pub fn fit(points: &[(f64, f64, f64)]) -> Option<Beam> {
    let mut p = start(points)?;
    let mut c = cost(&p, points);
    let mut mu = 1e-3;
    for _ in 0..200 {
        let mut jtj = [[0.0; 7]; 7];
        let mut jtr = [0.0; 7];
        for &(x, y, v) in points {
            let (m, j) = model(&p, x, y);
            let r = v - m;
            for (row, (t, ji)) in jtj.iter_mut().zip(jtr.iter_mut().zip(j)) {
                *t += ji * r;
                for (cell, jk) in row.iter_mut().zip(j) {
                    *cell += ji * jk;
                }
            }
        }
        let mut improved = false;
        while mu < 1e12 {
            let mut damped = jtj;
            for (i, row) in damped.iter_mut().enumerate() {
                row[i] += mu * jtj[i][i];
            }
            let Some(step) = solve_spd(damped, jtr) else {
                mu *= 10.0;
                continue;
            };
            let trial: P = std::array::from_fn(|i| p[i] + step[i]);
            let ct = cost(&trial, points);
            if ct.is_finite() && ct <= c {
                // Converged when the centre moves less than 1e-13 m and the shape by a
                // relative 1e-11 — far below anything the check resolves.
                let settled = (1..3).all(|i| step[i].abs() < 1e-13)
                    && (3..6).all(|i| step[i].abs() < 1e-11 * p[3].abs().max(p[5].abs()));
                p = trial;
                c = ct;
                mu = (mu * 0.3).max(1e-12);
                improved = true;
                if settled {
                    return beam(&p);
                }
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            // No step lowers the cost: at the minimum within rounding.
            return beam(&p);
        }
    }
    beam(&p)
}

/// The beam of fitted parameters (the covariance Σ = Q⁻¹ and its eigen-axes).
fn beam(p: &P) -> Option<Beam> {
    let (a, b, c) = (p[3], p[4], p[5]);
    let det = a * c - b * b;
    if !(det > 0.0 && a > 0.0) {
        return None;
    }
    let (sxx, syy, sxy) = (c / det, a / det, -b / det);
    let mean = 0.5 * (sxx + syy);
    let half = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    let (l1, l2) = (mean + half, mean - half);
    let theta = axis_angle(0.5 * (2.0 * sxy).atan2(sxx - syy));
    Some(Beam {
        x0: p[1],
        y0: p[2],
        fwhm_major: FWHM_PER_SIGMA * l1.sqrt(),
        fwhm_minor: FWHM_PER_SIGMA * l2.max(0.0).sqrt(),
        theta,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(truth: &Beam, amplitude: f64, offset: f64) -> Vec<(f64, f64, f64)> {
        let mut points = Vec::new();
        for i in 0..41 {
            for j in 0..37 {
                let (x, y) = (0.25 + (i as f64 - 20.0) * 0.004, 0.2 + (j as f64 - 18.0) * 0.0045);
                points.push((x, y, amplitude * truth.profile(x, y) + offset));
            }
        }
        points
    }

    #[test]
    fn a_sampled_gaussian_is_recovered() {
        for theta in [0.0, 0.3, 1.2, 2.0, 3.0] {
            let truth = Beam { x0: 0.253, y0: 0.197, fwhm_major: 0.041, fwhm_minor: 0.029, theta };
            let got = fit(&grid(&truth, 2.5, 0.01)).expect("converges");
            let (t, g) = (truth.observables(), got.observables());
            for k in 0..4 {
                assert!((t[k] - g[k]).abs() < 1e-9, "theta {theta}: {got:?}");
            }
            assert!(axis_difference(got.theta, theta).abs() < 1e-8, "{got:?}");
            assert!(got.fwhm_major >= got.fwhm_minor);
        }
    }

    #[test]
    fn angles_fold_and_differences_wrap() {
        assert!((axis_angle(-0.1) - (PI - 0.1)).abs() < 1e-12);
        assert!((axis_angle(PI + 0.2) - 0.2).abs() < 1e-12);
        assert!((axis_difference(0.05, PI - 0.05) - 0.1).abs() < 1e-12);
        assert!((axis_difference(PI - 0.05, 0.05) + 0.1).abs() < 1e-12);
    }
}
