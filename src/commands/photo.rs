//! Photogrammetry commands: the printable board and targets (`photo board`), camera
//! calibration from photographs of the board (`photo calibrate`), and raft positions
//! from photographs of the board and targets (`photo measure`), and what the detector finds
//! in each photograph (`photo detect`: `markers.csv`, `charuco.csv`).

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::accuracy::{write_measured, Measured};
use crate::csvio::{fmt_f64, write_csv};
use crate::error::{Error, Result};
use crate::photo::board::{write_board_set, BoardSpec};
use crate::photo::calibrate::{calibrate as solve, observe_board, ViewInput};
use crate::photo::camera::Camera;
use crate::photo::capture_time::capture_time;
use crate::photo::charuco::BoardGeometry;
use crate::photo::detect::CodeBook;
use crate::photo::dictionary::Dictionary;
use crate::photo::figures::{plot_coverage, plot_residuals};
use crate::photo::measure::{match_to_dwells, measure_image, median_position, DwellWindow, ImageMeasurement, Scene};
use crate::photo::overlay::write_overlay;
use crate::photo::raster::Raster;
use crate::progress::Progress;

/// `hotspot photo board`: the board of `board` (default: the reference's) and its targets
/// as PNGs at `dpi`, with the board file, into `out`.
pub fn board(board: Option<&Path>, dpi: f64, out: &Path) -> Result<String> {
    let spec = board.map(BoardSpec::read).transpose()?.unwrap_or_default();
    write_board_set(&spec, dpi, out)
}

/// Every photograph in a folder, by name: each file not hidden must be a JPEG or PNG
/// (checked when it is read, so a stray file is named rather than skipped silently).
fn photographs(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::reading(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::reading(dir, e))?;
        let path = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if path.is_file() && !hidden {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(Error::Rejected(format!("{}: no photographs in the folder", dir.display())));
    }
    Ok(files)
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// `hotspot photo calibrate`: intrinsics from photographs of the board, written to `out`
/// with `coverage.png` and `residuals.png` beside it.
pub fn calibrate(images: &Path, board: Option<&Path>, out: &Path, progress: &dyn Progress) -> Result<String> {
    let spec = board.map(BoardSpec::read).transpose()?.unwrap_or_default();
    let geometry = BoardGeometry::new(&spec);
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let files = photographs(images)?;
    let stage = progress.stage("detecting", files.len() as u64);
    let inputs: Vec<ViewInput> = files
        .par_iter()
        .map(|path| {
            let image = Raster::load(path)?;
            let view = observe_board(&image, &book, &geometry);
            stage.advance(1);
            Ok(ViewInput { name: file_name(path), size: (image.width as u32, image.height as u32), view })
        })
        .collect::<Result<_>>()?;
    drop(stage);
    let calibration = solve(&inputs, &geometry)?;
    let folder = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(folder).map_err(|e| Error::writing(folder, e))?;
    let mut extra = format!(
        "\n[calibration]\nrms_px = {}\nviews = {}\nboard = {:?}\n",
        fmt_f64(calibration.rms_px),
        calibration.views.len(),
        format!(
            "{} × {} squares of {} mm, markers {} mm",
            spec.squares[0], spec.squares[1], spec.square_mm, spec.marker_mm
        )
    );
    for view in &calibration.views {
        extra.push_str(&format!(
            "\n[[view]]\nfile = {:?}\ncorners = {}\nrms_px = {}\n",
            view.name,
            view.corners,
            fmt_f64(view.rms_px)
        ));
    }
    for (name, reason) in &calibration.rejected {
        extra.push_str(&format!("\n[[rejected]]\nfile = {name:?}\nreason = {reason:?}\n"));
    }
    calibration.camera.write(out, &extra)?;
    let (coverage, residuals) = (folder.join("coverage.png"), folder.join("residuals.png"));
    plot_coverage(&coverage, &calibration)?;
    plot_residuals(&residuals, &calibration)?;
    let c = &calibration.camera;
    let mut text = format!(
        "calibrated from {} of {} photographs: fx {:.2} px, fy {:.2} px, principal point ({:.1}, {:.1}) px held, RMS reprojection error {:.3} px\ndistortion k1 k2 p1 p2 k3 k4 k5 k6 = {}",
        calibration.views.len(),
        inputs.len(),
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        calibration.rms_px,
        c.distortion.iter().map(|d| format!("{d:.5}")).collect::<Vec<_>>().join(" ")
    );
    for (name, reason) in &calibration.rejected {
        text.push_str(&format!("\nnot used: {name}: {reason}"));
    }
    text.push_str(&format!("\nwrote {}, {}, {}", out.display(), coverage.display(), residuals.display()));
    Ok(text)
}

/// How photographs are matched to dwells.
pub enum Matching<'a> {
    /// One photograph per dwell, sorted by name, in the plan's order.
    Order,
    /// By EXIF capture time against the run's dwell windows; the camera's UTC offset for
    /// photographs that do not state one.
    Run { dir: &'a Path, utc_offset_hours: Option<f64> },
}

/// What `hotspot photo measure` is asked to do.
pub struct MeasureRequest<'a> {
    pub images: &'a Path,
    pub camera: &'a Path,
    pub plan: &'a Path,
    pub matching: Matching<'a>,
    pub board: Option<&'a Path>,
    pub out: &'a Path,
    /// Also write OUT/overlays/<photo>.png.
    pub overlays: bool,
}

