//! `hotspot align`: misalignments injected into the optics (elliptical Gaussian feeds on a
//! flat and a tilted mirror) recovered from the fitted beams — made by the model itself with
//! known noise, and through the timestream simulator and the reduction — with honest σ,
//! named degeneracies and located errors.

use crate::common;

use std::path::{Path, PathBuf};

use hotspot::align::model::Parameters;
use hotspot::align::{Dof, Model};
use hotspot::beam::fit::{BeamFit, FitStatus};
use hotspot::beam::optics::field::{Placement, SampledField};
use hotspot::beam::optics::zbf::BeamFile;
use hotspot::beam::optics::Complex64;
use hotspot::beam::results::FeedResult;
use hotspot::beam::GaussianBeam;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use crate::common::{hotspot, path_str, stderr};

/// Millimetre-wave wavelength of the test feeds (250 GHz).
const LAMBDA: f64 = 1.2e-3;
/// Source plane to mirror along the chief ray (m).
const DISTANCE: f64 = 0.25;
/// Where the mirror's (u, v) origin sits in the mapper frame (K1's centre).
const MIRROR: [f64; 2] = [0.29, 0.23];
/// Feed positions in the source plane (m): a 2 × 2 square on a 25 mm pitch.
const FEEDS: [(f64, f64); 4] = [(-0.0125, -0.0125), (0.0125, -0.0125), (-0.0125, 0.0125), (0.0125, 0.0125)];

/// An elliptical Gaussian aperture field (waists along x and y, flat phase) as a ZBF.
fn write_field(path: &Path, waist_x: f64, waist_y: f64) {
    let (n, pitch) = (32usize, 1.5e-3);
    let data = ndarray::Array2::from_shape_fn((n, n), |(iy, ix)| {
        let (x, y) = ((ix as f64 - n as f64 / 2.0) * pitch, (iy as f64 - n as f64 / 2.0) * pitch);
        Complex64::new((-(x / waist_x).powi(2) - (y / waist_y).powi(2)).exp(), 0.0)
    });
    let field = SampledField { dx: pitch, dy: pitch, wavelength: LAMBDA, data, placement: Placement::identity() };
    BeamFile::from_field(&field).write(path).unwrap();
}

/// A model of the four feeds on a mirror tilted by `tilt_deg` about its v axis, with `dofs`.
fn write_model(dir: &Path, tilt_deg: f64, dofs: &[&str], feeds: &[usize]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    write_field(&dir.join("feed.zbf"), 8e-3, 6e-3);
    let tilt = tilt_deg.to_radians();
    let mut model = format!(
        "[solve]\ndof = [{}]\nmagnification = 10.0\n",
        dofs.iter().map(|d| format!("{d:?}")).collect::<Vec<_>>().join(", ")
    );
    for &feed in feeds {
        let (fx, fy) = FEEDS[feed];
        // The chief ray of the feed at (fx, fy) meets the tilted plane at u = fx / cos(tilt).
        let surface = format!(
            "[source]\norigin_m = [{fx}, {fy}, 0.0]\n\n[target]\norigin_m = [0.0, 0.0, {DISTANCE}]\nrotation_deg = [0.0, {tilt_deg}, 0.0]\npoints = [41, 41]\npitch_m = [{}, 0.0022]\ncenter_m = [{}, {fy}]\n\n[output]\nfeed = {feed}\npol = 0\nmirror_origin_m = [{}, {}]\n",
            0.0022 / tilt.cos(),
            fx / tilt.cos(),
            MIRROR[0],
            MIRROR[1]
        );
        std::fs::write(dir.join(format!("feed{feed}.toml")), surface).unwrap();
        model.push_str(&format!(
            "\n[[beam]]\nfeed = {feed}\npol = 0\nsource = \"feed.zbf\"\nsurface = \"feed{feed}.toml\"\n"
        ));
    }
    let path = dir.join("model.toml");
    std::fs::write(&path, model).unwrap();
    path
}

