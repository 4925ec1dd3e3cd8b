//! Zemax beam files (ZBF), as written by OpticStudio's physical-optics propagation:
//! five little-endian i32 (version, nx, ny, is-polarised, units code 0–3 = mm/cm/in/m) and
//! 16 unused bytes, then
//! - format version 1: twelve f64 (dx, dy, then per direction x and y the pilot beam's z
//!   position, Rayleigh distance and waist, then wavelength, background index, receiver and
//!   system efficiency) and 64 unused bytes (field data at byte 196);
//! - format version 0 (older OpticStudio): ten f64 — dx, dy, x position, x Rayleigh range,
//!   wavelength, y position, y Rayleigh range, y waist, x waist, index — with no
//!   efficiencies and no padding (field data at byte 116);
//!
//! then Ex — and Ey for polarised files — as nx·ny interleaved (re, im) f64 with x varying
//! fastest (Fortran order). Lengths, including the wavelength, are in the file's units.
//! Files are written in version 1.
//!
//! Field order checked against two public readers (OpticStudio's own description as
//! reproduced in pyzdde's `readBeamFile` and Tidy3D's `read_zbf`): both read x fastest.

use std::path::Path;

use ndarray::Array2;

use crate::beam::optics::field::{Placement, SampledField};
use crate::beam::optics::Complex64;
use crate::error::{Error, Location, Result};

/// Length units of a beam file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    Millimetre,
    Centimetre,
    Inch,
    Metre,
}

impl LengthUnit {
    fn from_code(code: i32) -> Option<LengthUnit> {
        [LengthUnit::Millimetre, LengthUnit::Centimetre, LengthUnit::Inch, LengthUnit::Metre]
            .get(usize::try_from(code).ok()?)
            .copied()
    }

    fn code(self) -> i32 {
        self as i32
    }

    /// Metres per unit.
    pub fn metres(self) -> f64 {
        match self {
            LengthUnit::Millimetre => 1e-3,
            LengthUnit::Centimetre => 1e-2,
            LengthUnit::Inch => 0.0254,
            LengthUnit::Metre => 1.0,
        }
    }
}

/// The pilot Gaussian beam Zemax tracks along with the field, per direction.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pilot {
    pub z_position: f64,
    pub rayleigh: f64,
    pub waist: f64,
}

/// A beam file's contents, lengths in the file's units.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamFile {
    pub unit: LengthUnit,
    pub dx: f64,
    pub dy: f64,
    pub pilot: [Pilot; 2],
    pub wavelength: f64,
    pub index: f64,
    pub receiver_efficiency: f64,
    pub system_efficiency: f64,
    /// `[ny, nx]`: row iy, column ix.
    pub ex: Array2<Complex64>,
    pub ey: Option<Array2<Complex64>>,
}

const VERSION: i32 = 1;
const HEADER_BYTES: usize = 20 + 16 + 96 + 64;
/// Version 0 ends its header after ten doubles.
const HEADER_BYTES_V0: usize = 20 + 16 + 80;

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn i32(&mut self) -> i32 {
        let v = i32::from_le_bytes(self.bytes[self.at..self.at + 4].try_into().expect("4 bytes"));
        self.at += 4;
        v
    }

    fn f64(&mut self) -> f64 {
        let v = f64::from_le_bytes(self.bytes[self.at..self.at + 8].try_into().expect("8 bytes"));
        self.at += 8;
        v
    }

    fn field(&mut self, nx: usize, ny: usize) -> Array2<Complex64> {
        let mut data = Array2::<Complex64>::zeros((ny, nx));
        for iy in 0..ny {
            for ix in 0..nx {
                let re = self.f64();
                data[[iy, ix]] = Complex64::new(re, self.f64());
            }
        }
        data
    }
}

