//! The run executive against the simulator: full runs, faults and resume, durability
//! after kills, homing accuracy, the console, and a run through real pseudo-terminals.

use crate::common;

use std::collections::HashSet;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{hotspot, path_str, stderr, stdout};
use hotspot::executive::{Executive, HardwareSpec, StderrEvents};
use hotspot::hardware::sim::faults::FaultSpec;
use hotspot::hardware::sim::SimConfig;
use hotspot::setup::Setup;

/// A temporary directory with a 10 × 10 K1 snake (100 points) and a run directory path.
fn setup_run() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let args = ["snake", "--geometry", "K1", "--nx", "10", "--ny", "10", "--span", "0.3,0.2"];
    let plan = common::plan_file(dir.path(), "plan.csv", &args);
    let out = dir.path().join("run");
    (dir, plan, out)
}

fn run_sim(plan: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args =
        vec!["run", "--geometry", "K1", "--plan", path_str(plan), "--sim", "--speedup", "1000", "--out", path_str(out)];
    args.extend_from_slice(extra);
    hotspot(&args)
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path).unwrap().lines().skip(1).map(|l| l.split(',').map(str::to_string).collect()).collect()
}

fn column(rows: &[Vec<String>], index: usize) -> Vec<f64> {
    rows.iter().map(|r| r[index].parse().unwrap()).collect()
}

/// Largest distance between commanded and true positions (m).
fn worst_position_error(run: &Path) -> f64 {
    let dwells = csv_rows(&run.join("dwells.csv"));
    let truth = csv_rows(&run.join("sim_truth.csv"));
    assert_eq!(dwells.len(), truth.len());
    dwells
        .iter()
        .zip(&truth)
        .map(|(d, t)| {
            assert_eq!(d[0], t[0]);
            let dx = d[4].parse::<f64>().unwrap() - t[1].parse::<f64>().unwrap();
            let dy = d[5].parse::<f64>().unwrap() - t[2].parse::<f64>().unwrap();
            dx.hypot(dy)
        })
        .fold(0.0, f64::max)
}

