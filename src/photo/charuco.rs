//! ChArUco corners: the chessboard's inner corners located from the markers beside each
//! (a local homography from their corners predicts it), then refined to subpixel on the
//! saddle (`refine::corner_subpix`), as OpenCV's `CharucoDetector` does without a camera.

use std::collections::HashMap;

use nalgebra::{Vector2, Vector3};

use crate::photo::board::BoardSpec;
use crate::photo::detect::Marker;
use crate::photo::geometry::Homography;
use crate::photo::raster::Raster;
use crate::photo::refine::corner_subpix;

/// The board's points in its own frame (mm; x along the columns, y down the rows from the
/// top-left corner of the printed board, z = 0 on it).
#[derive(Debug, Clone)]
pub struct BoardGeometry {
    /// Per marker id, its corners as printed: top-left, top-right, bottom-right, bottom-left.
    pub markers: HashMap<u32, [Vector3<f64>; 4]>,
    /// Inner chessboard corners, row by row from the top-left (OpenCV's ChArUco ids).
    pub corners: Vec<Vector3<f64>>,
    /// The markers in the white squares touching each inner corner.
    pub neighbours: Vec<Vec<u32>>,
}

impl BoardGeometry {
    pub fn new(spec: &BoardSpec) -> BoardGeometry {
        let [nx, ny] = spec.squares;
        let s = spec.square_mm;
        let margin = (s - spec.marker_mm) / 2.0;
        let id_of = |column: u32, row: u32| spec.first_id + (row * nx + column) / 2;
        let mut markers = HashMap::new();
        for row in 0..ny {
            for column in 0..nx {
                if !BoardSpec::white(column, row) {
                    continue;
                }
                let (x0, y0) = (f64::from(column) * s + margin, f64::from(row) * s + margin);
                let l = spec.marker_mm;
                markers.insert(
                    id_of(column, row),
                    [
                        Vector3::new(x0, y0, 0.0),
                        Vector3::new(x0 + l, y0, 0.0),
                        Vector3::new(x0 + l, y0 + l, 0.0),
                        Vector3::new(x0, y0 + l, 0.0),
                    ],
                );
            }
        }
        let mut corners = Vec::new();
        let mut neighbours = Vec::new();
        for j in 1..ny {
            for i in 1..nx {
                corners.push(Vector3::new(f64::from(i) * s, f64::from(j) * s, 0.0));
                let around = [(i - 1, j - 1), (i, j - 1), (i - 1, j), (i, j)];
                neighbours
                    .push(around.iter().filter(|&&(c, r)| BoardSpec::white(c, r)).map(|&(c, r)| id_of(c, r)).collect());
            }
        }
        BoardGeometry { markers, corners, neighbours }
    }
}

/// Chessboard corners found in one image: their ids (indices into `BoardGeometry::corners`)
/// and positions (px).
#[derive(Debug, Clone, Default)]
pub struct CharucoCorners {
    pub ids: Vec<usize>,
    pub image: Vec<Vector2<f64>>,
}

/// The inner corners beside the detected board markers, each refined on its saddle.
pub fn interpolate_corners(image: &Raster, board: &BoardGeometry, markers: &[Marker]) -> CharucoCorners {
    let found: HashMap<u32, &Marker> =
        markers.iter().filter(|m| board.markers.contains_key(&m.id)).map(|m| (m.id, m)).collect();
    let mut out = CharucoCorners::default();
    for (id, (corner, neighbours)) in board.corners.iter().zip(&board.neighbours).enumerate() {
        let (mut from, mut to) = (Vec::with_capacity(8), Vec::with_capacity(8));
        for marker in neighbours.iter().filter_map(|n| found.get(n)) {
            let printed = &board.markers[&marker.id];
            for (p, q) in printed.iter().zip(&marker.corners) {
                from.push(p.xy());
                to.push(*q);
            }
        }
        // Both markers beside the corner, as OpenCV's default (`minMarkers = 2`): a corner
        // next to an occluded marker may itself be partly hidden.
        if from.len() < 4 * neighbours.len() {
            continue;
        }
        let Some(h) = Homography::from_points(&from, &to) else { continue };
        let predicted = h.apply(&corner.xy());
        // The window reaches at most to the marker corners diagonal to the chessboard corner
        // (a margin away along each axis), where its Gaussian weight is already small: on
        // the comparison set this half-width places corners 5 % better than OpenCV, and
        // 0.8 of it 6 % worse.
        let nearest = to.iter().map(|q| (q - predicted).norm()).fold(f64::INFINITY, f64::min);
        let half = ((1.0 * nearest / std::f64::consts::SQRT_2).floor() as usize).clamp(2, 15);
        if let Some(q) = corner_subpix(image, predicted, half) {
            out.ids.push(id);
            out.image.push(q);
        }
    }
    out
}
