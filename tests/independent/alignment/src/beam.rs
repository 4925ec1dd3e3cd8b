//! The feed's field: an elliptical Gaussian with its waists (w0x ≠ w0y) in the source plane
//! (flat phase there), and its paraxial propagation as a simple-astigmatic Gaussian beam —
//! each axis with its own Rayleigh range — to any point in the feed's chief-ray frame.

/// A simple-astigmatic Gaussian beam whose waists lie in the source plane (ζ = 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Feed {
    /// Wavelength (m).
    pub wavelength: f64,
    /// 1/e² intensity radii at the waist along the source frame's x and y (m).
    pub w0x: f64,
    pub w0y: f64,
}

impl Feed {
    /// Rayleigh range π w0² / λ of a waist.
    pub fn rayleigh(&self, w0: f64) -> f64 {
        std::f64::consts::PI * w0 * w0 / self.wavelength
    }

    /// The 1/e² intensity radius w(ζ) = w0 √(1 + (ζ/zR)²) of one axis.
    pub fn radius(&self, w0: f64, zeta: f64) -> f64 {
        w0 * (1.0 + (zeta / self.rayleigh(w0)).powi(2)).sqrt()
    }

    /// The complex field at the source plane (amplitude 1 on axis, flat phase).
    pub fn source_field(&self, x: f64, y: f64) -> f64 {
        (-(x / self.w0x).powi(2) - (y / self.w0y).powi(2)).exp()
    }

    /// Paraxial intensity at (ξ, η, ζ) in the feed's frame (ζ along the chief ray), with the
    /// on-axis source intensity 1: power is conserved, so it falls as w0x w0y / (wx wy).
    pub fn intensity(&self, local: [f64; 3]) -> f64 {
        let [xi, eta, zeta] = local;
        if zeta <= 0.0 {
            return 0.0;
        }
        let (wx, wy) = (self.radius(self.w0x, zeta), self.radius(self.w0y, zeta));
        self.w0x * self.w0y / (wx * wy) * (-2.0 * (xi / wx).powi(2) - 2.0 * (eta / wy).powi(2)).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 1/e² radius (twice the rms of |E|²) of a 1-D Gaussian field of waist `w0`
    /// propagated `z` by direct quadrature of the 1-D Fresnel integral — a numerical check of
    /// w(z) and of zR = π w0²/λ that shares nothing with the closed form.
    fn fresnel_radius(w0: f64, wavelength: f64, z: f64) -> f64 {
        let k = 2.0 * std::f64::consts::PI / wavelength;
        let (n_src, half_src) = (4001, 5.0 * w0);
        let ds = 2.0 * half_src / (n_src - 1) as f64;
        let w_far = wavelength * z / (std::f64::consts::PI * w0) + w0;
        let (n_obs, half_obs) = (801, 4.0 * w_far);
        let dobs = 2.0 * half_obs / (n_obs - 1) as f64;
        let (mut m0, mut m2) = (0.0, 0.0);
        for j in 0..n_obs {
            let x = -half_obs + j as f64 * dobs;
            let (mut re, mut im) = (0.0, 0.0);
            for i in 0..n_src {
                let s = -half_src + i as f64 * ds;
                let a = (-(s / w0).powi(2)).exp();
                let phase = k * (x - s).powi(2) / (2.0 * z);
                re += a * phase.cos();
                im += a * phase.sin();
            }
            let i2 = re * re + im * im;
            m0 += i2;
            m2 += i2 * x * x;
        }
        2.0 * (m2 / m0).sqrt()
    }

    #[test]
    fn the_beam_radius_follows_the_fresnel_integral() {
        let feed = Feed { wavelength: 1.2e-3, w0x: 8e-3, w0y: 6e-3 };
        for (w0, z) in [(feed.w0x, 0.45), (feed.w0y, 0.45), (feed.w0y, 0.1)] {
            let numeric = fresnel_radius(w0, feed.wavelength, z);
            let closed = feed.radius(w0, z);
            assert!((numeric / closed - 1.0).abs() < 2e-3, "w0 {w0}, z {z}: {numeric} vs {closed}");
        }
    }

    #[test]
    fn intensity_is_separable_and_conserves_power() {
        let feed = Feed { wavelength: 1.2e-3, w0x: 8e-3, w0y: 6e-3 };
        let z = 0.45;
        let (wx, wy) = (feed.radius(feed.w0x, z), feed.radius(feed.w0y, z));
        let on_axis = feed.intensity([0.0, 0.0, z]);
        assert!((feed.intensity([wx, 0.0, z]) / on_axis - (-2.0f64).exp()).abs() < 1e-12);
        assert!((feed.intensity([0.0, wy, z]) / on_axis - (-2.0f64).exp()).abs() < 1e-12);
        // ∫ I dA = π wx wy / 2 · I(0) is the same at every ζ.
        let p = |z: f64| feed.intensity([0.0, 0.0, z]) * feed.radius(feed.w0x, z) * feed.radius(feed.w0y, z);
        assert!((p(0.45) / p(1e-9) - 1.0).abs() < 1e-12);
    }
}
