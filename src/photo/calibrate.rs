//! Camera calibration from ChArUco views, as the reference does it: a view counts only
//! when ≥ 95 % of the board's corners are found; pinhole with the rational distortion,
//! principal point held at the image centre; Zhang's closed form for the focal lengths
//! and each view's pose, then Levenberg–Marquardt on the reprojection error of every
//! corner (`bundle`). Sets that cannot determine a camera are refused with the reason.

use nalgebra::{Matrix2, Vector2, Vector3};

use crate::error::{Error, Result};
use crate::photo::bundle::{refine, ViewPoints};
use crate::photo::camera::Camera;
use crate::photo::charuco::{interpolate_corners, BoardGeometry, CharucoCorners};
use crate::photo::detect::{detect_markers, CodeBook, Marker};
use crate::photo::geometry::{Homography, Pose};
use crate::photo::pose::initial_pose;
use crate::photo::raster::Raster;

/// What one photograph of the board shows.
#[derive(Debug, Clone)]
pub struct BoardView {
    pub markers: Vec<Marker>,
    pub corners: CharucoCorners,
    /// Median edge rise width of the markers found (px; 2.5 σ of a Gaussian blur).
    pub edge_width_px: f64,
}

/// Markers and chessboard corners of one image.
pub fn observe_board(image: &Raster, book: &CodeBook, board: &BoardGeometry) -> BoardView {
    let markers = detect_markers(image, book);
    let corners = interpolate_corners(image, board, &markers);
    let mut widths: Vec<f64> = markers.iter().map(|m| m.edge_width_px).collect();
    widths.sort_by(f64::total_cmp);
    let edge_width_px = widths.get(widths.len() / 2).copied().unwrap_or(f64::NAN);
    BoardView { markers, corners, edge_width_px }
}

/// A view offered to calibration: its name (the file) and image size.
#[derive(Debug, Clone)]
pub struct ViewInput {
    pub name: String,
    pub size: (u32, u32),
    pub view: BoardView,
}

/// Share of the board's corners a view must show to be used (the reference's rule).
pub const MIN_CORNER_FRACTION: f64 = 0.95;
/// Fewest usable views: the rational model has ten intrinsic unknowns here.
pub const MIN_VIEWS: usize = 10;
/// Views whose edges rise over more than this (px) are too blurred to place corners.
pub const MAX_EDGE_WIDTH_PX: f64 = 6.0;
/// The board's orientation must vary by more than this across the views (degrees), or
/// the focal length and the distance cannot be told apart.
pub const MIN_TILT_SPREAD_DEG: f64 = 5.0;

/// One view's part of the result.
#[derive(Debug, Clone)]
pub struct ViewResult {
    pub name: String,
    pub corners: usize,
    pub rms_px: f64,
    pub pose: Pose,
    /// Corner positions found (px) and their reprojection residuals (px).
    pub image: Vec<Vector2<f64>>,
    pub residuals: Vec<Vector2<f64>>,
}

/// A calibrated camera and how well it fits.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub camera: Camera,
    pub rms_px: f64,
    pub views: Vec<ViewResult>,
    /// Views not used, with the reason.
    pub rejected: Vec<(String, String)>,
}

/// Calibrates from the views (all of one image size).
pub fn calibrate(inputs: &[ViewInput], board: &BoardGeometry) -> Result<Calibration> {
    let Some(first) = inputs.first() else {
        return Err(Error::Rejected("no photographs to calibrate from".into()));
    };
    let (width, height) = first.size;
    if let Some(other) = inputs.iter().find(|v| v.size != first.size) {
        return Err(Error::Rejected(format!(
            "{} is {} × {} px but {} is {width} × {height}: calibrate one camera at one image size",
            other.name, other.size.0, other.size.1, first.name
        )));
    }
    let total = board.corners.len();
    let needed = (MIN_CORNER_FRACTION * total as f64).ceil() as usize;
    let mut kept = Vec::new();
    let mut rejected = Vec::new();
    for input in inputs {
        let found = input.view.corners.ids.len();
        if found < needed {
            rejected.push((input.name.clone(), format!("{found} of {total} corners found (need {needed})")));
        } else if input.view.edge_width_px.is_nan() || input.view.edge_width_px > MAX_EDGE_WIDTH_PX {
            rejected.push((
                input.name.clone(),
                format!("blurred: edges {:.1} px wide (at most {MAX_EDGE_WIDTH_PX} px)", input.view.edge_width_px),
            ));
        } else {
            kept.push(input);
        }
    }
    if kept.len() < MIN_VIEWS {
        let reasons: Vec<String> = rejected.iter().map(|(n, r)| format!("{n}: {r}")).collect();
        return Err(Error::Rejected(format!(
            "{} usable views of {} (need at least {MIN_VIEWS}){}{}",
            kept.len(),
            inputs.len(),
            if reasons.is_empty() { "" } else { "; not used: " },
            reasons.join("; ")
        )));
    }
    let views: Vec<ViewPoints> = kept
        .iter()
        .map(|v| ViewPoints {
            object: v.view.corners.ids.iter().map(|&id| board.corners[id]).collect(),
            image: v.view.corners.image.clone(),
        })
        .collect();
    let start = Camera::pinhole(width, height, 1.0, 1.0);
    let (fx, fy) = focal_lengths(&views, start.cx, start.cy).ok_or_else(degenerate)?;
    let camera = Camera::pinhole(width, height, fx, fy);
    let poses: Vec<Pose> = views
        .iter()
        .map(|v| initial_pose(&camera, &v.object, &v.image))
        .collect::<Option<_>>()
        .ok_or_else(degenerate)?;
    let normals: Vec<Vector3<f64>> = poses.iter().map(|p| p.rotation * Vector3::z()).collect();
    let spread = normals
        .iter()
        .flat_map(|a| normals.iter().map(move |b| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()))
        .fold(0.0, f64::max);
    if spread < MIN_TILT_SPREAD_DEG {
        return Err(Error::Rejected(format!(
            "the board faces the same way in every view (orientations within {spread:.1}°, need more than \
             {MIN_TILT_SPREAD_DEG}°): {}; photograph it tilted 20–45° in several directions",
            degenerate()
        )));
    }
    let fit = refine(&camera, &poses, &views).ok_or_else(degenerate)?;
    let c = &fit.camera;
    if !(c.fx.is_finite() && c.fy.is_finite() && c.fx > 0.0 && c.fy > 0.0) {
        return Err(degenerate());
    }
    let results = kept
        .iter()
        .zip(&views)
        .enumerate()
        .map(|(k, (input, view))| ViewResult {
            name: input.name.clone(),
            corners: view.image.len(),
            rms_px: fit.view_rms[k],
            pose: fit.poses[k],
            image: view.image.clone(),
            residuals: fit.residuals[k].clone(),
        })
        .collect();
    Ok(Calibration { camera: fit.camera, rms_px: fit.rms, views: results, rejected })
}

