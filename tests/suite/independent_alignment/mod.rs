//! An independent check of `hotspot align` (issue 30), written without reading its code: the
//! forward model is `tests/independent/alignment/` (paraxial astigmatic Gaussian beams on
//! flat and tilted mirrors, its own least-squares fits, the interface's misalignment
//! conventions). Measured beams are the tool's own nominal prediction plus this model's
//! (perturbed − nominal) plus noise of the σ written to `fits.csv`, so only the changes a
//! misalignment makes must agree between the two implementations. The tests print what they
//! measure (pulls, biases, χ²) to stderr; until `hotspot align` exists they say
//! `SKIPPED: … hotspot align not available` and return. `HOTSPOT_ALIGN_REALISATIONS=N` sets
//! the noise realisations per case (default 8); `HOTSPOT_ALIGN_KEEP=1` keeps the folders.
//!
//! Conventions this check had to read into the interface (each would show as a bias in the
//! noise-free solves if the tool reads it otherwise): the source assembly moves rigidly as
//! p' = O + A(R·Aᵀ(p − O) + t) — rotated about the nominal source frame's axes through its
//! origin first, then translated along those same fixed axes (the order the mapper formula
//! spells out; translating first would bias the tilt case by ~3σ and dx, dy by ~2σ where a
//! rotation is injected with them); each feed's axes turn by A·R·Aᵀ; `[source]` and
//! `[target]` `rotation_deg` are Rz·Ry·Rx (about x first), and `mirror_rotation_deg` turns
//! (u, v) counter-clockwise into (x, y) — both confirmed against `hotspot predict` (`predict`).

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::Mutex;

use crate::common::{hotspot, path_str, skipped, stderr};
use hotspot_alignment::{
    axis_difference, centre_of, fit, mapper_view, noisy, shifted, write_fits, Beam, Misalignment, Scene, Sigmas,
};
use rand::SeedableRng;
use serde_json::Value;

mod bad_input;
mod degeneracy;
mod predict;
mod recovery;

/// The σ written to `fits.csv`: 0.05 mm centroids, 0.2 % FWHMs, 0.5° axis angles.
const SIGMAS: Sigmas = Sigmas { centre: 5e-5, fwhm_fraction: 0.002, theta: 0.5 * PI / 180.0 };
const OBSERVABLES: [&str; 5] = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m", "theta_rad"];

/// The align runs share two cores with other work: one test drives the tool at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn align_available(test: &str) -> bool {
    let ok = hotspot(&["align", "--help"]).status.success();
    if !ok {
        skipped(test, "hotspot align not available");
    }
    ok
}

/// A scratch folder, removed at the end unless `HOTSPOT_ALIGN_KEEP` is set.
struct Work {
    _guard: Option<tempfile::TempDir>,
    path: PathBuf,
}

impl Work {
    fn path(&self) -> &Path {
        &self.path
    }
}

fn workdir() -> Work {
    let dir = tempfile::tempdir().unwrap();
    if std::env::var_os("HOTSPOT_ALIGN_KEEP").is_some() {
        let path = dir.keep();
        eprintln!("keeping {}", path.display());
        return Work { _guard: None, path };
    }
    Work { path: dir.path().to_path_buf(), _guard: Some(dir) }
}