/// `hotspot photo measure`: photographs matched to the plan's dwells; `measured.csv`
/// (what `hotspot accuracy` reads) and `images.csv` (every photograph's diagnostics) in `out`.
pub fn measure(request: MeasureRequest<'_>, progress: &dyn Progress) -> Result<String> {
    let MeasureRequest { images, camera, plan, matching, board, out, overlays } = request;
    let spec = board.map(BoardSpec::read).transpose()?.unwrap_or_default();
    let camera_model = Camera::read(camera)?;
    let plan_points = crate::plan::io::read_plan(plan)?.points;
    let files = photographs(images)?;
    // Per photograph, the plan point it shows, or why it cannot be used.
    let assigned: Vec<Result<u32, String>> = match matching {
        Matching::Order => {
            if files.len() != plan_points.len() {
                return Err(Error::Rejected(format!(
                    "{} photographs in {} but {} points in {}: one photograph per dwell, in the plan's order \
                     (or match them by capture time with --run)",
                    files.len(),
                    images.display(),
                    plan_points.len(),
                    plan.display()
                )));
            }
            plan_points.iter().map(|p| Ok(p.id)).collect()
        }
        Matching::Run { dir, utc_offset_hours } => {
            let log = crate::rundir::read_run_log(dir)?;
            let windows: Vec<DwellWindow> = log
                .dwells
                .iter()
                .map(|d| DwellWindow { point_id: d.point_id, start: d.t_start, end: d.t_end })
                .collect();
            let times: Vec<f64> = files.iter().map(|f| capture_time(f, utc_offset_hours)).collect::<Result<_>>()?;
            match_to_dwells(&times, &windows)
        }
    };
    let known: std::collections::BTreeSet<u32> = plan_points.iter().map(|p| p.id).collect();
    let id_named = |name: &str, default: u32| spec.targets.iter().find(|t| t.name == name).map_or(default, |t| t.id);
    let geometry = BoardGeometry::new(&spec);
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let scene = Scene {
        spec: &spec,
        board: &geometry,
        book: &book,
        camera: &camera_model,
        origin_id: id_named("origin", 998),
        raft_id: id_named("raft", 999),
    };
    if overlays {
        let folder = out.join("overlays");
        std::fs::create_dir_all(&folder).map_err(|e| Error::writing(&folder, e))?;
    }
    let stage = progress.stage("measuring", files.len() as u64);
    let results: Vec<ImageMeasurement> = files
        .par_iter()
        .map(|path| {
            let image = Raster::load(path)?;
            if (image.width as u32, image.height as u32) != (camera_model.width, camera_model.height) {
                return Err(Error::input(
                    crate::error::Location::file(path),
                    format!(
                        "a {} × {} px photograph, but {} was calibrated at {} × {} px",
                        image.width,
                        image.height,
                        camera.display(),
                        camera_model.width,
                        camera_model.height
                    ),
                ));
            }
            let (result, view) = measure_image(&image, &file_name(path), &scene);
            if overlays {
                let stem = path.file_stem().map_or_else(|| "photo".into(), |s| s.to_string_lossy().into_owned());
                write_overlay(
                    &out.join("overlays").join(format!("{stem}.png")),
                    &image,
                    &view,
                    &[scene.origin_id, scene.raft_id],
                )?;
            }
            stage.advance(1);
            Ok(result)
        })
        .collect::<Result<_>>()?;
    drop(stage);
    let origins: Vec<_> = results.iter().filter_map(|r| r.origin).collect();
    let origin = median_position(&origins);
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    let mut results = results;
    for (r, point) in results.iter_mut().zip(&assigned) {
        match point {
            Err(why) => r.problem = Some(why.clone()),
            Ok(id) if !known.contains(id) => r.problem = Some(format!("point {id} of the run is not in the plan")),
            Ok(_) => {}
        }
    }
    let image_rows = results.iter().zip(&assigned).map(|(r, point)| {
        vec![
            r.name.clone(),
            point.as_ref().map(u32::to_string).unwrap_or_default(),
            r.markers.to_string(),
            r.board_corners.to_string(),
            fmt_f64(r.reprojection_px),
            fmt_f64(r.distance_m),
            r.origin.is_some().to_string(),
            r.problem.clone().unwrap_or_default(),
        ]
    });
    let listing = out.join("images.csv");
    write_csv(
        &listing,
        &["image", "point_id", "markers", "board_corners", "reprojection_px", "distance_m", "origin_found", "problem"],
        image_rows,
    )?;
    // The listing is written whatever happens next: it is how the user sees which
    // photographs lacked what. measured.csv is written only when it can be whole.
    let measured = out.join("measured.csv");
    let Some(origin) = origin else {
        let _ = std::fs::remove_file(&measured);
        return Err(Error::Rejected(format!(
            "the origin target (id {}) is in none of the {} photographs (each one's markers and board corners are in {}; `hotspot photo detect` lists every marker found)",
            scene.origin_id,
            files.len(),
            listing.display()
        )));
    };
    let measured_rows: Vec<(Measured, Vec<String>)> = results
        .iter()
        .zip(&assigned)
        .filter(|(r, _)| r.problem.is_none())
        .filter_map(|(r, point)| {
            let raft = r.raft? - origin;
            let position = Measured { point_id: *point.as_ref().ok()?, x: raft.x, y: raft.y, z: raft.z };
            Some((
                position,
                vec![r.name.clone(), r.markers.to_string(), fmt_f64(r.reprojection_px), fmt_f64(r.distance_m)],
            ))
        })
        .collect();
    write_measured(&measured, &["image", "markers", "reprojection_px", "distance_m"], &measured_rows)?;
    if measured_rows.is_empty() {
        return Err(Error::Rejected(format!(
            "no photograph gave a raft position (each one's reason is in {}); measured.csv is empty",
            listing.display()
        )));
    }
    let skipped: Vec<String> =
        results.iter().filter_map(|r| r.problem.as_ref().map(|p| format!("skipped {}: {p}", r.name))).collect();
    let mut text = format!(
        "{} of {} photographs measured; origin target in {} (median position subtracted)",
        measured_rows.len(),
        files.len(),
        origins.len()
    );
    for line in &skipped {
        text.push('\n');
        text.push_str(line);
    }
    text.push_str(&format!("\nwrote {}, {}", measured.display(), listing.display()));
    Ok(text)
}

