//! The alignment model (`MODEL.toml`, owned here): the prediction itself — for every feed/pol
//! its ZBF field and `predict` surface — the degrees of freedom to solve for, and how each one
//! moves the optics. Evaluating the model at a set of parameter values propagates every
//! perturbed field and fits it with the measurement's fitter.
//!
//! Conventions (also in docs/formats.md):
//! - the *source plane* frame: origin at the mean of the beams' `[source] origin_m`, axes those
//!   of the first beam's `[source]` placement (its +z is the chief ray, toward the mirror);
//! - `dx`, `dy`, `dz`: every source translated along that frame's x, y, z (m; `dz` > 0 toward
//!   the mirror); `rotation`, `tilt_x`, `tilt_y`: right-handed rotations of the whole source
//!   assembly about the frame's z, x, y axes through its origin (rad), composed
//!   R = Rz(rotation)·Ry(tilt_y)·Rx(tilt_x);
//! - `mapper_dx`, `mapper_dy`, `mapper_rotation`: where the mapper sees what the model puts at
//!   p: p' = c + R(mapper_rotation)(p − c) + (mapper_dx, mapper_dy), c the mean of the nominal
//!   predicted centres, rotation counter-clockwise; θ' = θ + mapper_rotation.

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Vector3};
use serde::Deserialize;

use crate::beam::optics::field::Placement;
use crate::beam::optics::predict::{predict_intensity, predict_intensity_at, SurfaceSpec};
use crate::beam::optics::zbf::BeamFile;
use crate::beam::predicted::fit_intensity;
use crate::beam::GaussianBeam;
use crate::csvio::parse_toml;
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::progress::Silent;

/// A degree of freedom of the optics or of the mapper frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Dof {
    Dz,
    Dx,
    Dy,
    Rotation,
    TiltX,
    TiltY,
    MapperDx,
    MapperDy,
    MapperRotation,
}

