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
//! (u, v) counter-clockwise into (x, y) — both confirmed against `hotspot predict` below.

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

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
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

/// The first run's `alignment.json` says what it read and how its numbers hang together.
fn assert_consistent_report(solution: &Solution, written: &[Beam], scene: &Scene, dofs: &[&str], out: &Path) {
    let names: Vec<&str> =
        solution.json["parameters"].as_array().unwrap().iter().filter_map(|p| p["name"].as_str()).collect();
    assert_eq!(names, dofs, "parameters in the model's order");
    let correlation = &solution.json["correlation"];
    assert_eq!(correlation["names"].as_array().map(Vec::len), Some(dofs.len()), "{correlation}");
    assert_eq!(correlation["matrix"].as_array().map(Vec::len), Some(dofs.len()), "{correlation}");
    assert_eq!(solution.ndof, (5 * scene.feeds.len() - dofs.len()) as f64, "ndof = observables − parameters");
    for ((feed, _), beam) in scene.feeds.iter().zip(written) {
        let entry = solution.json["beams"].as_array().unwrap().iter().find(|b| b["feed"] == *feed).unwrap();
        for (name, truth) in OBSERVABLES.iter().zip(beam.observables()) {
            let o = entry["observables"].as_array().unwrap().iter().find(|o| o["name"] == *name).unwrap();
            let get = |k: &str| o[k].as_f64().unwrap_or_else(|| panic!("{k} of {o}"));
            assert!((get("measured") - truth).abs() <= 1e-12 * truth.abs().max(1e-3), "feed {feed} {name}: {o}");
            let residual = get("measured") - get("model");
            let residual = if *name == "theta_rad" { axis_difference(get("measured"), get("model")) } else { residual };
            assert!((get("residual") - residual).abs() < 1e-9, "feed {feed} {name}: {o}");
            assert!((get("pull") - get("residual") / get("sigma")).abs() < 1e-6, "feed {feed} {name}: {o}");
        }
    }
    for file in ["alignment.md", "alignment.png"] {
        assert!(out.join(file).is_file(), "{file} written");
    }
}

