//! Photogrammetry speed: one 12 MP photograph (4032 × 3024, the board and both targets at
//! 600 mm, rendered by the test scene) detected and posed on one core — markers, ChArUco
//! corners, board pose, target poses — five times; prints the median and each stage.
//!
//! `cargo bench --bench photo` (release). Target: under 1 s per photograph.

use std::time::Instant;

use hotspot::photo::board::BoardSpec;
use hotspot::photo::calibrate::observe_board;
use hotspot::photo::camera::Camera;
use hotspot::photo::charuco::BoardGeometry;
use hotspot::photo::detect::{detect_markers, CodeBook};
use hotspot::photo::dictionary::Dictionary;
use hotspot::photo::measure::{measure_image, Scene};
use hotspot::photo::raster::Raster;
use hotspot_scene as scene;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let lens = scene::Lens::phone();
    let bits = scene::dictionary_bits();
    let planes = scene::mapper_scene(&bits, (0.31, 0.32));
    let photo = scene::render(&lens, &planes, &[], &scene::Exposure::default());
    let image = Raster { width: photo.width() as usize, height: photo.height() as usize, pixels: photo.into_raw() };
    let spec = BoardSpec::default();
    let board = BoardGeometry::new(&spec);
    let book = CodeBook::new(&Dictionary::dict_4x4_1000());
    let mut camera = Camera::pinhole(4032, 3024, lens.fx, lens.fy);
    camera.distortion = lens.k;
    let scene = Scene { spec: &spec, board: &board, book: &book, camera: &camera, origin_id: 998, raft_id: 999 };
    // One core: the work below is single-threaded by construction; the pool is pinned too.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let (mut detect, mut observe, mut full) = (vec![], vec![], vec![]);
    let mut last = None;
    pool.install(|| {
        for _ in 0..5 {
            let t = Instant::now();
            let markers = detect_markers(&image, &book);
            detect.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let view = observe_board(&image, &book, &board);
            observe.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let (result, _) = measure_image(&image, "bench", &scene);
            full.push(t.elapsed().as_secs_f64());
            last = Some((markers.len(), view.corners.ids.len(), result));
        }
    });
    let (markers, corners, result) = last.unwrap();
    println!(
        "photo: 4032 × 3024 px, {markers} markers, {corners} ChArUco corners, reprojection {:.3} px",
        result.reprojection_px
    );
    println!("  detect markers          median {:.3} s", median(detect));
    println!("  + ChArUco corners       median {:.3} s", median(observe));
    let total = median(full);
    println!(
        "  + board and target poses median {total:.3} s  ({:.1} MP/s; target < 1 s: {})",
        12.19 / total,
        if total < 1.0 { "met" } else { "NOT met" }
    );
}
