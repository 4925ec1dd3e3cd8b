//! The optical scene of one alignment check: feeds on a square pitch in a source plane, all
//! looking along the source frame's z at a plane mirror (flat or tilted) sampled on a grid
//! per feed; the misalignments of the `hotspot align` interface applied to it (source assembly
//! and mapper frame); the footprints' fitted beams; and the files `hotspot align` reads
//! (`source.zbf`, one surface TOML per feed, `model.toml`, `fits.csv`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::beam::Feed;
use crate::fit::{axis_angle, axis_difference, fit, Beam};
use crate::geom::{add, dot, scale, sub, Placement, M3, V3};
use crate::zbf::Zbf;

/// Every degree of freedom `hotspot align` knows, in the interface's spelling.
pub const DOFS: [&str; 9] =
    ["dz", "dx", "dy", "rotation", "tilt_x", "tilt_y", "mapper_dx", "mapper_dy", "mapper_rotation"];

/// A misalignment: each degree of freedom's value (m or rad), zero where not set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Misalignment(pub [f64; 9]);

impl Misalignment {
    pub fn of(pairs: &[(&str, f64)]) -> Misalignment {
        let mut m = Misalignment::default();
        for &(name, value) in pairs {
            m.0[index(name)] = value;
        }
        m
    }

    pub fn get(&self, name: &str) -> f64 {
        self.0[index(name)]
    }
}

fn index(name: &str) -> usize {
    DOFS.iter().position(|d| *d == name).unwrap_or_else(|| panic!("{name} is not a degree of freedom"))
}

/// The mirror and its sampling: a plane placed like a surface TOML's `[target]`, the grid in
/// its (u, v), and how (u, v) lie in the mapper frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Mirror {
    pub origin: V3,
    pub rotation_deg: [f64; 3],
    /// Grid points along u and v (odd, so the centre is a sample).
    pub points: [usize; 2],
    pub pitch: [f64; 2],
    /// Mapper (x, y) of (u, v) = (0, 0), and the rotation of (u, v) into (x, y).
    pub mapper_origin: [f64; 2],
    pub mapper_rotation_deg: f64,
}

impl Mirror {
    pub fn placement(&self) -> Placement {
        Placement { origin: self.origin, rotation: M3::from_xyz_deg(self.rotation_deg) }
    }

    /// Mapper (x, y) of a mirror point (u, v).
    pub fn to_mapper(&self, u: f64, v: f64) -> (f64, f64) {
        let (s, c) = self.mapper_rotation_deg.to_radians().sin_cos();
        (self.mapper_origin[0] + c * u - s * v, self.mapper_origin[1] + s * u + c * v)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub name: &'static str,
    pub feed: Feed,
    /// Every feed's `[source] rotation_deg` (so the first feed's axes are the source frame's).
    pub source_rotation_deg: [f64; 3],
    /// Feed number and `[source] origin_m` (pol 0 for all).
    pub feeds: Vec<(u32, V3)>,
    pub mirror: Mirror,
    /// The ZBF sampling: n × n samples of this pitch (m).
    pub zbf_points: usize,
    pub zbf_pitch: f64,
}

/// λ = 1.2 mm; waists 8 mm × 6 mm, so a distance of 0.45 m is 2.7 and 4.8 Rayleigh ranges and
/// the footprints (FWHM ~27 × 34 mm) are clearly elliptical.
pub const FEED: Feed = Feed { wavelength: 1.2e-3, w0x: 8e-3, w0y: 6e-3 };
pub const PITCH_M: f64 = 0.022;
pub const DISTANCE_M: f64 = 0.45;

/// 3 × 3 feeds on the source frame's square pitch, numbered along x first from −x, −y.
fn square_feeds(frame: M3) -> Vec<(u32, V3)> {
    let mut feeds = Vec::new();
    for j in -1..=1 {
        for i in -1..=1 {
            let local = [f64::from(i) * PITCH_M, f64::from(j) * PITCH_M, 0.0];
            feeds.push((feeds.len() as u32, frame.apply(local)));
        }
    }
    feeds
}

impl Scene {
    /// A flat mirror at normal incidence 0.45 m from the sources; every frame aligned with
    /// the global axes, so (u, v) are the mapper's x, y about (0.30, 0.25) m.
    pub fn flat() -> Scene {
        Scene {
            name: "flat",
            feed: FEED,
            source_rotation_deg: [0.0, 0.0, 0.0],
            feeds: square_feeds(M3::IDENTITY),
            mirror: Mirror {
                origin: [0.0, 0.0, DISTANCE_M],
                rotation_deg: [0.0, 0.0, 0.0],
                points: [37, 37],
                pitch: [0.004, 0.004],
                mapper_origin: [0.30, 0.25],
                mapper_rotation_deg: 0.0,
            },
            zbf_points: 40,
            zbf_pitch: 1.3e-3,
        }
    }