#[test]
fn hotspot_align_recovers_injected_misalignments_with_honest_errors() {
    let test = "hotspot_align_recovers_injected_misalignments_with_honest_errors";
    if !align_available(test) {
        return;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = workdir();
    let n_noisy = realisations();
    let mut pulls: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut chi2_per_dof = Vec::new();
    eprintln!("\nhotspot align against an independent paraxial model (σ: 0.05 mm, 0.2 %, 0.5°)");
    for (k, case) in cases().iter().enumerate() {
        let scene = &case.scene;
        let base = dir.path().join(format!("case{k}"));
        scene.write_optics(&base).unwrap();
        let indices: Vec<usize> = (0..scene.feeds.len()).collect();
        let model = scene.write_model(&base, "model.toml", case.dofs, &indices).unwrap();
        let out = base.join("out");
        let reduced = base.join("reduced");
        let started = std::time::Instant::now();

        // Step 1: this model's nominal beams, to read the tool's own nominal prediction.
        let mine = scene.beams(&Misalignment::default());
        let first = solve(scene, &mine, &reduced, &model, &out);
        assert_consistent_report(&first, &mine, scene, case.dofs, &out);
        let tool = nominal_of(scene, &first);
        let worst =
            |f: &dyn Fn(&Beam, &Beam) -> f64| tool.iter().zip(&mine).map(|(t, m)| f(t, m).abs()).fold(0.0, f64::max);
        let d_centre = worst(&|t, m| (t.x0 - m.x0).hypot(t.y0 - m.y0));
        let d_fwhm =
            worst(&|t, m| (t.fwhm_major / m.fwhm_major - 1.0).abs().max((t.fwhm_minor / m.fwhm_minor - 1.0).abs()));
        let d_theta = worst(&|t, m| axis_difference(t.theta, m.theta));
        eprintln!(
            "\n[{}] first run {:.1} s; tool nominal − paraxial, worst beam: centre {:.3} mm, FWHM {:.2} %, θ {:.3}°",
            case.label,
            started.elapsed().as_secs_f64(),
            d_centre * 1e3,
            d_fwhm * 100.0,
            d_theta.to_degrees()
        );
        // Rayleigh–Sommerfeld and paraxial optics differ a little in absolute terms; more
        // than this is a convention (placement, mapper frame) read differently.
        assert!(
            d_centre < 1e-3 && d_fwhm < 0.03 && d_theta < 2f64.to_radians(),
            "[{}] nominal far from paraxial",
            case.label
        );

        // The unperturbed measurement, noise-free: exactly consistent with zero, with the σ
        // the measurement errors give (this model's linear forecast; not scaled by χ², which
        // is zero here).
        let expected = forecast(scene, case.dofs).expect("a well-posed case");
        let zero = solve(scene, &tool, &reduced, &model, &out);
        eprintln!("  {:>16} {:>12} {:>12}", "parameter", "σ (tool)", "σ (forecast)");
        for (name, sigma) in case.dofs.iter().zip(&expected) {
            let (v, s) = zero.value(name);
            let (scale, unit) = units(name);
            eprintln!("  {name:>16} {:>9.5} {unit:<2} {:>9.5} {unit:<2}", s * scale, sigma * scale);
            assert!(v.abs() <= 0.02 * s, "[{}] unperturbed {name} = {v} ± {s}", case.label);
            assert!((s / sigma - 1.0).abs() < 0.1, "[{}] {name}: σ {s}, forecast {sigma}", case.label);
        }
        assert!(zero.chi2 < 1e-3, "[{}] unperturbed χ² {}", case.label, zero.chi2);

        // Each truth noise-free: the bias of the two implementations' sensitivities.
        eprintln!("  noise-free   {:>16} {:>12} {:>12} {:>12} {:>8}", "parameter", "truth", "solved", "σ", "bias/σ");
        for (t, truth) in case.truths.iter().enumerate() {
            let solution = solve(scene, &observed(scene, &tool, &mine, truth), &reduced, &model, &out);
            for name in case.dofs {
                let (v, s) = solution.value(name);
                let (scale, unit) = units(name);
                let bias = (v - truth.get(name)) / s;
                eprintln!(
                    "  truth {t}      {name:>16} {:>9.4} {unit:<2} {:>9.4} {unit:<2} {:>9.4} {unit:<2} {bias:>8.3}",
                    truth.get(name) * scale,
                    v * scale,
                    s * scale
                );
                assert!(
                    bias.abs() < 2.0,
                    "[{}] truth {t}: {name} = {v} ± {s}, injected {} (a bias only where rotations and \
                     translations are injected together points at their order of composition)",
                    case.label,
                    truth.get(name)
                );
            }
            eprintln!("  truth {t}      χ²/ndof noise-free {:.4}", solution.chi2 / solution.ndof);
        }

        // Noise realisations: the unperturbed case, then the truths in turn.
        let mut case_pulls: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
        for r in 0..n_noisy {
            let truth = if r == 0 { Misalignment::default() } else { case.truths[(r - 1) % 2] };
            let mut rng = rand::rngs::SmallRng::seed_from_u64(1000 * k as u64 + r as u64);
            let measured = noisy(&observed(scene, &tool, &mine, &truth), &SIGMAS, &mut rng);
            let solution = solve(scene, &measured, &reduced, &model, &out);
            for name in case.dofs {
                let (v, s) = solution.value(name);
                let pull = (v - truth.get(name)) / s;
                assert!(
                    pull.abs() < 4.5,
                    "[{}] realisation {r}: {name} = {v} ± {s}, truth {}",
                    case.label,
                    truth.get(name)
                );
                if r == 0 {
                    assert!(pull.abs() < 3.5, "[{}] unperturbed with noise: {name} = {v} ± {s}", case.label);
                }
                case_pulls.entry(name).or_default().push(pull);
            }
            chi2_per_dof.push(solution.chi2 / solution.ndof);
        }
        eprintln!("  {n_noisy} noisy     {:>16} {:>10} {:>10}", "parameter", "mean pull", "pull rms");
        for (name, p) in &case_pulls {
            let mean = p.iter().sum::<f64>() / p.len() as f64;
            eprintln!("               {name:>16} {mean:>10.3} {:>10.3}", rms(p));
            pulls.entry(name).or_default().extend(p);
        }
        eprintln!("  case took {:.1} s", started.elapsed().as_secs_f64());
    }

    eprintln!("\npooled over the cases: {:>16} {:>6} {:>10} {:>10}", "parameter", "pulls", "mean", "rms");
    let mut all = Vec::new();
    for (name, p) in &pulls {
        let mean = p.iter().sum::<f64>() / p.len() as f64;
        eprintln!("                       {name:>16} {:>6} {mean:>10.3} {:>10.3}", p.len(), rms(p));
        // A mean this far off is a bias, not noise (≥ 3σ of the mean for 8 or more pulls).
        assert!(mean.abs() < 3.0 / (p.len() as f64).sqrt() + 0.25, "{name}: mean pull {mean}");
        assert!((0.6..1.5).contains(&rms(p)), "{name}: pull rms {} over {} pulls", rms(p), p.len());
        all.extend(p);
    }
    let chi2_mean = chi2_per_dof.iter().sum::<f64>() / chi2_per_dof.len() as f64;
    eprintln!(
        "all parameters: {} pulls, rms {:.3}; χ²/ndof mean {chi2_mean:.3} over {} solves",
        all.len(),
        rms(&all),
        chi2_per_dof.len()
    );
    assert!((0.8..1.25).contains(&rms(&all)), "pooled pull rms {}", rms(&all));
    assert!((0.75..1.3).contains(&chi2_mean), "mean χ²/ndof {chi2_mean}");
    assert!(chi2_per_dof.iter().all(|c| (0.3..2.5).contains(c)), "χ²/ndof {chi2_per_dof:?}");
}

#[test]
fn a_degenerate_pair_is_reported_as_the_combination_it_measures() {
    let test = "a_degenerate_pair_is_reported_as_the_combination_it_measures";
    if !align_available(test) {
        return;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = workdir();
    // On the flat mirror every chief ray is parallel to the mapper's z: moving the sources
    // along x and moving the mapper frame along x move every footprint alike.
    let scene = Scene::flat();
    let base = dir.path().join("degenerate");
    scene.write_optics(&base).unwrap();
    let indices: Vec<usize> = (0..scene.feeds.len()).collect();
    let dofs = ["dz", "dx", "mapper_dx"];
    let model = scene.write_model(&base, "model.toml", &dofs, &indices).unwrap();
    let (reduced, out) = (base.join("reduced"), base.join("out"));
    let mine = scene.beams(&Misalignment::default());
    let tool = nominal_of(&scene, &solve(&scene, &mine, &reduced, &model, &out));
    // Three truths: the same sum dx + mapper_dx twice, then half of it.
    let truths = [(0.0015, 0.0005), (0.0005, 0.0015), (0.001, 0.0)];
    let mut combination_values = Vec::new();
    for (dx, mapper_dx) in truths {
        let truth = Misalignment::of(&[("dz", 0.005), ("dx", dx), ("mapper_dx", mapper_dx)]);
        let solution = solve(&scene, &observed(&scene, &tool, &mine, &truth), &reduced, &model, &out);
        let entry = solution
            .degenerate
            .iter()
            .find(|d| {
                let names: Vec<&str> =
                    d["parameters"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
                names.contains(&"dx") && names.contains(&"mapper_dx")
            })
            .unwrap_or_else(|| panic!("no degeneracy naming dx and mapper_dx in {}", solution.json))
            .clone();
        eprintln!("dx {:.2} mm + mapper_dx {:.2} mm: degenerate {entry}", dx * 1e3, mapper_dx * 1e3);
        for name in ["dx", "mapper_dx"] {
            match solution.parameters.get(name) {
                Some((None, _)) | Some((_, None)) => {}
                Some((Some(v), Some(s))) => {
                    assert!(*s > 0.01, "{name} = {v} ± {s} reported as confident although degenerate")
                }
                None => panic!("{name} missing from parameters"),
            }
        }
        let (v, s) = solution.value("dz");
        assert!((v - 0.005).abs() < 2.0 * s, "dz = {v} ± {s} beside the degeneracy");
        let value = entry["value"].as_f64().expect("the combination's value");
        let sigma = entry["sigma"].as_f64().expect("the combination's sigma");
        assert!(sigma > 0.0 && sigma < 1e-4, "the combination is measured: σ {sigma}");
        combination_values.push((value, sigma));
    }
    // Whatever its normalisation, what is measured is linear in dx + mapper_dx.
    let [(a, s), (b, _), (c, _)] = combination_values[..] else { unreachable!() };
    assert!(a.abs() > 10.0 * s, "the combination's value {a} ± {s} is not zero");
    assert!((a - b).abs() < 0.1 * s + 1e-3 * a.abs(), "same sum, different values: {a} vs {b}");
    assert!((c - a / 2.0).abs() < 0.1 * s + 1e-3 * a.abs(), "half the sum: {c} vs {a}/2");
}

#[test]
fn bad_alignment_inputs_exit_2_naming_what_is_wrong() {
    let test = "bad_alignment_inputs_exit_2_naming_what_is_wrong";
    if !align_available(test) {
        return;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = workdir();
    let scene = Scene::flat();
    let base = dir.path().join("bad");
    scene.write_optics(&base).unwrap();
    let reduced = base.join("reduced");
    let rows: Vec<(u32, Beam)> = scene.feeds.iter().map(|f| f.0).zip(scene.beams(&Misalignment::default())).collect();
    write_fits(&reduced, &rows, &SIGMAS).unwrap();

    // fits.csv has feeds 0–8; the model only 0–7.
    let model = scene.write_model(&base, "missing_feed.toml", &["dz", "dx"], &(0..8).collect::<Vec<_>>()).unwrap();
    let output = run_align(&reduced, &model, &base.join("out1"));
    eprintln!("missing feed: {}", stderr(&output).trim());
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("missing_feed.toml"), "names the model file: {message}");
    let names_feed = regex::Regex::new(r"(?i)feed\W{0,3}8\b").unwrap();
    assert!(names_feed.is_match(&message), "names feed 8: {message}");

    let indices: Vec<usize> = (0..scene.feeds.len()).collect();
    let model = scene.write_model(&base, "unknown_dof.toml", &["dz", "shear_x"], &indices).unwrap();
    let output = run_align(&reduced, &model, &base.join("out2"));
    eprintln!("unknown dof: {}", stderr(&output).trim());
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("unknown_dof.toml"), "names the model file: {message}");
    assert!(message.contains("solve") && message.contains("dof"), "names solve.dof: {message}");
    assert!(message.contains("shear_x"), "names the unknown value: {message}");
}

#[test]
fn the_cases_are_well_posed_and_the_degenerate_set_is_not() {
    // The design of the checks above, in this model alone (no hotspot): every case's
    // parameters are determined and every injected value stands well clear of its σ, and
    // the set the degeneracy test uses is singular here too.
    eprintln!("\nforecast σ of each case (this model, linear):");
    for case in cases() {
        let sigmas = forecast(&case.scene, case.dofs).unwrap_or_else(|| panic!("[{}] singular", case.label));
        for (name, s) in case.dofs.iter().zip(&sigmas) {
            let (scale, unit) = units(name);
            eprintln!("  [{}] {name:>16} σ {:.5} {unit}", case.label, s * scale);
            for truth in &case.truths {
                assert!(truth.get(name).abs() > 5.0 * s, "[{}] {name}: {} against σ {s}", case.label, truth.get(name));
            }
        }
    }
    assert!(
        forecast(&Scene::flat(), &["dz", "dx", "mapper_dx"]).is_none(),
        "dx and mapper_dx alike on the flat mirror"
    );
    assert!(forecast(&Scene::flat(), &["dz", "dx", "dy", "rotation", "mapper_rotation"]).is_none());
}

/// `hotspot predict`'s gridded intensity (`feed,pol,x_m,y_m,intensity`) as fit samples.
fn read_grid(path: &Path) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap_or_else(|| panic!("{n} in {header:?}"));
    let (x, y, v) = (col("x_m"), col("y_m"), col("intensity"));
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|s| s.parse().unwrap_or(f64::NAN)).collect();
            (f[x], f[y], f[v])
        })
        .collect()
}

