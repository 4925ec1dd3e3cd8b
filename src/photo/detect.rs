//! ArUco marker detection: adaptive threshold, connected dark regions, their outer
//! contours simplified to convex quadrilaterals, the bits read through each quad's
//! perspective and matched against the dictionary in all four rotations, then the corners
//! refined AprilTag-style (`refine::fit_quad_edges`).
//!
//! Parameters follow OpenCV's `DetectorParameters` where they have a meaning here
//! (threshold constant 7, polygon accuracy 3 % of the perimeter, minimum perimeter 3 % of
//! the image's larger side, 13 % of each cell ignored at its edges when reading bits).

use std::collections::HashMap;

use nalgebra::Vector2;

use crate::photo::dictionary::Dictionary;
use crate::photo::geometry::Homography;
use crate::photo::raster::Raster;
use crate::photo::refine::{fit_quad_edges, EdgeFit};

/// One decoded marker: its id and its corners in the image (px), in the order OpenCV
/// gives them: the printed marker's top-left, top-right, bottom-right, bottom-left.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub id: u32,
    pub corners: [Vector2<f64>; 4],
    /// Mean 0–100 % rise width of the marker's edges (px): large when the image is blurred.
    pub edge_width_px: f64,
}

impl Marker {
    pub fn centre(&self) -> Vector2<f64> {
        self.corners.iter().sum::<Vector2<f64>>() / 4.0
    }

    /// Mean side length (px).
    pub fn side_px(&self) -> f64 {
        (0..4).map(|k| (self.corners[(k + 1) % 4] - self.corners[k]).norm()).sum::<f64>() / 4.0
    }
}

/// Threshold constant subtracted from the local mean (grey levels), as OpenCV's.
const THRESHOLD_CONSTANT: i32 = 7;
/// Polygon approximation tolerance, a fraction of the contour's length.
const POLYGON_ACCURACY: f64 = 0.03;
/// Smallest marker perimeter, a fraction of the image's larger side.
const MIN_PERIMETER_RATE: f64 = 0.03;
/// Fraction of each cell ignored at its edges when reading its bit.
const CELL_MARGIN: f64 = 0.13;
/// Border cells that may read white before a candidate is refused.
const MAX_BORDER_ERRORS: usize = 3;

/// The dictionary's codes in every rotation: code → (id, quarter-turns).
pub struct CodeBook {
    size: usize,
    codes: HashMap<u64, (u32, usize)>,
}

impl CodeBook {
    pub fn new(dictionary: &Dictionary) -> CodeBook {
        let n = dictionary.size;
        let mut codes = HashMap::with_capacity(dictionary.markers.len() * 4);
        for (id, bits) in dictionary.markers.iter().enumerate() {
            let mut grid = bits.clone();
            for turns in 0..4 {
                codes.entry(pack(&grid)).or_insert((id as u32, turns));
                grid = rotate_clockwise(&grid, n);
            }
        }
        CodeBook { size: n, codes }
    }
}

fn pack(bits: &[bool]) -> u64 {
    bits.iter().fold(0u64, |code, &b| (code << 1) | u64::from(b))
}

/// The grid turned a quarter clockwise: `out[i][j] = in[n-1-j][i]`.
fn rotate_clockwise(bits: &[bool], n: usize) -> Vec<bool> {
    (0..n * n).map(|k| bits[(n - 1 - k % n) * n + k / n]).collect()
}

/// Finds every marker of the code book in the image.
pub fn detect_markers(image: &Raster, book: &CodeBook) -> Vec<Marker> {
    let shorter = image.width.min(image.height);
    let mut windows = vec![odd((shorter / 200).max(7)), odd((shorter / 60).max(21))];
    windows.dedup();
    let min_perimeter = MIN_PERIMETER_RATE * image.width.max(image.height) as f64;
    let mut found: Vec<Marker> = Vec::new();
    for window in windows {
        let dark = threshold(image, window);
        for contour in outer_contours(&dark, image.width, image.height, min_perimeter) {
            let Some(quad) = quadrilateral(&contour, min_perimeter) else { continue };
            let Some((id, turns)) = decode(image, &quad, book) else { continue };
            let ordered = [0, 1, 2, 3].map(|k| quad[(k + turns) % 4]);
            let Some(EdgeFit { corners, edge_width_px }) = fit_quad_edges(image, &ordered, None) else { continue };
            let marker = Marker { id, corners, edge_width_px };
            let duplicate =
                found.iter().any(|m| m.id == id && (m.centre() - marker.centre()).norm() < 0.5 * m.side_px());
            if !duplicate {
                found.push(marker);
            }
        }
    }
    found.sort_by_key(|m| m.id);
    found
}

fn odd(n: usize) -> usize {
    n | 1
}