fn realisations() -> usize {
    let default = if crate::common::long_tests() { 64 } else { 8 };
    std::env::var("HOTSPOT_ALIGN_REALISATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// One `alignment.json`, as the interface describes it.
#[derive(Debug)]
struct Solution {
    /// name → (value, sigma); None where the tool says not determined.
    parameters: BTreeMap<String, (Option<f64>, Option<f64>)>,
    chi2: f64,
    ndof: f64,
    degenerate: Vec<Value>,
    /// (feed, pol) → the nominal prediction of each observable.
    predicted: BTreeMap<(u64, u64), [f64; 5]>,
    json: Value,
}

impl Solution {
    fn value(&self, name: &str) -> (f64, f64) {
        match self.parameters.get(name) {
            Some((Some(v), Some(s))) => (*v, *s),
            other => panic!("{name}: not solved ({other:?}) in {}", self.json),
        }
    }
}

fn number(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn read_solution(out: &Path) -> Solution {
    let text = std::fs::read_to_string(out.join("alignment.json")).expect("alignment.json");
    let json: Value = serde_json::from_str(&text).expect("alignment.json is JSON");
    let parameters = json["parameters"]
        .as_array()
        .expect("a parameters list")
        .iter()
        .map(|p| (p["name"].as_str().expect("a name").to_string(), (number(&p["value"]), number(&p["sigma"]))))
        .collect();
    let mut predicted = BTreeMap::new();
    for beam in json["beams"].as_array().expect("a beams list") {
        let key = (beam["feed"].as_u64().expect("feed"), beam["pol"].as_u64().expect("pol"));
        let obs = beam["observables"].as_array().expect("observables");
        let get = |name: &str| {
            let o = obs.iter().find(|o| o["name"] == name).unwrap_or_else(|| panic!("{name} in {beam}"));
            o["predicted"].as_f64().unwrap_or_else(|| panic!("predicted {name} in {beam}"))
        };
        predicted.insert(key, OBSERVABLES.map(get));
    }
    Solution {
        parameters,
        chi2: json["chi2"].as_f64().expect("chi2"),
        ndof: json["ndof"].as_f64().expect("ndof"),
        degenerate: json["degenerate"].as_array().cloned().unwrap_or_default(),
        predicted,
        json,
    }
}

fn run_align(reduced: &Path, model: &Path, out: &Path) -> Output {
    hotspot(&["align", "--reduced", path_str(reduced), "--model", path_str(model), "--out", path_str(out)])
}

/// Writes `beams` as `reduced/fits.csv`, runs align and reads its answer (asserting exit 0).
fn solve(scene: &Scene, beams: &[Beam], reduced: &Path, model: &Path, out: &Path) -> Solution {
    let rows: Vec<(u32, Beam)> = scene.feeds.iter().map(|f| f.0).zip(beams.iter().copied()).collect();
    write_fits(reduced, &rows, &SIGMAS).unwrap();
    let output = run_align(reduced, model, out);
    assert_eq!(output.status.code(), Some(0), "hotspot align: {}", stderr(&output));
    read_solution(out)
}

/// The tool's nominal predictions as beams, in the scene's feed order.
fn nominal_of(scene: &Scene, solution: &Solution) -> Vec<Beam> {
    scene
        .feeds
        .iter()
        .map(|(feed, _)| {
            let p = solution.predicted.get(&(u64::from(*feed), 0)).unwrap_or_else(|| panic!("feed {feed} predicted"));
            Beam { x0: p[0], y0: p[1], fwhm_major: p[2], fwhm_minor: p[3], theta: p[4] }
        })
        .collect()
}

/// What a mapper measures for `truth`: the tool's nominal moved by this model's change of
/// each footprint under the source part of `truth`, then seen through its mapper part
/// (about the tool's nominal centres' mean, as the interface defines it).
fn observed(scene: &Scene, tool: &[Beam], mine: &[Beam], truth: &Misalignment) -> Vec<Beam> {
    let moved = shifted(tool, mine, &scene.beams(truth));
    mapper_view(&moved, truth, centre_of(tool))
}

fn units(name: &str) -> (f64, &'static str) {
    if name.contains("rotation") || name.contains("tilt") {
        (180.0 / PI, "°")
    } else {
        (1e3, "mm")
    }
}

/// The linear error forecast of this model for `dofs`: the σ of each parameter from
/// (JᵀWJ)⁻¹, J by central differences of the observed beams, W the inverse variances of
/// [`SIGMAS`]; None when JᵀWJ is singular (a degenerate set). What the tool's σ should be.
fn forecast(scene: &Scene, dofs: &[&str]) -> Option<Vec<f64>> {
    let mine = scene.beams(&Misalignment::default());
    let weights: Vec<f64> = mine.iter().flat_map(|b| SIGMAS.of(b).map(|s| s.powi(-2))).collect();
    let columns: Vec<Vec<f64>> = dofs
        .iter()
        .map(|name| {
            let h = 1e-4;
            let at = |v: f64| observed(scene, &mine, &mine, &Misalignment::of(&[(name, v)]));
            let (plus, minus) = (at(h), at(-h));
            plus.iter()
                .zip(&minus)
                .flat_map(|(p, m)| {
                    let (p, m) = (p.observables(), m.observables());
                    let mut d: [f64; 5] = std::array::from_fn(|k| (p[k] - m[k]) / (2.0 * h));
                    d[4] = axis_difference(p[4], m[4]) / (2.0 * h);
                    d
                })
                .collect()
        })
        .collect();
    let n = dofs.len();
    // The Fisher matrix, normalised to unit diagonal so singularity is judged scale-free.
    let f: Vec<Vec<f64>> = (0..n)
        .map(|a| (0..n).map(|b| (0..weights.len()).map(|k| weights[k] * columns[a][k] * columns[b][k]).sum()).collect())
        .collect();
    let d: Vec<f64> = (0..n).map(|a| f[a][a].sqrt()).collect();
    let mut m: Vec<Vec<f64>> = (0..n).map(|a| (0..n).map(|b| f[a][b] / (d[a] * d[b])).collect()).collect();
    let mut inv: Vec<Vec<f64>> = (0..n).map(|a| (0..n).map(|b| f64::from(u8::from(a == b))).collect()).collect();
    for c in 0..n {
        let p = (c..n).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs())).unwrap();
        if m[p][c].abs() < 1e-6 {
            return None;
        }
        m.swap(c, p);
        inv.swap(c, p);
        let pivot = m[c][c];
        for k in 0..n {
            m[c][k] /= pivot;
            inv[c][k] /= pivot;
        }
        for r in (0..n).filter(|&r| r != c) {
            let factor = m[r][c];
            for k in 0..n {
                m[r][k] -= factor * m[c][k];
                inv[r][k] -= factor * inv[c][k];
            }
        }
    }
    Some((0..n).map(|a| inv[a][a].sqrt() / d[a]).collect())
}

/// One alignment case: a scene, the degrees of freedom solved for and two injected truths.
struct Case {
    label: &'static str,
    scene: Scene,
    dofs: &'static [&'static str],
    truths: [Misalignment; 2],
}