/// Resumes a run without faults and checks it is complete and whole: 100 dwells, 21
/// edges each, one truth row each, no duplicates.
fn resume_to_completion(plan: &Path, out: &Path) {
    let resumed = run_sim(plan, out, &["--resume"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 100);
    assert_eq!(csv_rows(&out.join("chop_edges.csv")).len(), 2100);
    assert_eq!(csv_rows(&out.join("sim_truth.csv")).len(), 100);
    assert_no_duplicate_dwells(out);
    // The resumed session continues the virtual clock: one ordered log, no dwell or edge
    // earlier than one logged before it.
    let starts = column(&csv_rows(&out.join("dwells.csv")), 7);
    assert!(starts.windows(2).all(|w| w[1] > w[0]), "dwell starts go back in time");
    let edges = column(&csv_rows(&out.join("chop_edges.csv")), 1);
    assert!(edges.windows(2).all(|w| w[1] >= w[0]), "chop edges go back in time");
}

fn assert_no_duplicate_dwells(run: &Path) {
    let ids: Vec<String> = csv_rows(&run.join("dwells.csv")).into_iter().map(|r| r[0].clone()).collect();
    let unique: HashSet<&String> = ids.iter().collect();
    assert_eq!(unique.len(), ids.len(), "duplicated dwells");
}

#[test]
fn simulated_run_writes_the_run_directory_contract() {
    let (_dir, plan, out) = setup_run();
    let output = run_sim(&plan, &out, &[]);
    assert!(output.status.success(), "{}", stderr(&output));
    let dwells = std::fs::read_to_string(out.join("dwells.csv")).unwrap();
    assert!(dwells.starts_with(
        "point_id,role,row,col,x_m,y_m,sources,t_start,t_end,chop_hz,n_flashes,duty,enc_sw,enc_nw,enc_ne,enc_se\n"
    ));
    let rows = csv_rows(&out.join("dwells.csv"));
    assert_eq!(rows.len(), 100);
    let starts = column(&rows, 7);
    let ends = column(&rows, 8);
    assert!(starts.windows(2).all(|w| w[0] < w[1]), "t_start monotonic");
    for (s, e) in starts.iter().zip(&ends) {
        // First ON edge to last OFF edge: 9.5 periods of 0.2 s.
        assert!((e - s - 1.9).abs() < 1e-6, "dwell {s} .. {e}");
    }
    let edges = csv_rows(&out.join("chop_edges.csv"));
    assert_eq!(edges.len(), 100 * 21);
    for (k, chunk) in edges.chunks(21).enumerate() {
        assert!(chunk.iter().all(|e| e[0] == rows[k][0]));
        let states: Vec<&str> = chunk.iter().map(|e| e[2].as_str()).collect();
        assert_eq!(states[0], "0", "the sequence starts OFF");
        assert!(states[1..].chunks(2).all(|p| p == ["1", "0"]));
        let times: Vec<f64> = chunk.iter().map(|e| e[1].parse().unwrap()).collect();
        assert!(times.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(times[1], starts[k]);
        assert_eq!(times[20], ends[k]);
    }
    let toml = std::fs::read_to_string(out.join("run.toml")).unwrap();
    for key in ["plan_sha256", "start_time_unix", "software_version", "mode = \"simulator\"", "[chop]"] {
        assert!(toml.contains(key), "run.toml lacks {key}:\n{toml}");
    }
    let worst = worst_position_error(&out);
    assert!(worst < 0.5e-3, "true position within 0.5 mm of commanded (worst {worst} m)");
}

#[test]
fn without_the_spool_correction_positions_are_measurably_worse() {
    let (dir, plan, _) = setup_run();
    let (on, off) = (dir.path().join("on"), dir.path().join("off"));
    assert!(run_sim(&plan, &on, &[]).status.success());
    assert!(run_sim(&plan, &off, &["--no-spool-correction"]).status.success());
    let (with, without) = (worst_position_error(&on), worst_position_error(&off));
    // The span excess at K1's cable lengths is tens of micrometres; encoder rounding ~1 µm.
    assert!(without > 5.0 * with && without > 10e-6, "with {with} m, without {without} m");
}

#[test]
fn stalled_axis_stops_the_run_safely_and_resume_completes_it() {
    let (_dir, plan, out) = setup_run();
    common::assert_exit(&run_sim(&plan, &out, &["--sim-faults", "stall=sw@30"]), 1, "sw axis");
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 30);
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(events.contains("FAULT: ") && events.contains("overload"), "{events}");
    let fault_at = events.find("FAULT: ").unwrap();
    assert!(events[fault_at..].contains("all axes terminated (/_T)") && events[fault_at..].contains("emitters off"));
    resume_to_completion(&plan, &out);
    let ids: Vec<u32> = csv_rows(&out.join("dwells.csv")).iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(ids, (0..100).collect::<Vec<_>>());
    assert!(std::fs::read_to_string(out.join("events.log")).unwrap().contains("run resumed: 30 of 100"));
}

#[test]
fn dropped_and_garbled_replies_are_retried_and_counted() {
    let (_dir, plan, out) = setup_run();
    let output = run_sim(&plan, &out, &["--sim-faults", "drop=0.02,garbage=0.02,delay=0.05"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 100);
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    let summary = events.lines().find(|l| l.contains("run complete")).unwrap();
    let count = |what: &str| -> u64 {
        let before = summary.split(&format!(" {what}")).next().unwrap();
        before.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!(count("retries") > 50, "{summary}");
    assert!(count("garbage bytes") > 50, "{summary}");
    assert!(count("late replies") > 10, "{summary}");
    assert!(worst_position_error(&out) < 0.5e-3);
}

#[test]
fn a_dead_board_stops_the_run() {
    let (_dir, plan, out) = setup_run();
    let output = run_sim(&plan, &out, &["--sim-faults", "dead=ne@50"]);
    common::assert_exit(&output, 1, "board 1 (ne axis) did not answer");
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 50);
}

#[test]
fn resume_refuses_another_plan_and_a_used_directory_needs_resume() {
    let (dir, plan, out) = setup_run();
    assert_eq!(run_sim(&plan, &out, &["--sim-faults", "stall=se@3"]).status.code(), Some(1));
    common::assert_exit(&run_sim(&plan, &out, &[]), 2, "resume the run");
    let other = dir.path().join("other.csv");
    let mut text = std::fs::read_to_string(&plan).unwrap();
    text = text.replacen("0.15,", "0.151,", 1);
    std::fs::write(&other, text).unwrap();
    common::assert_exit(&run_sim(&other, &out, &["--resume"]), 2, "plan_sha256");
    // Another rig (chop frequency) or frame is refused too, naming what differs.
    let rig = dir.path().join("rig.toml");
    std::fs::write(&rig, "[timing]\nchop_hz = 2.0\n").unwrap();
    let output = run_sim(&plan, &out, &["--resume", "--rig", path_str(&rig)]);
    common::assert_exit(&output, 2, "rig.timing.chop_hz: 5.0 vs 2.0");
    let geometry = dir.path().join("geometry.csv");
    let k1 = std::fs::read_to_string(common::fixture("hotspot/geometry_K1.csv")).unwrap();
    std::fs::write(&geometry, k1.replace("0.05819,", "0.05829,")).unwrap();
    let mut args = vec!["run", "--geometry", path_str(&geometry), "--plan", path_str(&plan), "--sim"];
    args.extend(["--speedup", "1000", "--resume", "--out", path_str(&out)]);
    common::assert_exit(&hotspot(&args), 2, "geometry_eyelets");
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 3);
    // An explicit simulator start before what is logged would put dwells back in time.
    common::assert_exit(&run_sim(&plan, &out, &["--resume", "--sim-start", "1000000000"]), 2, "last logged time");
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 3);
}

