//! `hotspot predict`: a ZBF field propagated by Rayleigh–Sommerfeld onto a mirror surface
//! described in TOML, written as the gridded-intensity predicted-beam contract
//! (`feed,pol,freq_ghz,x_m,y_m,intensity`, peak 1 per frequency, mapper-frame metres) plus
//! an optional PNG with the half-intensity contour. Several frequencies are predicted from
//! several ZBFs (each at its own wavelength) or from one aperture field propagated at each
//! wavelength asked for (a feed whose aperture field does not change across the band).
//!
//! The surface file:
//!
//! ```toml
//! [source]                       # the ZBF plane (its chief-ray frame) in global coordinates
//! origin_m = [0.0, 0.0, 0.0]
//! rotation_deg = [0.0, 0.0, 0.0] # about x, then y, then z
//!
//! [target]                       # the mirror: a grid of points in its own (u, v) frame
//! origin_m = [0.0, 0.0, 0.5]
//! rotation_deg = [0.0, 30.0, 0.0]
//! sag = { kind = "plane" }       # or { kind = "conic", radius = 1.2, conic = 0.0 }
//! points = [81, 81]
//! pitch_m = [0.002, 0.002]
//! center_m = [0.0, 0.0]          # (u, v) of the grid's centre
//!
//! [output]
//! feed = 0
//! pol = 0
//! mirror_origin_m = [0.29, 0.23] # mapper (x, y) of the mirror's (u, v) = (0, 0)
//! mirror_rotation_deg = 0.0      # (u, v) axes rotated into the mapper's (x, y)
//! kernel = "exact"               # or "fresnel"
//! ```
//!
//! The intensity is |E|² at each point (for a polarised file |Ex|² + |Ey|²): by
//! reciprocity, the coupling of a source at that point of the mirror into the feed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::Array2;
use plotters::prelude::*;
use serde::Deserialize;

