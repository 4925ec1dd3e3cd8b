//! Grey-level images: the one place photographs are decoded (JPEG or PNG, EXIF orientation
//! ignored as the reference's OpenCV reads them) and sampled between pixels.

use std::io::BufRead;
use std::path::Path;

use crate::error::{Error, Location, Result};

/// A grey-level image, row-major from the top-left.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// Largest photograph accepted (pixels): 100 MP, four times a 24 MP camera's frame.
pub const MAX_PIXELS: u64 = 100_000_000;

impl Raster {
    /// Decodes a photograph to grey, checking its declared size before any pixel is
    /// allocated; a file that is not a JPEG or PNG is an error naming it.
    pub fn load(path: &Path) -> Result<Raster> {
        let bad = |message: String| Error::input(Location::file(path), message);
        let file = std::fs::File::open(path).map_err(|e| Error::reading(path, e))?;
        let mut reader = std::io::BufReader::new(file);
        let head = reader.fill_buf().map_err(|e| Error::reading(path, e))?;
        let format = match head {
            [0xFF, 0xD8, 0xFF, ..] => image::ImageFormat::Jpeg,
            [0x89, b'P', b'N', b'G', ..] => image::ImageFormat::Png,
            _ => return Err(bad("not a JPEG or PNG photograph (its first bytes are neither)".into())),
        };
        let decoder = image::io::Reader::with_format(reader, format);
        let (width, height) = {
            let probe = std::io::BufReader::new(std::fs::File::open(path).map_err(|e| Error::reading(path, e))?);
            image::io::Reader::with_format(probe, format)
                .into_dimensions()
                .map_err(|e| bad(format!("unreadable {format:?} header: {e}")))?
        };
        if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_PIXELS {
            return Err(bad(format!("a {width} × {height} px image: 1 px to {} MP accepted", MAX_PIXELS / 1_000_000)));
        }
        let mut decoder = decoder;
        let mut limits = image::io::Limits::default();
        limits.max_image_width = Some(width);
        limits.max_image_height = Some(height);
        limits.max_alloc = Some(MAX_PIXELS * 8);
        decoder.limits(limits);
        let picture = decoder.decode().map_err(|e| bad(format!("undecodable {format:?}: {e}")))?;
        let grey = picture.into_luma8();
        Ok(Raster { width: grey.width() as usize, height: grey.height() as usize, pixels: grey.into_raw() })
    }

    /// The value at integer pixel (x, y), clamped to the image.
    #[inline]
    pub fn at(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        f32::from(self.pixels[y * self.width + x])
    }

    /// Bilinear interpolation at (x, y) in pixel coordinates (pixel centres at integers).
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> f32 {
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let (x0, y0) = (x0 as isize, y0 as isize);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x0 + 1, y0) * fx;
        let bottom = self.at(x0, y0 + 1) * (1.0 - fx) + self.at(x0 + 1, y0 + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    /// Whether (x, y) lies at least `margin` pixels inside the image.
    pub fn inside(&self, x: f64, y: f64, margin: f64) -> bool {
        x >= margin && y >= margin && x <= self.width as f64 - 1.0 - margin && y <= self.height as f64 - 1.0 - margin
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_sampling_interpolates_between_pixel_centres() {
        let r = Raster { width: 2, height: 2, pixels: vec![0, 100, 200, 50] };
        assert_eq!(r.sample(0.0, 0.0), 0.0);
        assert_eq!(r.sample(0.5, 0.0), 50.0);
        assert_eq!(r.sample(0.5, 0.5), 87.5);
        assert_eq!(r.sample(5.0, -3.0), 100.0, "clamped outside");
    }

    #[test]
    fn a_file_that_is_not_a_photograph_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notes.jpg");
        std::fs::write(&path, b"shopping list").unwrap();
        let message = Raster::load(&path).unwrap_err().to_string();
        assert!(message.contains("notes.jpg") && message.contains("not a JPEG or PNG"), "{message}");
        let truncated = dir.path().join("cut.png");
        std::fs::write(&truncated, [0x89, b'P', b'N', b'G', 13, 10, 26, 10, 0, 0]).unwrap();
        let message = Raster::load(&truncated).unwrap_err().to_string();
        assert!(message.contains("cut.png"), "{message}");
    }
}
