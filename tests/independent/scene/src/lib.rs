//! Photographs rendered independently of hotspot's photogrammetry: a camera with OpenCV's
//! rational distortion written out again here (not hotspot's `Camera`), the ChArUco board
//! and loose targets drawn from the dictionary file by their printed geometry, each pixel
//! the mean of four rays (one jittered in each quarter) traced through the lens onto the planes, then Gaussian lens blur,
//! sensor noise and 8-bit quantisation. Occluders (the raft's body) hide part of a view.

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The camera: pinhole, rational distortion (k1 k2 p1 p2 k3 k4 k5 k6).
#[derive(Clone, Debug)]
pub struct Lens {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k: [f64; 8],
}

impl Lens {
    /// A phone-like 12 MP camera with moderate barrel distortion.
    pub fn phone() -> Lens {
        Lens {
            width: 4032,
            height: 3024,
            fx: 3050.0,
            fy: 3046.0,
            cx: 2015.5,
            cy: 1511.5,
            k: [0.11, -0.24, 0.0006, -0.0004, 0.09, 0.03, -0.02, 0.04],
        }
    }

    fn distorted(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = self.k;
        let r2 = x * x + y * y;
        let num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
        let f = num / den;
        (x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x), y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)
    }

    /// Where a camera-frame point lands (px).
    pub fn pixel(&self, p: Vector3<f64>) -> Vector2<f64> {
        let (x, y) = self.distorted(p.x / p.z, p.y / p.z);
        Vector2::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// The undistorted ray (x, y, 1) through a pixel, by fixed-point iteration then a few
    /// secant-free Gauss–Newton steps with a finite-difference Jacobian.
    fn ray(&self, u: f64, v: f64) -> (f64, f64) {
        let (tx, ty) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let (mut x, mut y) = (tx, ty);
        for _ in 0..30 {
            let (dx, dy) = self.distorted(x, y);
            let (ex, ey) = (dx - tx, dy - ty);
            if ex.abs() + ey.abs() < 1e-13 {
                break;
            }
            let h = 1e-6;
            let (ax, ay) = self.distorted(x + h, y);
            let (bx, by) = self.distorted(x, y + h);
            let (j11, j21, j12, j22) = ((ax - dx) / h, (ay - dy) / h, (bx - dx) / h, (by - dy) / h);
            let det = j11 * j22 - j12 * j21;
            x -= (j22 * ex - j12 * ey) / det;
            y -= (-j21 * ex + j11 * ey) / det;
        }
        (x, y)
    }
}

/// A flat printed thing in the scene: a function of its own (x, y) in mm giving the
/// reflectance (0 black … 1 white) or None outside it, and its pose into the camera.
pub struct Plane<'a> {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    pub paint: Box<dyn Fn(f64, f64) -> Option<f64> + Sync + 'a>,
    /// What `paint` can cover in its own frame: x from, y from, x to, y to (mm).
    pub extent: [f64; 4],
}

/// The dictionary's bits, read from the data file directly (not through hotspot).
pub fn dictionary_bits() -> Vec<[bool; 16]> {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../data/aruco/DICT_4X4_1000.csv"),
    )
    .unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("id"))
        .map(|l| {
            let bits = l.split(',').nth(1).unwrap().trim();
            let mut out = [false; 16];
            for (o, b) in out.iter_mut().zip(bits.bytes()) {
                *o = b == b'1';
            }
            out
        })
        .collect()
}

fn marker_paint(bits: [bool; 16], side: f64, x: f64, y: f64) -> f64 {
    // x, y from the marker's top-left corner, in mm; a one-cell black border.
    let cell = side / 6.0;
    let (i, j) = ((y / cell).floor() as i64, (x / cell).floor() as i64);
    if !(1..=4).contains(&i) || !(1..=4).contains(&j) {
        return 0.0;
    }
    if bits[((i - 1) * 4 + (j - 1)) as usize] {
        1.0
    } else {
        0.0
    }
}

