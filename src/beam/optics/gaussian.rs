//! The analytic fundamental-mode (TEM00) Gaussian beam: w(z), R(z) and the Gouy phase, as
//! a source field and as truth for the propagators. Paraxial; z from the waist.

use std::f64::consts::PI;

use ndarray::Array2;

use crate::beam::optics::field::{Placement, SampledField};
use crate::beam::optics::Complex64;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianMode {
    /// 1/e field radius at the waist (m).
    pub waist: f64,
    pub wavelength: f64,
}

impl GaussianMode {
    pub fn rayleigh(&self) -> f64 {
        PI * self.waist * self.waist / self.wavelength
    }

    /// 1/e field radius (1/e² intensity) at z.
    pub fn radius(&self, z: f64) -> f64 {
        self.waist * (1.0 + (z / self.rayleigh()).powi(2)).sqrt()
    }

    /// Radius of curvature of the wavefront at z (infinite at the waist).
    pub fn curvature_radius(&self, z: f64) -> f64 {
        if z == 0.0 {
            f64::INFINITY
        } else {
            z * (1.0 + (self.rayleigh() / z).powi(2))
        }
    }

    pub fn gouy(&self, z: f64) -> f64 {
        (z / self.rayleigh()).atan()
    }

    /// The field at transverse offset (x, y) and distance z from the waist, with unit
    /// amplitude on axis at the waist: (w0/w) e^{−ρ²/w²} e^{i(kz + kρ²/2R − ψ)}.
    pub fn field(&self, x: f64, y: f64, z: f64) -> Complex64 {
        let k = 2.0 * PI / self.wavelength;
        let w = self.radius(z);
        let rho2 = x * x + y * y;
        let curvature = self.curvature_radius(z);
        let phase = k * z + if curvature.is_finite() { k * rho2 / (2.0 * curvature) } else { 0.0 } - self.gouy(z);
        Complex64::from_polar(self.waist / w * (-rho2 / (w * w)).exp(), phase)
    }

    /// The beam sampled on an `n × n` grid of pitch `pitch` at distance z from its waist
    /// (the plane's phase referenced to the axis there), placed by `placement`.
    pub fn sampled(&self, n: usize, pitch: f64, z: f64, placement: Placement) -> SampledField {
        let reference = self.field(0.0, 0.0, z).arg();
        let mut data = Array2::<Complex64>::zeros((n, n));
        let centre = (n / 2) as f64;
        for ((iy, ix), value) in data.indexed_iter_mut() {
            let (x, y) = ((ix as f64 - centre) * pitch, (iy as f64 - centre) * pitch);
            *value = self.field(x, y, z) * Complex64::from_polar(1.0, -reference);
        }
        SampledField { dx: pitch, dy: pitch, wavelength: self.wavelength, data, placement }
    }

    /// Total power Σ|E|² dA = π w0² / 2 (unit axial amplitude at the waist).
    pub fn power(&self) -> f64 {
        PI * self.waist * self.waist / 2.0
    }
}