fn cases() -> Vec<Case> {
    let deg = PI / 180.0;
    vec![
        Case {
            label: "flat, translations + rotation",
            scene: Scene::flat(),
            dofs: &["dz", "dx", "dy", "rotation"],
            truths: [
                Misalignment::of(&[("dz", 0.005), ("dx", 0.0015), ("dy", -0.001), ("rotation", deg)]),
                Misalignment::of(&[("dz", -0.010), ("dx", -0.002), ("dy", 0.0012), ("rotation", -deg)]),
            ],
        },
        Case {
            label: "tilted 25°, translations + rotation",
            scene: Scene::tilted(),
            dofs: &["dz", "dx", "dy", "rotation"],
            truths: [
                Misalignment::of(&[("dz", 0.010), ("dx", 0.001), ("dy", 0.002), ("rotation", deg)]),
                Misalignment::of(&[("dz", -0.005), ("dx", -0.0015), ("dy", -0.001), ("rotation", -deg)]),
            ],
        },
        Case {
            label: "tilted 25°, tilts",
            scene: Scene::tilted(),
            dofs: &["dz", "rotation", "tilt_x", "tilt_y"],
            truths: [
                Misalignment::of(&[("dz", 0.005), ("rotation", deg), ("tilt_x", 0.5 * deg), ("tilt_y", -0.3 * deg)]),
                Misalignment::of(&[("dz", -0.010), ("rotation", -deg), ("tilt_x", -0.3 * deg), ("tilt_y", 0.5 * deg)]),
            ],
        },
        Case {
            label: "flat, mapper frame",
            scene: Scene::flat(),
            dofs: &["dz", "mapper_dx", "mapper_dy", "mapper_rotation"],
            truths: [
                Misalignment::of(&[
                    ("dz", -0.005),
                    ("mapper_dx", 0.0015),
                    ("mapper_dy", -0.002),
                    ("mapper_rotation", deg),
                ]),
                Misalignment::of(&[
                    ("dz", 0.010),
                    ("mapper_dx", -0.001),
                    ("mapper_dy", 0.001),
                    ("mapper_rotation", -deg),
                ]),
            ],
        },
    ]
}
