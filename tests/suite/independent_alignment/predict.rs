//! The independent model against `hotspot predict` (Rayleigh–Sommerfeld from the generator's
//! ZBF): the fitted beams lie where the paraxial model puts them, and each misalignment changes
//! them the same in both.

use super::*;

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
