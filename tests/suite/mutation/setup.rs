//! Set-up files, mutated: geometry, rig, plans and reference profiles (read, then checked
//! against K1), batch job TOML and the driver's commands.

use super::*;

/// A plan (or reference profile) read, then checked against K1's workspace and statics.
fn read_and_check_plan(file: &Path, _: &Path) -> Outcome {
    let plan = hotspot::plan::io::read_plan(file).map_err(|e| e.to_string())?;
    let setup = k1();
    let _ = hotspot::plan::check::check_plan(&plan, &setup.kinematics(), &setup.rig);
    Ok(())
}

#[test]
fn set_up_files_and_plans_never_panic() {
    use hotspot::plan::check::check_plan;
    let started = Instant::now();
    let m = made();
    let fixture = |p: &str| read(common::fixture(p));
    let targets = vec![
        Target {
            name: "geometry",
            original: fixture("hotspot/geometry_K1.csv"),
            shape: Shape::Text,
            cases: 300,
            file: "geometry.csv",
            beside: vec![],
            entry: |file, _| {
                let geometry = hotspot::geometry::Geometry::from_csv(file).map_err(|e| e.to_string())?;
                // What a geometry is used for first: a plan around the frame centre, checked
                // against the frame's kinematics and statics.
                let setup = hotspot::setup::Setup { geometry, rig: hotspot::rig::Rig::default() };
                let circle = hotspot::plan::request::PatternRequest::Circle { center: None, radius: 0.05, n: 8 };
                if let Ok(plan) = hotspot::plan::request::build_plan(&setup, &circle, None) {
                    let _ = check_plan(&plan, &setup.kinematics(), &setup.rig);
                }
                Ok(())
            },
        },
        Target {
            name: "rig",
            original: read(common::repo_file("data/rig/reference.toml")),
            shape: Shape::Text,
            cases: 300,
            file: "rig.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::rig::Rig::from_toml_file(file)),
        },
        Target {
            name: "plan",
            original: read(m.run.parent().unwrap().join("plan.csv")),
            shape: Shape::Text,
            cases: 300,
            file: "plan.csv",
            beside: vec![],
            entry: read_and_check_plan,
        },
        Target {
            name: "reference profile",
            original: fixture("hotspot/profile_circle_frame.csv"),
            shape: Shape::Text,
            cases: 200,
            file: "profile.csv",
            beside: vec![],
            entry: read_and_check_plan,
        },
        Target {
            name: "batch TOML",
            original: b"[[job]]\nname = \"K1\"\ntimestreams = [\"a.parquet\"]\nchannels = \"c.csv\"\nrun = \"run\"\n\
                        out = \"out\"\nspecs = [0, 1]\npols = [0]\n\n[[job]]\nname = \"K2\"\ntimestreams = [\"b.parquet\"]\n\
                        channels = \"c.csv\"\nrun = \"run2\"\nout = \"out2\"\n"
                .to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "jobs.toml",
            beside: vec![],
            entry: |file, _| outcome(hotspot::pipeline::batch::read_jobs(file)),
        },
        Target {
            name: "driver commands",
            original: b"/1m50h10V50000L5000R\n/2A1000R\n/_T\n/1?0\n/3P2000R\n/4aE1000R\n/1z-250R\n".to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "commands.txt",
            beside: vec![],
            entry: |file, _| {
                use hotspot::hardware::protocol::{parse_commands, split_frame};
                let text = String::from_utf8_lossy(&std::fs::read(file).unwrap()).into_owned();
                let mut all = true;
                for line in text.lines() {
                    let _ = hotspot::hardware::emitter::parse_command(line);
                    all &= split_frame(line).is_some_and(|(_, command)| parse_commands(command).is_ok());
                }
                if all { Ok(()) } else { Err(format!("{}: a command line refused", file.display())) }
            },
        },
    ];
    report("set-up files and plans", started, sweep(0, targets));
}
