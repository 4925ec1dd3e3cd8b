//! Detector files, mutated: channel maps, channel layouts and sync tables, MCE runfiles and
//! flat files, Parquet timestreams, TIME netCDF archives and the reference executive's HDF5
//! telemetry.

use super::*;

/// 64 frames in the synthetic runfile's layout (4 cards of 33 × 8, data mode 1): small
/// enough that each case decodes it in milliseconds.
fn small_flat_file() -> Vec<u8> {
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut bytes = Vec::new();
    let mut writer = FlatWriter::new(&mut bytes, layout.clone(), 33, 92, 165);
    for frame in 0..64u32 {
        let values: Vec<f64> =
            (0..layout.channel_count()).map(|c| (f64::from(frame) * 0.3 + c as f64).sin() * 1e3).collect();
        writer.write_frame(frame, 1000 + frame as i32, &writer.encode(&values)).unwrap();
    }
    drop(writer);
    bytes
}

/// The second telemetry log of the fixture sequence (the first is the one mutated).
const SECOND_LOG: &str = "hotspot_2026-05-28_20-27-33.hdf5";

#[test]
fn detector_files_never_panic() {
    use hotspot::instrument::inspect::describe;
    let started = Instant::now();
    let m = made();
    let runfile = read(m.synth.join("mce0.dat.run"));
    let flat_file = small_flat_file();
    let targets = vec![
        Target {
            name: "channel map",
            original: read(m.synth.join("channels.csv")),
            shape: Shape::Text,
            cases: 300,
            file: "channels.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::channels::ChannelMap::read(file)),
        },
        Target {
            name: "channel layout",
            original: read(common::fixture("time_channel_map_pol0.csv")),
            shape: Shape::Text,
            cases: 60,
            file: "layout.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::channels::ChannelMap::time_from_layout(file)),
        },
        Target {
            name: "sync table",
            original: b"sync,t\n100,1780000000.0\n200,1780000001.0\n300,1780000002.0\n".to_vec(),
            shape: Shape::Text,
            cases: 200,
            file: "sync.csv",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::FrameTiming::read_sync_table(file)),
        },
        Target {
            name: "MCE runfile (real)",
            original: read(common::fixture("mce/time_iteration_1.run")),
            shape: Shape::Text,
            cases: 300,
            file: "real.run",
            beside: vec![],
            entry: |file, _| outcome(hotspot::instrument::runfile::Runfile::read(file)),
        },
        Target {
            name: "MCE runfile + flat file",
            original: runfile.clone(),
            shape: Shape::Text,
            cases: 200,
            file: "mce0.dat.run",
            beside: vec![("mce0.dat", flat_file.clone())],
            entry: |_, dir| outcome(describe(&dir.join("mce0.dat"), None, None, 0)),
        },
        Target {
            name: "MCE flat file",
            original: flat_file,
            shape: Shape::Binary,
            cases: 200,
            file: "mce0.dat",
            beside: vec![("mce0.dat.run", runfile)],
            entry: |file, _| outcome(describe(file, None, None, 0)),
        },
        Target {
            name: "Parquet timestreams",
            original: read(m.synth.join("timestreams.parquet")),
            shape: Shape::Binary,
            cases: 200,
            file: "timestreams.parquet",
            beside: vec![],
            entry: |file, _| {
                let set = hotspot::instrument::stream::StreamSet::open(&[file.to_path_buf()], None)
                    .map_err(|e| e.to_string())?;
                let _ = set.read_all();
                outcome(describe(file, None, None, 0))
            },
        },
        Target {
            name: "TIME netCDF archive",
            original: read(common::fixture("netcdf/measurement/archive/raw_mce_2026-05-28T20:27:40.nc")),
            shape: Shape::Binary,
            cases: 40,
            file: "raw_mce_2026-05-28T20:27:40.nc",
            beside: vec![],
            entry: |file, _| outcome(describe(file, None, None, 0)),
        },
        Target {
            name: "reference telemetry (HDF5)",
            original: read(common::fixture("hotspot_log/measurement/hotspot_2026-05-28_20-26-37.hdf5")),
            shape: Shape::Binary,
            cases: 80,
            file: "hotspot_2026-05-28_20-26-37.hdf5",
            beside: vec![
                ("profile.csv", read(common::fixture("hotspot_log/measurement/profile.csv"))),
                (SECOND_LOG, read(common::fixture(&format!("hotspot_log/measurement/{SECOND_LOG}")))),
            ],
            entry: |file, dir| {
                let setup = k1();
                let out = dir.join("imported");
                outcome(hotspot::telemetry::import_hotspot_log(
                    &[file.to_path_buf(), dir.join(SECOND_LOG)],
                    &dir.join("profile.csv"),
                    &setup.geometry,
                    &setup.rig,
                    &out,
                ))
            },
        },
    ];
    report("detector files", started, sweep(2, targets));
}