fn degenerate() -> Error {
    Error::Rejected(
        "the views do not determine the camera (coplanar, fronto-parallel or too few distinct poses)".into(),
    )
}

/// Zhang's closed form with the principal point known and no skew: with the image moved
/// to the principal point, B = diag(1/fx², 1/fy², 1), and each view's homography
/// [h1 h2 h3] gives h1ᵀBh2 = 0 and h1ᵀBh1 = h2ᵀBh2, linear in (1/fx², 1/fy²).
fn focal_lengths(views: &[ViewPoints], cx: f64, cy: f64) -> Option<(f64, f64)> {
    let mut ata = Matrix2::zeros();
    let mut atb = Vector2::zeros();
    for view in views {
        let plane: Vec<Vector2<f64>> = view.object.iter().map(|p| p.xy()).collect();
        let centred: Vec<Vector2<f64>> = view.image.iter().map(|q| Vector2::new(q.x - cx, q.y - cy)).collect();
        let h = Homography::from_points(&plane, &centred)?.0;
        let h = h / h.norm();
        let (h1, h2) = (h.column(0), h.column(1));
        let rows = [
            ([h1[0] * h2[0], h1[1] * h2[1]], -h1[2] * h2[2]),
            ([h1[0] * h1[0] - h2[0] * h2[0], h1[1] * h1[1] - h2[1] * h2[1]], -(h1[2] * h1[2] - h2[2] * h2[2])),
        ];
        for (a, b) in rows {
            let a = Vector2::new(a[0], a[1]);
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let solution = ata.try_inverse()? * atb;
    (solution.x > 0.0 && solution.y > 0.0).then(|| (1.0 / solution.x.sqrt(), 1.0 / solution.y.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::photo::board::BoardSpec;
    use nalgebra::Rotation3;

    fn synthetic_views(camera: &Camera, tilts: &[(f64, f64)]) -> (BoardGeometry, Vec<ViewInput>) {
        let board = BoardGeometry::new(&BoardSpec::default());
        let inputs = tilts
            .iter()
            .enumerate()
            .map(|(k, &(a, b))| {
                let pose = Pose {
                    rotation: Rotation3::new(Vector3::new(a, b, 0.05 * k as f64)),
                    translation: Vector3::new(-90.0, -120.0, 450.0 + 10.0 * k as f64),
                };
                let image = board.corners.iter().map(|c| camera.project(&pose.apply(c)).unwrap()).collect();
                let corners = CharucoCorners { ids: (0..board.corners.len()).collect(), image };
                ViewInput {
                    name: format!("view{k}"),
                    size: (camera.width, camera.height),
                    view: BoardView { markers: vec![], corners, edge_width_px: 1.0 },
                }
            })
            .collect();
        (board, inputs)
    }

    #[test]
    fn exact_corners_give_back_the_camera() {
        let mut truth = Camera::pinhole(4032, 3024, 3100.0, 3080.0);
        truth.distortion = [0.08, -0.15, 0.0005, -0.0003, 0.05, 0.01, 0.0, 0.02];
        let tilts: Vec<(f64, f64)> =
            (0..12).map(|k| (0.4 * (f64::from(k) * 0.9).sin(), 0.4 * (f64::from(k) * 1.3).cos())).collect();
        let (board, inputs) = synthetic_views(&truth, &tilts);
        let fit = calibrate(&inputs, &board).unwrap();
        assert!(fit.rms_px < 1e-3, "rms {}", fit.rms_px);
        assert!((fit.camera.fx / truth.fx - 1.0).abs() < 1e-5 && (fit.camera.fy / truth.fy - 1.0).abs() < 1e-5);
    }

    #[test]
    fn a_board_always_facing_the_camera_is_refused() {
        let truth = Camera::pinhole(4032, 3024, 3100.0, 3100.0);
        let (board, inputs) = synthetic_views(&truth, &[(0.0, 0.0); 12]);
        let message = calibrate(&inputs, &board).unwrap_err().to_string();
        assert!(message.contains("do not determine the camera"), "{message}");
        let (board, few) = synthetic_views(&truth, &[(0.3, 0.1), (-0.2, 0.3), (0.1, -0.3)]);
        let message = calibrate(&few, &board).unwrap_err().to_string();
        assert!(message.contains("3 usable views of 3 (need at least 10)"), "{message}");
    }
}