/// Dark pixels: darker than their `window`-wide local mean by the threshold constant.
/// The local mean comes from running column sums, so the cost does not grow with the window.
fn threshold(image: &Raster, window: usize) -> Vec<bool> {
    let (w, h, r) = (image.width, image.height, window / 2);
    let mut columns = vec![0u32; w];
    let mut dark = vec![false; w * h];
    let row = |y: usize| &image.pixels[y * w..(y + 1) * w];
    for y in 0..r.min(h) {
        for (c, &p) in columns.iter_mut().zip(row(y)) {
            *c += u32::from(p);
        }
    }
    let mut prefix = vec![0u32; w + 1];
    for y in 0..h {
        if y + r < h {
            for (c, &p) in columns.iter_mut().zip(row(y + r)) {
                *c += u32::from(p);
            }
        }
        if y > r {
            for (c, &p) in columns.iter_mut().zip(row(y - r - 1)) {
                *c -= u32::from(p);
            }
        }
        let rows = (y + r).min(h - 1) + 1 - y.saturating_sub(r);
        for x in 0..w {
            prefix[x + 1] = prefix[x] + columns[x];
        }
        let out = &mut dark[y * w..(y + 1) * w];
        for (x, (d, &p)) in out.iter_mut().zip(row(y)).enumerate() {
            let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1) + 1);
            let count = ((x1 - x0) * rows) as i64;
            let sum = i64::from(prefix[x1] - prefix[x0]);
            // p < mean − C, in integers: p·count < sum − C·count.
            *d = i64::from(p) * count < sum - i64::from(THRESHOLD_CONSTANT) * count;
        }
    }
    dark
}

/// The outer boundary (8-connected, clockwise in the image) of each dark region whose
/// bounding box could hold a marker of at least `min_perimeter`.
fn outer_contours(dark: &[bool], w: usize, h: usize, min_perimeter: f64) -> Vec<Vec<(i32, i32)>> {
    // Two-pass labelling with union–find; each region's first pixel in raster order is
    // its top-left boundary pixel, where tracing starts.
    let mut labels = vec![0u32; w * h];
    let mut parent: Vec<u32> = vec![0];
    fn find(parent: &mut [u32], mut a: u32) -> u32 {
        while parent[a as usize] != a {
            parent[a as usize] = parent[parent[a as usize] as usize];
            a = parent[a as usize];
        }
        a
    }
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !dark[i] {
                continue;
            }
            let mut neighbours = [0u32; 4];
            if x > 0 {
                neighbours[0] = labels[i - 1];
            }
            if y > 0 {
                let up = i - w;
                neighbours[1] = labels[up];
                if x > 0 {
                    neighbours[2] = labels[up - 1];
                }
                if x + 1 < w {
                    neighbours[3] = labels[up + 1];
                }
            }
            let mut label = 0;
            for &n in neighbours.iter().filter(|&&n| n != 0) {
                let root = find(&mut parent, n);
                if label == 0 {
                    label = root;
                } else if root != label {
                    let (lo, hi) = (label.min(root), label.max(root));
                    parent[hi as usize] = lo;
                    label = lo;
                }
            }
            if label == 0 {
                label = parent.len() as u32;
                parent.push(label);
            }
            labels[i] = label;
        }
    }
    let n = parent.len();
    let roots: Vec<u32> = (0..n as u32).map(|a| find(&mut parent, a)).collect();
    // Bounding box and first pixel of each region.
    let mut boxes: Vec<[usize; 5]> = vec![[usize::MAX, usize::MAX, 0, 0, usize::MAX]; n];
    for y in 0..h {
        for x in 0..w {
            let l = labels[y * w + x];
            if l == 0 {
                continue;
            }
            let root = roots[l as usize];
            labels[y * w + x] = root;
            let b = &mut boxes[root as usize];
            if b[4] == usize::MAX {
                b[4] = y * w + x;
            }
            b[0] = b[0].min(x);
            b[1] = b[1].min(y);
            b[2] = b[2].max(x);
            b[3] = b[3].max(y);
        }
    }
    let max_perimeter = 4.0 * w.max(h) as f64;
    let mut contours = Vec::new();
    for (root, b) in boxes.iter().enumerate() {
        if b[4] == usize::MAX {
            continue;
        }
        let (bw, bh) = ((b[2] - b[0] + 1) as f64, (b[3] - b[1] + 1) as f64);
        // A convex quad's perimeter lies between 2·(its box's larger side) and 2·(w + h).
        if 2.0 * (bw + bh) < min_perimeter || 2.0 * bw.max(bh) > max_perimeter || bw < 8.0 || bh < 8.0 {
            continue;
        }
        contours.push(trace(&labels, w, h, root as u32, b[4]));
    }
    contours
}

