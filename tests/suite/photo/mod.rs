//! Photogrammetry: the printable board and targets are OpenCV's, pixel for pixel (up to
//! the rounding of cell edges), and print at their true size; markers and corners are found
//! as well as OpenCV finds them; cameras are calibrated and raft positions measured from
//! rendered photographs with known truth.

use crate::common;

use crate::common::{assert_exit, hotspot, path_str, stderr, stdout};
use hotspot::photo::board::{render_board, render_target, BoardSpec};
use hotspot::photo::calibrate::{calibrate, observe_board, ViewInput};
use hotspot::photo::charuco::BoardGeometry;
use hotspot::photo::detect::CodeBook;
use hotspot::photo::dictionary::Dictionary;
use hotspot::photo::raster::Raster;
use hotspot_scene as scene;
use nalgebra::{Vector2, Vector3};

mod board;
mod calibration;
mod detection;
mod measurement;

fn grey(path: &std::path::Path) -> image::GrayImage {
    image::open(path).unwrap().to_luma8()
}

/// Fraction of pixels whose black/white differs between a drawing and OpenCV's.
fn mismatch(mine: &hotspot::photo::raster::Raster, reference: &image::GrayImage) -> f64 {
    assert_eq!((mine.width as u32, mine.height as u32), reference.dimensions());
    let differ = mine.pixels.iter().zip(reference.pixels()).filter(|(a, b)| (**a > 127) != (b[0] > 127)).count();
    differ as f64 / mine.pixels.len() as f64
}

fn raster_of(image: &image::GrayImage) -> Raster {
    Raster { width: image.width() as usize, height: image.height() as usize, pixels: image.as_raw().clone() }
}

/// The camera file for the scene's lens, as `photo calibrate` writes one.
/// The renderer's true lens as a hotspot camera (the same pinhole and OpenCV-ordered
/// distortion terms).
fn camera_of(lens: &scene::Lens) -> hotspot::photo::camera::Camera {
    let mut camera = hotspot::photo::camera::Camera::pinhole(lens.width as u32, lens.height as u32, lens.fx, lens.fy);
    (camera.cx, camera.cy, camera.distortion) = (lens.cx, lens.cy, lens.k);
    camera
}
