//! Pose of a planar target from its points: the homography to undistorted image
//! coordinates gives a start, Levenberg–Marquardt (the levenberg-marquardt crate, with the
//! derivatives of `bundle::PoseSteps`) the answer. A lone square
//! marker can look nearly the same from two poses (its normal mirrored about the line of
//! sight); both are refined and the one that reprojects better is kept.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{Dyn, OMatrix, OVector, Vector2, Vector3, U6};

use crate::photo::bundle::PoseSteps;
use crate::photo::camera::Camera;
use crate::photo::geometry::{Homography, Pose};

/// Reprojection error of a pose, for the crate's solver: residuals are observed − projected
/// pixels, parameters the rotation vector and translation.
struct PoseProblem<'a> {
    camera: &'a Camera,
    object: &'a [Vector3<f64>],
    image: &'a [Vector2<f64>],
    params: OVector<f64, U6>,
}

impl PoseProblem<'_> {
    fn pose(&self) -> Pose {
        Pose::from_params(self.params.as_slice())
    }

    fn rms(&self) -> Option<f64> {
        self.residuals().map(|r| (r.norm_squared() / self.object.len() as f64).sqrt())
    }
}

impl LeastSquaresProblem<f64, Dyn, U6> for PoseProblem<'_> {
    type ResidualStorage = nalgebra::VecStorage<f64, Dyn, nalgebra::U1>;
    type JacobianStorage = nalgebra::VecStorage<f64, Dyn, U6>;
    type ParameterStorage = nalgebra::ArrayStorage<f64, 6, 1>;

    fn set_params(&mut self, x: &OVector<f64, U6>) {
        self.params = *x;
    }

    fn params(&self) -> OVector<f64, U6> {
        self.params
    }

    fn residuals(&self) -> Option<OVector<f64, Dyn>> {
        let pose = self.pose();
        let mut r = OVector::<f64, Dyn>::zeros(2 * self.object.len());
        for (k, (o, i)) in self.object.iter().zip(self.image).enumerate() {
            let p = self.camera.project(&pose.apply(o))?;
            r[2 * k] = i.x - p.x;
            r[2 * k + 1] = i.y - p.y;
        }
        Some(r)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U6>> {
        // Of the residuals: minus the projection's derivatives.
        let steps = PoseSteps::new(&self.pose());
        let mut j = OMatrix::<f64, Dyn, U6>::zeros(2 * self.object.len());
        for (k, o) in self.object.iter().enumerate() {
            for (col, [du, dv]) in steps.derivatives(self.camera, o).iter().enumerate() {
                j[(2 * k, col)] = -du;
                j[(2 * k + 1, col)] = -dv;
            }
        }
        Some(j)
    }
}

/// Refines a pose from `start`; None when a point falls behind the camera.
fn refine_pose(camera: &Camera, object: &[Vector3<f64>], image: &[Vector2<f64>], start: &Pose) -> Option<(Pose, f64)> {
    let problem = PoseProblem { camera, object, image, params: OVector::<f64, U6>::from(start.to_params()) };
    let (solved, _) = LevenbergMarquardt::new().with_patience(100).minimize(problem);
    Some((solved.pose(), solved.rms()?))
}

/// A fitted pose and how well it reprojects.
#[derive(Debug, Clone, Copy)]
pub struct PoseFit {
    pub pose: Pose,
    /// RMS reprojection error (px).
    pub rms_px: f64,
    /// Reprojection RMS of the other of the two mirror poses ÷ this one's (∞ when only one
    /// was tried); near 1 the pose is ambiguous.
    pub ambiguity: f64,
}

/// The start pose of a plane (z = 0) from object points and pixels.
pub fn initial_pose(camera: &Camera, object: &[Vector3<f64>], image: &[Vector2<f64>]) -> Option<Pose> {
    let plane: Vec<Vector2<f64>> = object.iter().map(|p| p.xy()).collect();
    let rays: Vec<Vector2<f64>> = image.iter().map(|q| camera.undistort(q)).collect();
    Pose::from_plane_homography(&Homography::from_points(&plane, &rays)?)
}

/// The pose of a planar target (z = 0 in its own frame) from at least four points.
pub fn planar_pose(camera: &Camera, object: &[Vector3<f64>], image: &[Vector2<f64>], square: bool) -> Option<PoseFit> {
    let start = initial_pose(camera, object, image)?;
    let (pose, rms) = refine_pose(camera, object, image, &start)?;
    let mut best = PoseFit { pose, rms_px: rms, ambiguity: f64::INFINITY };
    if square {
        let other = pose.mirrored_about_line_of_sight();
        if let Some((second, second_rms)) = refine_pose(camera, object, image, &other) {
            let (a, b) = (rms.max(1e-12), second_rms.max(1e-12));
            if b < a {
                best = PoseFit { pose: second, rms_px: second_rms, ambiguity: a / b };
            } else {
                best.ambiguity = b / a;
            }
        }
    }
    Some(best)
}

/// A square marker's corners in its own frame (mm; centred, y down as printed), in the
/// order detection gives them.
pub fn square_corners(size_mm: f64) -> [Vector3<f64>; 4] {
    let h = size_mm / 2.0;
    [Vector3::new(-h, -h, 0.0), Vector3::new(h, -h, 0.0), Vector3::new(h, h, 0.0), Vector3::new(-h, h, 0.0)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn a_pose_is_recovered_from_a_perturbed_start() {
        let camera = Camera::pinhole(2000, 1500, 1800.0, 1800.0);
        let truth = Pose {
            rotation: Rotation3::new(Vector3::new(0.2, -0.3, 0.05)),
            translation: Vector3::new(-20.0, 10.0, 500.0),
        };
        let object: Vec<Vector3<f64>> =
            (0..16).map(|k| Vector3::new(f64::from(k % 4) * 30.0, f64::from(k / 4) * 30.0, 0.0)).collect();
        let image: Vec<Vector2<f64>> = object.iter().map(|o| camera.project(&truth.apply(o)).unwrap()).collect();
        let start = Pose {
            rotation: Rotation3::new(Vector3::new(0.25, -0.25, 0.0)),
            translation: Vector3::new(-10.0, 0.0, 450.0),
        };
        let (pose, rms) = refine_pose(&camera, &object, &image, &start).unwrap();
        assert!(rms < 1e-6, "rms {rms}");
        assert!((pose.translation - truth.translation).norm() < 1e-5);
    }

    #[test]
    fn a_tilted_marker_is_posed_and_its_mirror_pose_refused() {
        let camera = Camera::pinhole(4032, 3024, 3000.0, 3000.0);
        let truth = Pose {
            rotation: Rotation3::new(Vector3::new(0.5, 0.2, 0.1)),
            translation: Vector3::new(40.0, -30.0, 500.0),
        };
        let object = square_corners(24.93);
        let image: Vec<Vector2<f64>> = object.iter().map(|o| camera.project(&truth.apply(o)).unwrap()).collect();
        let fit = planar_pose(&camera, &object, &image, true).unwrap();
        assert!((fit.pose.translation - truth.translation).norm() < 1e-4, "{:?}", fit.pose.translation);
        assert!(fit.pose.rotation.angle_to(&truth.rotation) < 1e-6);
        assert!(fit.ambiguity > 10.0, "noise-free: the mirror pose fits far worse ({})", fit.ambiguity);
    }
}