    /// A mirror tilted 25° about the global y axis (incidence 25°); the source assembly turned
    /// 15° about its chief ray, so the source frame's axes are not the global ones and the
    /// footprints' axes not the mirror's; (u, v) turned 10° into the mapper frame.
    pub fn tilted() -> Scene {
        let rotation = [0.0, 0.0, 15.0];
        Scene {
            name: "tilted",
            feed: FEED,
            source_rotation_deg: rotation,
            feeds: square_feeds(M3::from_xyz_deg(rotation)),
            mirror: Mirror {
                origin: [0.0, 0.0, DISTANCE_M],
                rotation_deg: [0.0, 25.0, 0.0],
                points: [37, 37],
                pitch: [0.0044, 0.004],
                mapper_origin: [0.30, 0.25],
                mapper_rotation_deg: 10.0,
            },
            zbf_points: 40,
            zbf_pitch: 1.3e-3,
        }
    }

    /// The nominal placement of feed `i`'s ZBF plane.
    pub fn nominal(&self, i: usize) -> Placement {
        Placement { origin: self.feeds[i].1, rotation: M3::from_xyz_deg(self.source_rotation_deg) }
    }

    /// The source-plane frame: origin the mean of the feeds' origins, axes the first feed's.
    pub fn source_frame(&self) -> Placement {
        let n = self.feeds.len() as f64;
        let origin = scale(self.feeds.iter().fold([0.0; 3], |s, f| add(s, f.1)), 1.0 / n);
        Placement { origin, rotation: self.nominal(0).rotation }
    }

    /// Feed `i`'s placement under the source-assembly part of `m`: the rigid motion
    /// p → O + A (R A⁻¹ (p − O) + t), R = Rz(rotation)·Ry(tilt_y)·Rx(tilt_x) and
    /// t = (dx, dy, dz), both in the source frame (origin O, axes A) — rotated about the
    /// nominal frame's axes through its origin, then translated along them.
    pub fn placement(&self, i: usize, m: &Misalignment) -> Placement {
        let frame = self.source_frame();
        let a = frame.rotation;
        let r = M3::rz(m.get("rotation")).mul(&M3::ry(m.get("tilt_y"))).mul(&M3::rx(m.get("tilt_x")));
        let nominal = self.nominal(i);
        let local = a.transpose().apply(sub(nominal.origin, frame.origin));
        let moved = add(r.apply(local), [m.get("dx"), m.get("dy"), m.get("dz")]);
        Placement {
            origin: add(frame.origin, a.apply(moved)),
            rotation: a.mul(&r).mul(&a.transpose()).mul(&nominal.rotation),
        }
    }

    /// (u, v) where feed `i`'s nominal chief ray meets the mirror: its grid's centre.
    pub fn grid_centre(&self, i: usize) -> [f64; 2] {
        let (feed, mirror) = (self.nominal(i), self.mirror.placement());
        let (d, n) = (feed.rotation.axis(2), mirror.rotation.axis(2));
        let t = dot(sub(mirror.origin, feed.origin), n) / dot(d, n);
        let local = mirror.to_local(add(feed.origin, scale(d, t)));
        [local[0], local[1]]
    }

