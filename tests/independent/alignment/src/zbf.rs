//! A Zemax POP beam file (ZBF, format version 1) writer and reader, from the layout in
//! `docs/formats.md`: five little-endian i32 (version, nx, ny, polarised, unit code), 16
//! unused bytes, twelve f64 (dx, dy; x position, Rayleigh range, waist; the same for y;
//! wavelength, index, receiver and system efficiency), 64 unused bytes, then Ex as nx·ny
//! interleaved (re, im) f64, x fastest; sample (ix, iy) at ((ix − nx/2)·dx, (iy − ny/2)·dy).
//! This writer uses unit code 3 (metres), so every length in the file is in metres.

use std::path::Path;

use crate::beam::Feed;

pub const HEADER_BYTES: usize = 196;
/// Unit code of metres.
pub const METRES: i32 = 3;

/// A sampled unpolarised field and the pilot beam recorded with it.
#[derive(Clone, Debug, PartialEq)]
pub struct Zbf {
    pub nx: usize,
    pub ny: usize,
    pub dx: f64,
    pub dy: f64,
    /// (position, Rayleigh range, waist) of the pilot beam along x and along y.
    pub pilot_x: [f64; 3],
    pub pilot_y: [f64; 3],
    pub wavelength: f64,
    /// Ex, x fastest.
    pub field: Vec<(f64, f64)>,
}

impl Zbf {
    /// The feed's source-plane field sampled on an n × n grid of pitch `pitch` (m).
    pub fn of_feed(feed: &Feed, n: usize, pitch: f64) -> Zbf {
        let mut field = Vec::with_capacity(n * n);
        for iy in 0..n {
            for ix in 0..n {
                let (x, y) = ((ix as f64 - (n / 2) as f64) * pitch, (iy as f64 - (n / 2) as f64) * pitch);
                field.push((feed.source_field(x, y), 0.0));
            }
        }
        Zbf {
            nx: n,
            ny: n,
            dx: pitch,
            dy: pitch,
            pilot_x: [0.0, feed.rayleigh(feed.w0x), feed.w0x],
            pilot_y: [0.0, feed.rayleigh(feed.w0y), feed.w0y],
            wavelength: feed.wavelength,
            field,
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_BYTES + 16 * self.field.len());
        for v in [1, self.nx as i32, self.ny as i32, 0, METRES] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&[0u8; 16]);
        let [px, rx, wx] = self.pilot_x;
        let [py, ry, wy] = self.pilot_y;
        for v in [self.dx, self.dy, px, rx, wx, py, ry, wy, self.wavelength, 1.0, 1.0, 1.0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&[0u8; 64]);
        for &(re, im) in &self.field {
            out.extend_from_slice(&re.to_le_bytes());
            out.extend_from_slice(&im.to_le_bytes());
        }
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Zbf, String> {
        let i32_at = |k: usize| i32::from_le_bytes(bytes[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        let f64_at = |at: usize| f64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        if bytes.len() < HEADER_BYTES {
            return Err(format!("{} bytes: shorter than the header", bytes.len()));
        }
        if i32_at(0) != 1 || i32_at(3) != 0 || i32_at(4) != METRES {
            return Err("not an unpolarised version-1 file in metres".into());
        }
        let (nx, ny) = (i32_at(1) as usize, i32_at(2) as usize);
        if bytes.len() != HEADER_BYTES + 16 * nx * ny {
            return Err(format!("{} bytes for {nx} × {ny}", bytes.len()));
        }
        let d = |k: usize| f64_at(36 + 8 * k);
        let field = (0..nx * ny).map(|i| (f64_at(HEADER_BYTES + 16 * i), f64_at(HEADER_BYTES + 16 * i + 8))).collect();
        Ok(Zbf {
            nx,
            ny,
            dx: d(0),
            dy: d(1),
            pilot_x: [d(2), d(3), d(4)],
            pilot_y: [d(5), d(6), d(7)],
            wavelength: d(8),
            field,
        })
    }

    /// Writes the file (to a temporary name, then renamed into place).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        crate::write_atomic(path, &self.to_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_field_reads_back_and_has_the_documented_layout() {
        let feed = Feed { wavelength: 1.2e-3, w0x: 8e-3, w0y: 6e-3 };
        let zbf = Zbf::of_feed(&feed, 8, 1.3e-3);
        let bytes = zbf.to_bytes();
        assert_eq!(bytes.len(), 196 + 16 * 64);
        assert_eq!(&bytes[0..4], &1i32.to_le_bytes());
        assert_eq!(&bytes[16..20], &3i32.to_le_bytes());
        assert_eq!(f64::from_le_bytes(bytes[36..44].try_into().unwrap()), 1.3e-3);
        assert_eq!(f64::from_le_bytes(bytes[100..108].try_into().unwrap()), 1.2e-3, "wavelength is the 9th f64");
        assert_eq!(Zbf::from_bytes(&bytes).unwrap(), zbf);
        // The grid centre is sample (n/2, n/2): amplitude 1 there.
        let centre = zbf.field[4 * 8 + 4];
        assert_eq!(centre, (1.0, 0.0));
        let right = zbf.field[4 * 8 + 5].0;
        assert!((right - (-(1.3f64 / 8.0).powi(2)).exp()).abs() < 1e-15);
    }
}