/// The reference ChArUco board (15 × 20 squares of 12 mm, 8.82 mm markers from id 0),
/// origin at its top-left corner, y down the rows.
pub fn board_paint(bits: &[[bool; 16]]) -> impl Fn(f64, f64) -> Option<f64> + Sync + '_ {
    move |x, y| {
        let (s, m, nx, ny) = (12.0, 8.82, 15i64, 20i64);
        // A 10 mm white border around the print.
        if x < -10.0 || y < -10.0 || x > nx as f64 * s + 10.0 || y > ny as f64 * s + 10.0 {
            return None;
        }
        if x < 0.0 || y < 0.0 || x >= nx as f64 * s || y >= ny as f64 * s {
            return Some(1.0);
        }
        let (c, r) = ((x / s).floor() as i64, (y / s).floor() as i64);
        if (c + r) % 2 == 0 {
            return Some(0.0);
        }
        let margin = (s - m) / 2.0;
        let (u, v) = (x - c as f64 * s - margin, y - r as f64 * s - margin);
        if u < 0.0 || v < 0.0 || u >= m || v >= m {
            return Some(1.0);
        }
        Some(marker_paint(bits[((r * nx + c) / 2) as usize], m, u, v))
    }
}

/// A loose target: marker `id` of `side` mm centred on its own origin, y down as printed,
/// with a white quiet zone of one cell.
pub fn target_paint(bits: &[[bool; 16]], id: usize, side: f64) -> impl Fn(f64, f64) -> Option<f64> + Sync + '_ {
    move |x, y| {
        let half = side / 2.0;
        let zone = half + side / 6.0;
        if x.abs() > zone || y.abs() > zone {
            return None;
        }
        if x.abs() >= half || y.abs() >= half {
            return Some(1.0);
        }
        Some(marker_paint(bits[id], side, x + half, y + half))
    }
}

/// The inner corners of the reference board (mm, board frame), row by row.
pub fn board_corners() -> Vec<Vector3<f64>> {
    (1..20).flat_map(|j| (1..15).map(move |i| Vector3::new(f64::from(i) * 12.0, f64::from(j) * 12.0, 0.0))).collect()
}

/// How a photograph is degraded.
#[derive(Clone, Copy, Debug)]
pub struct Exposure {
    pub blur_px: f64,
    pub noise: f64,
    pub seed: u64,
    /// Grey level of black and of white paper.
    pub black: f64,
    pub white: f64,
    /// Background grey (the wall behind).
    pub background: f64,
}

impl Default for Exposure {
    fn default() -> Exposure {
        Exposure { blur_px: 1.0, noise: 2.0, seed: 1, black: 30.0, white: 215.0, background: 95.0 }
    }
}

/// A plane in the camera frame: normal n, offset d (n·p = d), inverse rotation, translation.
type PreparedPlane = (Vector3<f64>, f64, Matrix3<f64>, Vector3<f64>);