    /// Feed `i`'s grid: each sample's global position and mapper (x, y).
    pub fn grid(&self, i: usize) -> Vec<(V3, (f64, f64))> {
        let (centre, mirror) = (self.grid_centre(i), self.mirror.placement());
        let [nu, nv] = self.mirror.points;
        let mut samples = Vec::with_capacity(nu * nv);
        for iv in 0..nv {
            for iu in 0..nu {
                let u = centre[0] + (iu as f64 - (nu - 1) as f64 / 2.0) * self.mirror.pitch[0];
                let v = centre[1] + (iv as f64 - (nv - 1) as f64 / 2.0) * self.mirror.pitch[1];
                samples.push((mirror.to_global([u, v, 0.0]), self.mirror.to_mapper(u, v)));
            }
        }
        samples
    }

    /// Feed `i`'s footprint under the source-assembly part of `m`, fitted in the mapper frame
    /// (the mapper-frame part is applied by [`mapper_view`]).
    pub fn beam(&self, i: usize, m: &Misalignment) -> Beam {
        let placement = self.placement(i, m);
        let points: Vec<(f64, f64, f64)> =
            self.grid(i).into_iter().map(|(p, (x, y))| (x, y, self.feed.intensity(placement.to_local(p)))).collect();
        fit(&points).unwrap_or_else(|| panic!("{}: feed {i}'s footprint does not fit", self.name))
    }

    /// Every feed's beam under `m`'s source part.
    pub fn beams(&self, m: &Misalignment) -> Vec<Beam> {
        (0..self.feeds.len()).map(|i| self.beam(i, m)).collect()
    }

    /// The surface TOML of feed `i` (`hotspot predict`'s format) with its ZBF plane at
    /// `origin`, turned by `rotation_deg` (about x, then y, then z).
    pub fn surface_toml(&self, i: usize, origin: V3, rotation_deg: [f64; 3]) -> String {
        let v3 = |v: V3| format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2]);
        let v2 = |v: [f64; 2]| format!("[{:?}, {:?}]", v[0], v[1]);
        let m = &self.mirror;
        let mut s = String::new();
        writeln!(s, "# {} scene, feed {} (written by hotspot-alignment)", self.name, self.feeds[i].0).unwrap();
        writeln!(s, "[source]\norigin_m = {}\nrotation_deg = {}\n", v3(origin), v3(rotation_deg)).unwrap();
        writeln!(
            s,
            "[target]\norigin_m = {}\nrotation_deg = {}\nsag = {{ kind = \"plane\" }}\npoints = [{}, {}]\npitch_m = {}\ncenter_m = {}\n",
            v3(m.origin),
            v3(m.rotation_deg),
            m.points[0],
            m.points[1],
            v2(m.pitch),
            v2(self.grid_centre(i))
        )
        .unwrap();
        writeln!(
            s,
            "[output]\nfeed = {}\npol = 0\nmirror_origin_m = {}\nmirror_rotation_deg = {:?}\nkernel = \"exact\"",
            self.feeds[i].0,
            v2(m.mapper_origin),
            m.mapper_rotation_deg
        )
        .unwrap();
        s
    }

    /// Writes `source.zbf` and `feed{N}.toml` (nominal placements) into `dir`.
    pub fn write_optics(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        Zbf::of_feed(&self.feed, self.zbf_points, self.zbf_pitch).write(&dir.join("source.zbf"))?;
        for i in 0..self.feeds.len() {
            let toml = self.surface_toml(i, self.feeds[i].1, self.source_rotation_deg);
            crate::write_atomic(&dir.join(format!("feed{}.toml", self.feeds[i].0)), toml.as_bytes())?;
        }
        Ok(())
    }

    /// Writes `model.toml` into `dir` (next to the optics) for these degrees of freedom and
    /// the feeds at `indices`; returns its path.
    pub fn write_model(&self, dir: &Path, name: &str, dofs: &[&str], indices: &[usize]) -> std::io::Result<PathBuf> {
        let mut s = String::from("[solve]\ndof = [");
        s.push_str(&dofs.iter().map(|d| format!("\"{d}\"")).collect::<Vec<_>>().join(", "));
        s.push_str("]\n");
        for &i in indices {
            let feed = self.feeds[i].0;
            write!(s, "\n[[beam]]\nfeed = {feed}\npol = 0\nsource = \"source.zbf\"\nsurface = \"feed{feed}.toml\"\n")
                .unwrap();
        }
        let path = dir.join(name);
        crate::write_atomic(&path, s.as_bytes())?;
        Ok(path)
    }
}

