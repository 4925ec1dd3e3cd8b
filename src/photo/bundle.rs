//! Levenberg–Marquardt on reprojection error for calibration: intrinsics and every view's
//! pose free (a single pose alone is solved with the levenberg-marquardt crate in `pose`,
//! from the same derivatives, `PoseSteps`). The normal equations are built
//! from each point's 16 non-zero derivatives (10 intrinsics, 6 of its view's pose) and
//! solved densely: with 46 views that is a 286 × 286 system per step, where a solver on
//! the full 24 000 × 286 Jacobian (the levenberg-marquardt crate's QR) would spend seconds.
//! Derivatives are central differences of the camera model, so the model lives in one
//! place (`camera`) and cannot disagree with its own derivatives.

use nalgebra::{DMatrix, DVector, Vector2, Vector3};

use crate::photo::camera::Camera;
use crate::photo::geometry::Pose;

/// The points of one view: positions on the target (mm, its own frame) and where they were
/// found in the image (px).
#[derive(Debug, Clone, Default)]
pub struct ViewPoints {
    pub object: Vec<Vector3<f64>>,
    pub image: Vec<Vector2<f64>>,
}

/// What a refinement found.
#[derive(Debug, Clone)]
pub struct Refined {
    pub camera: Camera,
    pub poses: Vec<Pose>,
    /// Per view, the root-mean-square reprojection error (px, over points).
    pub view_rms: Vec<f64>,
    /// Over all points: sqrt(Σ|residual|² / points), OpenCV's calibration RMS.
    pub rms: f64,
    /// Per view and point, observed − projected (px).
    pub residuals: Vec<Vec<Vector2<f64>>>,
}

/// Intrinsic parameters refined in calibration: fx, fy and the eight distortion terms
/// (the principal point is held, as the reference holds it).
const INTRINSICS: usize = 10;

fn intrinsics_of(c: &Camera) -> [f64; INTRINSICS] {
    let d = c.distortion;
    [c.fx, c.fy, d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]]
}

fn with_intrinsics(c: &Camera, p: &[f64]) -> Camera {
    let mut out = c.clone();
    out.fx = p[0];
    out.fy = p[1];
    out.distortion.copy_from_slice(&p[2..10]);
    out
}

/// Residual (observed − projected) of every point, or None when one falls behind the camera.
fn residuals(camera: &Camera, poses: &[Pose], views: &[ViewPoints]) -> Option<Vec<Vec<Vector2<f64>>>> {
    views
        .iter()
        .zip(poses)
        .map(|(view, pose)| {
            view.object
                .iter()
                .zip(&view.image)
                .map(|(o, i)| camera.project(&pose.apply(o)).map(|p| i - p))
                .collect::<Option<Vec<_>>>()
        })
        .collect()
}

fn cost(r: &[Vec<Vector2<f64>>]) -> f64 {
    r.iter().flatten().map(|v| v.norm_squared()).sum()
}

fn step(value: f64) -> f64 {
    1e-6 * value.abs().max(1e-2)
}

/// Central-difference derivative of a projection, zero where a side falls behind the camera.
fn derivative(plus: Option<Vector2<f64>>, minus: Option<Vector2<f64>>, h: f64) -> [f64; 2] {
    match (plus, minus) {
        (Some(p), Some(m)) => [(p.x - m.x) / (2.0 * h), (p.y - m.y) / (2.0 * h)],
        _ => [0.0, 0.0],
    }
}

/// A pose nudged ± a step in each of its six parameters, built once and shared by every
/// point seen from it.
pub struct PoseSteps {
    steps: Vec<(Pose, Pose, f64)>,
}

impl PoseSteps {
    pub fn new(pose: &Pose) -> PoseSteps {
        let params = pose.to_params();
        let steps = (0..6)
            .map(|k| {
                let h = step(params[k]);
                let (mut plus, mut minus) = (params, params);
                plus[k] += h;
                minus[k] -= h;
                (Pose::from_params(&plus), Pose::from_params(&minus), h)
            })
            .collect();
        PoseSteps { steps }
    }