#[test]
fn torn_tails_from_a_kill_are_repaired_on_resume() {
    let (_dir, plan, out) = setup_run();
    assert_eq!(run_sim(&plan, &out, &["--sim-faults", "stall=nw@12"]).status.code(), Some(1));
    // What a kill between writes leaves: edges and truth of an uncommitted dwell, and a
    // half-written dwell row.
    let append = |name: &str, text: &str| {
        let mut f = std::fs::OpenOptions::new().append(true).open(out.join(name)).unwrap();
        f.write_all(text.as_bytes()).unwrap();
    };
    append("chop_edges.csv", "12,1797061196.6961489,0\n12,1797061196.79");
    append("sim_truth.csv", "12,0.25,0.2\n");
    append("dwells.csv", "12,grid,7,2,0.21666");
    resume_to_completion(&plan, &out);
}

#[test]
fn killing_the_process_at_any_moment_leaves_only_complete_rows() {
    let (_dir, plan, out) = setup_run();
    for delay_ms in [900u64, 1700] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hotspot"))
            .args(["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--speedup", "300"])
            .args(["--resume", "--out", path_str(&out)])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap();
        child.wait().unwrap();
        for name in ["dwells.csv", "chop_edges.csv"] {
            if let Ok(text) = std::fs::read_to_string(out.join(name)) {
                let complete = text.ends_with('\n');
                let rows = csv_rows(&out.join(name));
                let fields = if name == "dwells.csv" { 16 } else { 3 };
                assert!(rows.iter().take(rows.len().saturating_sub(1)).all(|r| r.len() == fields));
                // A torn last line is possible only for files the repair runs on; dwell rows
                // are written in one write, so they are whole.
                if name == "dwells.csv" {
                    assert!(complete && rows.iter().all(|r| r.len() == fields), "torn dwell row");
                }
            }
        }
    }
    let resumed = run_sim(&plan, &out, &["--resume"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 100);
    assert_eq!(csv_rows(&out.join("chop_edges.csv")).len(), 2100);
    assert_no_duplicate_dwells(&out);
}

#[test]
fn homing_finds_every_hard_stop_within_5_ticks() {
    let setup = Setup::load("K1", None).unwrap();
    for seed in [1, 7, 42] {
        let config =
            SimConfig { geometry: setup.geometry.clone(), rig: setup.rig.clone(), faults: FaultSpec::default(), seed };
        let spec = HardwareSpec::Simulator { config: Box::new(config), speedup: None, start: None };
        let mut executive = Executive::connect(&spec, &setup.geometry, &setup.rig, true).unwrap();
        let report = executive.home(setup.geometry.default_center(), &mut StderrEvents).unwrap();
        let world = executive.simulator().unwrap();
        let stops = world.lock().unwrap().hard_stop_counts();
        for (corner, count) in hotspot::geometry::Corner::ALL.iter().zip(stops) {
            assert!(count.abs() <= 5.0, "seed {seed}: {corner} home is {count} ticks from the true stop");
        }
        assert!(report.residual_m < 1e-5);
        let parked = executive.true_position().unwrap();
        assert!((parked - setup.geometry.default_center()).norm() < 0.1e-3);
    }
}