/// Moore-neighbour tracing of the region `label` from its first pixel in raster order,
/// stopped (Jacob's criterion) when the start is left again towards the second pixel.
fn trace(labels: &[u32], w: usize, h: usize, label: u32, start: usize) -> Vec<(i32, i32)> {
    // Neighbours clockwise in the image (y down), starting west.
    const STEPS: [(i32, i32); 8] = [(-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1)];
    let inside = |x: i32, y: i32| {
        x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h && labels[y as usize * w + x as usize] == label
    };
    let direction = |dx: i32, dy: i32| STEPS.iter().position(|&s| s == (dx, dy));
    let s = ((start % w) as i32, (start / w) as i32);
    let mut contour = vec![s];
    // The first pixel in raster order has background to its west.
    let (mut p, mut back) = (s, 0usize);
    let limit = 8 * (w + h);
    while contour.len() <= limit {
        let mut next = None;
        for k in 1..=8 {
            let d = (back + k) % 8;
            let q = (p.0 + STEPS[d].0, p.1 + STEPS[d].1);
            if inside(q.0, q.1) {
                let before = STEPS[(back + k - 1) % 8];
                next = Some((q, (p.0 + before.0 - q.0, p.1 + before.1 - q.1)));
                break;
            }
        }
        let Some((q, (bx, by))) = next else { break }; // a lone pixel
        if p == s && contour.len() > 1 && q == contour[1] {
            contour.pop(); // the start, reached again
            break;
        }
        let Some(b) = direction(bx, by) else { break };
        back = b;
        p = q;
        contour.push(p);
    }
    contour
}

/// The contour simplified (Douglas–Peucker) to a convex quadrilateral, clockwise, or None.
fn quadrilateral(contour: &[(i32, i32)], min_perimeter: f64) -> Option<[Vector2<f64>; 4]> {
    if contour.len() < 8 {
        return None;
    }
    let points: Vec<Vector2<f64>> = contour.iter().map(|&(x, y)| Vector2::new(f64::from(x), f64::from(y))).collect();
    let n = points.len();
    let length: f64 = (0..n).map(|k| (points[(k + 1) % n] - points[k]).norm()).sum();
    if length < min_perimeter {
        return None;
    }
    let epsilon = POLYGON_ACCURACY * length;
    // Split the closed curve at two far-apart points, simplify each half.
    let a = 0;
    let b = (0..n)
        .max_by(|&i, &j| (points[i] - points[a]).norm_squared().total_cmp(&(points[j] - points[a]).norm_squared()))?;
    let a = (0..n)
        .max_by(|&i, &j| (points[i] - points[b]).norm_squared().total_cmp(&(points[j] - points[b]).norm_squared()))?;
    let (a, b) = (a.min(b), a.max(b));
    let mut keep = vec![a];
    simplify(&points, a, b, epsilon, &mut keep);
    keep.push(b);
    let mut second: Vec<Vector2<f64>> = points[b..].iter().chain(points[..=a].iter()).copied().collect();
    let mut rest = vec![];
    let m = second.len();
    simplify(&second, 0, m - 1, epsilon, &mut rest);
    let mut vertices: Vec<Vector2<f64>> = keep.iter().map(|&k| points[k]).collect();
    vertices.extend(rest.iter().map(|&k| second[k]));
    second.clear();
    if vertices.len() != 4 {
        return None;
    }
    let quad = [vertices[0], vertices[1], vertices[2], vertices[3]];
    // Convex, clockwise (positive area with y down), no short side.
    let cross = |k: usize| {
        let (p, q, r) = (quad[k], quad[(k + 1) % 4], quad[(k + 2) % 4]);
        let (u, v) = (q - p, r - q);
        u.x * v.y - u.y * v.x
    };
    let signs: Vec<f64> = (0..4).map(cross).collect();
    let quad = if signs.iter().all(|&s| s > 0.0) {
        quad
    } else if signs.iter().all(|&s| s < 0.0) {
        [quad[0], quad[3], quad[2], quad[1]]
    } else {
        return None;
    };
    let shortest = (0..4).map(|k| (quad[(k + 1) % 4] - quad[k]).norm()).fold(f64::INFINITY, f64::min);
    (shortest >= 0.05 * length).then_some(quad)
}

/// Douglas–Peucker between indices `a` and `b` (exclusive), pushing kept indices in order.
fn simplify(points: &[Vector2<f64>], a: usize, b: usize, epsilon: f64, keep: &mut Vec<usize>) {
    if b <= a + 1 {
        return;
    }
    let (p, q) = (points[a], points[b]);
    let d = q - p;
    let norm = d.norm().max(1e-12);
    let (far, distance) = (a + 1..b)
        .map(|k| {
            let v = points[k] - p;
            (k, (d.x * v.y - d.y * v.x).abs() / norm)
        })
        .fold((a, -1.0), |best, c| if c.1 > best.1 { c } else { best });
    if distance > epsilon {
        simplify(points, a, far, epsilon, keep);
        keep.push(far);
        simplify(points, far, b, epsilon, keep);
    }
}