/// Renders the planes (nearest wins) and disk occluders (image centre, radius px, grey).
pub fn render(
    lens: &Lens,
    planes: &[Plane<'_>],
    occluders: &[(Vector2<f64>, f64, f64)],
    exposure: &Exposure,
) -> image::GrayImage {
    let (w, h) = (lens.width, lens.height);
    // Rays on a coarse grid, interpolated between (the distortion is smooth).
    const STEP: usize = 8;
    let (gw, gh) = (w / STEP + 2, h / STEP + 2);
    let grid: Vec<(f64, f64)> =
        (0..gh * gw).map(|k| lens.ray(((k % gw) * STEP) as f64, ((k / gw) * STEP) as f64)).collect();
    let ray_at = |u: f64, v: f64| {
        let (gx, gy) = (u / STEP as f64, v / STEP as f64);
        let (ix, iy) = ((gx.floor() as usize).min(gw - 2), (gy.floor() as usize).min(gh - 2));
        let (fx, fy) = (gx - ix as f64, gy - iy as f64);
        let at = |i: usize, j: usize| grid[j * gw + i];
        let lerp = |a: (f64, f64), b: (f64, f64), t: f64| (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        let top = lerp(at(ix, iy), at(ix + 1, iy), fx);
        let bottom = lerp(at(ix, iy + 1), at(ix + 1, iy + 1), fx);
        lerp(top, bottom, fy)
    };
    // Each plane in the camera frame: normal n, offset d (n·p = d), and the inverse pose.
    let prepared: Vec<PreparedPlane> = planes
        .iter()
        .map(|p| {
            let n = p.rotation * Vector3::z();
            (n, n.dot(&p.translation), p.rotation.inverse().into_inner(), p.translation)
        })
        .collect();
    let shade = |u: f64, v: f64| -> f64 {
        for (centre, radius, grey) in occluders {
            if (Vector2::new(u, v) - centre).norm() < *radius {
                return *grey;
            }
        }
        let (x, y) = ray_at(u, v);
        let d = Vector3::new(x, y, 1.0);
        let mut best: Option<(f64, f64)> = None;
        for ((n, offset, inverse, t), plane) in prepared.iter().zip(planes) {
            let denom = n.dot(&d);
            if denom.abs() < 1e-12 {
                continue;
            }
            let s = offset / denom;
            if s <= 0.0 || best.is_some_and(|(b, _)| b <= s) {
                continue;
            }
            let local = inverse * (d * s - t);
            if let Some(r) = (plane.paint)(local.x, local.y) {
                best = Some((s, r));
            }
        }
        match best {
            Some((_, r)) => exposure.black + (exposure.white - exposure.black) * r,
            None => exposure.background,
        }
    };
    // Only the part of the frame the planes and occluders can cover is traced; the rest
    // is plain background.
    let mut region = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    let mut grow = |q: Vector2<f64>| {
        region = [region[0].min(q.x), region[1].min(q.y), region[2].max(q.x), region[3].max(q.y)];
    };
    for plane in planes {
        let [x0, y0, x1, y1] = plane.extent;
        for k in 0..=40 {
            let f = f64::from(k) / 40.0;
            for (x, y) in
                [(x0 + (x1 - x0) * f, y0), (x0 + (x1 - x0) * f, y1), (x0, y0 + (y1 - y0) * f), (x1, y0 + (y1 - y0) * f)]
            {
                let p = plane.rotation * Vector3::new(x, y, 0.0) + plane.translation;
                if p.z > 1.0 {
                    grow(lens.pixel(p));
                }
            }
        }
    }
    for (centre, radius, _) in occluders {
        grow(centre - Vector2::new(*radius, *radius));
        grow(centre + Vector2::new(*radius, *radius));
    }
    let pad = 4.0 * exposure.blur_px + 4.0;
    let clip = |v: f64, limit: usize| v.clamp(0.0, limit as f64 - 1.0) as usize;
    let (rx0, ry0) = (clip(region[0] - pad, w), clip(region[1] - pad, h));
    let (rx1, ry1) = (clip(region[2] + pad, w) + 1, clip(region[3] + pad, h) + 1);
    let mut pixels = vec![0u8; w * h];
    let mut rng = rand::rngs::SmallRng::seed_from_u64(exposure.seed);
    let noise = Normal::new(0.0, exposure.noise.max(1e-9)).unwrap();
    let emit = |v: f64, rng: &mut rand::rngs::SmallRng| (v + noise.sample(rng)).round().clamp(0.0, 255.0) as u8;
    if rx1 > rx0 && ry1 > ry0 {
        let (rw, rh) = (rx1 - rx0, ry1 - ry0);
        use rayon::prelude::*;
        let mut value = vec![0f32; rw * rh];
        value.par_iter_mut().enumerate().for_each(|(k, out)| {
            let (u, v) = ((rx0 + k % rw) as f64, (ry0 + k / rw) as f64);
            // Stratified jitter: one ray at a random place in each quarter of the pixel, so
            // the mean over rays is the pixel's true coverage (a fixed 2 × 2 grid would bias
            // edges that run along the pixel grid by up to an eighth of a pixel).
            let mut sum = 0.0;
            for q in 0..4u64 {
                let h = splitmix(exposure.seed ^ (((k as u64) << 2) | q));
                let (jx, jy) = ((h >> 40) as f64 / (1u64 << 24) as f64, (h & 0xFF_FFFF) as f64 / (1u64 << 24) as f64);
                let (sx, sy) = ((q % 2) as f64, (q / 2) as f64);
                sum += shade(u - 0.5 + (sx + jx) / 2.0, v - 0.5 + (sy + jy) / 2.0);
            }
            *out = (sum / 4.0) as f32;
        });
        let blurred = gaussian_blur(&value, rw, rh, exposure.blur_px);
        for y in 0..h {
            for x in 0..w {
                let inside = (rx0..rx1).contains(&x) && (ry0..ry1).contains(&y);
                let v = if inside { f64::from(blurred[(y - ry0) * rw + (x - rx0)]) } else { exposure.background };
                pixels[y * w + x] = emit(v, &mut rng);
            }
        }
    } else {
        for p in pixels.iter_mut() {
            *p = emit(exposure.background, &mut rng);
        }
    }
    image::GrayImage::from_raw(w as u32, h as u32, pixels).unwrap()
}

/// SplitMix64: a well-mixed 64-bit hash, so each ray's jitter depends only on its pixel.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn gaussian_blur(values: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    if sigma <= 0.0 {
        return values.to_vec();
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius).map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let mut rows = vec![0f32; w * h];
    for y in 0..h {
        let line = &values[y * w..(y + 1) * w];
        for x in 0..w {
            let mut s = 0.0;
            for (j, k) in kernel.iter().enumerate() {
                let xx = (x as isize + j as isize - radius).clamp(0, w as isize - 1) as usize;
                s += k * line[xx];
            }
            rows[y * w + x] = s;
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for (j, k) in kernel.iter().enumerate() {
            let yy = (y as isize + j as isize - radius).clamp(0, h as isize - 1) as usize;
            let (src, dst) = (&rows[yy * w..(yy + 1) * w], &mut out[y * w..(y + 1) * w]);
            for (d, s) in dst.iter_mut().zip(src) {
                *d += k * s;
            }
        }
    }
    out
}

/// One photograph of the comparison set (hotspot against OpenCV's own pipeline): the board
/// with the origin (998) and raft (999) targets beside it in its plane, about 500 mm
/// from the camera, oblique, noisy, blurred, sometimes partly hidden by the raft's body.
pub struct ComparisonView {
    pub name: String,
    pub image: image::GrayImage,
    /// Board corner id → true pixel position.
    pub corners: Vec<(usize, Vector2<f64>)>,
    /// Target id → true centre in the board frame (mm; x right, y down the print, z = 0).
    pub targets: Vec<(u32, Vector3<f64>)>,
    /// Target id → true pixel positions of its corners (printed top-left, top-right,
    /// bottom-right, bottom-left).
    pub target_corners: Vec<(u32, [Vector2<f64>; 4])>,
}

/// Target centres of the comparison set in the board frame (mm).
pub const COMPARISON_TARGETS: [(u32, [f64; 2]); 2] = [(998, [-40.0, 60.0]), (999, [225.0, 190.0])];

/// Photographs in the comparison set.
pub const COMPARISON_VIEWS: usize = 8;

/// Renders photograph `k` of the comparison set (deterministic).
pub fn comparison_view(k: usize, lens: &Lens, bits: &[[bool; 16]]) -> ComparisonView {
    let f = k as f64;
    let (rotation, translation) = board_facing(
        f * 2.39996,
        0.30 + 0.35 * ((f * 0.61).sin()).abs(),
        0.25 * (f * 1.7).sin(),
        Vector3::new(30.0 * (f * 1.1).sin() - 2.0, 20.0 * (f * 0.8).cos() - 5.0, 500.0 + 25.0 * (f * 0.9).sin()),
    );
    let at = |x: f64, y: f64| rotation * Vector3::new(x, y, 0.0) + translation;
    let mut planes = vec![board_plane(bits, (rotation, translation))];
    for (id, [x, y]) in COMPARISON_TARGETS {
        planes.push(target_plane(bits, id as usize, (rotation, translation), Vector3::new(x, y, 0.0)));
    }
    // In every other view the raft's body (beside its target) hides part of the board's
    // lower-right corner.
    let occluders = if k % 2 == 1 { vec![(lens.pixel(at(185.0, 225.0)), 150.0, 45.0)] } else { vec![] };
    let exposure =
        Exposure { seed: 500 + k as u64, blur_px: 0.9 + 0.3 * (k % 3) as f64, noise: 2.5, ..Exposure::default() };
    let image = render(lens, &planes, &occluders, &exposure);
    let hidden = |q: Vector2<f64>| occluders.iter().any(|(c, r, _)| (q - c).norm() < *r);
    let corners = board_corners()
        .iter()
        .enumerate()
        .map(|(id, c)| (id, lens.pixel(rotation * c + translation)))
        .filter(|(_, q)| !hidden(*q))
        .collect();
    let targets = COMPARISON_TARGETS.iter().map(|&(id, [x, y])| (id, Vector3::new(x, y, 0.0))).collect();
    let h = 24.93 / 2.0;
    let target_corners = COMPARISON_TARGETS
        .iter()
        .map(|&(id, [x, y])| (id, [(-h, -h), (h, -h), (h, h), (-h, h)].map(|(dx, dy)| lens.pixel(at(x + dx, y + dy)))))
        .collect();
    ComparisonView { name: format!("view_{k:02}.png"), image, corners, targets, target_corners }
}

/// The board tilted `tilt` rad about the in-plane axis at `azimuth`, spun `spin` about its
/// normal, its centre (90, 120) mm at `centre` (mm) in the camera frame.
pub fn board_facing(azimuth: f64, tilt: f64, spin: f64, centre: Vector3<f64>) -> (Rotation3<f64>, Vector3<f64>) {
    let axis = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
    let rotation = Rotation3::new(axis * tilt) * Rotation3::new(Vector3::z() * spin);
    (rotation, centre - rotation * Vector3::new(90.0, 120.0, 0.0))
}

/// View `k` of a calibration series: the board at 460–540 mm, tilted 20–34° in turning
/// directions, spread over the frame.
pub fn calibration_pose(k: usize) -> (Rotation3<f64>, Vector3<f64>) {
    let f = k as f64;
    board_facing(
        f * 2.39996,
        0.35 + 0.25 * (f * 0.77).sin().abs(),
        0.3 * (f * 1.3).sin(),
        Vector3::new(140.0 * (f * 0.9).sin(), 70.0 * (f * 1.7).cos(), 500.0 + 40.0 * (f * 0.5).sin()),
    )
}

/// The board as a plane of the scene at a pose.
pub fn board_plane(bits: &[[bool; 16]], (rotation, translation): (Rotation3<f64>, Vector3<f64>)) -> Plane<'_> {
    Plane { rotation, translation, paint: Box::new(board_paint(bits)), extent: [-10.0, -10.0, 190.0, 250.0] }
}

