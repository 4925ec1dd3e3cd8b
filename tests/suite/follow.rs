//! `reduce --follow` on a run replayed as it was made: a finished simulated run and its MCE
//! flat files are copied into a fresh run directory and timestream folder a dwell at a
//! time (each dwell's chop edges, its frames — the last frame often cut mid-way until the
//! next step — then its `dwells.csv` row), while the live reduction follows them. It must
//! report every dwell once, in the run's order, end by itself, and leave the products of a
//! batch `reduce` of the same files.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::common;
use crate::common::path_str;
use hotspot::instrument::stream::StreamSet;

const BEAMS: &str = "feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n0,*,0.27,0.24,0.10,0.08,0.4\n5,*,0.32,0.22,0.11,0.10,1.1\n";

/// A finished measurement: the run directory, the MCE flat files and the channel map.
struct Measurement {
    run: PathBuf,
    flat_files: Vec<PathBuf>,
    channels: PathBuf,
    beams: PathBuf,
}

fn measurement(dir: &Path) -> Measurement {
    let run = common::simulated_run(
        dir,
        &["snake", "--geometry", "K1", "--nx", "5", "--ny", "4", "--span", "0.16,0.1", "--center", "0.29,0.23"],
    );
    let beams = dir.join("beams.csv");
    std::fs::write(&beams, BEAMS).unwrap();
    let synth = dir.join("synth");
    common::synthesize(&run, &beams, &synth, &["--feeds", "0,5", "--specs", "0-2", "--snr", "10", "--format", "mce"]);
    let flat_files = vec![synth.join("mce0.dat"), synth.join("mce1.dat")];
    Measurement { run, flat_files, channels: synth.join("channels.csv"), beams }
}

/// Replays a measurement into `live/`: the run directory and the flat files grow dwell by
/// dwell. `dwells` limits how many are written (the rest never arrive: a stalled run).
struct Replay {
    header: String,
    dwell_rows: Vec<(u32, String)>,
    edges_header: String,
    edge_rows: Vec<(u32, String)>,
    /// Each dwell's last time (t_end).
    dwell_ends: Vec<f64>,
    frame_times: Vec<f64>,
    sources: Vec<(PathBuf, Vec<u8>, usize)>,
}

impl Replay {
    fn new(m: &Measurement) -> Replay {
        let text = std::fs::read_to_string(m.run.join("dwells.csv")).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap().to_string();
        let columns: Vec<&str> = header.split(',').collect();
        let (id, t_end) = (
            columns.iter().position(|c| *c == "point_id").unwrap(),
            columns.iter().position(|c| *c == "t_end").unwrap(),
        );
        let rows: Vec<Vec<String>> = lines.map(|l| l.split(',').map(str::to_string).collect()).collect();
        let dwell_rows = rows.iter().map(|r| (r[id].parse().unwrap(), r.join(","))).collect();
        let dwell_ends = rows.iter().map(|r| r[t_end].parse().unwrap()).collect();
        let edges = std::fs::read_to_string(m.run.join("chop_edges.csv")).unwrap();
        let mut edge_lines = edges.lines();
        let edges_header = edge_lines.next().unwrap().to_string();
        let edge_id = edges_header.split(',').position(|c| c == "point_id").unwrap();
        let edge_rows =
            edge_lines.map(|l| (l.split(',').nth(edge_id).unwrap().parse().unwrap(), l.to_string())).collect();
        let set = StreamSet::open(&m.flat_files, None).unwrap();
        let sources = m
            .flat_files
            .iter()
            .map(|p| {
                let bytes = std::fs::read(p).unwrap();
                let frame = bytes.len() / set.frames();
                assert_eq!(bytes.len() % set.frames(), 0, "whole frames, none dropped");
                (p.clone(), bytes, frame)
            })
            .collect();
        Replay { header, dwell_rows, edges_header, edge_rows, dwell_ends, frame_times: set.times.clone(), sources }
    }

    fn dwells(&self) -> usize {
        self.dwell_rows.len()
    }

    /// Starts the live folders: run.toml, empty logs with their headers, the runfiles and
    /// empty flat files.
    fn start(&self, m: &Measurement, live: &Path) -> (PathBuf, Vec<PathBuf>) {
        let run = live.join("run");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::copy(m.run.join("run.toml"), run.join("run.toml")).unwrap();
        std::fs::write(run.join("dwells.csv"), format!("{}\n", self.header)).unwrap();
        std::fs::write(run.join("chop_edges.csv"), format!("{}\n", self.edges_header)).unwrap();
        let ts = live.join("ts");
        std::fs::create_dir_all(&ts).unwrap();
        let mut flats = Vec::new();
        for (source, _, _) in &self.sources {
            let name = source.file_name().unwrap();
            let runfile = format!("{}.run", source.display());
            std::fs::copy(&runfile, ts.join(format!("{}.run", name.to_string_lossy()))).unwrap();
            std::fs::write(ts.join(name), b"").unwrap();
            flats.push(ts.join(name));
        }
        (run, flats)
    }

