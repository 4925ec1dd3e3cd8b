//! The mapper's frame and raft: corner eyelets, the hotspot geometry CSV, and the
//! mirror presets (K1, K2, K3, F1, P1 and the lab breadboards).
//!
//! Mapper frame (docs/formats.md): origin at the SW corner of the mirror, +x along the lower
//! jaw toward SE, +y toward the north jaw, metres. A preset's mirror envelope spans
//! `[0, envelope_x] x [0, envelope_y]` in that frame.

use std::fmt;
use std::path::Path;

use nalgebra::Vector2;

use crate::csvio::CsvTable;
use crate::error::{Error, Location, Result};

pub type Point = Vector2<f64>;

/// Largest coordinate accepted anywhere in the mapper frame (m).
pub const LARGEST_M: f64 = 100.0;
/// The four corners, in the order used for every per-axis array in the crate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Corner {
    Sw,
    Nw,
    Ne,
    Se,
}

impl Corner {
    pub const ALL: [Corner; 4] = [Corner::Sw, Corner::Nw, Corner::Ne, Corner::Se];

    pub fn name(self) -> &'static str {
        match self {
            Corner::Sw => "sw",
            Corner::Nw => "nw",
            Corner::Ne => "ne",
            Corner::Se => "se",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    /// Signs of the raft eyelet offset from the raft centre: (±w/2, ±h/2).
    fn offset_signs(self) -> (f64, f64) {
        match self {
            Corner::Sw => (-1.0, -1.0),
            Corner::Nw => (-1.0, 1.0),
            Corner::Ne => (1.0, 1.0),
            Corner::Se => (1.0, -1.0),
        }
    }
}

impl fmt::Display for Corner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The mirror a frame is clamped to, when known.
#[derive(Debug, Clone, PartialEq)]
pub struct Mirror {
    pub name: String,
    pub width_m: f64,
    pub height_m: f64,
}

impl Mirror {
    pub fn center(&self) -> Point {
        Point::new(self.width_m / 2.0, self.height_m / 2.0)
    }
}

/// Frame eyelets and raft size: everything the kinematics needs about the mechanism.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// Frame eyelet positions, indexed by [`Corner::index`].
    pub frame: [Point; 4],
    /// Raft eyelet separation along x (m).
    pub raft_width: f64,
    /// Raft eyelet separation along y (m).
    pub raft_height: f64,
    pub mirror: Option<Mirror>,
}

/// A preset: name, embedded CSV, and whether the reference uses the centre emitter only.
struct Preset {
    name: &'static str,
    csv: &'static str,
}

const PRESETS: &[Preset] = &[
    Preset { name: "K1", csv: include_str!("../data/geometry/K1.csv") },
    Preset { name: "K2", csv: include_str!("../data/geometry/K2.csv") },
    Preset { name: "K3", csv: include_str!("../data/geometry/K3.csv") },
    Preset { name: "F1", csv: include_str!("../data/geometry/F1.csv") },
    Preset { name: "P1", csv: include_str!("../data/geometry/P1.csv") },
    Preset { name: "breadboard24", csv: include_str!("../data/geometry/breadboard24.csv") },
    Preset { name: "breadboard25", csv: include_str!("../data/geometry/breadboard25.csv") },
];

const GEOMETRY_COLUMNS: [&str; 10] = ["sw_0", "sw_1", "nw_0", "nw_1", "se_0", "se_1", "ne_0", "ne_1", "w", "h"];