/// A 24.93 mm target in the board's plane, its centre at `centre` (mm, board frame).
pub fn target_plane(
    bits: &[[bool; 16]],
    id: usize,
    (rotation, translation): (Rotation3<f64>, Vector3<f64>),
    centre: Vector3<f64>,
) -> Plane<'_> {
    Plane {
        rotation,
        translation: rotation * centre + translation,
        paint: Box::new(target_paint(bits, id, 24.93)),
        extent: [-17.0, -17.0, 17.0, 17.0],
    }
}

/// The mapper seen by the measuring camera: the board in the mapper plane with its
/// top-left corner at (0, 0.45) m, the origin target at [`ORIGIN_AT`], the raft target at
/// `raft` (m, mapper frame); the camera 600 mm away, tilted 15° about x and 8° about y.
pub fn mapper_scene(bits: &[[bool; 16]], raft: (f64, f64)) -> [Plane<'_>; 3] {
    let rotation = Rotation3::new(Vector3::x() * 0.26) * Rotation3::new(Vector3::y() * -0.14);
    let board_of = |x: f64, y: f64| Vector3::new(1000.0 * x, -1000.0 * (y - 0.45), 0.0);
    let pose = (rotation, Vector3::new(0.0, 0.0, 600.0) - rotation * board_of(0.18, 0.33));
    [
        board_plane(bits, pose),
        target_plane(bits, 998, pose, board_of(ORIGIN_AT.0, ORIGIN_AT.1)),
        target_plane(bits, 999, pose, board_of(raft.0, raft.1)),
    ]
}

/// Where the origin target sits in [`mapper_scene`] (m, mapper frame).
pub const ORIGIN_AT: (f64, f64) = (0.22, 0.24);
