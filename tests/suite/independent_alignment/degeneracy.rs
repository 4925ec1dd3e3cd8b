//! Degeneracy: a degenerate pair is reported as the combination it measures; the cases are well
//! posed by this model's own forecast and the degenerate set is not.

use super::*;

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
