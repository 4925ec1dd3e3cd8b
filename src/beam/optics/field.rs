//! Sampled complex fields on planes placed in 3-D, and target surfaces as grids of 3-D
//! points (a plane at any tilt, or a sampled sag for powered mirrors).
//!
//! A plane's local frame has its samples at (x, y, 0) and its normal along local +z; the
//! placement maps local to global coordinates: p = origin + R · p_local. For a Zemax field
//! the local frame is the chief-ray frame of the surface it was saved at.

use nalgebra::{Rotation3, Vector3};
use ndarray::Array2;
use serde::Deserialize;

use crate::beam::optics::Complex64;

/// Where a local frame sits in global coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub origin: Vector3<f64>,
    pub rotation: Rotation3<f64>,
}

impl Placement {
    pub fn identity() -> Placement {
        Placement { origin: Vector3::zeros(), rotation: Rotation3::identity() }
    }

    /// Origin and rotations about the global x, then y, then z axes (radians).
    pub fn from_angles(origin: [f64; 3], angles: [f64; 3]) -> Placement {
        Placement {
            origin: Vector3::from(origin),
            rotation: Rotation3::from_euler_angles(angles[0], angles[1], angles[2]),
        }
    }

    pub fn to_global(&self, local: Vector3<f64>) -> Vector3<f64> {
        self.origin + self.rotation * local
    }

    /// The frame's +z axis in global coordinates.
    pub fn normal(&self) -> Vector3<f64> {
        self.rotation * Vector3::z()
    }
}

/// A complex scalar field sampled on a regular grid of a plane: `data[[iy, ix]]` at local
/// x = (ix − nx/2)·dx, y = (iy − ny/2)·dy (the grid centre is sample nx/2, as in Zemax).
#[derive(Debug, Clone, PartialEq)]
pub struct SampledField {
    pub dx: f64,
    pub dy: f64,
    pub wavelength: f64,
    pub data: Array2<Complex64>,
    pub placement: Placement,
}

impl SampledField {
    pub fn nx(&self) -> usize {
        self.data.ncols()
    }

    pub fn ny(&self) -> usize {
        self.data.nrows()
    }

    /// Local coordinates of sample (ix, iy).
    pub fn local(&self, ix: usize, iy: usize) -> (f64, f64) {
        ((ix as f64 - (self.nx() / 2) as f64) * self.dx, (iy as f64 - (self.ny() / 2) as f64) * self.dy)
    }

    /// Σ|E|² dA: the power through the plane.
    pub fn power(&self) -> f64 {
        self.data.iter().map(|e| e.norm_sqr()).sum::<f64>() * self.dx * self.dy
    }

    pub fn wavenumber(&self) -> f64 {
        2.0 * std::f64::consts::PI / self.wavelength
    }
}

/// The shape of a target surface in its local frame: z = sag(u, v).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Sag {
    Plane,
    /// A conic of vertex radius `radius` (m; positive: centre of curvature at +z) and conic
    /// constant `conic` (0 sphere, −1 paraboloid).
    Conic {
        radius: f64,
        #[serde(default)]
        conic: f64,
    },
}

impl Sag {
    /// The sag at (u, v), or None where the surface does not exist there (beyond a conic's
    /// aperture, where (1 + k)·c²·r² > 1) or is not a finite height.
    pub fn height(&self, u: f64, v: f64) -> Option<f64> {
        if let Sag::Conic { radius, conic } = *self {
            let c = 1.0 / radius;
            // Written so that an overflowing c² counts as beyond the aperture, not as NaN.
            let reach = (1.0 + conic) * (c * c) * (u * u + v * v);
            if reach > 1.0 || reach.is_nan() {
                return None;
            }
        }
        Some(self.at(u, v)).filter(|z| z.is_finite())
    }

    pub fn at(&self, u: f64, v: f64) -> f64 {
        match *self {
            Sag::Plane => 0.0,
            Sag::Conic { radius, conic } => {
                let c = 1.0 / radius;
                let r2 = u * u + v * v;
                c * r2 / (1.0 + (1.0 - (1.0 + conic) * c * c * r2).max(0.0).sqrt())
            }
        }
    }
}

/// A grid of points on a surface: `nu × nv` samples at local (u, v) = ((iu − (nu−1)/2)·du,
/// (iv − (nv−1)/2)·dv) plus an offset, lifted onto the sag and placed in 3-D.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceGrid {
    pub placement: Placement,
    pub sag: Sag,
    pub nu: usize,
    pub nv: usize,
    pub du: f64,
    pub dv: f64,
    /// Local (u, v) of the grid's centre.
    pub center: (f64, f64),
}

impl SurfaceGrid {
    /// Local (u, v) of point (iu, iv).
    pub fn local(&self, iu: usize, iv: usize) -> (f64, f64) {
        (
            self.center.0 + (iu as f64 - (self.nu as f64 - 1.0) / 2.0) * self.du,
            self.center.1 + (iv as f64 - (self.nv as f64 - 1.0) / 2.0) * self.dv,
        )
    }

    /// Every point in global coordinates, row by row (v outer, u inner).
    pub fn points(&self) -> Vec<Vector3<f64>> {
        (0..self.nv)
            .flat_map(|iv| (0..self.nu).map(move |iu| (iu, iv)))
            .map(|(iu, iv)| {
                let (u, v) = self.local(iu, iv);
                self.placement.to_global(Vector3::new(u, v, self.sag.at(u, v)))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spherical_sag_is_the_cap_height_and_a_paraboloid_is_r_squared_over_2r() {
        let sphere = Sag::Conic { radius: 2.0, conic: 0.0 };
        let r: f64 = 0.3;
        assert!((sphere.at(0.3, 0.0) - (2.0 - (4.0 - r * r).sqrt())).abs() < 1e-15);
        let paraboloid = Sag::Conic { radius: 2.0, conic: -1.0 };
        assert!((paraboloid.at(0.18, 0.24) - 0.09 / 4.0).abs() < 1e-15);
        assert_eq!(Sag::Plane.at(1.0, 1.0), 0.0);
    }

    #[test]
    fn a_tilted_grid_lies_in_its_plane_and_keeps_its_pitch() {
        let grid = SurfaceGrid {
            placement: Placement::from_angles([0.1, 0.0, 0.5], [0.0, 0.3, 0.0]),
            sag: Sag::Plane,
            nu: 3,
            nv: 2,
            du: 0.01,
            dv: 0.02,
            center: (0.0, 0.0),
        };
        let points = grid.points();
        let normal = grid.placement.normal();
        for p in &points {
            assert!((p - grid.placement.origin).dot(&normal).abs() < 1e-15);
        }
        assert!(((points[1] - points[0]).norm() - 0.01).abs() < 1e-15);
        assert!(((points[3] - points[0]).norm() - 0.02).abs() < 1e-15);
    }
}