use crate::beam::optics::contour::contour_segments;
use crate::beam::optics::field::{Placement, Sag, SurfaceGrid};
use crate::beam::optics::rs::{pair_count, propagate, Kernel};
use crate::beam::optics::zbf::BeamFile;
use crate::csvio::{fmt_f64, parse_toml, write_csv};
use crate::error::{Error, Location, Result};
use crate::plot::{drawing_error, mm_chart, render_png};
use crate::progress::Progress;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlaneSpec {
    origin_m: [f64; 3],
    #[serde(default)]
    rotation_deg: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TargetSpec {
    origin_m: [f64; 3],
    #[serde(default)]
    rotation_deg: [f64; 3],
    #[serde(default = "plane")]
    sag: Sag,
    points: [usize; 2],
    pitch_m: [f64; 2],
    #[serde(default)]
    center_m: [f64; 2],
}

fn plane() -> Sag {
    Sag::Plane
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum KernelName {
    Exact,
    Fresnel,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutputSpec {
    feed: u32,
    pol: u32,
    #[serde(default)]
    mirror_origin_m: [f64; 2],
    #[serde(default)]
    mirror_rotation_deg: f64,
    #[serde(default = "exact")]
    kernel: KernelName,
}

fn exact() -> KernelName {
    KernelName::Exact
}

/// A parsed surface file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceSpec {
    source: PlaneSpec,
    target: TargetSpec,
    output: OutputSpec,
}

fn placement(origin: [f64; 3], degrees: [f64; 3]) -> Placement {
    Placement::from_angles(origin, degrees.map(f64::to_radians))
}

impl SurfaceSpec {
    pub fn read(path: &Path) -> Result<SurfaceSpec> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let spec: SurfaceSpec = parse_toml(path, &text)?;
        let t = &spec.target;
        let at = |field: &str| Location::file(path).at_column(field);
        if t.points.iter().any(|&n| !(2..=4096).contains(&n)) {
            return Err(Error::input(
                at("target.points"),
                format!("{:?}: expected 2 to 4096 points per side", t.points),
            ));
        }
        if t.pitch_m.iter().any(|&d| !(d.is_finite() && d > 0.0)) {
            return Err(Error::input(at("target.pitch_m"), format!("{:?}: expected positive lengths", t.pitch_m)));
        }
        if let Sag::Conic { radius, conic } = t.sag {
            if !(radius.is_finite() && radius != 0.0 && radius.abs() <= 1e4) {
                return Err(Error::input(
                    at("target.sag.radius"),
                    format!("{radius}: expected a nonzero radius within ±1e4 m"),
                ));
            }
            if !(conic.is_finite() && conic.abs() <= 1e3) {
                return Err(Error::input(
                    at("target.sag.conic"),
                    format!("{conic}: expected a conic constant within ±1000"),
                ));
            }
        }
        // The grid must lie on the surface: a conic exists only within its aperture (and
        // a radius as small as 1e-300 has none), and its sag must be a height a bench
        // has. Both grow with the distance from the vertex, so the corners decide.
        let grid = spec.grid();
        let corners = [(0, 0), (grid.nu - 1, 0), (0, grid.nv - 1), (grid.nu - 1, grid.nv - 1)];
        for (iu, iv) in corners {
            let (u, v) = grid.local(iu, iv);
            let largest = crate::geometry::LARGEST_M * 10.0;
            if !grid.sag.height(u, v).is_some_and(|z| z.abs() <= largest) {
                return Err(Error::input(
                    at("target.sag"),
                    format!(
                        "the grid's corner (u, v) = ({u:.4}, {v:.4}) m is not on this surface (beyond the conic's aperture, or a sag beyond ±{largest} m): use a larger radius or a smaller grid"
                    ),
                ));
            }
        }
        // Every length and angle finite and of a size an optical bench can have: a NaN
        // or 1e308 here would propagate into a grid no figure or fit can use.
        let lengths: [(&str, &[f64]); 6] = [
            ("source.origin_m", &spec.source.origin_m),
            ("target.origin_m", &t.origin_m),
            ("target.pitch_m", &t.pitch_m),
            ("target.center_m", &t.center_m),
            ("output.mirror_origin_m", &spec.output.mirror_origin_m),
            ("output.mirror_rotation_deg", std::slice::from_ref(&spec.output.mirror_rotation_deg)),
        ];
        for (field, values) in lengths {
            if let Some(v) = values.iter().find(|v| !(v.is_finite() && v.abs() <= crate::geometry::LARGEST_M * 10.0)) {
                return Err(Error::input(at(field), format!("{v}: expected a finite value within ±1000")));
            }
        }
        for (field, angles) in
            [("source.rotation_deg", &spec.source.rotation_deg), ("target.rotation_deg", &t.rotation_deg)]
        {
            if let Some(v) = angles.iter().find(|v| !(v.is_finite() && v.abs() <= 360.0)) {
                return Err(Error::input(at(field), format!("{v}: expected an angle within ±360°")));
            }
        }
        Ok(spec)
    }

    pub fn source_placement(&self) -> Placement {
        placement(self.source.origin_m, self.source.rotation_deg)
    }

    /// The same surface with the source plane placed at `source` (the alignment solver moves
    /// the field this way).
    pub fn with_source_placement(&self, source: Placement) -> SurfaceSpec {
        let (x, y, z) = source.rotation.euler_angles();
        let mut moved = self.clone();
        moved.source = PlaneSpec {
            origin_m: [source.origin.x, source.origin.y, source.origin.z],
            rotation_deg: [x.to_degrees(), y.to_degrees(), z.to_degrees()],
        };
        moved
    }

    pub fn grid(&self) -> SurfaceGrid {
        let t = &self.target;
        SurfaceGrid {
            placement: placement(t.origin_m, t.rotation_deg),
            sag: t.sag,
            nu: t.points[0],
            nv: t.points[1],
            du: t.pitch_m[0],
            dv: t.pitch_m[1],
            center: (t.center_m[0], t.center_m[1]),
        }
    }

    /// Mapper-frame (x, y) of the mirror's local (u, v).
    pub fn mirror_xy(&self, u: f64, v: f64) -> (f64, f64) {
        let (s, c) = self.output.mirror_rotation_deg.to_radians().sin_cos();
        let [x0, y0] = self.output.mirror_origin_m;
        (x0 + c * u - s * v, y0 + s * u + c * v)
    }
}

/// The predicted intensity on the grid, `[nv, nu]`, normalised to a peak of 1.
pub struct Prediction {
    pub intensity: Array2<f64>,
    pub grid: SurfaceGrid,
    pub pairs: usize,
    pub seconds: f64,
    /// The wavelength (m) the field was propagated at.
    pub wavelength_m: f64,
}

/// The speed of light (m/s): frequencies and wavelengths convert through it.
pub const SPEED_OF_LIGHT: f64 = 299_792_458.0;

/// Propagates every component of `beam` onto the surface of `spec`, at the file's own
/// wavelength.
pub fn predict_intensity(
    beam: &BeamFile,
    spec: &SurfaceSpec,
    progress: &dyn Progress,
    source: &Path,
) -> Result<Prediction> {
    predict_intensity_at(beam, spec, beam.wavelength * beam.unit.metres(), progress, source)
}

/// Propagates every component of `beam` onto the surface of `spec` as a field of
/// wavelength `wavelength_m`: the same aperture samples, radiating at another frequency.
pub fn predict_intensity_at(
    beam: &BeamFile,
    spec: &SurfaceSpec,
    wavelength_m: f64,
    progress: &dyn Progress,
    source: &Path,
) -> Result<Prediction> {
    let grid = spec.grid();
    let points = grid.points();
    let mut fields = beam.fields(spec.source_placement());
    for field in &mut fields {
        field.wavelength = wavelength_m;
    }
    let normal = spec.source_placement().normal();
    let origin = spec.source_placement().origin;
    if let Some(k) = points.iter().position(|p| (p - origin).dot(&normal) <= 0.0) {
        return Err(Error::input(
            Location::file(source).at_column("target"),
            format!("target point {k} lies behind the source plane: the field propagates along the source frame's +z"),
        ));
    }
    let kernel = match spec.output.kernel {
        KernelName::Exact => Kernel::Exact,
        KernelName::Fresnel => Kernel::Fresnel,
    };
    let start = Instant::now();
    let mut intensity = Array2::<f64>::zeros((grid.nv, grid.nu));
    let mut pairs = 0;
    for field in &fields {
        let values = propagate(field, &points, kernel, progress);
        pairs += pair_count(field, points.len());
        for (slot, value) in intensity.iter_mut().zip(values) {
            *slot += value.norm_sqr();
        }
    }
    // A NaN or ±∞ intensity is no prediction: refused, never written as if it were one.
    let bad = intensity.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(Error::input(
            Location::file(source).at_column("target"),
            format!(
                "{bad} of {} predicted intensities are not finite: the grid or its placement is degenerate",
                intensity.len()
            ),
        ));
    }
    let peak = intensity.iter().copied().fold(0.0, f64::max);
    if peak.is_nan() || peak <= 0.0 {
        return Err(Error::Rejected("the propagated field is zero everywhere on the target grid".into()));
    }
    intensity.mapv_inplace(|v| v / peak);
    Ok(Prediction { intensity, grid, pairs, seconds: start.elapsed().as_secs_f64(), wavelength_m })
}