    /// Writes dwell `k` (0-based): its edges, the frames up to just past its end — the last
    /// written partly when `cut` — and then its row. The last dwell brings every frame.
    fn write_dwell(&self, k: usize, run: &Path, flats: &[PathBuf], written: &mut [usize], cut: bool) {
        let (id, row) = &self.dwell_rows[k];
        let mut edges = std::fs::OpenOptions::new().append(true).open(run.join("chop_edges.csv")).unwrap();
        for (_, line) in self.edge_rows.iter().filter(|(e, _)| e == id) {
            writeln!(edges, "{line}").unwrap();
        }
        let last = k + 1 == self.dwells();
        let frames = if last {
            self.frame_times.len()
        } else {
            self.frame_times.partition_point(|&t| t < self.dwell_ends[k] + 0.3)
        };
        for ((_, bytes, frame), (flat, done)) in self.sources.iter().zip(flats.iter().zip(written.iter_mut())) {
            let mut end = frames * frame;
            if cut && !last {
                end += frame / 2; // a frame caught mid-write
            }
            let mut file = std::fs::OpenOptions::new().append(true).open(flat).unwrap();
            file.write_all(&bytes[*done..end.max(*done)]).unwrap();
            *done = end.max(*done);
        }
        let mut dwells = std::fs::OpenOptions::new().append(true).open(run.join("dwells.csv")).unwrap();
        writeln!(dwells, "{row}").unwrap();
    }
}

