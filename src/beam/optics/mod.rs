//! Predicted beams from physical optics: a complex field reported by Zemax's physical-optics
//! propagation (a ZBF file) on one surface, propagated by brute-force Rayleigh–Sommerfeld
//! summation onto a grid of points on the next mirror's surface, which may be tilted and
//! curved (Fourier methods need parallel planes). Angular-spectrum propagation (rustfft)
//! and analytic Gaussian beams are the cross-checks.
//!
//! Units: metres and radians throughout; fields carry their wavelength. Phase convention
//! e^{+i(kr − ωt)}: a field propagating along +z has phase +kz.

pub mod angular;
pub mod contour;
pub mod field;
pub mod gaussian;
pub mod predict;
pub mod rs;
pub mod sincos;
pub mod zbf;

pub use rustfft::num_complex::Complex64;
