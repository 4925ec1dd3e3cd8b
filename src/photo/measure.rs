//! Raft positions from photographs: in each image the board's pose (from its ChArUco
//! corners) and the loose targets' poses (planar PnP on their four corners); each target's
//! centre expressed in the board's frame with the board's axes turned onto the mapper's
//! (x along the columns, y up the printed rows, z out of the board towards the camera);
//! the raft relative to the median position of the origin target over all images.

use nalgebra::Vector3;

use crate::photo::board::BoardSpec;
use crate::photo::calibrate::{observe_board, BoardView};
use crate::photo::camera::Camera;
use crate::photo::charuco::BoardGeometry;
use crate::photo::detect::CodeBook;
use crate::photo::pose::{planar_pose, square_corners};
use crate::photo::raster::Raster;
use crate::photo::refine::refine_with_camera;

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

/// Measures one photograph; also returns what was found in it (for overlays).
pub fn measure_image(image: &Raster, name: &str, scene: &Scene<'_>) -> (ImageMeasurement, BoardView) {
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
        return (result, view);
    }
    let object: Vec<Vector3<f64>> = view.corners.ids.iter().map(|&id| scene.board.corners[id]).collect();
    let Some(board) = planar_pose(scene.camera, &object, &view.corners.image, false) else {
        result.problem = Some("the board's pose could not be solved".into());
        return (result, view);
    };
    let mut squared = board.rms_px.powi(2) * object.len() as f64;
    let mut points = object.len();
    let mut locate = |id: u32| -> Option<(Vector3<f64>, f64)> {
        let marker = view.markers.iter().find(|m| m.id == id)?;
        let corners = refine_with_camera(image, &marker.corners, scene.camera);
        let fit = planar_pose(scene.camera, &square_corners(scene.target_size(id)), &corners, true)?;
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
    (result, view)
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

/// A dwell's window: its point and when it began and ended (UNIX s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DwellWindow {
    pub point_id: u32,
    pub start: f64,
    pub end: f64,
}

/// The dwell each photograph was taken in, by its capture time: `Ok(point_id)`, or why
/// not (outside every dwell, or a later photograph of a dwell already photographed).
pub fn match_to_dwells(times: &[f64], dwells: &[DwellWindow]) -> Vec<Result<u32, String>> {
    let mut taken = std::collections::BTreeMap::new();
    times
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let Some(dwell) = dwells.iter().find(|d| d.start <= t && t <= d.end) else {
                let nearest = dwells
                    .iter()
                    .map(|d| if t < d.start { d.start - t } else { t - d.end })
                    .fold(f64::INFINITY, f64::min);
                return Err(format!("taken outside every dwell ({nearest:.1} s from the nearest)"));
            };
            match taken.get(&dwell.point_id) {
                Some(first) => {
                    Err(format!("dwell of point {} already photographed (photograph {first})", dwell.point_id))
                }
                None => {
                    taken.insert(dwell.point_id, k + 1);
                    Ok(dwell.point_id)
                }
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn photographs_match_the_dwell_they_were_taken_in() {
        let dwells = [
            DwellWindow { point_id: 7, start: 100.0, end: 110.0 },
            DwellWindow { point_id: 8, start: 115.0, end: 125.0 },
        ];
        let matched = match_to_dwells(&[105.0, 112.0, 116.0, 124.0], &dwells);
        assert_eq!(matched[0], Ok(7));
        assert!(matched[1].as_ref().unwrap_err().contains("outside every dwell (2.0 s"));
        assert_eq!(matched[2], Ok(8));
        assert!(matched[3].as_ref().unwrap_err().contains("already photographed (photograph 3)"));
    }
}