/// Writes the gridded-intensity contract: every prediction's grid, each with its
/// frequency (GHz).
pub fn write_prediction(path: &Path, predictions: &[(f64, Prediction)], spec: &SurfaceSpec) -> Result<()> {
    let (feed, pol) = (spec.output.feed.to_string(), spec.output.pol.to_string());
    let rows = predictions.iter().flat_map(|(ghz, prediction)| {
        let (feed, pol, ghz) = (feed.clone(), pol.clone(), fmt_f64(*ghz));
        prediction.intensity.indexed_iter().map(move |((iv, iu), &value)| {
            let (u, v) = prediction.grid.local(iu, iv);
            let (x, y) = spec.mirror_xy(u, v);
            vec![feed.clone(), pol.clone(), ghz.clone(), fmt_f64(x), fmt_f64(y), fmt_f64(value)]
        })
    });
    write_csv(path, &["feed", "pol", "freq_ghz", "x_m", "y_m", "intensity"], rows)
}

/// The Gaussian the measurement's fitter finds in a prediction's grid (mapper frame), or
/// the fitter's status when it finds none.
pub fn predicted_beam(
    prediction: &Prediction,
    spec: &SurfaceSpec,
) -> std::result::Result<crate::beam::GaussianBeam, crate::beam::fit::FitStatus> {
    let points: Vec<(crate::geometry::Point, f64)> = prediction
        .intensity
        .indexed_iter()
        .map(|((iv, iu), &value)| {
            let (u, v) = prediction.grid.local(iu, iv);
            let (x, y) = spec.mirror_xy(u, v);
            (crate::geometry::Point::new(x, y), value)
        })
        .collect();
    crate::beam::predicted::fit_intensity(&points)
}