/// The mean of the beams' centres.
pub fn centre_of(beams: &[Beam]) -> (f64, f64) {
    let n = beams.len() as f64;
    (beams.iter().map(|b| b.x0).sum::<f64>() / n, beams.iter().map(|b| b.y0).sum::<f64>() / n)
}

/// What the mapper sees of `beams` under `m`'s mapper part: p' = c + R(p − c) + d, θ' = θ + φ,
/// with c = `centre` (the model's nominal centres' mean).
pub fn mapper_view(beams: &[Beam], m: &Misalignment, centre: (f64, f64)) -> Vec<Beam> {
    let phi = m.get("mapper_rotation");
    let (s, c) = phi.sin_cos();
    beams
        .iter()
        .map(|b| {
            let (dx, dy) = (b.x0 - centre.0, b.y0 - centre.1);
            Beam {
                x0: centre.0 + c * dx - s * dy + m.get("mapper_dx"),
                y0: centre.1 + s * dx + c * dy + m.get("mapper_dy"),
                theta: axis_angle(b.theta + phi),
                ..*b
            }
        })
        .collect()
}

/// `base` moved by (perturbed − nominal) of this model, beam by beam (the angle difference
/// wrapped into [−π/2, π/2)).
pub fn shifted(base: &[Beam], nominal: &[Beam], perturbed: &[Beam]) -> Vec<Beam> {
    base.iter()
        .zip(nominal.iter().zip(perturbed))
        .map(|(b, (n, p))| Beam {
            x0: b.x0 + p.x0 - n.x0,
            y0: b.y0 + p.y0 - n.y0,
            fwhm_major: b.fwhm_major + p.fwhm_major - n.fwhm_major,
            fwhm_minor: b.fwhm_minor + p.fwhm_minor - n.fwhm_minor,
            theta: axis_angle(b.theta + axis_difference(p.theta, n.theta)),
        })
        .collect()
}

/// The measurement σ written to `fits.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sigmas {
    /// Centroid σ (m).
    pub centre: f64,
    /// FWHM σ as a fraction of the FWHM.
    pub fwhm_fraction: f64,
    /// Axis-angle σ (rad).
    pub theta: f64,
}

impl Sigmas {
    pub fn of(&self, beam: &Beam) -> [f64; 5] {
        [
            self.centre,
            self.centre,
            self.fwhm_fraction * beam.fwhm_major,
            self.fwhm_fraction * beam.fwhm_minor,
            self.theta,
        ]
    }
}

/// `beams` with Gaussian noise of `sigmas` drawn from `rng`.
pub fn noisy(beams: &[Beam], sigmas: &Sigmas, rng: &mut impl rand::Rng) -> Vec<Beam> {
    let mut g = || -> f64 { rng.sample(rand_distr::StandardNormal) };
    beams
        .iter()
        .map(|b| {
            let s = sigmas.of(b);
            Beam {
                x0: b.x0 + s[0] * g(),
                y0: b.y0 + s[1] * g(),
                fwhm_major: b.fwhm_major + s[2] * g(),
                fwhm_minor: b.fwhm_minor + s[3] * g(),
                theta: axis_angle(b.theta + s[4] * g()),
            }
        })
        .collect()
}

