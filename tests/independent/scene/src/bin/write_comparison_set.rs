//! Writes the comparison set to a folder for `tests/independent/opencv_charuco.py`:
//! the photographs, `corners_truth.csv` (image,id,u,v), `targets_truth.csv`
//! (image,id,x_mm,y_mm,z_mm in the board frame), `target_corners_truth.csv` (image,id,corner,u,v) and `camera.csv` (the lens).
//!
//! `cargo run -p hotspot-scene --release --bin write_comparison_set -- DIR`

use std::fmt::Write as _;

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("usage: write_comparison_set DIR"));
    std::fs::create_dir_all(&dir).unwrap();
    let lens = hotspot_scene::Lens::phone();
    let bits = hotspot_scene::dictionary_bits();
    let (mut corners, mut targets) = (String::from("image,id,u,v\n"), String::from("image,id,x_mm,y_mm,z_mm\n"));
    let mut target_corners = String::from("image,id,corner,u,v\n");
    for k in 0..hotspot_scene::COMPARISON_VIEWS {
        let view = hotspot_scene::comparison_view(k, &lens, &bits);
        view.image.save(dir.join(&view.name)).unwrap();
        for (id, q) in &view.corners {
            writeln!(corners, "{},{id},{},{}", view.name, q.x, q.y).unwrap();
        }
        for (id, p) in &view.targets {
            writeln!(targets, "{},{id},{},{},{}", view.name, p.x, p.y, p.z).unwrap();
        }
        for (id, quad) in &view.target_corners {
            for (c, q) in quad.iter().enumerate() {
                writeln!(target_corners, "{},{id},{c},{},{}", view.name, q.x, q.y).unwrap();
            }
        }
    }
    std::fs::write(dir.join("corners_truth.csv"), corners).unwrap();
    std::fs::write(dir.join("targets_truth.csv"), targets).unwrap();
    std::fs::write(dir.join("target_corners_truth.csv"), target_corners).unwrap();
    let k: Vec<String> = lens.k.iter().map(|v| v.to_string()).collect();
    std::fs::write(
        dir.join("camera.csv"),
        format!(
            "width,height,fx,fy,cx,cy,k\n{},{},{},{},{},{},{}\n",
            lens.width,
            lens.height,
            lens.fx,
            lens.fy,
            lens.cx,
            lens.cy,
            k.join(" ")
        ),
    )
    .unwrap();
}
