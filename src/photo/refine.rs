//! Subpixel refinement. Marker corners AprilTag-style: each side's edge located along its
//! normal at many points (the steepest grey-level change, interpolated), a straight line
//! fitted through them by weighted total least squares, corners where adjacent lines
//! meet. Chessboard corners as OpenCV's `cornerSubPix`: the point whose offsets to the
//! pixels around it are orthogonal to their gradients.

use nalgebra::{Matrix2, Vector2};

use crate::photo::camera::Camera;
use crate::photo::raster::Raster;

/// Refined corners of a quad and how sharp its edges were.
pub struct EdgeFit {
    pub corners: [Vector2<f64>; 4],
    /// Mean edge rise width (contrast ÷ steepest gradient, px): 2.5 σ for a Gaussian blur.
    pub edge_width_px: f64,
}

/// A marker's corners refitted with the lens known (`fit_quad_edges` with the camera), or
/// as detected when the refit fails.
pub fn refine_with_camera(image: &Raster, corners: &[Vector2<f64>; 4], camera: &Camera) -> [Vector2<f64>; 4] {
    fit_quad_edges(image, corners, Some(camera)).map_or(*corners, |fit| fit.corners)
}

/// A straight line through `point` along unit `direction`.
#[derive(Clone, Copy)]
struct Line {
    point: Vector2<f64>,
    direction: Vector2<f64>,
}

impl Line {
    fn intersect(&self, other: &Line) -> Option<Vector2<f64>> {
        let m = Matrix2::from_columns(&[self.direction, -other.direction]);
        let t = m.try_inverse()? * (other.point - self.point);
        Some(self.point + self.direction * t.x)
    }
}

/// Refits the four sides of a dark quad (clockwise, dark inside) to the image's edges.
/// With a camera, the edge points are undistorted before the lines are fitted, so a
/// marker's sides are straight where they really are (in the image, lens distortion bows
/// them by a fraction of a pixel near the frame's corners). None when a side shows no
/// edge (the candidate was not a marker's outline).
pub fn fit_quad_edges(image: &Raster, quad: &[Vector2<f64>; 4], camera: Option<&Camera>) -> Option<EdgeFit> {
    let mut corners = *quad;
    let mut width_sum = 0.0;
    for pass in 0..2 {
        let side = (0..4).map(|k| (corners[(k + 1) % 4] - corners[k]).norm()).sum::<f64>() / 4.0;
        // First pass: search widely about the contour's sides; second pass: about the
        // fitted lines, far enough to reach both grey levels but inside the border cell
        // (a sixth of the side for a 4 × 4 marker).
        let reach = if pass == 0 { (side / 12.0).clamp(3.0, 12.0) } else { (side / 16.0).clamp(2.5, 5.0) };
        let mut lines = Vec::with_capacity(4);
        width_sum = 0.0;
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            let (line, width) = fit_edge(image, a, b, reach, camera)?;
            lines.push(line);
            width_sum += width;
        }
        let mut refined = corners;
        for k in 0..4 {
            let meet = lines[(k + 3) % 4].intersect(&lines[k])?;
            refined[k] = match camera {
                Some(c) => c.project(&nalgebra::Vector3::new(meet.x, meet.y, 1.0))?,
                None => meet,
            };
            if (refined[k] - corners[k]).norm() > 2.0 * reach + 2.0 {
                return None;
            }
        }
        corners = refined;
    }
    Some(EdgeFit { corners, edge_width_px: width_sum / 4.0 })
}

