//! Pose of a planar target from its points: the homography to undistorted image
//! coordinates gives a start, Levenberg–Marquardt (`bundle`) the answer. A lone square
//! marker can look nearly the same from two poses (its normal mirrored about the line of
//! sight); both are refined and the one that reprojects better is kept.

use nalgebra::{Vector2, Vector3};

use crate::photo::bundle::{refine, ViewPoints};
use crate::photo::camera::Camera;
use crate::photo::geometry::{Homography, Pose};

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
    let views = [ViewPoints { object: object.to_vec(), image: image.to_vec() }];
    let first = refine(camera, &[start], &views, false)?;
    let mut best = PoseFit { pose: first.poses[0], rms_px: first.rms, ambiguity: f64::INFINITY };
    if square {
        let other = first.poses[0].mirrored_about_line_of_sight();
        if let Some(second) = refine(camera, &[other], &views, false) {
            let (a, b) = (first.rms.max(1e-12), second.rms.max(1e-12));
            if b < a {
                best = PoseFit { pose: second.poses[0], rms_px: second.rms, ambiguity: a / b };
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