/// A `fits.csv` (`docs/formats.md`) of converged co-add fits, pol 0, with `sigmas` as the
/// errors; prediction and comparison columns empty.
pub fn fits_csv(rows: &[(u32, Beam)], sigmas: &Sigmas) -> String {
    let names = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m", "theta_rad", "peak", "offset"];
    let mut header: Vec<String> = ["feed", "pol", "band", "freq_ghz"].map(String::from).to_vec();
    header.extend(names.iter().map(|n| n.to_string()));
    header.extend(names.iter().map(|n| format!("{n}_err")));
    header.extend(["chi2_red", "status", "round"].map(String::from));
    header.extend(
        [
            "pred_x0_m",
            "pred_y0_m",
            "pred_fwhm_major_m",
            "pred_fwhm_minor_m",
            "pred_theta_rad",
            "dx_m",
            "dy_m",
            "fwhm_major_ratio",
            "fwhm_minor_ratio",
            "dx_sig",
            "dy_sig",
            "fwhm_major_sig",
            "fwhm_minor_sig",
            "theta_diff_rad",
            "theta_diff_sig",
        ]
        .map(String::from),
    );
    let mut out = header.join(",") + "\n";
    for (feed, b) in rows {
        let e = sigmas.of(b);
        let values: Vec<String> = b.observables().iter().chain(&[1.0, 0.0]).map(|v| format!("{v}")).collect();
        let errors: Vec<String> = e.iter().chain(&[0.01, 0.001]).map(|v| format!("{v}")).collect();
        writeln!(out, "{feed},0,-1,,{},{},1,converged,0{}", values.join(","), errors.join(","), ",".repeat(15))
            .unwrap();
    }
    out
}