/// The measurement's 1σ in the fast cases: centroids 0.1 mm, FWHMs 0.3 %, angles 0.5°.
const SIGMA_CENTRE: f64 = 1e-4;
const SIGMA_FWHM: f64 = 3e-3;
const SIGMA_THETA: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// A converged fit of `beam` with the fast cases' σ, its parameters drawn with that noise.
fn measured(feed: u32, beam: GaussianBeam, rng: &mut rand::rngs::StdRng) -> FeedResult {
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut noise = || normal.sample(rng);
    let fit = BeamFit {
        beam: GaussianBeam {
            center: beam.center + hotspot::geometry::Point::new(noise() * SIGMA_CENTRE, noise() * SIGMA_CENTRE),
            fwhm_major: beam.fwhm_major * (1.0 + noise() * SIGMA_FWHM),
            fwhm_minor: beam.fwhm_minor * (1.0 + noise() * SIGMA_FWHM),
            theta: beam.theta + noise() * SIGMA_THETA,
        },
        peak: 1.0,
        offset: 0.0,
        x0_err: SIGMA_CENTRE,
        y0_err: SIGMA_CENTRE,
        fwhm_major_err: beam.fwhm_major * SIGMA_FWHM,
        fwhm_minor_err: beam.fwhm_minor * SIGMA_FWHM,
        theta_err: SIGMA_THETA,
        peak_err: 0.01,
        offset_err: 0.01,
        chi2_red: 1.0,
        status: FitStatus::Converged,
        round: false,
    };
    FeedResult { feed, pol: 0, band: None, fit, predicted: None, predicted_freq_ghz: None }
}

/// The injected cases: (label, tilt of the mirror, misalignment).
fn cases() -> Vec<(&'static str, f64, Parameters)> {
    let p = Parameters::default;
    vec![
        ("flat, dz +10 mm", 0.0, p().with(Dof::Dz, 10e-3)),
        (
            "flat, dz −5 mm, dx 1 mm, rotation 1°",
            0.0,
            p().with(Dof::Dz, -5e-3).with(Dof::Dx, 1e-3).with(Dof::Rotation, 1f64.to_radians()),
        ),
        ("tilted 25°, dz −10 mm, dy 2 mm", 25.0, p().with(Dof::Dz, -10e-3).with(Dof::Dy, 2e-3)),
        (
            "tilted 25°, dz +5 mm, dx −1.5 mm, rotation −1°",
            25.0,
            p().with(Dof::Dz, 5e-3).with(Dof::Dx, -1.5e-3).with(Dof::Rotation, -1f64.to_radians()),
        ),
        ("tilted 25°, unperturbed", 25.0, p()),
    ]
}

const DOFS: [&str; 4] = ["dz", "dx", "dy", "rotation"];

#[test]
fn misalignments_injected_into_the_model_are_recovered_with_honest_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let mut pulls: Vec<f64> = Vec::new();
    println!("{:<48} {:>9} {:>11} {:>11} {:>7}", "case", "dof", "injected", "solved ± σ", "pull");
    for (k, (label, tilt, truth)) in cases().into_iter().enumerate() {
        let model_path = write_model(&dir.path().join(format!("case{k}")), tilt, &DOFS, &[0, 1, 2, 3]);
        let model = Model::read(&model_path).unwrap();
        let perturbed = model.optics_at(&truth).unwrap();
        // One cache for every case: the beams of a tilt are the same files, propagated once.
        let cache = dir.path().join("sensitivities.json");
        let mut rng = rand::rngs::StdRng::seed_from_u64(7 + k as u64);
        for realisation in 0..8 {
            let fits: Vec<FeedResult> =
                model.beams.iter().zip(&perturbed).map(|(b, beam)| measured(b.feed, *beam, &mut rng)).collect();
            let reductions = vec![(PathBuf::from(format!("realisation{realisation}")), fits)];
            let solution = hotspot::align::solve_reductions(&model, &reductions, Some(&cache)).unwrap();
            assert!(solution.degenerate.is_empty(), "{label}: {:?}", solution.degenerate);
            for dof in model.dofs.iter().copied() {
                let p = solution.parameter(dof).unwrap();
                let (value, sigma) = (p.value.unwrap(), p.sigma.unwrap());
                let pull = (value - truth.get(dof)) / sigma;
                if realisation == 0 {
                    let (v, u) = dof.display(value);
                    println!(
                        "{label:<48} {:>9} {:>+9.3}{u} {v:>+8.3} ± {:.3} {pull:>+7.2}",
                        dof.name(),
                        dof.display(truth.get(dof)).0,
                        dof.display(sigma).0
                    );
                }
                assert!(pull.abs() < 4.5, "{label}: {} = {value} ± {sigma}, injected {}", dof.name(), truth.get(dof));
                pulls.push(pull);
            }
        }
        assert!(cache.is_file(), "the sensitivities are cached");
    }
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
    let within_2 = pulls.iter().filter(|p| p.abs() <= 2.0).count() as f64 / pulls.len() as f64;
    println!("pull rms {rms:.3} over {} solved values; {:.1} % within 2σ", pulls.len(), within_2 * 100.0);
    assert!((0.8..=1.25).contains(&rms), "pull rms {rms}");
    assert!(within_2 > 0.9, "{within_2}");
}