impl Geometry {
    /// Names of the embedded presets.
    pub fn preset_names() -> Vec<&'static str> {
        PRESETS.iter().map(|p| p.name).collect()
    }

    /// An embedded preset by (case-insensitive) name.
    pub fn preset(name: &str) -> Option<Geometry> {
        let preset = PRESETS.iter().find(|p| p.name.eq_ignore_ascii_case(name))?;
        let source = format!("<preset {}>", preset.name);
        let table = CsvTable::parse(Path::new(&source), preset.csv.as_bytes()).ok()?;
        Geometry::from_table(&table).ok()
    }

    /// A preset name or a path to a geometry CSV.
    pub fn load(spec: &str) -> Result<Geometry> {
        let path = Path::new(spec);
        if !path.exists() {
            if let Some(geometry) = Geometry::preset(spec) {
                return Ok(geometry);
            }
            return Err(Error::input(
                Location::file(path),
                format!(
                    "no such geometry file, and not a preset name (presets: {})",
                    Geometry::preset_names().join(", ")
                ),
            ));
        }
        Geometry::from_csv(path)
    }

    /// Reads the hotspot geometry CSV (one data row; extra columns ignored, except the
    /// optional `mirror,envelope_x_m,envelope_y_m` this project's presets carry).
    pub fn from_csv(path: &Path) -> Result<Geometry> {
        Geometry::from_table(&CsvTable::read(path)?)
    }

    fn from_table(table: &CsvTable) -> Result<Geometry> {
        let columns: Vec<usize> = GEOMETRY_COLUMNS.iter().map(|c| table.column(c)).collect::<Result<_>>()?;
        table.require_rows("one row of eyelet coordinates")?;
        if table.len() > 1 {
            let extra = table.rows().nth(1).map(|r| r.line()).unwrap_or(3);
            return Err(Error::input(
                Location::file(table.source()).at_line(extra),
                format!("expected exactly one data row, found {}", table.len()),
            ));
        }
        let row = table.rows().next().expect("checked above");
        let v: Vec<f64> = columns.iter().map(|&c| row.f64(c)).collect::<Result<_>>()?;
        let mirror = match (
            table.optional_column("mirror"),
            table.optional_column("envelope_x_m"),
            table.optional_column("envelope_y_m"),
        ) {
            (Some(name), Some(x), Some(y)) => {
                Some(Mirror { name: row.raw(name).to_string(), width_m: row.f64(x)?, height_m: row.f64(y)? })
            }
            _ => None,
        };
        let geometry = Geometry {
            frame: [
                Point::new(v[0], v[1]), // sw
                Point::new(v[2], v[3]), // nw
                Point::new(v[6], v[7]), // ne
                Point::new(v[4], v[5]), // se
            ],
            raft_width: v[8],
            raft_height: v[9],
            mirror,
        };
        geometry
            .validate()
            .map_err(|message| Error::input(Location::file(table.source()).at_line(row.line()), message))?;
        Ok(geometry)
    }

    /// Writes the geometry CSV `from_csv` reads (with the mirror columns when known), atomically.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let [sw, nw, ne, se] = self.frame;
        let mut header: Vec<&str> = GEOMETRY_COLUMNS.to_vec();
        let mut row: Vec<String> = [sw.x, sw.y, nw.x, nw.y, se.x, se.y, ne.x, ne.y, self.raft_width, self.raft_height]
            .into_iter()
            .map(crate::csvio::fmt_f64)
            .collect();
        if let Some(mirror) = &self.mirror {
            header.extend(["mirror", "envelope_x_m", "envelope_y_m"]);
            row.extend([
                mirror.name.clone(),
                crate::csvio::fmt_f64(mirror.width_m),
                crate::csvio::fmt_f64(mirror.height_m),
            ]);
        }
        crate::csvio::write_csv(path, &header, [row])
    }

    /// Checks that the frame is a convex, counter-clockwise sw→se→ne→nw quadrilateral
    /// and that the raft is smaller than the frame.
    pub fn validate(&self) -> std::result::Result<(), String> {
        // A mapper frame is a metre or so across: beyond 100 m a value is a unit mistake,
        // and it would size workspace grids beyond any memory.
        if let Some(p) = self.frame.iter().find(|p| !(p.x.abs() <= LARGEST_M && p.y.abs() <= LARGEST_M)) {
            return Err(format!("frame eyelet ({}, {}) m lies outside ±{LARGEST_M} m", p.x, p.y));
        }
        if !(self.raft_width <= LARGEST_M && self.raft_height <= LARGEST_M) {
            return Err(format!("raft size w={} h={} must be below {LARGEST_M} m", self.raft_width, self.raft_height));
        }
        if self.raft_width <= 0.0 || self.raft_height <= 0.0 {
            return Err(format!("raft size w={} h={} must be positive", self.raft_width, self.raft_height));
        }
        let ring = self.frame_ring();
        for i in 0..4 {
            let (a, b, c) = (ring[i], ring[(i + 1) % 4], ring[(i + 2) % 4]);
            let cross = (b - a).perp(&(c - b));
            if cross <= 0.0 {
                return Err("frame eyelets must form a convex quadrilateral with sw lower-left, se lower-right, \
                     ne upper-right and nw upper-left"
                    .to_string());
            }
        }
        Ok(())
    }

    pub fn frame_eyelet(&self, corner: Corner) -> Point {
        self.frame[corner.index()]
    }

    /// Frame eyelets in counter-clockwise order (sw, se, ne, nw).
    pub fn frame_ring(&self) -> [Point; 4] {
        [self.frame[0], self.frame[3], self.frame[2], self.frame[1]]
    }

    /// The raft eyelet of `corner` when the raft centre is at `center` (raft not rotated).
    pub fn raft_eyelet(&self, corner: Corner, center: Point) -> Point {
        let (sx, sy) = corner.offset_signs();
        center + Point::new(sx * self.raft_width / 2.0, sy * self.raft_height / 2.0)
    }

    /// Offset of a raft eyelet from the raft centre.
    pub fn raft_offset(&self, corner: Corner) -> Point {
        self.raft_eyelet(corner, Point::zeros())
    }

    /// Centre of the frame-eyelet quadrilateral (mean of the corners).
    pub fn frame_center(&self) -> Point {
        self.frame.iter().sum::<Point>() / 4.0
    }

    /// The default scan centre: the mirror centre for a preset, else the frame centre.
    pub fn default_center(&self) -> Point {
        self.mirror.as_ref().map_or_else(|| self.frame_center(), Mirror::center)
    }

    /// Default emitter groups: centre only for K1 (the reference's K1 maps), all three otherwise.
    pub fn default_sources(&self) -> u8 {
        match &self.mirror {
            Some(m) if m.name.eq_ignore_ascii_case("K1") => 1,
            _ => 7,
        }
    }

    /// A short label for reports.
    pub fn label(&self) -> String {
        self.mirror.as_ref().map_or_else(|| "custom frame".to_string(), |m| m.name.clone())
    }
}