/// Writes `fits.csv` into `dir` (created if needed).
pub fn write_fits(dir: &Path, rows: &[(u32, Beam)], sigmas: &Sigmas) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join("fits.csv");
    crate::write_atomic(&path, fits_csv(rows, sigmas).as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(scene: &Scene) -> Vec<Beam> {
        scene.beams(&Misalignment::default())
    }

    #[test]
    fn on_the_flat_mirror_nominal_footprints_are_the_analytic_beams() {
        let scene = Scene::flat();
        let feed = &scene.feed;
        for (i, b) in all(&scene).iter().enumerate() {
            let o = scene.feeds[i].1;
            assert!((b.x0 - 0.30 - o[0]).abs() < 1e-9 && (b.y0 - 0.25 - o[1]).abs() < 1e-9, "{b:?}");
            // Source y has the smaller waist, so it diverges faster: the major axis is along y.
            let wy = feed.radius(feed.w0y, DISTANCE_M);
            let wx = feed.radius(feed.w0x, DISTANCE_M);
            assert!((b.fwhm_major / (wy * (2.0 * 2f64.ln()).sqrt()) - 1.0).abs() < 1e-9, "{b:?}");
            assert!((b.fwhm_minor / (wx * (2.0 * 2f64.ln()).sqrt()) - 1.0).abs() < 1e-9, "{b:?}");
            assert!((b.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        }
    }

    #[test]
    fn translations_and_rotations_move_flat_footprints_rigidly() {
        let scene = Scene::flat();
        let nominal = all(&scene);
        let moved = scene.beams(&Misalignment::of(&[("dx", 0.0015), ("dy", -0.001)]));
        for (n, m) in nominal.iter().zip(&moved) {
            assert!((m.x0 - n.x0 - 0.0015).abs() < 1e-9 && (m.y0 - n.y0 + 0.001).abs() < 1e-9);
            assert!((m.fwhm_major - n.fwhm_major).abs() < 1e-9);
        }
        // A 1° turn about the chief ray through the central feed: centres turn about (0.30,
        // 0.25), counter-clockwise, and every ellipse turns with them.
        let a = 1f64.to_radians();
        let turned = scene.beams(&Misalignment::of(&[("rotation", a)]));
        for (n, t) in nominal.iter().zip(&turned) {
            let (dx, dy) = (n.x0 - 0.30, n.y0 - 0.25);
            assert!((t.x0 - 0.30 - (dx * a.cos() - dy * a.sin())).abs() < 1e-9);
            assert!((t.y0 - 0.25 - (dx * a.sin() + dy * a.cos())).abs() < 1e-9);
            assert!((axis_difference(t.theta, n.theta) - a).abs() < 1e-8);
        }
        // dz toward the mirror shrinks every footprint as w(z) says.
        let closer = scene.beams(&Misalignment::of(&[("dz", 0.01)]));
        let f = &scene.feed;
        let ratio = f.radius(f.w0y, DISTANCE_M - 0.01) / f.radius(f.w0y, DISTANCE_M);
        assert!((closer[4].fwhm_major / nominal[4].fwhm_major - ratio).abs() < 1e-9);
    }

    #[test]
    fn tilts_are_right_handed_about_the_source_axes() {
        let scene = Scene::flat();
        let nominal = all(&scene);
        let t = 0.005;
        // About +x, the chief ray (+z) turns toward −y.
        let about_x = scene.beams(&Misalignment::of(&[("tilt_x", t)]));
        assert!((about_x[4].y0 - nominal[4].y0 + DISTANCE_M * t.tan()).abs() < 2e-6, "{:?}", about_x[4]);
        assert!((about_x[4].x0 - nominal[4].x0).abs() < 1e-9);
        // About +y, it turns toward +x.
        let about_y = scene.beams(&Misalignment::of(&[("tilt_y", t)]));
        assert!((about_y[4].x0 - nominal[4].x0 - DISTANCE_M * t.tan()).abs() < 2e-6, "{:?}", about_y[4]);
    }

    #[test]
    fn the_tilted_scene_uses_the_source_frame_and_the_mapper_rotation() {
        let scene = Scene::tilted();
        let nominal = all(&scene);
        // The central feed's chief ray meets the mirror at its origin: mapper (0.30, 0.25).
        assert!((nominal[4].x0 - 0.30).abs() < 3e-4 && (nominal[4].y0 - 0.25).abs() < 3e-4, "{:?}", nominal[4]);
        // dx is along the source frame's x, turned 15° from global x; on the mirror, global
        // x is stretched by 1/cos 25° along u, and (u, v) turn 10° into the mapper frame.
        let moved = scene.beams(&Misalignment::of(&[("dx", 0.002)]));
        let (s, c) = 15f64.to_radians().sin_cos();
        let (du, dv) = (0.002 * c / 25f64.to_radians().cos(), 0.002 * s);
        let (s10, c10) = 10f64.to_radians().sin_cos();
        let expect = (c10 * du - s10 * dv, s10 * du + c10 * dv);
        let got = (moved[4].x0 - nominal[4].x0, moved[4].y0 - nominal[4].y0);
        assert!((got.0 - expect.0).abs() < 2e-5 && (got.1 - expect.1).abs() < 2e-5, "{got:?} vs {expect:?}");
    }

    #[test]
    fn the_mapper_view_turns_about_the_given_centre() {
        let scene = Scene::flat();
        let nominal = all(&scene);
        let c = centre_of(&nominal);
        let m = Misalignment::of(&[("mapper_rotation", 0.02), ("mapper_dx", 0.001), ("mapper_dy", -0.002)]);
        let seen = mapper_view(&nominal, &m, c);
        let back = centre_of(&seen);
        assert!((back.0 - c.0 - 0.001).abs() < 1e-12 && (back.1 - c.1 + 0.002).abs() < 1e-12);
        assert!((axis_difference(seen[0].theta, nominal[0].theta) - 0.02).abs() < 1e-12);
        let r0 = (nominal[0].x0 - c.0).hypot(nominal[0].y0 - c.1);
        let r1 = (seen[0].x0 - 0.001 - c.0).hypot(seen[0].y0 + 0.002 - c.1);
        assert!((r0 - r1).abs() < 1e-12);
    }

    #[test]
    fn fits_csv_has_the_documented_columns() {
        let b = Beam { x0: 0.3, y0: 0.25, fwhm_major: 0.034, fwhm_minor: 0.027, theta: 1.5 };
        let text = fits_csv(&[(3, b)], &Sigmas { centre: 5e-5, fwhm_fraction: 0.002, theta: 0.0087 });
        let lines: Vec<&str> = text.lines().collect();
        let header: Vec<&str> = lines[0].split(',').collect();
        let row: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(header.len(), row.len());
        let at = |name: &str| row[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!((at("feed"), at("band"), at("status")), ("3", "-1", "converged"));
        assert_eq!(at("fwhm_minor_m").parse::<f64>().unwrap(), 0.027);
        assert_eq!(at("fwhm_major_m_err").parse::<f64>().unwrap(), 0.002 * 0.034);
        assert_eq!(at("pred_x0_m"), "");
    }
}
