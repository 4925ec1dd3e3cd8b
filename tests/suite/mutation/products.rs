//! Beams and reduction products, mutated: ZBF files, predict surface TOML, predicted beams
//! (Gaussian tables and grids), `maps.parquet`, `lockin.parquet`, `fits.csv` and
//! `provenance.json`.

use super::*;

#[test]
fn beams_and_reduction_products_never_panic() {
    use hotspot::beam::optics::field::{Placement, SampledField};
    use hotspot::beam::optics::zbf::BeamFile;
    use hotspot::beam::optics::Complex64;
    let started = Instant::now();
    let m = made();
    let dir = tempfile::tempdir().unwrap();
    let zbf = dir.path().join("beam.zbf");
    let data = ndarray::Array2::from_shape_fn((16, 16), |(iy, ix)| {
        let r2 = (ix as f64 - 7.5).powi(2) + (iy as f64 - 7.5).powi(2);
        Complex64::new((-r2 / 20.0).exp(), 0.0)
    });
    let field = SampledField { dx: 2e-3, dy: 2e-3, wavelength: 1e-3, data, placement: Placement::identity() };
    BeamFile::from_field(&field).write(&zbf).unwrap();
    let surface = "[source]\norigin_m = [0.0, 0.0, 0.0]\nrotation_deg = [0.0, 0.0, 0.0]\n\n[target]\n\
                   origin_m = [0.0, 0.0, 0.2]\nrotation_deg = [0.0, 20.0, 0.0]\nsag = { kind = \"conic\", radius = 1.2, conic = 0.0 }\n\
                   points = [8, 8]\npitch_m = [0.004, 0.004]\ncenter_m = [0.0, 0.0]\n\n[output]\nfeed = 0\npol = 0\n\
                   mirror_origin_m = [0.29, 0.23]\nmirror_rotation_deg = 0.0\nkernel = \"exact\"\n";
    let predict: fn(&Path, &Path) -> Outcome = |_, dir| {
        let out = dir.join("predicted.csv");
        let source = dir.join("beam.zbf");
        let surface = dir.join("surface.toml");
        outcome(hotspot::beam::optics::predict::predict(
            &[source],
            &[],
            &surface,
            &out,
            false,
            &hotspot::progress::Silent,
        ))
    };
    let reduced = |name: &str| read(m.reduced.join(name));
    let mut gridded = String::from("feed,pol,x_m,y_m,intensity\n");
    for row in 0..9 {
        for col in 0..9 {
            let (x, y) = (0.25 + 0.01 * f64::from(col), 0.19 + 0.01 * f64::from(row));
            // An elliptical beam: a circular one leaves its axis angle undetermined.
            let r2 = ((x - 0.29f64) / 0.015).powi(2) + ((y - 0.23f64) / 0.011).powi(2);
            gridded.push_str(&format!("0,0,{x:.3},{y:.3},{:.6}\n", (-r2 / 2.0).exp()));
        }
    }
    let targets = vec![
        Target {
            name: "ZBF",
            original: read(&zbf),
            shape: Shape::Binary,
            cases: 200,
            file: "beam.zbf",
            beside: vec![("surface.toml", surface.as_bytes().to_vec())],
            entry: predict,
        },
        Target {
            name: "predict surface TOML",
            original: surface.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 300,
            file: "surface.toml",
            beside: vec![("beam.zbf", read(&zbf))],
            entry: predict,
        },
        Target {
            name: "predicted beams (Gaussian table)",
            original: BEAMS.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "beams.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::predicted::read_predicted(file)),
        },
        Target {
            name: "predicted beams (gridded)",
            original: gridded.as_bytes().to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "predicted.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::predicted::read_predicted(file)),
        },
        Target {
            name: "maps.parquet",
            original: reduced("maps.parquet"),
            shape: Shape::Binary,
            cases: 150,
            file: "maps.parquet",
            beside: vec![],
            entry: |file, dir| {
                let maps = hotspot::reduce::products::Maps::read(file).map_err(|e| e.to_string())?;
                let results = hotspot::beam::results::fit_all(&maps.samples(), &[], &maps.weights, 5.0).results;
                for image in maps.images() {
                    let result = results.iter().find(|r| r.feed == image.feed && r.pol == image.pol);
                    let _ = hotspot::publish::maps::plot_map(&dir.join("map.png"), &image, result, "K1", Some(0.0185));
                }
                Ok(())
            },
        },
        Target {
            name: "lockin.parquet",
            original: reduced("lockin.parquet"),
            shape: Shape::Binary,
            cases: 150,
            file: "lockin.parquet",
            beside: vec![],
            entry: |file, _| outcome(hotspot::reduce::products::read_lockin(file)),
        },
        Target {
            name: "fits.csv",
            original: reduced("fits.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "fits.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::beam::results::read_fits(file)),
        },
        Target {
            name: "provenance.json",
            original: reduced("provenance.json"),
            shape: Shape::Text,
            cases: 300,
            file: "provenance.json",
            beside: vec![],
            entry: |file, _| outcome(hotspot::reduce::products::Provenance::read(file)),
        },
    ];
    report("beams and reduction products", started, sweep(3, targets));
}
