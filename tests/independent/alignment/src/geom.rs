//! Small 3-D vector and rotation algebra (right-handed, active rotations) for placing feeds,
//! mirrors and grids; written here so the model shares no geometry code with hotspot.

pub type V3 = [f64; 3];

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A 3 × 3 matrix, rows first. As a placement its columns are the local axes in global
/// coordinates: global = origin + R · local.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct M3(pub [[f64; 3]; 3]);

impl M3 {
    pub const IDENTITY: M3 = M3([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    /// Right-handed rotation by `a` rad about x (y toward z).
    pub fn rx(a: f64) -> M3 {
        let (s, c) = a.sin_cos();
        M3([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    }

    /// Right-handed rotation about y (z toward x).
    pub fn ry(a: f64) -> M3 {
        let (s, c) = a.sin_cos();
        M3([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    }

    /// Right-handed rotation about z (x toward y).
    pub fn rz(a: f64) -> M3 {
        let (s, c) = a.sin_cos();
        M3([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    }

    /// The placement of a surface TOML's `rotation_deg = [about x, then y, then z]`: the
    /// rotation about x applied first, so R = Rz · Ry · Rx.
    pub fn from_xyz_deg(deg: [f64; 3]) -> M3 {
        let [a, b, c] = deg.map(f64::to_radians);
        M3::rz(c).mul(&M3::ry(b)).mul(&M3::rx(a))
    }

    /// The inverse of [`M3::from_xyz_deg`] (β kept in [−90°, 90°]).
    pub fn to_xyz_deg(&self) -> [f64; 3] {
        let r = &self.0;
        let b = (-r[2][0]).clamp(-1.0, 1.0).asin();
        let a = r[2][1].atan2(r[2][2]);
        let c = r[1][0].atan2(r[0][0]);
        [a, b, c].map(f64::to_degrees)
    }

    pub fn mul(&self, o: &M3) -> M3 {
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.0[i][k] * o.0[k][j]).sum();
            }
        }
        M3(m)
    }

    pub fn apply(&self, v: V3) -> V3 {
        let r = &self.0;
        [dot(r[0], v), dot(r[1], v), dot(r[2], v)]
    }

    pub fn transpose(&self) -> M3 {
        let r = &self.0;
        M3([[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]])
    }

    /// Column `i`: the placement's local axis `i` in global coordinates.
    pub fn axis(&self, i: usize) -> V3 {
        [self.0[0][i], self.0[1][i], self.0[2][i]]
    }
}

/// A frame placed in global coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub origin: V3,
    pub rotation: M3,
}

impl Placement {
    pub fn to_global(&self, local: V3) -> V3 {
        add(self.origin, self.rotation.apply(local))
    }

    pub fn to_local(&self, global: V3) -> V3 {
        self.rotation.transpose().apply(sub(global, self.origin))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: V3, b: V3) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn rotations_are_right_handed() {
        let q = std::f64::consts::FRAC_PI_2;
        assert!(close(M3::rz(q).apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        assert!(close(M3::rx(q).apply([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]));
        assert!(close(M3::ry(q).apply([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]));
    }

    #[test]
    fn xyz_angles_round_trip_and_apply_x_first() {
        let deg = [12.0, -33.0, 71.0];
        let r = M3::from_xyz_deg(deg);
        let back = r.to_xyz_deg();
        assert!((0..3).all(|i| (back[i] - deg[i]).abs() < 1e-9), "{back:?}");
        // About x first: y → z, then the z rotation leaves z alone.
        let r = M3::from_xyz_deg([90.0, 0.0, 90.0]);
        assert!(close(r.apply([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]));
        assert!(close(r.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
    }

    #[test]
    fn placements_invert() {
        let p = Placement { origin: [0.1, -0.2, 0.3], rotation: M3::from_xyz_deg([5.0, 25.0, -40.0]) };
        let v = [0.01, 0.02, 0.4];
        assert!(close(p.to_local(p.to_global(v)), v));
        assert!(close(p.rotation.axis(2), p.rotation.apply([0.0, 0.0, 1.0])));
    }
}