impl BeamFile {
    /// Reads a beam file; every inconsistency names the file and the field.
    pub fn read(path: &Path) -> Result<BeamFile> {
        let bytes = std::fs::read(path).map_err(|e| Error::reading(path, e))?;
        let at = |field: &str| Location::file(path).at_column(field);
        if bytes.len() < HEADER_BYTES_V0 {
            return Err(Error::input(
                Location::file(path),
                format!("{} bytes: shorter than the {HEADER_BYTES_V0}-byte ZBF header", bytes.len()),
            ));
        }
        let mut r = Reader { bytes: &bytes, at: 0 };
        let (version, nx, ny, polarised, units) = (r.i32(), r.i32(), r.i32(), r.i32(), r.i32());
        let header_bytes = match version {
            0 => HEADER_BYTES_V0,
            1 => HEADER_BYTES,
            _ => {
                return Err(Error::input(at("version"), format!("format version {version}; versions 0 and 1 are read")))
            }
        };
        if bytes.len() < header_bytes {
            return Err(Error::input(
                Location::file(path),
                format!(
                    "{} bytes: shorter than the {header_bytes}-byte header of a version-{version} ZBF",
                    bytes.len()
                ),
            ));
        }
        let size = |n: i32, name: &str| {
            usize::try_from(n)
                .ok()
                .filter(|&n| (1..=1 << 14).contains(&n))
                .ok_or_else(|| Error::input(at(name), format!("{n} samples: expected 1 to 16384")))
        };
        let (nx, ny) = (size(nx, "nx")?, size(ny, "ny")?);
        let unit = LengthUnit::from_code(units).ok_or_else(|| {
            Error::input(at("units"), format!("unit code {units}: expected 0 (mm), 1 (cm), 2 (in) or 3 (m)"))
        })?;
        let polarised = match polarised {
            0 => false,
            1 => true,
            other => return Err(Error::input(at("ispol"), format!("{other}: expected 0 or 1"))),
        };
        r.at += 16;
        let (dx, dy) = (r.f64(), r.f64());
        let mut pilot = [Pilot::default(); 2];
        let (wavelength, index, receiver_efficiency, system_efficiency);
        if version == 0 {
            let (x_position, x_rayleigh) = (r.f64(), r.f64());
            wavelength = r.f64();
            let (y_position, y_rayleigh, y_waist, x_waist) = (r.f64(), r.f64(), r.f64(), r.f64());
            index = r.f64();
            pilot = [
                Pilot { z_position: x_position, rayleigh: x_rayleigh, waist: x_waist },
                Pilot { z_position: y_position, rayleigh: y_rayleigh, waist: y_waist },
            ];
            (receiver_efficiency, system_efficiency) = (0.0, 0.0);
        } else {
            for p in &mut pilot {
                *p = Pilot { z_position: r.f64(), rayleigh: r.f64(), waist: r.f64() };
            }
            (wavelength, index, receiver_efficiency, system_efficiency) = (r.f64(), r.f64(), r.f64(), r.f64());
            r.at += 64;
        }
        let fields = if polarised { 2 } else { 1 };
        let expected = header_bytes + fields * nx * ny * 16;
        if bytes.len() != expected {
            return Err(Error::input(
                Location::file(path),
                format!(
                    "{} bytes: a {}{nx} × {ny} beam file of format version {version} has {expected}",
                    bytes.len(),
                    if polarised { "polarised " } else { "" }
                ),
            ));
        }
        for (value, name) in [(dx, "dx"), (dy, "dy")] {
            // A sample spacing beyond a metre is no optical field; 1e300 would overflow
            // every coordinate computed from it.
            if !(value.is_finite() && value > 0.0 && value * unit.metres() <= 1.0) {
                return Err(Error::input(
                    at(name),
                    format!("grid spacing {value}: expected a positive length of at most 1 m"),
                ));
            }
        }
        let metres = wavelength * unit.metres();
        if !(1e-7..=0.1).contains(&metres) {
            return Err(Error::input(
                at("wavelength"),
                format!("{wavelength} file units = {metres} m: expected 100 nm to 10 cm"),
            ));
        }
        let ex = r.field(nx, ny);
        let ey = polarised.then(|| r.field(nx, ny));
        // Amplitudes must be finite, and small enough that |E|² summed over the grid stays
        // finite: a NaN would otherwise turn the whole propagated field into NaN (or zero).
        for (field, name) in std::iter::once((&ex, "Ex")).chain(ey.as_ref().map(|e| (e, "Ey"))) {
            if let Some((k, v)) =
                field.iter().enumerate().find(|(_, v)| !(v.norm_sqr().is_finite() && v.norm() <= 1e100))
            {
                return Err(Error::input(
                    at(name),
                    format!("sample {} (row {}, column {}) is {v}: expected a finite amplitude", k, k / nx, k % nx),
                ));
            }
        }
        Ok(BeamFile { unit, dx, dy, pilot, wavelength, index, receiver_efficiency, system_efficiency, ex, ey })
    }

    /// Writes the file (via a temporary file renamed into place).
    pub fn write(&self, path: &Path) -> Result<()> {
        let (ny, nx) = self.ex.dim();
        let mut bytes = Vec::with_capacity(HEADER_BYTES + 32 * nx * ny);
        for v in [VERSION, nx as i32, ny as i32, i32::from(self.ey.is_some()), self.unit.code(), 0, 0, 0, 0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let mut doubles = vec![self.dx, self.dy];
        for p in &self.pilot {
            doubles.extend([p.z_position, p.rayleigh, p.waist]);
        }
        doubles.extend([self.wavelength, self.index, self.receiver_efficiency, self.system_efficiency]);
        doubles.extend([0.0; 8]);
        for field in std::iter::once(&self.ex).chain(self.ey.as_ref()) {
            // Row-major [iy, ix] iteration is x fastest, the file's order.
            doubles.extend(field.iter().flat_map(|c| [c.re, c.im]));
        }
        for d in doubles {
            bytes.extend_from_slice(&d.to_le_bytes());
        }
        crate::csvio::write_atomically(path, |out| out.write_all(&bytes))
    }

    /// The field components as sampled fields in metres, placed by `placement`.
    pub fn fields(&self, placement: Placement) -> Vec<SampledField> {
        let m = self.unit.metres();
        std::iter::once(&self.ex)
            .chain(self.ey.as_ref())
            .map(|data| SampledField {
                dx: self.dx * m,
                dy: self.dy * m,
                wavelength: self.wavelength * m,
                data: data.clone(),
                placement,
            })
            .collect()
    }

    /// A single-component file in metres holding `field`.
    pub fn from_field(field: &SampledField) -> BeamFile {
        BeamFile {
            unit: LengthUnit::Metre,
            dx: field.dx,
            dy: field.dy,
            pilot: [Pilot::default(); 2],
            wavelength: field.wavelength,
            index: 1.0,
            receiver_efficiency: 0.0,
            system_efficiency: 0.0,
            ex: field.data.clone(),
            ey: None,
        }
    }
}