/// The edge along side a→b (dark on its right, i.e. inside a clockwise quad with y down):
/// samples along the side, the steepest rise along the outward normal within ±`reach`.
/// With a camera the line is fitted to the undistorted (normalised) edge points.
fn fit_edge(
    image: &Raster,
    a: Vector2<f64>,
    b: Vector2<f64>,
    reach: f64,
    camera: Option<&Camera>,
) -> Option<(Line, f64)> {
    let along = b - a;
    let length = along.norm();
    if length < 4.0 {
        return None;
    }
    let t = along / length;
    // Outward normal: with y down and the quad clockwise, the inside is to the right of a→b.
    let outward = Vector2::new(t.y, -t.x);
    let samples = ((length / 2.0) as usize).clamp(6, 60);
    const STEP: f64 = 0.25;
    let steps = (2.0 * reach / STEP).ceil() as usize + 1;
    let mut points = Vec::with_capacity(samples);
    let mut widths = Vec::with_capacity(samples);
    let mut profile = vec![0f64; steps + 2];
    for s in 0..samples {
        // Keep clear of the corners, where the neighbouring side's edge would pull.
        let f = 0.12 + 0.76 * (s as f64 + 0.5) / samples as f64;
        let base = a + along * f;
        for (k, value) in profile.iter_mut().enumerate() {
            let d = -reach + (k as f64 - 1.0) * STEP;
            let p = base + outward * d;
            *value = f64::from(image.sample(p.x, p.y));
        }
        // The steepest rise (dark inside → bright outside) says which edge this is; the
        // edge itself is where the profile crosses halfway between its dark and bright
        // ends, interpolated — unbiased for a blurred edge, where the gradient of an
        // interpolated profile is flat across a pixel and its maximum ill-defined.
        let g = |k: usize| (profile[k + 1] - profile[k - 1]) / (2.0 * STEP);
        let (mut best, mut at) = (0.0, 0usize);
        for k in 1..=steps {
            if g(k) > best {
                best = g(k);
                at = k;
            }
        }
        let (dark, bright) = (
            profile[..=at].iter().copied().fold(f64::INFINITY, f64::min),
            profile[at..].iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        let contrast = bright - dark;
        if at == 0 || contrast <= 4.0 {
            continue;
        }
        let mid = 0.5 * (dark + bright);
        // The crossing nearest the steepest point.
        let crossing = (0..profile.len() - 1)
            .filter(|&k| profile[k] < mid && profile[k + 1] >= mid)
            .min_by_key(|&k| k.abs_diff(at));
        let Some(k) = crossing else { continue };
        let fraction = (mid - profile[k]) / (profile[k + 1] - profile[k]);
        let d = -reach + (k as f64 - 1.0 + fraction) * STEP;
        let edge = base + outward * d;
        points.push((camera.map_or(edge, |c| c.undistort(&edge)), best));
        widths.push(contrast / best);
    }
    if points.len() < 4 {
        return None;
    }
    // Weighted total least squares: the line through the weighted centroid along the
    // principal direction.
    let total: f64 = points.iter().map(|(_, w)| w).sum();
    let centroid = points.iter().map(|(p, w)| p * *w).sum::<Vector2<f64>>() / total;
    let mut scatter = Matrix2::zeros();
    for (p, w) in &points {
        let d = p - centroid;
        scatter += d * d.transpose() * *w;
    }
    let eigen = scatter.symmetric_eigen();
    let direction = eigen.eigenvectors.column(eigen.eigenvalues.imax()).into_owned();
    widths.sort_by(f64::total_cmp);
    Some((Line { point: centroid, direction }, widths[widths.len() / 2]))
}

/// OpenCV's `cornerSubPix` on a saddle point: iterates q ← (Σ w g gᵀ)⁻¹ Σ w g gᵀ p over
/// the pixels p within `half` of q (Gaussian-weighted), until it moves less than 0.01 px.
/// None when the window leaves the image or the estimate runs away.
pub fn corner_subpix(image: &Raster, start: Vector2<f64>, half: usize) -> Option<Vector2<f64>> {
    let h = half as f64;
    let mut q = start;
    let sigma2 = (h / std::f64::consts::SQRT_2).max(1.0).powi(2);
    for _ in 0..40 {
        if !image.inside(q.x, q.y, h + 2.0) {
            return None;
        }
        let mut a = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for dy in -(half as i64)..=half as i64 {
            for dx in -(half as i64)..=half as i64 {
                let (fx, fy) = (dx as f64, dy as f64);
                let p = Vector2::new(q.x + fx, q.y + fy);
                let gx = f64::from(image.sample(p.x + 1.0, p.y) - image.sample(p.x - 1.0, p.y)) * 0.5;
                let gy = f64::from(image.sample(p.x, p.y + 1.0) - image.sample(p.x, p.y - 1.0)) * 0.5;
                let w = (-(fx * fx + fy * fy) / (2.0 * sigma2)).exp();
                let g = Vector2::new(gx, gy);
                let ggt = g * g.transpose() * w;
                a += ggt;
                b += ggt * p;
            }
        }
        let next = a.try_inverse()? * b;
        let moved = (next - q).norm();
        q = next;
        if (q - start).norm() > h {
            return None;
        }
        if moved < 0.01 {
            break;
        }
    }
    Some(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Edge profile of a lens-blurred step (logistic, width comparable to σ = 0.8 px).
    fn ramp(d: f64) -> f64 {
        1.0 / (1.0 + (-d / 0.45).exp())
    }

    /// A dark square with blurred edges on white, its corners at known subpixel places.
    fn square_image(x0: f64, y0: f64, side: f64) -> Raster {
        let (w, h) = (80usize, 80usize);
        let mut pixels = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (x, y) = (x as f64, y as f64);
                let dark = ramp(x - x0) * ramp(x0 + side - x) * ramp(y - y0) * ramp(y0 + side - y);
                pixels[y as usize * w + x as usize] = (230.0 - 200.0 * dark).round() as u8;
            }
        }
        Raster { width: w, height: h, pixels }
    }

    #[test]
    fn edge_fitting_finds_subpixel_corners() {
        let (x0, y0, side) = (20.3, 17.6, 40.0);
        let image = square_image(x0, y0, side);
        // Edges at x0 and x0 + side in pixel coordinates whose centres are integers:
        // the edge between dark and light sits at x0 − 0.5 + … — the cover model puts it at x0.
        let rough = [
            Vector2::new(x0 + 1.0, y0 - 1.0),
            Vector2::new(x0 + side - 1.0, y0 + 1.0),
            Vector2::new(x0 + side + 1.0, y0 + side - 1.0),
            Vector2::new(x0 - 1.0, y0 + side + 1.0),
        ];
        let fit = fit_quad_edges(&image, &rough, None).unwrap();
        let truth = [(x0, y0), (x0 + side, y0), (x0 + side, y0 + side), (x0, y0 + side)];
        for (c, t) in fit.corners.iter().zip(truth) {
            assert!((c - Vector2::new(t.0, t.1)).norm() < 0.05, "{c:?} vs {t:?}");
        }
        assert!(fit.edge_width_px < 2.5, "a sharp edge: {}", fit.edge_width_px);
    }

    #[test]
    fn corner_subpix_finds_a_chessboard_saddle() {
        let (cx, cy) = (40.37, 38.81);
        let (w, h) = (80usize, 80usize);
        let mut pixels = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = (2.0 * ramp(x as f64 - cx) - 1.0, 2.0 * ramp(y as f64 - cy) - 1.0);
                pixels[y * w + x] = (120.0 + 100.0 * sx * sy).round() as u8;
            }
        }
        let image = Raster { width: w, height: h, pixels };
        let q = corner_subpix(&image, Vector2::new(41.5, 37.6), 6).unwrap();
        assert!((q - Vector2::new(cx, cy)).norm() < 0.05, "{q:?}");
    }
}