impl Dof {
    pub const ALL: [Dof; 9] = [
        Dof::Dz,
        Dof::Dx,
        Dof::Dy,
        Dof::Rotation,
        Dof::TiltX,
        Dof::TiltY,
        Dof::MapperDx,
        Dof::MapperDy,
        Dof::MapperRotation,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Dof::Dz => "dz",
            Dof::Dx => "dx",
            Dof::Dy => "dy",
            Dof::Rotation => "rotation",
            Dof::TiltX => "tilt_x",
            Dof::TiltY => "tilt_y",
            Dof::MapperDx => "mapper_dx",
            Dof::MapperDy => "mapper_dy",
            Dof::MapperRotation => "mapper_rotation",
        }
    }

    pub fn parse(name: &str) -> Option<Dof> {
        Dof::ALL.into_iter().find(|d| d.name() == name)
    }

    pub fn is_angle(self) -> bool {
        matches!(self, Dof::Rotation | Dof::TiltX | Dof::TiltY | Dof::MapperRotation)
    }

    /// SI unit of the value.
    pub fn unit(self) -> &'static str {
        if self.is_angle() {
            "rad"
        } else {
            "m"
        }
    }

    /// Whether it moves the mapper frame (applied to the fitted beam exactly) rather than
    /// the optics (propagated).
    pub fn is_mapper(self) -> bool {
        matches!(self, Dof::MapperDx | Dof::MapperDy | Dof::MapperRotation)
    }

    /// The finite-difference half-step: small against the misalignments solved for (mm,
    /// a degree), large against the fitter's convergence (~1e-9 of a beam).
    pub fn step(self) -> f64 {
        if self.is_angle() {
            2e-3
        } else {
            0.5e-3
        }
    }

    /// The value in the units a person reads (mm, degrees).
    pub fn display(self, value: f64) -> (f64, &'static str) {
        if self.is_angle() {
            (value.to_degrees(), "°")
        } else {
            (value * 1e3, "mm")
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SolveSpec {
    dof: Vec<String>,
    #[serde(default)]
    magnification: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum PolSpec {
    Index(u32),
    Any(String),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct BeamSpec {
    feed: u32,
    pol: PolSpec,
    source: PathBuf,
    surface: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    solve: SolveSpec,
    beam: Vec<BeamSpec>,
}

/// One feed/pol of the model: its field and surface, read and checked.
#[derive(Debug, Clone)]
pub struct ModelBeam {
    pub feed: u32,
    /// None: every polarisation of the feed (`pol = "*"`).
    pub pol: Option<u32>,
    pub source: PathBuf,
    pub surface: PathBuf,
    pub field: BeamFile,
    pub spec: SurfaceSpec,
    /// SHA-256 of the field's and the surface's bytes and the frequency propagated at (the
    /// sensitivity cache's key).
    pub digest: String,
    /// The frequency the measurement it is compared with was made at (GHz): the co-add's
    /// effective frequency when the reduction knew it, else the field's own (None).
    pub freq_ghz: Option<f64>,
}

impl ModelBeam {
    pub fn label(&self) -> String {
        match self.pol {
            Some(p) => format!("feed {} pol {p}", self.feed),
            None => format!("feed {} pol *", self.feed),
        }
    }

    pub fn matches(&self, feed: u32, pol: u32) -> bool {
        self.feed == feed && self.pol.is_none_or(|p| p == pol)
    }
}

/// A read `MODEL.toml`.
#[derive(Debug, Clone)]
pub struct Model {
    pub path: PathBuf,
    pub dofs: Vec<Dof>,
    /// The telescope's magnification, for the axial offset as a secondary-mirror move.
    pub magnification: Option<f64>,
    pub beams: Vec<ModelBeam>,
    /// The source-plane frame every optical degree of freedom is expressed in.
    pub plane: Placement,
}

/// Largest misalignment the model is evaluated at: beyond it the linearised solution and the
/// surface grids of the prediction stop meaning anything.
const LARGEST_LENGTH_M: f64 = 0.05;
const LARGEST_ANGLE_RAD: f64 = 0.2;

impl Model {
    pub fn read(path: &Path) -> Result<Model> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let file: ModelFile = parse_toml(path, &text)?;
        let at = |key: &str| Location::file(path).at_column(key);
        if file.solve.dof.is_empty() {
            return Err(Error::input(at("solve.dof"), "no degree of freedom to solve for"));
        }
        let mut dofs = Vec::new();
        for name in &file.solve.dof {
            let dof = Dof::parse(name).ok_or_else(|| {
                Error::input(
                    at("solve.dof"),
                    format!(
                        "{name:?} is not a degree of freedom (expected any of {})",
                        Dof::ALL.map(Dof::name).join(", ")
                    ),
                )
            })?;
            if dofs.contains(&dof) {
                return Err(Error::input(at("solve.dof"), format!("{name:?} is listed twice")));
            }
            dofs.push(dof);
        }
        if let Some(m) = file.solve.magnification {
            if !(m.is_finite() && m.abs() >= 1e-3 && m.abs() <= 1e4) {
                return Err(Error::input(
                    at("solve.magnification"),
                    format!("{m}: expected a magnification of 0.001 to 10000"),
                ));
            }
        }
        if file.beam.is_empty() {
            return Err(Error::input(at("beam"), "no [[beam]] table: the model predicts nothing"));
        }
        let folder = path.parent().unwrap_or(Path::new("."));
        let mut beams: Vec<ModelBeam> = Vec::new();
        for (k, spec) in file.beam.iter().enumerate() {
            let key = |field: &str| at(&format!("beam[{k}].{field}"));
            let pol = match &spec.pol {
                PolSpec::Index(p) => Some(*p),
                PolSpec::Any(s) if s == "*" => None,
                PolSpec::Any(s) => {
                    return Err(Error::input(key("pol"), format!("{s:?}: expected a polarisation index or \"*\"")))
                }
            };
            if beams.iter().any(|b| b.feed == spec.feed && (b.pol.is_none() || pol.is_none() || b.pol == pol)) {
                return Err(Error::input(
                    key("feed"),
                    format!("feed {} pol {:?} is in the model twice", spec.feed, pol),
                ));
            }
            let (source, surface) = (folder.join(&spec.source), folder.join(&spec.surface));
            for (field, file) in [("source", &source), ("surface", &surface)] {
                if !file.is_file() {
                    return Err(Error::input(key(field), format!("{}: no such file", file.display())));
                }
            }
            let field = BeamFile::read(&source)?;
            let surface_spec = SurfaceSpec::read(&surface)?;
            let digest = digest_of(&[&source, &surface])?;
            beams.push(ModelBeam {
                feed: spec.feed,
                pol,
                source,
                surface,
                field,
                spec: surface_spec,
                digest,
                freq_ghz: None,
            });
        }
        let plane = source_plane(&beams);
        Ok(Model { path: path.to_path_buf(), dofs, magnification: file.solve.magnification, beams, plane })
    }

    /// The model's beams in the mapper frame (before the mapper transform) at `values`
    /// (one per [`Model::dofs`] entry, others zero). Propagates each beam once.
    pub fn optics_at(&self, values: &Parameters) -> Result<Vec<GaussianBeam>> {
        use rayon::prelude::*;
        self.beams.par_iter().map(|beam| self.optics_of(beam, values)).collect()
    }

    /// One beam at `values` (optical degrees of freedom only).
    pub fn optics_of(&self, beam: &ModelBeam, values: &Parameters) -> Result<GaussianBeam> {
        for dof in Dof::ALL.into_iter().filter(|d| !d.is_mapper()) {
            let v = values.get(dof);
            let largest = if dof.is_angle() { LARGEST_ANGLE_RAD } else { LARGEST_LENGTH_M };
            if !(v.is_finite() && v.abs() <= largest) {
                return Err(Error::Rejected(format!(
                    "the solution moved {} to {v:e} {}, beyond the ±{largest} the model is evaluated over: the data do not constrain it",
                    dof.name(),
                    dof.unit()
                )));
            }
        }
        let placement = moved_source(&self.plane, &beam.spec.source_placement(), values);
        let spec = beam.spec.with_source_placement(placement);
        // Like for like: the aperture field propagated at the measurement's frequency (the
        // same assumption as `predict --freqs`, a field that does not change across the band).
        let prediction = match beam.freq_ghz {
            Some(ghz) => {
                predict_intensity_at(&beam.field, &spec, SPEED_OF_LIGHT / (ghz * 1e9), &Silent, &beam.surface)?
            }
            None => predict_intensity(&beam.field, &spec, &Silent, &beam.surface)?,
        };
        let grid = &prediction.grid;
        let points: Vec<(Point, f64)> = prediction
            .intensity
            .indexed_iter()
            .map(|((iv, iu), &value)| {
                let (u, v) = grid.local(iu, iv);
                let (x, y) = spec.mirror_xy(u, v);
                (Point::new(x, y), value)
            })
            .collect();
        fit_intensity(&points).map_err(|status| {
            Error::input(
                Location::file(&beam.surface),
                format!(
                    "{}: the propagated field moved by the alignment parameters could not be fitted with a Gaussian ({status}); the surface grid must hold the whole main lobe",
                    beam.label()
                ),
            )
        })
    }
}

/// The speed of light (m/s), for a frequency's wavelength.
const SPEED_OF_LIGHT: f64 = 299_792_458.0;

impl Model {
    /// The model compared at the frequency of each beam's measurement (`frequencies`, one
    /// per model beam; None keeps the field's own wavelength).
    pub fn at_frequencies(&self, frequencies: &[Option<f64>]) -> Model {
        let mut model = self.clone();
        for (beam, ghz) in model.beams.iter_mut().zip(frequencies) {
            if let Some(ghz) = ghz.filter(|g| g.is_finite() && *g > 0.0) {
                beam.freq_ghz = Some(ghz);
                beam.digest = format!("{}@{ghz:.6}GHz", beam.digest.split('@').next().unwrap_or_default());
            }
        }
        model
    }
}

/// SHA-256 over several files' bytes, in order.
fn digest_of(files: &[&Path]) -> Result<String> {
    use sha2::{Digest, Sha256};
    let mut hasher = Sha256::new();
    for file in files {
        let bytes = std::fs::read(file).map_err(|e| Error::reading(file, e))?;
        hasher.update((bytes.len() as u64).to_le_bytes());
        hasher.update(&bytes);
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The source plane: the mean of the sources' origins, oriented as the first source.
fn source_plane(beams: &[ModelBeam]) -> Placement {
    let n = beams.len().max(1) as f64;
    let origin = beams.iter().map(|b| b.spec.source_placement().origin).sum::<Vector3<f64>>() / n;
    let rotation = beams.first().map_or_else(Rotation3::identity, |b| b.spec.source_placement().rotation);
    Placement { origin, rotation }
}

/// A source placement after the assembly's rigid motion in the source-plane frame.
fn moved_source(plane: &Placement, source: &Placement, values: &Parameters) -> Placement {
    let local = Rotation3::from_axis_angle(&Vector3::z_axis(), values.get(Dof::Rotation))
        * Rotation3::from_axis_angle(&Vector3::y_axis(), values.get(Dof::TiltY))
        * Rotation3::from_axis_angle(&Vector3::x_axis(), values.get(Dof::TiltX));
    let turn = plane.rotation * local * plane.rotation.inverse();
    let shift = plane.rotation * Vector3::new(values.get(Dof::Dx), values.get(Dof::Dy), values.get(Dof::Dz));
    Placement { origin: plane.origin + turn * (source.origin - plane.origin) + shift, rotation: turn * source.rotation }
}

/// Values of every degree of freedom (zero unless set).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Parameters([f64; 9]);

impl Parameters {
    pub fn get(&self, dof: Dof) -> f64 {
        self.0[dof as usize]
    }

    pub fn with(mut self, dof: Dof, value: f64) -> Parameters {
        self.0[dof as usize] = value;
        self
    }
}

/// The mapper frame's motion applied to a beam the optics put at `beam`: rotation about
/// `centre`, then the shift (exact: the fit of a rigidly moved map is the moved fit).
pub fn in_mapper_frame(beam: GaussianBeam, centre: Point, values: &Parameters) -> GaussianBeam {
    let (s, c) = values.get(Dof::MapperRotation).sin_cos();
    let d = beam.center - centre;
    let rotated = Point::new(c * d.x - s * d.y, s * d.x + c * d.y);
    let shift = Point::new(values.get(Dof::MapperDx), values.get(Dof::MapperDy));
    GaussianBeam {
        center: centre + rotated + shift,
        theta: (beam.theta + values.get(Dof::MapperRotation)).rem_euclid(std::f64::consts::PI),
        ..beam
    }
}