#[test]
fn the_fit_is_a_real_solution_not_a_linearisation() {
    // A 10 mm axial offset changes the beam by a few per cent, where a single linear step
    // from the nominal model would leave a bias: the Gauss–Newton iteration through the full
    // propagation removes it. Noise-free fits must come back at the injected values.
    let dir = tempfile::tempdir().unwrap();
    let model = Model::read(&write_model(dir.path(), 25.0, &DOFS, &[0, 1, 2, 3])).unwrap();
    let truth = Parameters::default().with(Dof::Dz, 10e-3).with(Dof::Dx, 2e-3).with(Dof::Rotation, 0.02);
    let beams = model.optics_at(&truth).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let fits: Vec<FeedResult> = model
        .beams
        .iter()
        .zip(&beams)
        .map(|(b, beam)| FeedResult {
            fit: BeamFit { beam: *beam, ..measured(b.feed, *beam, &mut rng).fit },
            ..measured(b.feed, *beam, &mut rng)
        })
        .collect();
    let solution = hotspot::align::solve_reductions(&model, &[(PathBuf::from("exact"), fits)], None).unwrap();
    for dof in model.dofs.iter().copied() {
        let p = solution.parameter(dof).unwrap();
        let error = (p.value.unwrap() - truth.get(dof)).abs();
        assert!(error < 0.02 * p.sigma.unwrap(), "{}: {:?} against {}", dof.name(), p.value, truth.get(dof));
    }
    assert!(solution.chi2 < 1e-3, "χ² {} for noise-free data", solution.chi2);
    assert!(solution.iterations >= 2, "iterated");
}

/// A reduction directory holding just `fits.csv` for `fits`.
fn reduced_dir(dir: &Path, fits: &[FeedResult]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    hotspot::beam::results::write_fits(&dir.join("fits.csv"), fits).unwrap();
    dir.to_path_buf()
}

