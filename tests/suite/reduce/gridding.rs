//! How dwells become maps: plans without a grid binned to the pixel size, combined
//! polarisations, and spectral bands whose beams grow with wavelength.

use super::*;

/// Rows of a map keyed by position (mm, rounded) → (value, σ).
fn pixels_by_position(maps: &DataFrame, feed: u32, pol: u32) -> std::collections::BTreeMap<(i64, i64), (f64, f64)> {
    let (feeds, pols) = (f64s(maps, "feed"), f64s(maps, "pol"));
    let (x, y, v, s) = (f64s(maps, "x_m"), f64s(maps, "y_m"), f64s(maps, "value"), f64s(maps, "sigma"));
    (0..feeds.len())
        .filter(|&k| feeds[k] as u32 == feed && pols[k] as u32 == pol)
        .map(|k| (((x[k] * 1e3).round() as i64, (y[k] * 1e3).round() as i64), (v[k], s[k])))
        .collect()
}

#[test]
fn plans_without_a_grid_are_binned_to_the_pixel_size() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = synth(dir.path(), &run, "synth", &["--snr", "5", "--seed", "12"]);
    let gridded = dir.path().join("gridded");
    assert!(reduce(&run, &data, &gridded, &["--clock-offset", "0", "--no-drift"]).status.success());
    // The same run with its grid indices removed (as a free-form plan would log them).
    let free = dir.path().join("free_run");
    std::fs::create_dir_all(&free).unwrap();
    std::fs::copy(run.join("chop_edges.csv"), free.join("chop_edges.csv")).unwrap();
    let dwells = std::fs::read_to_string(run.join("dwells.csv")).unwrap();
    let mut lines = dwells.lines();
    let mut text = format!("{}\n", lines.next().unwrap());
    for line in lines {
        let mut fields: Vec<&str> = line.split(',').collect();
        if fields[1] == "grid" {
            (fields[2], fields[3]) = ("-1", "-1");
        }
        text.push_str(&fields.join(","));
        text.push('\n');
    }
    std::fs::write(free.join("dwells.csv"), text).unwrap();
    // Without --pixel the grid comes back from the plan's regular pitch: the same map.
    let inferred = dir.path().join("inferred");
    let output = reduce(&free, &data, &inferred, &["--clock-offset", "0", "--no-drift"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(
        pixels_by_position(&read_frame(&inferred.join("maps.parquet")), 0, 0),
        pixels_by_position(&read_frame(&gridded.join("maps.parquet")), 0, 0)
    );
    // At the plan's own 40 mm spacing every dwell is its own pixel, as in the gridded map.
    let fine = dir.path().join("fine");
    let output = reduce(&free, &data, &fine, &["--clock-offset", "0", "--no-drift", "--pixel", "0.04,0.04"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let reference = pixels_by_position(&read_frame(&gridded.join("maps.parquet")), 0, 0);
    let fine_map = pixels_by_position(&read_frame(&fine.join("maps.parquet")), 0, 0);
    assert_eq!(fine_map.len(), reference.len());
    for (key, (v, s)) in &reference {
        let (fv, fs) = fine_map[key];
        assert!((fv - v).abs() < 1e-9 * v.abs().max(1.0) && (fs / s - 1.0).abs() < 1e-12, "{key:?}");
    }
    // At 120 mm, each pixel is the inverse-variance mean of the dwells nearest its centre.
    let coarse = dir.path().join("coarse");
    let output = reduce(&free, &data, &coarse, &["--clock-offset", "0", "--no-drift", "--pixel", "0.12,0.12"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let binned = pixels_by_position(&read_frame(&coarse.join("maps.parquet")), 0, 0);
    let (x_min, y_min) = (reference.keys().map(|k| k.0).min().unwrap(), reference.keys().map(|k| k.1).min().unwrap());
    let mut expected: std::collections::BTreeMap<(i64, i64), (f64, f64)> = std::collections::BTreeMap::new();
    for (&(x, y), &(v, s)) in &reference {
        let centre = (
            x_min + ((x - x_min) as f64 / 120.0).round() as i64 * 120,
            y_min + ((y - y_min) as f64 / 120.0).round() as i64 * 120,
        );
        let entry = expected.entry(centre).or_insert((0.0, 0.0));
        entry.0 += v / (s * s);
        entry.1 += 1.0 / (s * s);
    }
    assert_eq!(binned.len(), expected.len(), "{binned:?}");
    for (key, (sum, weight)) in expected {
        let (v, s) = binned[&key];
        assert!((v - sum / weight).abs() < 1e-9 * v.abs().max(1.0), "{key:?}: {v} vs {}", sum / weight);
        assert!((s * weight.sqrt() - 1.0).abs() < 1e-12, "{key:?}: σ {s} vs {}", weight.sqrt().recip());
    }
}

#[test]
fn combined_polarisations_add_their_information() {
    let dir = tempfile::tempdir().unwrap();
    let run = run_dir(dir.path());
    let data = dir.path().join("synth");
    let args =
        ["--feeds", "0,5", "--specs", "0-2", "--pols", "0,1", "--format", "parquet", "--snr", "10", "--seed", "4"];
    common::synthesize(&run, &dir.path().join("beams.csv"), &data, &args);
    let separate = dir.path().join("separate");
    assert!(reduce(&run, &data, &separate, &["--clock-offset", "0"]).status.success());
    let combined = dir.path().join("combined");
    let truth = data.join("truth.csv");
    let output =
        reduce(&run, &data, &combined, &["--clock-offset", "0", "--combine-pols", "--predicted", path_str(&truth)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let (maps_separate, maps_combined) =
        (read_frame(&separate.join("maps.parquet")), read_frame(&combined.join("maps.parquet")));
    assert!(f64s(&maps_combined, "pol").iter().all(|&p| p == 2.0));
    let (pol0, pol1) = (pixels_by_position(&maps_separate, 0, 0), pixels_by_position(&maps_separate, 0, 1));
    let both = pixels_by_position(&maps_combined, 0, 2);
    assert_eq!(both.len(), 35);
    for (key, (_, s)) in &both {
        let expected = (pol0[key].1.powi(-2) + pol1[key].1.powi(-2)).sqrt().recip();
        assert!((s / expected - 1.0).abs() < 0.05, "{key:?}: σ {s} vs {expected}");
    }
    let fits = std::fs::read_to_string(combined.join("fits.csv")).unwrap();
    let header: Vec<&str> = fits.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = fits.lines().nth(1).unwrap().split(',').collect();
    let value = |name: &str| -> f64 { row[header.iter().position(|h| *h == name).unwrap()].parse().unwrap() };
    assert_eq!((row[0], row[1]), ("0", "2"));
    assert!(value("dx_m").hypot(value("dy_m")) < 1e-3, "{row:?}");
}

/// `--spec-bins 4` on data whose beams scale as λ (FWHM ∝ 1/ν across 186–324 GHz, the
/// table's width at the 255 GHz band centre): each band's map is fitted, the fits grow with
/// wavelength as injected, the power law through them has α ≈ −1, and every file carries
/// the band.
#[test]
fn spectral_bands_recover_beams_that_grow_with_wavelength() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["snake", "--geometry", "K1", "--nx", "13", "--ny", "9", "--span", "0.24,0.16", "--center", "0.29,0.23"];
    let run = common::simulated_run(d, &args);
    std::fs::write(
        d.join("beams.csv"),
        "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n3,*,0.29,0.23,0.05,0.05,0\n",
    )
    .unwrap();
    let data = d.join("synth");
    let synth_args =
        ["--feeds", "3", "--pols", "0", "--specs", "0-59", "--snr", "5", "--fwhm-scaling", "--format", "parquet"];
    common::synthesize(&run, &d.join("beams.csv"), &data, &synth_args);
    let out = d.join("reduced");
    let output = reduce(&run, &data, &out, &["--spec-bins", "4", "--clock-offset", "0"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let printed = common::stdout(&output);
    assert!(printed.contains("4 spectral bands at"), "{printed}");

    let fits = common::reduction::fit_rows(&out);
    let coadd: Vec<_> = fits.iter().filter(|r| r["band"] == "-1").collect();
    assert_eq!(coadd.len(), 1, "one co-add: feed 3 pol 0");
    let mut bands: Vec<(f64, f64)> = fits
        .iter()
        .filter(|r| r["band"] != "-1")
        .map(|r| {
            assert_eq!(r["status"], "converged", "{r:?}");
            let size = (r["fwhm_major_m"].parse::<f64>().unwrap() * r["fwhm_minor_m"].parse::<f64>().unwrap()).sqrt();
            (r["freq_ghz"].parse::<f64>().unwrap(), size)
        })
        .collect();
    bands.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert_eq!(bands.len(), 4);
    // Band k co-adds channels 15k .. 15k+14: centred on channel 15k + 7.
    for (k, &(frequency, size)) in bands.iter().enumerate() {
        let expected_frequency = 186.0 + 138.0 * (15.0 * k as f64 + 7.0) / 59.0;
        assert!((frequency - expected_frequency).abs() < 1e-9, "band {k} at {frequency} GHz");
        // A band co-adds beams 1.1× wide from end to end: its fit is their mean within 2 %.
        let truth = 0.05 * 255.0 / frequency;
        assert!((size / truth - 1.0).abs() < 0.02, "band {k}: {size} m against {truth} m");
    }
    assert!(bands.windows(2).all(|w| w[1].1 < w[0].1), "larger at longer wavelength: {bands:?}");

    let summary = hotspot::publish::summary::Summary::read(&out.join("summary.json")).unwrap();
    assert_eq!(summary.band_beams.len(), 4);
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(common::repo_file("docs/summary.schema.json")).unwrap()).unwrap();
    let document: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(common::schema::violations(&document, &schema), Vec::<String>::new());
    let scaling = &summary.band_scaling[0];
    let (alpha, error) = (scaling.alpha.unwrap(), scaling.alpha_err.unwrap());
    assert!((alpha + 1.0).abs() < 0.05 && error > 0.0 && error < 0.05, "α = {alpha} ± {error}");
    let maps = read_frame(&out.join("maps.parquet"));
    let band = maps.column("band").unwrap().i32().unwrap();
    assert_eq!(band.iter().filter(|b| *b == Some(-1)).count(), 117, "the co-add's 13 × 9 pixels");
    assert_eq!(band.len(), 5 * 117, "and each band's");
    assert!(out.join("maps/band_sizes.png").exists());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Beams across the band") && report.contains("consistent with diffraction"), "{report}");

    // Impossible binnings are refused before any work, naming the flag.
    let too_many = reduce(&run, &data, &d.join("bad"), &["--spec-bins", "61"]);
    common::assert_exit(&too_many, 2, "--spec-bins asks for 61 bands");
    let outside = reduce(&run, &data, &d.join("bad"), &["--spec-group", "0-9", "--spec-group", "70-80"]);
    common::assert_exit(&outside, 2, "spectral group 2");
    assert!(!d.join("bad").exists(), "nothing left behind");
}
