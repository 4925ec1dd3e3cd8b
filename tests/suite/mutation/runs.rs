//! Run directories (`dwells.csv`, `chop_edges.csv`, `run.toml`), measured positions and error
//! fields, mutated.

use super::*;

#[test]
fn run_directories_and_positions_never_panic() {
    let started = Instant::now();
    let m = made();
    let run_file = |name: &str| read(m.run.join(name));
    let beside = |skip: &str| -> Vec<(&'static str, Vec<u8>)> {
        ["run.toml", "dwells.csv", "chop_edges.csv", "sim_truth.csv"]
            .into_iter()
            .filter(|n| *n != skip)
            .map(|n| (n, run_file(n)))
            .collect()
    };
    let run_entry: fn(&Path, &Path) -> Outcome = |_, dir| {
        let log = hotspot::rundir::read_run_log(dir);
        let _ = hotspot::rundir::RunMeta::read(dir);
        let _ = hotspot::rundir::read_truth(dir);
        outcome(log)
    };
    let truth = run_file("sim_truth.csv");
    let measured: String = String::from_utf8_lossy(&truth).replace("x_true_m,y_true_m", "x_m,y_m");
    let targets = vec![
        Target {
            name: "dwells.csv",
            original: run_file("dwells.csv"),
            shape: Shape::Text,
            cases: 400,
            file: "dwells.csv",
            beside: beside("dwells.csv"),
            entry: run_entry,
        },
        Target {
            name: "chop_edges.csv",
            original: run_file("chop_edges.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "chop_edges.csv",
            beside: beside("chop_edges.csv"),
            entry: run_entry,
        },
        Target {
            name: "run.toml",
            original: run_file("run.toml"),
            shape: Shape::Text,
            cases: 300,
            file: "run.toml",
            beside: beside("run.toml"),
            entry: |_, dir| outcome(hotspot::rundir::RunMeta::read(dir)),
        },
        Target {
            name: "measured positions",
            original: measured.into_bytes(),
            shape: Shape::Text,
            cases: 300,
            file: "measured.csv",
            beside: vec![("plan.csv", read(m.run.parent().unwrap().join("plan.csv")))],
            entry: |file, dir| {
                let measured = hotspot::accuracy::read_measured(file, [0.0; 3]).map_err(|e| e.to_string())?;
                let plan = hotspot::plan::io::read_plan(&dir.join("plan.csv")).unwrap();
                let _ = hotspot::accuracy::analyse(&plan, &measured, file);
                let samples = hotspot::accuracy::field::ErrorSamples::of_run(&plan, &measured);
                let _ = hotspot::accuracy::field::ErrorField::fit(&samples, 1e-3);
                Ok(())
            },
        },
        Target {
            name: "error field",
            original: b"x_m,y_m,dx_m,dy_m\n0.2,0.2,0.001,0\n0.3,0.2,0,0.001\n0.3,0.3,-0.001,0\n0.2,0.3,0,-0.001\n"
                .to_vec(),
            shape: Shape::Text,
            cases: 300,
            file: "error_field.csv",
            beside: vec![],
            entry: |file, _| {
                let samples = hotspot::accuracy::field::ErrorSamples::read(file).map_err(|e| e.to_string())?;
                if let Ok(field) = hotspot::accuracy::field::ErrorField::fit(&samples, 1e-3) {
                    let _ = field.error_at(hotspot::geometry::Point::new(0.25, 0.25));
                }
                Ok(())
            },
        },
    ];
    report("run directories and positions", started, sweep(1, targets));
}