#[test]
fn a_degenerate_choice_of_dofs_is_named_with_the_combination_measured_not_solved() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = write_model(&dir.path().join("model"), 0.0, &["dz", "dx", "mapper_dx", "dy"], &[0, 1, 2, 3]);
    let model = Model::read(&model_path).unwrap();
    let truth = Parameters::default().with(Dof::Dx, 1.5e-3).with(Dof::Dz, 3e-3);
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let fits: Vec<FeedResult> = model
        .beams
        .iter()
        .zip(model.optics_at(&truth).unwrap())
        .map(|(b, beam)| measured(b.feed, beam, &mut rng))
        .collect();
    let reduced = reduced_dir(&dir.path().join("reduced"), &fits);
    let out = dir.path().join("out");
    let output =
        hotspot(&["align", "--reduced", path_str(&reduced), "--model", path_str(&model_path), "--out", path_str(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = common::stdout(&output);
    assert!(text.contains("degenerate"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("alignment.json")).unwrap()).unwrap();
    let degenerate = json["degenerate"].as_array().unwrap();
    assert_eq!(degenerate.len(), 1, "{degenerate:?}");
    let names: Vec<&str> =
        degenerate[0]["parameters"].as_array().unwrap().iter().map(|n| n.as_str().unwrap()).collect();
    assert_eq!(names, ["dx", "mapper_dx"]);
    // A lateral source shift on a flat mirror at normal incidence moves the beam one for one.
    let coefficient = degenerate[0]["coefficients"][1][1].as_f64().unwrap();
    assert!((coefficient - 1.0).abs() < 1e-3, "{coefficient}");
    let measured_sum = degenerate[0]["value"].as_f64().unwrap();
    let sigma = degenerate[0]["sigma"].as_f64().unwrap();
    assert!((measured_sum - 1.5e-3).abs() < 3.0 * sigma, "{measured_sum} ± {sigma}");
    for p in json["parameters"].as_array().unwrap() {
        let name = p["name"].as_str().unwrap();
        assert_eq!(p["value"].is_null(), names.contains(&name), "{p}");
    }
    let dz = json["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "dz").unwrap();
    assert!((dz["value"].as_f64().unwrap() - 3e-3).abs() < 3.0 * dz["sigma"].as_f64().unwrap(), "{dz}");
    assert!(out.join("alignment.md").is_file() && out.join("alignment.png").is_file());
}

#[test]
fn bad_models_and_uncovered_beams_are_refused_naming_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = write_model(&dir.path().join("model"), 0.0, &["dz"], &[0, 1]);
    let model = Model::read(&model_path).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let beams = model.optics_at(&Parameters::default()).unwrap();
    let mut fits: Vec<FeedResult> =
        model.beams.iter().zip(&beams).map(|(b, beam)| measured(b.feed, *beam, &mut rng)).collect();
    fits.push(measured(7, beams[0], &mut rng));
    let reduced = reduced_dir(&dir.path().join("reduced"), &fits);
    let out = dir.path().join("out");
    let run = |model: &Path| {
        hotspot(&["align", "--reduced", path_str(&reduced), "--model", path_str(model), "--out", path_str(&out)])
    };
    let output = run(&model_path);
    common::assert_exit(&output, 2, "feed 7 pol 0");
    assert!(stderr(&output).contains("model.toml"), "{}", stderr(&output));
    assert!(!out.join("alignment.json").exists(), "nothing written for a refused model");

    let text = std::fs::read_to_string(&model_path).unwrap();
    let bad = dir.path().join("model/bad.toml");
    std::fs::write(&bad, text.replace("dof = [\"dz\"]", "dof = [\"dz\", \"focus\"]")).unwrap();
    common::assert_exit(&run(&bad), 2, "solve.dof");
    std::fs::write(&bad, text.replace("feed0.toml", "missing.toml")).unwrap();
    common::assert_exit(&run(&bad), 2, "beam[0].surface");
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let output =
        hotspot(&["align", "--reduced", path_str(&empty), "--model", path_str(&model_path), "--out", path_str(&out)]);
    common::assert_exit(&output, 2, "fits.csv");
}

/// One realisation through the timestream simulator: the perturbed model's beams
/// synthesised into timestreams for `run` (noise seed `seed`), reduced with `--model`, and
/// the solution read back from the reduction's `alignment/alignment.json`.
fn simulated_solution(dir: &Path, run: &Path, model_path: &Path, beams: &Path, seed: u64) -> serde_json::Value {
    let synth = dir.join(format!("synth{seed}"));
    let seed_text = seed.to_string();
    common::synthesize(
        run,
        beams,
        &synth,
        &[
            "--feeds", "0-3", "--pols", "0", "--specs", "0-2", "--snr", "10", "--format", "parquet", "--seed",
            &seed_text,
        ],
    );
    let out = dir.join(format!("reduced{seed}"));
    let output = hotspot(&[
        "reduce",
        "--timestreams",
        path_str(&synth.join("timestreams.parquet")),
        "--channels",
        path_str(&synth.join("channels.csv")),
        "--run",
        path_str(run),
        "--clock-offset",
        "0",
        "--model",
        path_str(model_path),
        "--out",
        path_str(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let text = common::stdout(&output);
    assert!(text.contains("alignment:"), "{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["alignment"]["parameters"].is_array(), "summary.json carries the alignment block");
    serde_json::from_str(&std::fs::read_to_string(out.join("alignment/alignment.json")).unwrap()).unwrap()
}

#[test]
fn misalignments_are_recovered_through_the_timestream_simulator_and_the_reduction() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // One run covers every beam: 13 × 13 dwells over 90 mm around the mirror's centre.
    let run = common::simulated_run(
        d,
        &["snake", "--geometry", "K1", "--nx", "13", "--ny", "13", "--span", "0.09,0.09", "--center", "0.29,0.23"],
    );
    let cases = [
        ("flat, dz +10 mm, dy 1 mm", 0.0, Parameters::default().with(Dof::Dz, 10e-3).with(Dof::Dy, 1e-3)),
        ("flat, unperturbed", 0.0, Parameters::default()),
        (
            "tilted 25°, dz −5 mm, dx 2 mm, rotation 1°",
            25.0,
            Parameters::default().with(Dof::Dz, -5e-3).with(Dof::Dx, 2e-3).with(Dof::Rotation, 1f64.to_radians()),
        ),
    ];
    let mut pulls = Vec::new();
    println!("{:<44} {:>9} {:>10} {:>18} {:>7}", "case", "dof", "injected", "solved ± σ", "pull");
    for (k, (label, tilt, truth)) in cases.iter().enumerate() {
        let case = d.join(format!("case{k}"));
        let model_path = write_model(&case.join("model"), *tilt, &DOFS, &[0, 1, 2, 3]);
        let model = Model::read(&model_path).unwrap();
        let mut table = String::from("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n");
        for (b, beam) in model.beams.iter().zip(model.optics_at(truth).unwrap()) {
            table.push_str(&format!(
                "{},0,{},{},{},{},{}\n",
                b.feed, beam.center.x, beam.center.y, beam.fwhm_major, beam.fwhm_minor, beam.theta
            ));
        }
        let beams = case.join("truth.csv");
        std::fs::write(&beams, table).unwrap();
        // The unperturbed case needs fewer realisations to show it is consistent with zero.
        let seeds = if truth == &Parameters::default() { 1..=4 } else { 1..=8 };
        for seed in seeds {
            let solution = simulated_solution(&case, &run, &model_path, &beams, seed);
            assert!(solution["degenerate"].as_array().unwrap().is_empty(), "{label}: {}", solution["degenerate"]);
            for p in solution["parameters"].as_array().unwrap() {
                let dof = Dof::parse(p["name"].as_str().unwrap()).unwrap();
                let (value, sigma) = (p["value"].as_f64().unwrap(), p["sigma"].as_f64().unwrap());
                let pull = (value - truth.get(dof)) / sigma;
                if seed == 1 {
                    let (v, u) = dof.display(value);
                    println!(
                        "{label:<44} {:>9} {:>+8.3}{u} {v:>+9.3} ± {:<6.3} {pull:>+7.2}",
                        dof.name(),
                        dof.display(truth.get(dof)).0,
                        dof.display(sigma).0
                    );
                }
                assert!(pull.abs() < 4.0, "{label} seed {seed}: {} = {value} ± {sigma}", dof.name());
                pulls.push(pull);
            }
        }
    }
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
    let mean = pulls.iter().sum::<f64>() / pulls.len() as f64;
    println!("through the simulator: pull rms {rms:.3}, mean {mean:+.3} over {} solved values", pulls.len());
    // To look at the products (report, figures): HOTSPOT_ALIGN_KEEP=DIR keeps them there.
    if let Some(keep) = std::env::var_os("HOTSPOT_ALIGN_KEEP") {
        let _ = std::process::Command::new("cp").arg("-r").arg(d).arg(&keep).status();
    }
    assert!((0.8..=1.25).contains(&rms), "pull rms {rms}");
}

#[test]
fn two_maps_of_one_mirror_solved_together_halve_the_variance() {
    let dir = tempfile::tempdir().unwrap();
    let model = Model::read(&write_model(dir.path(), 25.0, &DOFS, &[0, 1, 2, 3])).unwrap();
    let truth = Parameters::default().with(Dof::Dz, 5e-3).with(Dof::Dy, 1e-3);
    let beams = model.optics_at(&truth).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let mut map = || -> Vec<FeedResult> {
        model.beams.iter().zip(&beams).map(|(b, beam)| measured(b.feed, *beam, &mut rng)).collect()
    };
    let (first, second) = (map(), map());
    let cache = dir.path().join("sensitivities.json");
    let one = hotspot::align::solve_reductions(&model, &[(PathBuf::from("a"), first.clone())], Some(&cache)).unwrap();
    let both = hotspot::align::solve_reductions(
        &model,
        &[(PathBuf::from("a"), first), (PathBuf::from("b"), second)],
        Some(&cache),
    )
    .unwrap();
    assert_eq!(both.beams.len(), 8, "every beam of both maps is a measurement");
    assert_eq!(both.ndof, 2 * 4 * 5 - 4);
    for dof in model.dofs.iter().copied() {
        let (a, b) = (one.parameter(dof).unwrap(), both.parameter(dof).unwrap());
        // σ scaled by √(χ²/ndof) only when above 1: the ratio is 1/√2 up to that factor.
        let ratio = b.sigma.unwrap() / a.sigma.unwrap() * one.sigma_scale / both.sigma_scale;
        assert!((ratio - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-6, "{}: σ ratio {ratio}", dof.name());
        assert!((b.value.unwrap() - truth.get(dof)).abs() < 3.0 * b.sigma.unwrap(), "{}", dof.name());
    }
}
