//! The calibration board and loose targets, as TOML and as printable PNGs.
//!
//! The default is the reference's: a ChArUco board of 15 × 20 squares of 12.00 mm with
//! 8.82 mm `DICT_4X4_1000` markers, and single 24.93 mm markers — id 998 for the
//! mapper-frame origin, id 999 for the raft. The board follows OpenCV's (≥ 4.6, not the
//! legacy pattern) layout so boards printed by either read the same: the top-left square is
//! black, markers sit centred in the white squares, their ids counting from `first_id`
//! row by row from the top-left, each drawn with a one-cell black border.
//!
//! ```toml
//! dictionary = "DICT_4X4_1000"
//! squares = [15, 20]        # along x (columns), along y (rows)
//! square_mm = 12.0
//! marker_mm = 8.82
//! first_id = 0
//! targets = [{ id = 998, size_mm = 24.93, name = "origin" }, { id = 999, size_mm = 24.93, name = "raft" }]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::csvio::{parse_toml, write_atomically};
use crate::error::{Error, Result};
use crate::photo::dictionary::Dictionary;
use crate::photo::raster::Raster;

/// A loose single-marker target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub id: u32,
    pub size_mm: f64,
    pub name: String,
}

/// The board file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardSpec {
    pub dictionary: String,
    pub squares: [u32; 2],
    pub square_mm: f64,
    pub marker_mm: f64,
    #[serde(default)]
    pub first_id: u32,
    #[serde(default)]
    pub targets: Vec<Target>,
}

impl Default for BoardSpec {
    fn default() -> Self {
        BoardSpec {
            dictionary: "DICT_4X4_1000".into(),
            squares: [15, 20],
            square_mm: 12.0,
            marker_mm: 8.82,
            first_id: 0,
            targets: vec![
                Target { id: 998, size_mm: 24.93, name: "origin".into() },
                Target { id: 999, size_mm: 24.93, name: "raft".into() },
            ],
        }
    }
}

impl BoardSpec {
    /// Reads a board file, refusing sizes and ids no board can have.
    pub fn read(path: &Path) -> Result<BoardSpec> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let spec: BoardSpec = parse_toml(path, &text)?;
        spec.check().map_err(|m| Error::input(crate::error::Location::file(path), m))?;
        Ok(spec)
    }

    fn check(&self) -> std::result::Result<(), String> {
        let dictionary = self.dictionary()?;
        let [nx, ny] = self.squares;
        if !(2..=100).contains(&nx) || !(2..=100).contains(&ny) {
            return Err(format!("squares {nx} × {ny}: each 2 to 100"));
        }
        if !(self.square_mm.is_finite() && (1.0..=500.0).contains(&self.square_mm)) {
            return Err(format!("square_mm {} must lie in 1 .. 500 mm", self.square_mm));
        }
        if !(self.marker_mm.is_finite() && self.marker_mm > 0.0 && self.marker_mm < self.square_mm) {
            return Err(format!("marker_mm {} must be positive and smaller than square_mm", self.marker_mm));
        }
        let last = self.first_id as usize + self.marker_count();
        if last > dictionary.markers.len() {
            return Err(format!(
                "the board needs ids {} to {}, beyond {} (ids 0 to {})",
                self.first_id,
                last - 1,
                dictionary.name,
                dictionary.markers.len() - 1
            ));
        }
        for t in &self.targets {
            dictionary.marker(t.id).map_err(|e| e.to_string())?;
            if (self.first_id..last as u32).contains(&t.id) {
                return Err(format!("target {} ({}) uses an id the board carries", t.id, t.name));
            }
            if !(t.size_mm.is_finite() && (1.0..=1000.0).contains(&t.size_mm)) {
                return Err(format!("target {} size_mm {} must lie in 1 .. 1000 mm", t.id, t.size_mm));
            }
        }
        Ok(())
    }

    fn dictionary(&self) -> std::result::Result<Dictionary, String> {
        match self.dictionary.as_str() {
            "DICT_4X4_1000" => Ok(Dictionary::dict_4x4_1000()),
            other => Err(format!("dictionary {other:?} is not known (DICT_4X4_1000)")),
        }
    }

    /// Markers on the board: one per white square.
    pub fn marker_count(&self) -> usize {
        let [nx, ny] = self.squares;
        (nx as usize * ny as usize) / 2
    }

    /// The board's size (mm).
    pub fn size_mm(&self) -> (f64, f64) {
        (f64::from(self.squares[0]) * self.square_mm, f64::from(self.squares[1]) * self.square_mm)
    }

    /// Whether the square at (column, row) from the top-left is white (holds a marker).
    pub fn white(column: u32, row: u32) -> bool {
        (column + row) % 2 == 1
    }
}

/// The value a marker of `bits` (size × size, with its one-cell black border) shows at
/// (u, v) in [0, 1)² of its own square.
fn marker_value(bits: &[bool], size: usize, u: f64, v: f64) -> u8 {
    let cells = size + 2;
    let (i, j) = ((v * cells as f64) as usize, (u * cells as f64) as usize);
    if i == 0 || j == 0 || i > size || j > size {
        return 0;
    }
    if bits[(i - 1) * size + (j - 1)] {
        255
    } else {
        0
    }
}

