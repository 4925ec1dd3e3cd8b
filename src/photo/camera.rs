//! The camera model and its file (`camera.toml`): a pinhole with OpenCV's rational
//! distortion (k1 k2 p1 p2 k3 k4 k5 k6), so intrinsics from either tool mean the same.
//!
//! With x = X/Z, y = Y/Z, r² = x² + y²:
//! radial = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶),
//! x' = x·radial + 2 p1 x y + p2 (r² + 2x²), y' = y·radial + p1 (r² + 2y²) + 2 p2 x y,
//! u = fx x' + cx, v = fy y' + cy (pixel centres at integers, origin top-left).

use std::path::Path;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::csvio::{parse_toml, write_atomically};
use crate::error::{Error, Location, Result};

/// Intrinsics and distortion of one camera at one image size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1 k2 p1 p2 k3 k4 k5 k6, OpenCV's order.
    pub distortion: [f64; 8],
}

impl Camera {
    /// A distortion-free camera with its principal point at the image centre, as OpenCV
    /// places it when it is held fixed without a guess.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64) -> Camera {
        Camera {
            width,
            height,
            fx,
            fy,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            distortion: [0.0; 8],
        }
    }

    /// Normalised coordinates (x, y) distorted.
    pub fn distort(&self, x: f64, y: f64) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = self.distortion;
        let r2 = x * x + y * y;
        let (r4, r6) = (r2 * r2, r2 * r2 * r2);
        let radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) / (1.0 + k4 * r2 + k5 * r4 + k6 * r6);
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The pixel a point in the camera frame images to, or None behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z <= 1e-9 {
            return None;
        }
        let d = self.distort(p.x / p.z, p.y / p.z);
        Some(Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy))
    }

    /// Normalised, undistorted coordinates of a pixel: the distortion inverted by Newton's
    /// method on the forward model (numerical Jacobian), from the pixel's own position.
    pub fn undistort(&self, pixel: &Vector2<f64>) -> Vector2<f64> {
        let target = Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        let mut p = target;
        for _ in 0..20 {
            let f = self.distort(p.x, p.y) - target;
            if f.norm() < 1e-14 {
                break;
            }
            let e = 1e-7;
            let jx = (self.distort(p.x + e, p.y) - self.distort(p.x - e, p.y)) / (2.0 * e);
            let jy = (self.distort(p.x, p.y + e) - self.distort(p.x, p.y - e)) / (2.0 * e);
            let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
            let Some(inverse) = j.try_inverse() else { break };
            p -= inverse * f;
        }
        p
    }

    /// Reads `camera.toml` (as `photo calibrate` writes it: this table under `[camera]`).
    pub fn read(path: &Path) -> Result<Camera> {
        #[derive(Deserialize)]
        struct File {
            camera: Camera,
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let file: File = parse_toml(path, &text)?;
        let c = file.camera;
        let at = |field: &str| Location::file(path).at_column(format!("camera.{field}"));
        if !(1..=100_000).contains(&c.width) || !(1..=100_000).contains(&c.height) {
            return Err(Error::input(
                at("width"),
                format!("an image of {} × {} px is not a camera's", c.width, c.height),
            ));
        }
        for (name, value) in [("fx", c.fx), ("fy", c.fy)] {
            if !(value.is_finite() && value > 1.0) {
                return Err(Error::input(at(name), format!("focal length {value} px must be positive")));
            }
        }
        for (name, value) in [("cx", c.cx), ("cy", c.cy)] {
            if !value.is_finite() {
                return Err(Error::input(at(name), format!("principal point {value} is not a number")));
            }
        }
        if c.distortion.iter().any(|d| !d.is_finite()) {
            return Err(Error::input(at("distortion"), "distortion coefficients must be numbers"));
        }
        Ok(c)
    }

    /// Writes the camera (and whatever `extra` tables the caller adds) atomically.
    pub fn write(&self, path: &Path, extra: &str) -> Result<()> {
        #[derive(Serialize)]
        struct File<'a> {
            camera: &'a Camera,
        }
        let text = toml::to_string(&File { camera: self }).map_err(|e| Error::Runtime(e.to_string()))?;
        write_atomically(path, |w| {
            w.write_all(text.as_bytes())?;
            w.write_all(extra.as_bytes())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistortion_inverts_the_rational_model() {
        let mut camera = Camera::pinhole(4032, 3024, 3000.0, 3000.0);
        camera.distortion = [0.12, -0.3, 0.001, -0.0005, 0.1, 0.05, -0.02, 0.04];
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.6, 0.45), (0.65, 0.49)] {
            let pixel = camera.project(&Vector3::new(x, y, 1.0)).unwrap();
            let back = camera.undistort(&pixel);
            assert!((back - Vector2::new(x, y)).norm() < 1e-10, "({x}, {y}) → {back:?}");
        }
        // Without distortion the model is the pinhole: a point at (0.1, 0) lies 300 px right of centre.
        let plain = Camera::pinhole(4032, 3024, 3000.0, 3000.0);
        assert_eq!(plain.project(&Vector3::new(0.1, 0.0, 1.0)).unwrap(), Vector2::new(2015.5 + 300.0, 1511.5));
    }
}
