//! What `photo measure` saw in a photograph, drawn over it: every decoded marker outlined
//! (board markers green, the origin and raft targets red, their first corner marked), each
//! ChArUco corner as a blue cross. Large photographs are halved so the PNG stays small.

use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Vector2;

use crate::error::Result;
use crate::photo::calibrate::BoardView;
use crate::photo::raster::Raster;
use crate::plot::write_rgb_png;

/// Writes the overlay of `view` (found in `image`) as PNG; `targets` are drawn in red.
pub fn write_overlay(path: &Path, image: &Raster, view: &BoardView, targets: &[u32]) -> Result<()> {
    let step = if image.width > 3000 { 2 } else { 1 };
    let (w, h) = (image.width / step, image.height / step);
    let mut canvas = RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = image.pixels[(y as usize * step) * image.width + x as usize * step];
        Rgb([v, v, v])
    });
    let scale = 1.0 / step as f64;
    for marker in &view.markers {
        let colour = if targets.contains(&marker.id) { Rgb([230, 30, 30]) } else { Rgb([20, 200, 60]) };
        for k in 0..4 {
            line(&mut canvas, marker.corners[k] * scale, marker.corners[(k + 1) % 4] * scale, colour);
        }
        let first = marker.corners[0] * scale;
        for d in -2i32..=2 {
            for e in -2i32..=2 {
                put(&mut canvas, first.x as i64 + i64::from(d), first.y as i64 + i64::from(e), colour);
            }
        }
    }
    for q in &view.corners.image {
        let c = q * scale;
        line(&mut canvas, c - Vector2::new(4.0, 0.0), c + Vector2::new(4.0, 0.0), Rgb([40, 90, 255]));
        line(&mut canvas, c - Vector2::new(0.0, 4.0), c + Vector2::new(0.0, 4.0), Rgb([40, 90, 255]));
    }
    write_rgb_png(path, canvas.as_raw(), (w as u32, h as u32))
}

fn put(canvas: &mut RgbImage, x: i64, y: i64, colour: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < canvas.width() && (y as u32) < canvas.height() {
        canvas.put_pixel(x as u32, y as u32, colour);
    }
}

/// A two-pixel-wide straight line.
fn line(canvas: &mut RgbImage, a: Vector2<f64>, b: Vector2<f64>, colour: Rgb<u8>) {
    let steps = ((b - a).norm().ceil() as usize).clamp(1, 20_000);
    for s in 0..=steps {
        let p = a + (b - a) * (s as f64 / steps as f64);
        put(canvas, p.x.round() as i64, p.y.round() as i64, colour);
        put(canvas, p.x.round() as i64 + 1, p.y.round() as i64, colour);
    }
}