/// A marker as `photo detect` lists it: its id, its corners as detected (OpenCV's order and
/// pixel convention), and per corner how far the lens-aware edge refit moves it (px; None
/// without a camera).
type FoundMarker = (u32, [nalgebra::Vector2<f64>; 4], [Option<f64>; 4]);

/// One photograph's detections, as `photo detect` lists them.
struct Detections {
    name: String,
    markers: Vec<FoundMarker>,
    charuco: Vec<(usize, nalgebra::Vector2<f64>)>,
}

/// `hotspot photo detect`: every marker and ChArUco corner found in each photograph of
/// `images`, as `markers.csv` (`image,id,corner,x_px,y_px,residual_px`) and `charuco.csv`
/// (`image,corner_id,x_px,y_px`) in `out`, with overlays when asked; one line per photograph.
pub fn detect(
    images: &Path,
    board: Option<&Path>,
    camera: Option<&Path>,
    overlays: bool,
    out: &Path,
    progress: &dyn Progress,
) -> Result<String> {
    let spec = board.map(BoardSpec::read).transpose()?.unwrap_or_default();
    let camera_model = camera.map(Camera::read).transpose()?;
    let files = photographs(images)?;
    let geometry = BoardGeometry::new(&spec);
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let targets: Vec<u32> = spec.targets.iter().map(|t| t.id).collect();
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    if overlays {
        let folder = out.join("overlays");
        std::fs::create_dir_all(&folder).map_err(|e| Error::writing(&folder, e))?;
    }
    let stage = progress.stage("detecting", files.len() as u64);
    let found: Vec<Detections> = files
        .par_iter()
        .map(|path| {
            let image = Raster::load(path)?;
            let view = observe_board(&image, &book, &geometry);
            let markers = view
                .markers
                .iter()
                .map(|m| {
                    let moved = camera_model.as_ref().map(|c| {
                        let refined = crate::photo::refine::refine_with_camera(&image, &m.corners, c);
                        [0, 1, 2, 3].map(|k| (refined[k] - m.corners[k]).norm())
                    });
                    (m.id, m.corners, [0, 1, 2, 3].map(|k| moved.map(|d| d[k])))
                })
                .collect();
            let charuco = view.corners.ids.iter().copied().zip(view.corners.image.iter().copied()).collect();
            if overlays {
                let stem = path.file_stem().map_or_else(|| "photo".into(), |s| s.to_string_lossy().into_owned());
                write_overlay(&out.join("overlays").join(format!("{stem}.png")), &image, &view, &targets)?;
            }
            stage.advance(1);
            Ok(Detections { name: file_name(path), markers, charuco })
        })
        .collect::<Result<_>>()?;
    drop(stage);
    let marker_rows = found.iter().flat_map(|d| {
        d.markers.iter().flat_map(move |(id, corners, moved)| {
            (0..4).map(move |k| {
                vec![
                    d.name.clone(),
                    id.to_string(),
                    k.to_string(),
                    fmt_f64(corners[k].x),
                    fmt_f64(corners[k].y),
                    moved[k].map(fmt_f64).unwrap_or_default(),
                ]
            })
        })
    });
    let markers_csv = out.join("markers.csv");
    write_csv(&markers_csv, &["image", "id", "corner", "x_px", "y_px", "residual_px"], marker_rows)?;
    let charuco_rows = found.iter().flat_map(|d| {
        d.charuco.iter().map(move |(id, p)| vec![d.name.clone(), id.to_string(), fmt_f64(p.x), fmt_f64(p.y)])
    });
    let charuco_csv = out.join("charuco.csv");
    write_csv(&charuco_csv, &["image", "corner_id", "x_px", "y_px"], charuco_rows)?;
    let mut text = String::new();
    for d in &found {
        let board_markers = d.markers.iter().filter(|m| geometry.markers.contains_key(&m.0)).count();
        let seen: Vec<String> = targets
            .iter()
            .map(|t| format!("target {t} {}", if d.markers.iter().any(|m| m.0 == *t) { "found" } else { "missing" }))
            .collect();
        text.push_str(&format!(
            "{}: {} markers ({board_markers} of the board's {}), {} ChArUco corners; {}\n",
            d.name,
            d.markers.len(),
            geometry.markers.len(),
            d.charuco.len(),
            seen.join(", ")
        ));
    }
    text.push_str(&format!("wrote {}, {}", markers_csv.display(), charuco_csv.display()));
    Ok(text)
}
