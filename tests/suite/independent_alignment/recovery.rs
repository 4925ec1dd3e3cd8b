//! Recovery: `hotspot align` finds injected misalignments with honest errors (pulls, biases and
//! χ² over noise realisations), and its report hangs together.

use super::*;

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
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