/// One line saying what the prediction is as a beam: its fitted centroid and FWHMs.
fn beam_line(
    spec: &SurfaceSpec,
    ghz: f64,
    beam: &std::result::Result<crate::beam::GaussianBeam, crate::beam::fit::FitStatus>,
) -> String {
    let which = format!("feed {} pol {} at {ghz:.3} GHz", spec.output.feed, spec.output.pol);
    match beam {
        Ok(b) => format!(
            "{which}: predicted beam centroid ({:.2}, {:.2}) mm, FWHM {:.2} × {:.2} mm, major axis at {:.1}° from +x",
            b.center.x * 1e3,
            b.center.y * 1e3,
            b.fwhm_major * 1e3,
            b.fwhm_minor * 1e3,
            if b.theta.is_finite() { b.theta.to_degrees() } else { 0.0 }
        ),
        Err(status) => {
            format!("{which}: the predicted intensity could not be fitted with a Gaussian (status {status})")
        }
    }
}

/// The intensity in mapper millimetres with its half-intensity contour (white), the
/// fitted Gaussian's half-maximum ellipse (red, dashed) and a colour bar.
pub fn plot_prediction(path: &Path, prediction: &Prediction, spec: &SurfaceSpec) -> Result<()> {
    let grid = &prediction.grid;
    let mm = |iu: f64, iv: f64| {
        let u = grid.center.0 + (iu - (grid.nu as f64 - 1.0) / 2.0) * grid.du;
        let v = grid.center.1 + (iv - (grid.nv as f64 - 1.0) / 2.0) * grid.dv;
        let (x, y) = spec.mirror_xy(u, v);
        (x * 1e3, y * 1e3)
    };
    let corners = [
        mm(-0.5, -0.5),
        mm(grid.nu as f64 - 0.5, -0.5),
        mm(-0.5, grid.nv as f64 - 0.5),
        mm(grid.nu as f64 - 0.5, grid.nv as f64 - 0.5),
    ];
    let (x0, x1) = corners.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| (a.min(c.0), b.max(c.0)));
    let (y0, y1) = corners.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| (a.min(c.1), b.max(c.1)));
    let segments = contour_segments(&prediction.intensity, 0.5);
    let fitted = predicted_beam(prediction, spec).ok();
    let peak = prediction.intensity.iter().copied().filter(|v| v.is_finite()).fold(0.0, f64::max);
    let peak = if peak > 0.0 { peak } else { 1.0 };
    render_png(path, (860, 680), |root| {
        let (root, bar) = root.split_horizontally(760);
        crate::plot::colour_bar(
            &bar,
            crate::plot::ColourScale::Sequential(0.0, peak),
            "intensity (relative)",
            (36, 48),
        )?;
        let root = &root;
        let title = format!(
            "feed {} pol {} at {:.1} GHz: predicted intensity; white half maximum, red fit",
            spec.output.feed,
            spec.output.pol,
            SPEED_OF_LIGHT / prediction.wavelength_m / 1e9
        );
        let mut chart = mm_chart(root, &title, x0..x1, y0..y1)?;
        let cells = prediction.intensity.indexed_iter().map(|((iv, iu), &value)| {
            let (a, b) = (mm(iu as f64 - 0.5, iv as f64 - 0.5), mm(iu as f64 + 0.5, iv as f64 + 0.5));
            Rectangle::new([a, b], crate::plot::colour(value, 0.0, peak).filled())
        });
        chart.draw_series(cells).map_err(drawing_error)?;
        for [a, b] in &segments {
            chart
                .draw_series(LineSeries::new([mm(a.0, a.1), mm(b.0, b.1)], WHITE.stroke_width(2)))
                .map_err(drawing_error)?;
        }
        if let Some(b) = fitted {
            let ellipse = crate::plot::ellipse(
                (b.center.x * 1e3, b.center.y * 1e3),
                (b.fwhm_major * 1e3, b.fwhm_minor * 1e3),
                b.theta,
            );
            chart.draw_series(DashedLineSeries::new(ellipse, 6, 4, RED.stroke_width(2))).map_err(drawing_error)?;
        }
        Ok(())
    })
}

/// One field to propagate: the file it comes from and the frequency (GHz) it radiates at.
struct Job {
    source: PathBuf,
    /// Shared by every frequency of one file (a field can be large).
    beam: std::rc::Rc<BeamFile>,
    ghz: f64,
}

