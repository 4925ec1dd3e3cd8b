//! Angular-spectrum propagation between parallel planes (rustfft): zero-pad the field,
//! transform, multiply by H = e^{i z √(k² − k_x² − k_y²)} (evanescent components decay),
//! transform back. The transfer function is band-limited as Matsushima & Shimobaba (2009)
//! prescribe, |f| < 1/(λ √((2Δf z)² + 1)), so its phase is never under-sampled; when that
//! limit cuts below the grid's Nyquist frequency, or the result reaches the padded grid's
//! edge (wrap-around), a warning says so.

use ndarray::Array2;
use rustfft::FftPlanner;

use crate::beam::optics::field::{Placement, SampledField};
use crate::beam::optics::Complex64;

/// A propagated field with what the sampling checks found.
#[derive(Debug, Clone)]
pub struct Propagated {
    pub field: SampledField,
    pub warnings: Vec<String>,
}

fn transpose(data: &[Complex64], rows: usize, cols: usize) -> Vec<Complex64> {
    let mut out = vec![Complex64::new(0.0, 0.0); data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

/// Spatial frequency (cycles per metre) of FFT bin `j` of `n` at pitch `d`.
fn frequency(j: usize, n: usize, d: f64) -> f64 {
    let signed = if j < n.div_ceil(2) { j as f64 } else { j as f64 - n as f64 };
    signed / (n as f64 * d)
}

/// Propagates `field` by `z` along its normal; the grid is padded `padding`-fold in each
/// direction and the result keeps the padded grid (same pitch, centred on the same axis).
pub fn propagate(field: &SampledField, z: f64, padding: usize) -> Propagated {
    let (ny, nx) = field.data.dim();
    let (p, q) = (nx * padding.max(1), ny * padding.max(1));
    // Keep sample nx/2 on padded sample p/2 (the grid centre convention).
    let (ox, oy) = (p / 2 - nx / 2, q / 2 - ny / 2);
    let mut buffer = vec![Complex64::new(0.0, 0.0); p * q];
    for ((iy, ix), v) in field.data.indexed_iter() {
        buffer[(iy + oy) * p + ix + ox] = *v;
    }
    let mut planner = FftPlanner::<f64>::new();
    planner.plan_fft_forward(p).process(&mut buffer);
    let mut spectrum = transpose(&buffer, q, p);
    planner.plan_fft_forward(q).process(&mut spectrum);

    let k = field.wavenumber();
    let two_pi = 2.0 * std::f64::consts::PI;
    let limit = |n: usize, d: f64| 1.0 / (field.wavelength * ((2.0 * z / (n as f64 * d)).powi(2) + 1.0).sqrt());
    let (limit_x, limit_y) = (limit(p, field.dx), limit(q, field.dy));
    let mut warnings = Vec::new();
    let (mut kept, mut cut) = (0.0, 0.0);
    for jx in 0..p {
        let fx = frequency(jx, p, field.dx);
        for jy in 0..q {
            let fy = frequency(jy, q, field.dy);
            let value = &mut spectrum[jx * q + jy];
            if fx.abs() > limit_x || fy.abs() > limit_y {
                cut += value.norm_sqr();
                *value = Complex64::new(0.0, 0.0);
                continue;
            }
            kept += value.norm_sqr();
            let kz2 = k * k - two_pi * two_pi * (fx * fx + fy * fy);
            let transfer = if kz2 >= 0.0 {
                Complex64::from_polar(1.0, kz2.sqrt() * z)
            } else {
                Complex64::new((-(-kz2).sqrt() * z).exp(), 0.0)
            };
            *value *= transfer;
        }
    }
    // The band limit only matters if the field has power beyond it.
    if cut > 1e-4 * (kept + cut) {
        let angle = |lim: f64| (lim * field.wavelength).min(1.0).asin().to_degrees();
        warnings.push(format!(
            "the grid under-samples a {z} m propagation: the transfer function is band-limited to {:.2}° × {:.2}° off axis, cutting {:.2} % of the field's angular spectrum; pad more or use Rayleigh-Sommerfeld",
            angle(limit_x),
            angle(limit_y),
            100.0 * cut / (kept + cut)
        ));
    }
    planner.plan_fft_inverse(q).process(&mut spectrum);
    let mut out = transpose(&spectrum, p, q);
    planner.plan_fft_inverse(p).process(&mut out);
    let scale = 1.0 / (p * q) as f64;
    let data = Array2::from_shape_vec((q, p), out.into_iter().map(|v| v * scale).collect()).expect("p × q samples");

    // Wrap-around check: power within the outer twentieth of the padded grid.
    let total: f64 = data.iter().map(|v| v.norm_sqr()).sum();
    let (bx, by) = ((p / 20).max(1), (q / 20).max(1));
    let edge: f64 = data
        .indexed_iter()
        .filter(|((iy, ix), _)| *ix < bx || *ix >= p - bx || *iy < by || *iy >= q - by)
        .map(|(_, v)| v.norm_sqr())
        .sum();
    if total > 0.0 && edge > 1e-4 * total {
        warnings.push(format!(
            "{:.2} % of the propagated power lies at the edge of the padded grid (wrap-around): increase the padding",
            100.0 * edge / total
        ));
    }
    let normal = field.placement.normal();
    let placement = Placement { origin: field.placement.origin + normal * z, rotation: field.placement.rotation };
    Propagated { field: SampledField { data, placement, ..field.clone() }, warnings }
}