/// Waits for the live reduction, killing it (and failing) after two minutes: a follow that
/// never ends must not hang the suite.
fn finished(mut child: Child) -> std::process::Output {
    let started = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > Duration::from_secs(120) {
            child.kill().unwrap();
            let output = finished(child);
            panic!("reduce --follow did not end within 120 s: {}", String::from_utf8_lossy(&output.stdout));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

fn follow(m: &Measurement, run: &Path, flats: &[PathBuf], out: &Path, extra: &[&str]) -> Child {
    let mut args = vec!["reduce", "--follow", "--timestreams"];
    args.extend(flats.iter().map(|p| path_str(p)));
    args.extend([
        "--channels",
        path_str(&m.channels),
        "--run",
        path_str(run),
        "--predicted",
        path_str(&m.beams),
        "--out",
        path_str(out),
    ]);
    args.extend_from_slice(extra);
    Command::new(env!("CARGO_BIN_EXE_hotspot"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `live: dwell N/M` numbers in the order printed.
fn dwell_numbers(stdout: &str) -> Vec<(usize, usize)> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("live: dwell "))
        .map(|rest| {
            let fraction = rest.split_whitespace().next().unwrap();
            let (n, m) = fraction.split_once('/').unwrap();
            (n.parse().unwrap(), m.parse().unwrap())
        })
        .collect()
}

/// A measurement made, its replay started in `DIR/live/` with its first `already(dwells)`
/// dwells written.
struct Started {
    m: Measurement,
    replay: Replay,
    live: PathBuf,
    run: PathBuf,
    flats: Vec<PathBuf>,
    /// Bytes written of each flat file.
    written: Vec<usize>,
    out: PathBuf,
}

fn started(dir: &Path, already: impl Fn(usize) -> usize) -> Started {
    let m = measurement(dir);
    let replay = Replay::new(&m);
    let live = dir.join("live");
    let (run, flats) = replay.start(&m, &live);
    let mut written = vec![0; flats.len()];
    for k in 0..already(replay.dwells()) {
        replay.write_dwell(k, &run, &flats, &mut written, false);
    }
    let out = live.join("reduced");
    Started { m, replay, live, run, flats, written, out }
}

#[test]
fn a_run_followed_as_it_grows_reports_every_dwell_and_ends_with_the_batch_products() {
    let dir = tempfile::tempdir().unwrap();
    // Started late: the first third of the run is already there.
    let Started { m, replay, live, run, flats, mut written, out } = started(dir.path(), |dwells| dwells / 3);
    let late = replay.dwells() / 3;
    let live_rrd = live.join("live.rrd");
    let child = follow(&m, &run, &flats, &out, &["--live-rrd", path_str(&live_rrd)]);
    for k in late..replay.dwells() {
        std::thread::sleep(Duration::from_millis(40));
        replay.write_dwell(k, &run, &flats, &mut written, k % 3 == 0);
    }
    let output = finished(child);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}\n{}", common::stderr(&output));

    eprintln!("{stdout}");
    let numbers = dwell_numbers(&stdout);
    let m_total = replay.dwells();
    assert_eq!(numbers, (1..=m_total).map(|n| (n, m_total)).collect::<Vec<_>>(), "{stdout}");
    assert!(stdout.contains("live: clock offset"), "the offset is estimated live: {stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("live: dwell") && l.contains("headline:")), "{stdout}");
    assert!(stdout.contains("every point of the plan has a dwell"), "{stdout}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("follow.json")).unwrap()).unwrap();
    assert_eq!(record["complete"], true);
    assert_eq!(record["ended_by"], "plan_complete");
    assert_eq!(record["dwells_followed"], m_total);

    // The batch reduction of the same files, now complete: the same products.
    let batch = dir.path().join("batch");
    let mut args = vec!["reduce", "--timestreams"];
    args.extend(flats.iter().map(|p| path_str(p)));
    let rest = ["--channels", path_str(&m.channels), "--run", path_str(&run), "--predicted", path_str(&m.beams)];
    args.extend(rest);
    args.extend(["--out", path_str(&batch)]);
    let batch_run = common::hotspot(&args);
    assert!(batch_run.status.success(), "{}", common::stderr(&batch_run));
    for file in ["fits.csv", "qa.csv", "phases.csv", "channel_weights.csv"] {
        let (a, b) = (std::fs::read(out.join(file)).unwrap(), std::fs::read(batch.join(file)).unwrap());
        assert!(a == b, "{file} differs between the live and the batch reduction");
    }
    use hotspot::reduce::products::Maps;
    assert_eq!(Maps::read(&out.join("maps.parquet")).unwrap(), Maps::read(&batch.join("maps.parquet")).unwrap());

    // The live recording: every map logged at many dwells (it grows), the raft at each,
    // fitted ellipses at the headline dwells, and the progress document.
    let updates = entity_dwells(&live_rrd);
    for feed in [0, 5] {
        for pol in [0, 1] {
            let map = updates.get(&format!("maps/feed{feed:02}/pol{pol}")).map_or(0, |d| d.len());
            assert!(map >= m_total / 2, "map feed {feed} pol {pol} updated at {map} dwells of {m_total}");
        }
    }
    assert_eq!(updates["mapper/raft/commanded"].len(), m_total);
    assert_eq!(updates["progress"].len(), m_total);
    assert!(updates["fits/feed00/pol0/measured"].len() >= 2, "ellipses as the fits converge");
}

/// Entity → the `dwell` times it was logged at, from a recording.
fn entity_dwells(rrd: &Path) -> std::collections::BTreeMap<String, std::collections::BTreeSet<i64>> {
    let reader = std::io::BufReader::new(std::fs::File::open(rrd).unwrap());
    let mut found: std::collections::BTreeMap<String, std::collections::BTreeSet<i64>> = Default::default();
    for message in re_log_encoding::DecoderApp::decode_lazy(reader) {
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = message.expect("a valid recording") {
            let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).expect("chunk");
            let entity = chunk.entity_path().to_string().trim_start_matches('/').to_string();
            let entry = found.entry(entity).or_default();
            if let Some(column) = chunk.timelines().get(&"dwell".into()) {
                entry.extend(column.times_raw().iter().copied());
            }
        }
    }
    found
}

#[test]
fn a_stalled_run_is_said_and_given_up_on_with_partial_products() {
    let dir = tempfile::tempdir().unwrap();
    let Started { m, replay, run, flats, out, .. } = started(dir.path(), |dwells| dwells / 2);
    let arrived = replay.dwells() / 2;
    let child = follow(&m, &run, &flats, &out, &["--give-up-after", "2", "--clock-offset", "0"]);
    let output = finished(child);
    let stdout = String::from_utf8_lossy(&output.stdout);
    eprintln!("{stdout}");
    assert_eq!(output.status.code(), Some(1), "partial products fail the command: {stdout}");
    assert!(common::stderr(&output).contains("partial:"), "{}", common::stderr(&output));
    assert!(stdout.contains("no new data for"), "{stdout}");
    // No dwell that arrived is lost: every one whose frames came is reported.
    let numbers: Vec<usize> = dwell_numbers(&stdout).into_iter().map(|(n, _)| n).collect();
    assert_eq!(numbers, (1..=arrived).collect::<Vec<_>>(), "{stdout}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("follow.json")).unwrap()).unwrap();
    assert_eq!((record["complete"].as_bool(), record["ended_by"].as_str()), (Some(false), Some("gave_up")));
    assert!(out.join("fits.csv").exists(), "what there is is written");
}

#[test]
fn parquet_cannot_be_followed() {
    let dir = tempfile::tempdir().unwrap();
    let parquet = dir.path().join("timestreams.parquet");
    std::fs::write(&parquet, b"PAR1").unwrap();
    let channels = dir.path().join("channels.csv");
    std::fs::write(&channels, "channel,feed,pol,spec,mce,mux_row,mux_col,good\nm0r00c00,0,0,0,0,0,0,1\n").unwrap();
    let output = common::hotspot(&[
        "reduce",
        "--follow",
        "--timestreams",
        path_str(&parquet),
        "--channels",
        path_str(&channels),
        "--run",
        path_str(dir.path()),
        "--out",
        path_str(&dir.path().join("out")),
    ]);
    common::assert_exit(&output, 2, "timestreams.parquet");
    assert!(common::stderr(&output).contains("not a live format"), "{}", common::stderr(&output));
    assert!(!dir.path().join("out").exists(), "nothing written");
}
