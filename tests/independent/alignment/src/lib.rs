//! An independent forward model for checking `hotspot align`, written from the interface and
//! `docs/formats.md` alone, sharing no code with hotspot: feeds with elliptical Gaussian
//! fields (waists w0x ≠ w0y, flat phase) written as ZBF files; their paraxial (simple
//! astigmatic) Gaussian beams evaluated on the grid of a flat or tilted plane mirror; the
//! footprints fitted by least squares with an elliptical Gaussian in the mapper frame; and
//! the source-assembly and mapper-frame misalignments of the interface applied to them.
//!
//! A check built on it does not need this model's absolute predictions to equal the
//! Rayleigh–Sommerfeld ones: it writes measured = the tool's nominal + (this model's
//! perturbed − this model's nominal), so only the *changes* a misalignment makes — where
//! paraxial optics is accurate — have to agree.

pub mod beam;
pub mod fit;
pub mod geom;
pub mod scene;
pub mod zbf;

pub use beam::Feed;
pub use fit::{axis_angle, axis_difference, fit, Beam};
pub use scene::{centre_of, fits_csv, mapper_view, noisy, shifted, write_fits, Misalignment, Scene, Sigmas, DOFS};

use std::io::Write as _;
use std::path::Path;

/// Writes `bytes` to a temporary name beside `path`, then renames it into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}