/// Runs `hotspot predict` for feed `i` with its ZBF plane under `m` and fits the grid.
fn predicted_fit(scene: &Scene, i: usize, m: &Misalignment, dir: &Path, tag: &str) -> (Beam, Vec<(f64, f64, f64)>) {
    let p = scene.placement(i, m);
    let toml = dir.join(format!("{tag}.toml"));
    std::fs::write(&toml, scene.surface_toml(i, p.origin, p.rotation.to_xyz_deg())).unwrap();
    let grid = dir.join(format!("{tag}.csv"));
    let output = hotspot(&[
        "predict",
        "--source",
        path_str(&dir.join("source.zbf")),
        "--surface",
        path_str(&toml),
        "--out",
        path_str(&grid),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let samples = read_grid(&grid);
    (fit(&samples).expect("the predicted grid fits"), samples)
}

#[test]
fn the_independent_model_agrees_with_hotspot_predict() {
    // The generator's ZBF read by `hotspot predict` (Rayleigh–Sommerfeld) onto its surface
    // TOMLs: the peak and the fitted beam where the paraxial model puts them, and — what the
    // alignment check rests on — the change each misalignment makes to the fitted beam the
    // same in both, to a fraction of the σ the check writes.
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = workdir();
    let deg = PI / 180.0;
    let perturbations = [
        ("dz +10 mm", Misalignment::of(&[("dz", 0.010)])),
        ("dx +2 mm", Misalignment::of(&[("dx", 0.002)])),
        ("rotation 1°", Misalignment::of(&[("rotation", deg)])),
        ("tilt_x 0.5°", Misalignment::of(&[("tilt_x", 0.5 * deg)])),
        ("tilt_y -0.5°", Misalignment::of(&[("tilt_y", -0.5 * deg)])),
    ];
    eprintln!("\nparaxial model against hotspot predict (differences in units of the check's σ)");
    for scene in [Scene::flat(), Scene::tilted()] {
        let base: PathBuf = dir.path().join(scene.name);
        scene.write_optics(&base).unwrap();
        for i in [0usize, 4] {
            let (rs, samples) = predicted_fit(&scene, i, &Misalignment::default(), &base, &format!("nominal{i}"));
            let mine = scene.beam(i, &Misalignment::default());
            // The grid's brightest sample is the one nearest the paraxial centre.
            let peak =
                samples.iter().copied().fold((0.0, 0.0, f64::NEG_INFINITY), |a, s| if s.2 > a.2 { s } else { a });
            let pitch = scene.mirror.pitch[0].max(scene.mirror.pitch[1]);
            assert!(
                (peak.0 - mine.x0).hypot(peak.1 - mine.y0) < pitch,
                "{} feed {i}: peak {peak:?}, {mine:?}",
                scene.name
            );
            let d = [
                (rs.x0 - mine.x0) * 1e3,
                (rs.y0 - mine.y0) * 1e3,
                (rs.fwhm_major / mine.fwhm_major - 1.0) * 100.0,
                (rs.fwhm_minor / mine.fwhm_minor - 1.0) * 100.0,
                axis_difference(rs.theta, mine.theta).to_degrees(),
            ];
            eprintln!(
                "{:>6} feed {i} nominal: RS − paraxial  x0 {:+.3} mm  y0 {:+.3} mm  FWHM {:+.2} % / {:+.2} %  θ {:+.3}°",
                scene.name, d[0], d[1], d[2], d[3], d[4]
            );
            // Waists of 6.7 and 5 wavelengths are paraxial: measured here, the two agree to
            // microns, 0.02 % and 0.01°.
            assert!(d[0].hypot(d[1]) < 0.02 && d[2].abs() < 0.1 && d[3].abs() < 0.1 && d[4].abs() < 0.05, "{d:?}");
            for (label, m) in &perturbations {
                let (rs_moved, _) = predicted_fit(&scene, i, m, &base, &format!("moved{i}"));
                let mine_moved = scene.beam(i, m);
                let s = SIGMAS.of(&mine);
                let change = |a: &Beam, b: &Beam| {
                    let (a, b) = (a.observables(), b.observables());
                    let mut c: [f64; 5] = std::array::from_fn(|k| a[k] - b[k]);
                    c[4] = axis_difference(a[4], b[4]);
                    c
                };
                let (c_rs, c_mine) = (change(&rs_moved, &rs), change(&mine_moved, &mine));
                let off: [f64; 5] = std::array::from_fn(|k| (c_rs[k] - c_mine[k]) / s[k]);
                eprintln!(
                    "{:>6} feed {i} {label:>13}: Δ(RS) − Δ(paraxial) / σ  {}",
                    scene.name,
                    off.iter().map(|o| format!("{o:+.3}")).collect::<Vec<_>>().join("  ")
                );
                // Measured here: below 0.01 σ; a convention read differently (an angle's order
                // or sign, the mapper rotation) would be tens of σ.
                assert!(off.iter().all(|o| o.abs() < 0.05), "{} feed {i} {label}: {off:?}", scene.name);
            }
        }
    }
}