/// Reads the marker's cells through the quad's perspective; returns the id and how many
/// quarter-turns clockwise the printed marker's top-left corner lies from `quad[0]`.
fn decode(image: &Raster, quad: &[Vector2<f64>; 4], book: &CodeBook) -> Option<(u32, usize)> {
    let n = book.size;
    let cells = n + 2;
    let unit = [Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(1.0, 1.0), Vector2::new(0.0, 1.0)];
    let h = Homography::from_points(&unit, quad)?;
    const SAMPLES: usize = 3;
    let mut values = vec![0f32; cells * cells];
    for i in 0..cells {
        for j in 0..cells {
            let mut sum = 0.0;
            for a in 0..SAMPLES {
                for b in 0..SAMPLES {
                    let span = 1.0 - 2.0 * CELL_MARGIN;
                    let v = (i as f64 + CELL_MARGIN + span * (a as f64 + 0.5) / SAMPLES as f64) / cells as f64;
                    let u = (j as f64 + CELL_MARGIN + span * (b as f64 + 0.5) / SAMPLES as f64) / cells as f64;
                    let p = h.apply(&Vector2::new(u, v));
                    sum += image.sample(p.x, p.y);
                }
            }
            values[i * cells + j] = sum / (SAMPLES * SAMPLES) as f32;
        }
    }
    let level = otsu(&values)?;
    let white: Vec<bool> = values.iter().map(|&v| v > level).collect();
    let border_errors = (0..cells * cells)
        .filter(|&k| {
            let (i, j) = (k / cells, k % cells);
            (i == 0 || j == 0 || i == cells - 1 || j == cells - 1) && white[k]
        })
        .count();
    if border_errors > MAX_BORDER_ERRORS {
        return None;
    }
    let inner: Vec<bool> = (0..n * n).map(|k| white[(k / n + 1) * cells + k % n + 1]).collect();
    book.codes.get(&pack(&inner)).copied()
}

/// Otsu's threshold of the cell values, or None when they are too uniform to hold a marker.
fn otsu(values: &[f32]) -> Option<f32> {
    let mean = values.iter().sum::<f32>() / values.len() as f32;
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / values.len() as f32).sqrt();
    if std < 5.0 {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f32::total_cmp);
    let total: f32 = sorted.iter().sum();
    let (mut best, mut level, mut below) = (-1.0f32, mean, 0.0f32);
    for k in 1..sorted.len() {
        below += sorted[k - 1];
        let (n0, n1) = (k as f32, (sorted.len() - k) as f32);
        let (m0, m1) = (below / n0, (total - below) / n1);
        let between = n0 * n1 * (m0 - m1).powi(2);
        if between > best {
            best = between;
            level = 0.5 * (sorted[k - 1] + sorted[k]);
        }
    }
    Some(level)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_turn_moves_the_top_left_bit_to_the_top_right() {
        let bits: Vec<bool> = (0..16).map(|k| k == 0).collect();
        let turned = rotate_clockwise(&bits, 4);
        assert!(turned[3] && turned.iter().filter(|&&b| b).count() == 1);
        assert_eq!(rotate_clockwise(&rotate_clockwise(&rotate_clockwise(&turned, 4), 4), 4), bits);
    }

    #[test]
    fn otsu_splits_two_levels_and_refuses_a_flat_patch() {
        let values = [10.0, 12.0, 11.0, 200.0, 190.0, 205.0];
        let level = otsu(&values).unwrap();
        assert!(level > 12.0 && level < 190.0);
        assert!(otsu(&[100.0, 101.0, 99.0, 100.0]).is_none());
    }

    #[test]
    fn the_outer_contour_of_a_filled_square_simplifies_to_its_corners() {
        let (w, h) = (40, 30);
        let dark: Vec<bool> = (0..w * h).map(|k| (5..25).contains(&(k % w)) && (8..22).contains(&(k / w))).collect();
        let contours = outer_contours(&dark, w, h, 10.0);
        assert_eq!(contours.len(), 1);
        let quad = quadrilateral(&contours[0], 10.0).unwrap();
        let mut corners: Vec<(i64, i64)> = quad.iter().map(|p| (p.x as i64, p.y as i64)).collect();
        corners.sort();
        assert_eq!(corners, vec![(5, 8), (5, 21), (24, 8), (24, 21)]);
    }
}
