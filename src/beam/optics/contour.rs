//! Contour lines of a sampled 2-D function by marching squares (line segments, each cell
//! crossed by the level contributing one or two; saddles resolved by the cell's mean).

use ndarray::Array2;

/// Segments where `values` (`[rows, cols]`, row = v index) crosses `level`, in (col, row)
/// index coordinates interpolated linearly along the cell edges.
pub fn contour_segments(values: &Array2<f64>, level: f64) -> Vec<[(f64, f64); 2]> {
    let (rows, cols) = values.dim();
    let mut segments = Vec::new();
    for r in 0..rows.saturating_sub(1) {
        for c in 0..cols.saturating_sub(1) {
            // Corners counter-clockwise from (c, r).
            let corners = [(c, r), (c + 1, r), (c + 1, r + 1), (c, r + 1)];
            let v: Vec<f64> = corners.iter().map(|&(cc, rr)| values[[rr, cc]] - level).collect();
            if v.iter().any(|x| !x.is_finite()) {
                continue;
            }
            let mut crossings = Vec::with_capacity(4);
            for e in 0..4 {
                let (a, b) = (e, (e + 1) % 4);
                if (v[a] > 0.0) != (v[b] > 0.0) {
                    let t = v[a] / (v[a] - v[b]);
                    let (pa, pb) = (corners[a], corners[b]);
                    crossings.push((
                        pa.0 as f64 + t * (pb.0 as f64 - pa.0 as f64),
                        pa.1 as f64 + t * (pb.1 as f64 - pa.1 as f64),
                    ));
                }
            }
            match crossings.len() {
                2 => segments.push([crossings[0], crossings[1]]),
                4 => {
                    // A saddle: the centre's side decides which edges join.
                    let centre_above = v.iter().sum::<f64>() > 0.0;
                    if centre_above == (v[0] > 0.0) {
                        segments.push([crossings[0], crossings[3]]);
                        segments.push([crossings[1], crossings[2]]);
                    } else {
                        segments.push([crossings[0], crossings[1]]);
                        segments.push([crossings[2], crossings[3]]);
                    }
                }
                _ => {}
            }
        }
    }
    segments
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_circle_contour_lies_on_the_circle() {
        let n = 41;
        let values = Array2::from_shape_fn((n, n), |(r, c)| {
            let (x, y) = (c as f64 - 20.0, r as f64 - 20.0);
            (-(x * x + y * y) / 100.0).exp()
        });
        // exp(−ρ²/100) = 1/2 at ρ = 10 √(ln 2).
        let radius = 10.0 * 2f64.ln().sqrt();
        let segments = contour_segments(&values, 0.5);
        assert!(segments.len() > 30);
        for point in segments.iter().flatten() {
            let rho = (point.0 - 20.0).hypot(point.1 - 20.0);
            assert!((rho - radius).abs() < 0.05, "{point:?} at {rho} vs {radius}");
        }
    }
}
