//! Raft positions from photographs: in each image the board's pose (from its ChArUco
//! corners) and the loose targets' poses (planar PnP on their four corners); each target's
//! centre expressed in the board's frame with the board's axes turned onto the mapper's
//! (x along the columns, y up the printed rows, z out of the board towards the camera);
//! the raft relative to the median position of the origin target over all images.

use nalgebra::Vector3;

use crate::photo::board::BoardSpec;
use crate::photo::calibrate::observe_board;
use crate::photo::camera::Camera;
use crate::photo::charuco::BoardGeometry;
use crate::photo::detect::CodeBook;
use crate::photo::pose::{planar_pose, square_corners};
use crate::photo::raster::Raster;

/// Fewest board corners for a board pose.
pub const MIN_BOARD_CORNERS: usize = 12;

/// What one photograph gave.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMeasurement {
    pub name: String,
    pub markers: usize,
    pub board_corners: usize,
    /// RMS reprojection error over the board's corners and the targets' corners (px).
    pub reprojection_px: f64,
    /// Camera to raft target (m), NaN when the raft target was not found.
    pub distance_m: f64,
    /// Target centres in the mapper-aligned board frame (m).
    pub origin: Option<Vector3<f64>>,
    pub raft: Option<Vector3<f64>>,
    /// Why the image gives no raft position, if it does not.
    pub problem: Option<String>,
}

/// The board, its targets and what to look for.
pub struct Scene<'a> {
    pub spec: &'a BoardSpec,
    pub board: &'a BoardGeometry,
    pub book: &'a CodeBook,
    pub camera: &'a Camera,
    pub origin_id: u32,
    pub raft_id: u32,
}

impl Scene<'_> {
    fn target_size(&self, id: u32) -> f64 {
        self.spec.targets.iter().find(|t| t.id == id).map_or(24.93, |t| t.size_mm)
    }
}

/// Board frame (x right, y down the print, z into it) → mapper axes (x, −y, −z), mm → m.
fn to_mapper(p: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, -p.y, -p.z) / 1000.0
}

/// Measures one photograph.
pub fn measure_image(image: &Raster, name: &str, scene: &Scene<'_>) -> ImageMeasurement {
    let view = observe_board(image, scene.book, scene.board);
    let mut result = ImageMeasurement {
        name: name.to_string(),
        markers: view.markers.len(),
        board_corners: view.corners.ids.len(),
        reprojection_px: f64::NAN,
        distance_m: f64::NAN,
        origin: None,
        raft: None,
        problem: None,
    };
    if view.corners.ids.len() < MIN_BOARD_CORNERS {
        result.problem =
            Some(format!("board not found ({} corners, need {MIN_BOARD_CORNERS})", view.corners.ids.len()));
        return result;
    }
    let object: Vec<Vector3<f64>> = view.corners.ids.iter().map(|&id| scene.board.corners[id]).collect();
    let Some(board) = planar_pose(scene.camera, &object, &view.corners.image, false) else {
        result.problem = Some("the board's pose could not be solved".into());
        return result;
    };
    let mut squared = board.rms_px.powi(2) * object.len() as f64;
    let mut points = object.len();
    let mut locate = |id: u32| -> Option<(Vector3<f64>, f64)> {
        let marker = view.markers.iter().find(|m| m.id == id)?;
        let fit = planar_pose(scene.camera, &square_corners(scene.target_size(id)), &marker.corners, true)?;
        squared += fit.rms_px.powi(2) * 4.0;
        points += 4;
        let in_board = board.pose.rotation.inverse() * (fit.pose.translation - board.pose.translation);
        Some((to_mapper(in_board), fit.pose.translation.norm() / 1000.0))
    };
    result.origin = locate(scene.origin_id).map(|(p, _)| p);
    if let Some((p, distance)) = locate(scene.raft_id) {
        result.raft = Some(p);
        result.distance_m = distance;
    } else {
        result.problem = Some(format!("raft target (id {}) not found", scene.raft_id));
    }
    result.reprojection_px = (squared / points as f64).sqrt();
    result
}

/// Component-wise median of positions.
pub fn median_position(positions: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if positions.is_empty() {
        return None;
    }
    let axis = |k: usize| {
        let mut v: Vec<f64> = positions.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    Some(Vector3::new(axis(0), axis(1), axis(2)))
}