/// The board drawn `px_per_mm` pixels to the millimetre, each pixel sampled at its centre.
pub fn render_board(spec: &BoardSpec, px_per_mm: f64) -> Result<Raster> {
    let dictionary = spec.dictionary().map_err(Error::Rejected)?;
    let (w_mm, h_mm) = spec.size_mm();
    let (width, height) = ((w_mm * px_per_mm).round() as usize, (h_mm * px_per_mm).round() as usize);
    check_size(width, height)?;
    let [nx, _] = spec.squares;
    // Marker id of each white square, counting row by row from the top-left.
    let id_of = |column: u32, row: u32| {
        let before = row * nx + column;
        spec.first_id + before / 2
    };
    let margin = (spec.square_mm - spec.marker_mm) / 2.0;
    let mut pixels = vec![0u8; width * height];
    for (y, line) in pixels.chunks_mut(width).enumerate() {
        let y_mm = (y as f64 + 0.5) * h_mm / height as f64;
        for (x, pixel) in line.iter_mut().enumerate() {
            let x_mm = (x as f64 + 0.5) * w_mm / width as f64;
            let (column, row) = ((x_mm / spec.square_mm) as u32, (y_mm / spec.square_mm) as u32);
            if !BoardSpec::white(column, row) {
                continue;
            }
            let (u_mm, v_mm) =
                (x_mm - f64::from(column) * spec.square_mm - margin, y_mm - f64::from(row) * spec.square_mm - margin);
            *pixel = if (0.0..spec.marker_mm).contains(&u_mm) && (0.0..spec.marker_mm).contains(&v_mm) {
                let bits = dictionary.marker(id_of(column, row))?;
                marker_value(bits, dictionary.size, u_mm / spec.marker_mm, v_mm / spec.marker_mm)
            } else {
                255
            };
        }
    }
    Ok(Raster { width, height, pixels })
}

/// A single marker target drawn `px_per_mm` to the millimetre with a white quiet zone of
/// one marker cell around it (cut along the outside).
pub fn render_target(spec: &BoardSpec, target: &Target, px_per_mm: f64) -> Result<Raster> {
    let dictionary = spec.dictionary().map_err(Error::Rejected)?;
    let bits = dictionary.marker(target.id)?;
    let cell = target.size_mm / (dictionary.size + 2) as f64;
    let side_mm = target.size_mm + 2.0 * cell;
    let side = (side_mm * px_per_mm).round() as usize;
    check_size(side, side)?;
    let mut pixels = vec![255u8; side * side];
    for (y, line) in pixels.chunks_mut(side).enumerate() {
        let v_mm = (y as f64 + 0.5) * side_mm / side as f64 - cell;
        for (x, pixel) in line.iter_mut().enumerate() {
            let u_mm = (x as f64 + 0.5) * side_mm / side as f64 - cell;
            if (0.0..target.size_mm).contains(&u_mm) && (0.0..target.size_mm).contains(&v_mm) {
                *pixel = marker_value(bits, dictionary.size, u_mm / target.size_mm, v_mm / target.size_mm);
            }
        }
    }
    Ok(Raster { width: side, height: side, pixels })
}

/// Largest image drawn (pixels a side): 30 000 is a 1.27 m board at 600 dpi.
const MAX_SIDE: usize = 30_000;

fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(Error::Rejected(format!("a {width} × {height} px image: 1 to {MAX_SIDE} px a side (lower --dpi)")));
    }
    Ok(())
}

/// Writes a raster as an 8-bit grey PNG whose `pHYs` chunk gives its physical resolution,
/// so it prints at its true size.
pub fn write_png(path: &Path, raster: &Raster, px_per_mm: f64) -> Result<()> {
    write_atomically(path, |out| {
        let mut encoder = png::Encoder::new(out, raster.width as u32, raster.height as u32);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        let per_metre = (px_per_mm * 1000.0).round() as u32;
        encoder.set_pixel_dims(Some(png::PixelDimensions { xppu: per_metre, yppu: per_metre, unit: png::Unit::Meter }));
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(&raster.pixels).map_err(std::io::Error::other)
    })
}

/// `hotspot photo board`: the board and each target as PNGs named with their physical size,
/// and the board file they were drawn from.
pub fn write_board_set(spec: &BoardSpec, dpi: f64, out: &Path) -> Result<String> {
    if !(dpi.is_finite() && (50.0..=2400.0).contains(&dpi)) {
        return Err(Error::Rejected(format!("--dpi {dpi} must lie in 50 .. 2400")));
    }
    spec.check().map_err(Error::Rejected)?;
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    let px_per_mm = dpi / 25.4;
    let (w, h) = spec.size_mm();
    let [nx, ny] = spec.squares;
    let mut written: Vec<PathBuf> = Vec::new();
    let board = out.join(format!(
        "charuco_{nx}x{ny}_square{:.2}mm_marker{:.2}mm_{w:.0}x{h:.0}mm.png",
        spec.square_mm, spec.marker_mm
    ));
    write_png(&board, &render_board(spec, px_per_mm)?, px_per_mm)?;
    written.push(board);
    for target in &spec.targets {
        let path = out.join(format!("marker_{}_{}_{:.2}mm.png", target.id, target.name, target.size_mm));
        write_png(&path, &render_target(spec, target, px_per_mm)?, px_per_mm)?;
        written.push(path);
    }
    let toml_path = out.join("board.toml");
    let text = toml::to_string(spec).map_err(|e| Error::Runtime(e.to_string()))?;
    write_atomically(&toml_path, |w| w.write_all(text.as_bytes()))?;
    written.push(toml_path);
    let names: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
    Ok(format!(
        "board {nx} × {ny} squares of {:.2} mm ({w:.0} × {h:.0} mm, {} markers from id {}), {} targets, at {dpi:.0} dpi: print at 100 % (the PNGs carry their resolution)\nwrote {}",
        spec.square_mm,
        spec.marker_count(),
        spec.first_id,
        spec.targets.len(),
        names.join(", ")
    ))
}