    /// d(pixel)/d(pose parameter) of `object` (target frame), one [du, dv] per parameter.
    pub fn derivatives(&self, camera: &Camera, object: &Vector3<f64>) -> [[f64; 2]; 6] {
        let mut out = [[0.0; 2]; 6];
        for (d, (plus, minus, h)) in out.iter_mut().zip(&self.steps) {
            *d = derivative(camera.project(&plus.apply(object)), camera.project(&minus.apply(object)), *h);
        }
        out
    }
}

/// Minimises the squared reprojection error over fx, fy, the distortion and every view's
/// pose, from the given start. None when the start already puts a point behind the camera
/// or the system is singular.
pub fn refine(camera: &Camera, poses: &[Pose], views: &[ViewPoints]) -> Option<Refined> {
    let n_views = views.len();
    let n = INTRINSICS + 6 * n_views;
    let mut camera = camera.clone();
    let mut poses = poses.to_vec();
    let mut r = residuals(&camera, &poses, views)?;
    let mut current = cost(&r);
    let mut lambda = 1e-3;
    for _ in 0..200 {
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut g = DVector::<f64>::zeros(n);
        let intr = intrinsics_of(&camera);
        // Perturbed cameras (±h per intrinsic) shared by every point.
        let shifted: Vec<(Camera, Camera, f64)> = (0..INTRINSICS)
            .map(|k| {
                let h = step(intr[k]);
                let (mut plus, mut minus) = (intr, intr);
                plus[k] += h;
                minus[k] -= h;
                (with_intrinsics(&camera, &plus), with_intrinsics(&camera, &minus), h)
            })
            .collect();
        for (v, (view, pose)) in views.iter().zip(&poses).enumerate() {
            let moved = PoseSteps::new(pose);
            let offset = INTRINSICS + 6 * v;
            for (k, o) in view.object.iter().enumerate() {
                let p_cam = pose.apply(o);
                let mut jac = [[0.0f64; 2]; INTRINSICS + 6];
                for (j, (plus, minus, h)) in shifted.iter().enumerate() {
                    jac[j] = derivative(plus.project(&p_cam), minus.project(&p_cam), *h);
                }
                jac[INTRINSICS..INTRINSICS + 6].copy_from_slice(&moved.derivatives(&camera, o));
                let index = |j: usize| if j < INTRINSICS { j } else { offset + j - INTRINSICS };
                let res = r[v][k];
                let used = INTRINSICS + 6;
                for j in 0..used {
                    let (jx, jy) = (jac[j][0], jac[j][1]);
                    g[index(j)] += jx * res.x + jy * res.y;
                    for l in 0..=j {
                        let value = jx * jac[l][0] + jy * jac[l][1];
                        a[(index(j), index(l))] += value;
                    }
                }
            }
        }
        // Symmetrise (only the lower triangle was accumulated).
        for j in 0..n {
            for l in 0..j {
                a[(l, j)] = a[(j, l)];
            }
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut damped = a.clone();
            for j in 0..n {
                damped[(j, j)] += lambda * a[(j, j)].max(1e-12);
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = chol.solve(&g);
            let mut intr_new = intr;
            for j in 0..INTRINSICS {
                intr_new[j] += delta[j];
            }
            let trial_camera = with_intrinsics(&camera, &intr_new);
            let trial_poses: Vec<Pose> = poses
                .iter()
                .enumerate()
                .map(|(v, pose)| {
                    let mut p = pose.to_params();
                    for (j, value) in p.iter_mut().enumerate() {
                        *value += delta[INTRINSICS + 6 * v + j];
                    }
                    Pose::from_params(&p)
                })
                .collect();
            if let Some(trial_r) = residuals(&trial_camera, &trial_poses, views) {
                let trial = cost(&trial_r);
                if trial < current {
                    let relative = (current - trial) / current.max(1e-300);
                    camera = trial_camera;
                    poses = trial_poses;
                    r = trial_r;
                    current = trial;
                    lambda = (lambda / 10.0).max(1e-12);
                    improved = relative > 1e-12;
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let points: usize = views.iter().map(|v| v.object.len()).sum();
    let view_rms =
        r.iter().map(|v| (v.iter().map(|e| e.norm_squared()).sum::<f64>() / v.len().max(1) as f64).sqrt()).collect();
    Some(Refined { camera, poses, view_rms, rms: (current / points.max(1) as f64).sqrt(), residuals: r })
}