/// The fields to propagate: each file at its own wavelength, or one file at every frequency
/// of `freqs_ghz` (its wavelength set to c/ν). Refuses a frequency outside what a
/// prediction may carry and two fields at one frequency.
fn jobs(sources: &[PathBuf], freqs_ghz: &[f64]) -> Result<Vec<Job>> {
    let jobs: Vec<Job> = match (sources, freqs_ghz) {
        ([], _) => return Err(Error::Rejected("no beam file to propagate".into())),
        (_, []) => sources
            .iter()
            .map(|source| {
                let beam = BeamFile::read(source)?;
                let ghz = SPEED_OF_LIGHT / (beam.wavelength * beam.unit.metres()) / 1e9;
                Ok(Job { source: source.clone(), beam: std::rc::Rc::new(beam), ghz })
            })
            .collect::<Result<_>>()?,
        ([source], _) => {
            let beam = std::rc::Rc::new(BeamFile::read(source)?);
            freqs_ghz.iter().map(|&ghz| Job { source: source.clone(), beam: beam.clone(), ghz }).collect()
        }
        _ => {
            return Err(Error::Rejected(
                "a list of frequencies scales one aperture field; several beam files carry their own".into(),
            ))
        }
    };
    let range = crate::beam::PREDICTED_FREQUENCY_GHZ;
    for (k, job) in jobs.iter().enumerate() {
        if !(job.ghz.is_finite() && range.contains(&job.ghz)) {
            return Err(Error::Rejected(format!(
                "{}: {} GHz is outside the {} to {} GHz a prediction may be made at",
                job.source.display(),
                job.ghz,
                range.start(),
                range.end()
            )));
        }
        if let Some(other) =
            jobs[..k].iter().find(|o| (o.ghz - job.ghz).abs() <= crate::beam::spectral::SAME_FREQUENCY_GHZ)
        {
            return Err(Error::Rejected(format!(
                "two predictions at one frequency: {} at {:.3} GHz and {} at {:.3} GHz",
                other.source.display(),
                other.ghz,
                job.source.display(),
                job.ghz
            )));
        }
    }
    Ok(jobs)
}

/// Where the figure of one of `count` predictions goes: `OUT.png`, or with several
/// frequencies `OUT_{ν}GHz.png`.
fn figure_path(out: &Path, ghz: f64, count: usize) -> PathBuf {
    if count == 1 {
        return out.with_extension("png");
    }
    let stem = out.file_stem().map_or_else(|| "predicted".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}_{}GHz.png", fmt_f64(ghz)))
}

/// The whole command: the `sources` (each at its own wavelength, or one at each of
/// `freqs_ghz`) propagated onto `surface`, written to `out`; returns the summary it prints.
pub fn predict(
    sources: &[PathBuf],
    freqs_ghz: &[f64],
    surface: &Path,
    out: &Path,
    png: bool,
    progress: &dyn Progress,
) -> Result<String> {
    let jobs = jobs(sources, freqs_ghz)?;
    let spec = SurfaceSpec::read(surface)?;
    let mut predictions = Vec::with_capacity(jobs.len());
    let mut lines = Vec::new();
    for job in &jobs {
        let wavelength = SPEED_OF_LIGHT / (job.ghz * 1e9);
        let prediction = predict_intensity_at(&job.beam, &spec, wavelength, progress, surface)?;
        lines.push(format!(
            "propagated {} ({} × {}) at ν = {:.3} GHz (λ = {:.1} µm) onto {} × {} points of {}: {:.3e} source×target pairs in {:.2} s ({:.3e} pairs/s)",
            job.source.display(),
            job.beam.ex.ncols(),
            job.beam.ex.nrows(),
            job.ghz,
            wavelength * 1e6,
            prediction.grid.nu,
            prediction.grid.nv,
            surface.display(),
            prediction.pairs as f64,
            prediction.seconds,
            prediction.pairs as f64 / prediction.seconds.max(1e-9),
        ));
        lines.push(beam_line(&spec, job.ghz, &predicted_beam(&prediction, &spec)));
        predictions.push((job.ghz, prediction));
    }
    write_prediction(out, &predictions, &spec)?;
    let mut written = vec![out.display().to_string()];
    if png {
        for (ghz, prediction) in &predictions {
            let png_path = figure_path(out, *ghz, predictions.len());
            plot_prediction(&png_path, prediction, &spec)?;
            written.push(png_path.display().to_string());
        }
    }
    lines.push(format!("wrote {}", written.join(", ")));
    Ok(lines.join("\n"))
}