#[test]
fn home_command_reports_the_simulated_stops() {
    let output = hotspot(&["home", "--geometry", "K1", "--sim"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(stdout(&output).contains("encoder counts at the true hard stops [0, 0, 0, 0]"), "{}", stdout(&output));
}

#[test]
fn hardware_choice_is_required() {
    let (_dir, plan, out) = setup_run();
    let output = hotspot(&["run", "--geometry", "K1", "--plan", path_str(&plan), "--out", path_str(&out)]);
    common::assert_exit(&output, 2, "--sim or both --stepper-port and --emitter-port");
}

#[test]
fn console_runs_a_script_from_stdin() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("small.csv");
    let made = hotspot(&["plan", "point", "--geometry", "K1", "--at", "0.3,0.2", "--out", path_str(&plan)]);
    assert!(made.status.success());
    let out = dir.path().join("console");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hotspot"))
        .args(["console", "--geometry", "K1", "--sim", "--speedup", "1000", "--out", path_str(&out)])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let script = format!("c\nb\nz\ns {}\nr\ng\nw\nq\n", plan.display());
    child.stdin.take().unwrap().write_all(script.as_bytes()).unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success());
    let text = String::from_utf8_lossy(&output.stdout);
    for expected in [
        "homed;",
        "blinked: 21 emitter edges",
        "unknown command \"z\"",
        "selected plan",
        "Completed: 1 dwells",
        "at the home position",
        "waiting",
        "bye",
    ] {
        assert!(text.contains(expected), "missing {expected:?} in:\n{text}");
    }
    assert_eq!(csv_rows(&out.join("run001/dwells.csv")).len(), 1);
}

#[test]
fn run_through_pseudo_terminals_via_serialport() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("p.csv");
    let made = hotspot(&[
        "plan",
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "2",
        "--ny",
        "2",
        "--span",
        "0.1,0.1",
        "--out",
        path_str(&plan),
    ]);
    assert!(made.status.success());
    let truth = dir.path().join("truth.csv");
    let mut server = Command::new(env!("CARGO_BIN_EXE_hotspot"))
        .args(["sim", "serve", "--geometry", "K1", "--speedup", "100", "--truth", path_str(&truth)])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(server.stdout.take().unwrap()).lines();
    let mut port = |label: &str| -> String {
        let line = lines.next().unwrap().unwrap();
        line.strip_prefix(label).unwrap_or_else(|| panic!("{line}")).trim().to_string()
    };
    let (stepper, emitter) = (port("stepper port:"), port("emitter port:"));
    assert!(stepper.starts_with("/dev/pts/"), "{stepper}");
    let out = dir.path().join("run");
    let started = Instant::now();
    let output = hotspot(&[
        "run",
        "--geometry",
        "K1",
        "--plan",
        path_str(&plan),
        "--stepper-port",
        &stepper,
        "--emitter-port",
        &emitter,
        "--speedup",
        "100",
        "--out",
        path_str(&out),
    ]);
    server.kill().unwrap();
    server.wait().unwrap();
    assert!(output.status.success(), "{}{}", stdout(&output), stderr(&output));
    assert!(started.elapsed() < Duration::from_secs(60));
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 4);
    assert_eq!(csv_rows(&out.join("chop_edges.csv")).len(), 84);
    let toml = std::fs::read_to_string(out.join("run.toml")).unwrap();
    assert!(toml.contains("mode = \"serial\"") && toml.contains(&stepper));
    // The server saw the four dwells on its emitter port and the raft where commanded.
    let truth_rows = csv_rows(&truth);
    let dwells = csv_rows(&out.join("dwells.csv"));
    assert_eq!(truth_rows.len(), 4);
    for (d, t) in dwells.iter().zip(&truth_rows) {
        let dx = d[4].parse::<f64>().unwrap() - t[1].parse::<f64>().unwrap();
        let dy = d[5].parse::<f64>().unwrap() - t[2].parse::<f64>().unwrap();
        assert!(dx.hypot(dy) < 0.5e-3);
    }
}

#[test]
fn ctrl_c_finishes_the_dwell_and_stops_cleanly() {
    let (_dir, plan, out) = setup_run();
    let child = Command::new(env!("CARGO_BIN_EXE_hotspot"))
        .args(["run", "--geometry", "K1", "--plan", path_str(&plan), "--sim", "--speedup", "200"])
        .args(["--out", path_str(&out)])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Interrupt once the run is under way (a loaded machine may take a while to home).
    let started = std::time::Instant::now();
    while std::fs::read_to_string(out.join("dwells.csv")).map_or(0, |t| t.lines().count()) < 3 {
        assert!(started.elapsed() < Duration::from_secs(120), "the run never started dwelling");
        std::thread::sleep(Duration::from_millis(20));
    }
    let sent = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(sent.success());
    let output = child.wait_with_output().unwrap();
    assert_eq!(output.status.code(), Some(130), "{}", String::from_utf8_lossy(&output.stdout));
    assert!(String::from_utf8_lossy(&output.stdout).contains("stopped on request"));
    let rows = csv_rows(&out.join("dwells.csv"));
    assert!(!rows.is_empty() && rows.len() < 100, "{} dwells", rows.len());
    assert_eq!(csv_rows(&out.join("chop_edges.csv")).len(), rows.len() * 21, "the last dwell was finished");
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(events.contains("stopped on request") && events.contains("all axes terminated"));
    let resumed = run_sim(&plan, &out, &["--resume"]);
    assert!(resumed.status.success());
    assert_eq!(csv_rows(&out.join("dwells.csv")).len(), 100);
    assert_no_duplicate_dwells(&out);
}

