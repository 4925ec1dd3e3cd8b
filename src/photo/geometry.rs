//! Plane-to-image geometry shared by detection, calibration and pose: homographies
//! (normalised DLT) and rigid poses with their rotation as a rotation vector.

use nalgebra::{Matrix3, Rotation3, SMatrix, SymmetricEigen, Vector2, Vector3};

/// A plane-to-plane projective map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub Matrix3<f64>);

impl Homography {
    /// The least-squares homography taking `from[k]` to `to[k]` (at least four points, no
    /// three of the first four collinear), by the DLT on Hartley-normalised points.
    pub fn from_points(from: &[Vector2<f64>], to: &[Vector2<f64>]) -> Option<Homography> {
        if from.len() < 4 || from.len() != to.len() {
            return None;
        }
        let (a, na) = normaliser(from)?;
        let (b, nb) = normaliser(to)?;
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for (p, q) in a.iter().zip(&b) {
            let rows = [
                [-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x],
                [0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y],
            ];
            for row in rows {
                let r = SMatrix::<f64, 9, 1>::from_row_slice(&row);
                ata += r * r.transpose();
            }
        }
        let eigen = SymmetricEigen::new(ata);
        let k = eigen.eigenvalues.imin();
        let v = eigen.eigenvectors.column(k);
        let h = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
        let full = nb.try_inverse()? * h * na;
        let scale = full[(2, 2)];
        if !scale.is_finite() || scale.abs() < 1e-300 {
            return Some(Homography(full / full.norm()));
        }
        Some(Homography(full / scale))
    }

    pub fn apply(&self, p: &Vector2<f64>) -> Vector2<f64> {
        let q = self.0 * Vector3::new(p.x, p.y, 1.0);
        Vector2::new(q.x / q.z, q.y / q.z)
    }
}

/// Points moved to their centroid and scaled to a mean distance of √2, and the matrix doing it.
fn normaliser(points: &[Vector2<f64>]) -> Option<(Vec<Vector2<f64>>, Matrix3<f64>)> {
    let centre = points.iter().sum::<Vector2<f64>>() / points.len() as f64;
    let spread = points.iter().map(|p| (p - centre).norm()).sum::<f64>() / points.len() as f64;
    if spread.is_nan() || spread <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / spread;
    let m = Matrix3::new(s, 0.0, -s * centre.x, 0.0, s, -s * centre.y, 0.0, 0.0, 1.0);
    Some((points.iter().map(|p| (p - centre) * s).collect(), m))
}

/// A rigid transform taking a target's (or board's) coordinates into the camera's:
/// `p_camera = rotation · p_target + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// Six parameters: the rotation vector, then the translation.
    pub fn to_params(&self) -> [f64; 6] {
        let r = self.rotation.scaled_axis();
        [r.x, r.y, r.z, self.translation.x, self.translation.y, self.translation.z]
    }

    pub fn from_params(p: &[f64]) -> Pose {
        Pose { rotation: Rotation3::new(Vector3::new(p[0], p[1], p[2])), translation: Vector3::new(p[3], p[4], p[5]) }
    }

    /// The pose of a plane (z = 0 in its own frame) from its homography to normalised,
    /// undistorted image coordinates: `H ∝ [r1 r2 t]`, the rotation made orthonormal and
    /// the plane put in front of the camera.
    pub fn from_plane_homography(h: &Homography) -> Option<Pose> {
        let m = h.0;
        let (h1, h2, h3) = (m.column(0).into_owned(), m.column(1).into_owned(), m.column(2).into_owned());
        let scale = 2.0 / (h1.norm() + h2.norm());
        if !scale.is_finite() {
            return None;
        }
        let sign = if h3.z * scale < 0.0 { -1.0 } else { 1.0 };
        let (r1, r2, t) = (h1 * scale * sign, h2 * scale * sign, h3 * scale * sign);
        let r3 = r1.cross(&r2);
        let approx = Matrix3::from_columns(&[r1, r2, r3]);
        let svd = approx.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        let mut r = u * v_t;
        if r.determinant() < 0.0 {
            let mut u = u;
            u.column_mut(2).neg_mut();
            r = u * v_t;
        }
        Some(Pose { rotation: Rotation3::from_matrix_unchecked(r), translation: t })
    }

    /// The other pose a small square target could have from nearly the same image: its
    /// normal reflected about the line of sight to its centre (a half-turn about that line
    /// composed with a half-turn of the target in its own plane).
    pub fn mirrored_about_line_of_sight(&self) -> Pose {
        let sight = self.translation.normalize();
        let about_sight = Rotation3::new(sight * std::f64::consts::PI);
        let in_plane = Rotation3::new(Vector3::z() * std::f64::consts::PI);
        Pose { rotation: about_sight * self.rotation * in_plane, translation: self.translation }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_homography_through_four_points_maps_a_fifth_exactly() {
        let truth = Homography(Matrix3::new(2.0, 0.3, 10.0, -0.2, 1.5, 5.0, 0.001, 0.002, 1.0));
        let from: Vec<Vector2<f64>> =
            [(0.0, 0.0), (100.0, 0.0), (100.0, 80.0), (0.0, 80.0)].iter().map(|&(x, y)| Vector2::new(x, y)).collect();
        let to: Vec<Vector2<f64>> = from.iter().map(|p| truth.apply(p)).collect();
        let h = Homography::from_points(&from, &to).unwrap();
        let probe = Vector2::new(37.0, 61.0);
        assert!((h.apply(&probe) - truth.apply(&probe)).norm() < 1e-9);
    }

    #[test]
    fn the_pose_of_a_plane_comes_back_from_its_homography() {
        let truth = Pose {
            rotation: Rotation3::new(Vector3::new(0.3, -0.2, 0.1)),
            translation: Vector3::new(0.05, -0.02, 0.6),
        };
        let r = truth.rotation.matrix();
        let m = Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), truth.translation]) * -3.0;
        let pose = Pose::from_plane_homography(&Homography(m)).unwrap();
        assert!((pose.translation - truth.translation).norm() < 1e-12);
        assert!(pose.rotation.angle_to(&truth.rotation) < 1e-12);
        // The mirrored pose keeps the centre and reflects the normal about the line of sight.
        let other = pose.mirrored_about_line_of_sight();
        let (n, n2, v) = (pose.rotation * Vector3::z(), other.rotation * Vector3::z(), pose.translation.normalize());
        assert!((n2 - (2.0 * n.dot(&v) * v - n)).norm() < 1e-12);
    }
}