/// The simulator's virtual clock seen through a UTC that steps back by `step` seconds once
/// `step_at` has passed, as NTP does to a wall clock; the monotonic time does not step.
struct SteppingClock {
    inner: std::sync::Arc<dyn hotspot::clock::Clock>,
    step_at: f64,
    step: f64,
}

impl hotspot::clock::Clock for SteppingClock {
    fn now(&self) -> f64 {
        let t = self.inner.now();
        if t >= self.step_at {
            t - self.step
        } else {
            t
        }
    }
    fn sleep(&self, seconds: f64) {
        self.inner.sleep(seconds);
    }
    fn real_duration(&self, seconds: f64) -> Duration {
        self.inner.real_duration(seconds)
    }
    fn monotonic(&self) -> f64 {
        self.inner.monotonic()
    }
}

#[test]
fn a_utc_step_during_a_chop_neither_stretches_nor_squeezes_the_flashes() {
    let setup = Setup::load("K1", None).unwrap();
    let config =
        SimConfig { geometry: setup.geometry.clone(), rig: setup.rig.clone(), faults: FaultSpec::default(), seed: 3 };
    let spec = HardwareSpec::Simulator { config: Box::new(config), speedup: None, start: None };
    let mut executive = Executive::connect(&spec, &setup.geometry, &setup.rig, true).unwrap();
    let virtual_clock = executive.clock.clone();
    let timing = setup.rig.timing.clone();
    let period = 1.0 / timing.chop_hz;
    for step in [1.0, -1.0] {
        let start = virtual_clock.now();
        executive.clock =
            std::sync::Arc::new(SteppingClock { inner: virtual_clock.clone(), step_at: start + 2.5 * period, step });
        let edges = executive.chop(1).unwrap();
        let elapsed = virtual_clock.now() - start;
        assert!(
            (elapsed - f64::from(timing.n_flashes) * period).abs() < 0.01,
            "a {step:+} s UTC step made the chop last {elapsed} s"
        );
        // The edges are stamped in UTC, so the step is visible in the log where it happened.
        let jumps: Vec<f64> =
            edges.windows(2).map(|w| w[1].0 - w[0].0).filter(|d| (d - period / 2.0).abs() > 0.05).collect();
        assert_eq!(jumps.len(), 1, "{edges:?}");
        assert!((jumps[0] - (period / 2.0 - step)).abs() < 0.01, "{jumps:?}");
    }
}

/// One duration model: `plan check`'s estimate and a simulated run of the same plan (the
/// executive's real move loop on the simulator's bus and plant, virtual clock) agree, from
/// the end of homing to the last dwell, within 3 %.
#[test]
fn the_plan_estimate_and_a_simulated_run_take_the_same_time() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "snake",
        "--geometry",
        "K1",
        "--nx",
        "8",
        "--ny",
        "6",
        "--span",
        "0.2,0.14",
        "--tie",
        "0.29,0.23",
        "--tie-every",
        "row",
    ];
    let run = common::simulated_run(dir.path(), &args);
    let setup = Setup::load("K1", None).unwrap();
    let plan = hotspot::plan::io::read_plan(&dir.path().join("plan.csv")).unwrap();
    let estimate = hotspot::plan::timing::estimate_duration(&plan, &setup.kinematics(), &setup.rig).total_s();
    // Seconds of the day of an events.log stamp (the run starts and ends on one day).
    let seconds = |line: &str| {
        let clock = &line[11..23];
        let parts: Vec<f64> = clock.split(':').map(|p| p.parse().unwrap()).collect();
        parts[0] * 3600.0 + parts[1] * 60.0 + parts[2]
    };
    let events = std::fs::read_to_string(run.join("events.log")).unwrap();
    let (started, homed) =
        (seconds(events.lines().next().unwrap()), seconds(events.lines().find(|l| l.contains(" homed: ")).unwrap()));
    let start_unix = hotspot::rundir::RunMeta::read(&run).unwrap().start_time_unix;
    let last = hotspot::rundir::read_run_log(&run).unwrap().dwells.last().unwrap().t_end;
    let simulated = last - start_unix - (homed - started);
    assert!(
        (simulated / estimate - 1.0).abs() < 0.03,
        "simulated {simulated:.1} s against the estimate {estimate:.1} s"
    );
}
