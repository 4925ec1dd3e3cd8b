//! More reproductions from the mutation sweep, refused with exit 2 naming the file and with
//! nothing written; inputs of the wrong kind named for what they are.

use super::*;

#[test]
fn convert_refuses_to_write_what_reduce_would_refuse() {
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("stuck.dat");
    // The real runfile's layout (4 cards, 33 rows, data mode 1) beside the file.
    std::fs::copy(common::fixture("mce/time_iteration_1.run"), dir.path().join("stuck.dat.run")).unwrap();
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut writer = FlatWriter::new(std::fs::File::create(&data).unwrap(), layout.clone(), 33, 92, 45);
    // Frame counters that do not move: every frame at the same time.
    for _ in 0..5 {
        writer.write_frame(7, 0, &writer.encode(&vec![1.0; layout.channel_count()])).unwrap();
    }
    drop(writer);
    let out = dir.path().join("out.parquet");
    let output = hotspot(&["convert", path_str(&data), "--t0", "1780000000", "--to", path_str(&out)]);
    common::assert_exit(&output, 2, "sample times must increase");
    assert!(stderr(&output).contains("stuck.dat"), "{}", stderr(&output));
    assert!(!out.exists(), "nothing written");
}

#[test]
fn more_sweep_reproductions_exit_2_naming_the_file() {
    use hotspot::beam::optics::field::{Placement, SampledField};
    use hotspot::beam::optics::zbf::BeamFile;
    use hotspot::beam::optics::Complex64;
    use hotspot::instrument::mce::{FlatWriter, Layout};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let file = |name: &str, text: &str| {
        let path = d.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };

    // A small flat file in the real runfile's layout, its runfile beside it.
    let data = d.join("small.dat");
    let runfile = std::fs::read_to_string(common::fixture("mce/time_iteration_1.run")).unwrap();
    std::fs::write(d.join("small.dat.run"), &runfile).unwrap();
    let layout = Layout { cards: vec![1, 2, 3, 4], rows: 33, cols: 8, data_modes: vec![1; 4] };
    let mut writer = FlatWriter::new(std::fs::File::create(&data).unwrap(), layout.clone(), 33, 92, 45);
    for frame in 0..20 {
        writer.write_frame(frame, 100 + frame as i32, &writer.encode(&vec![1.0; layout.channel_count()])).unwrap();
    }
    drop(writer);
    for t0 in ["inf", "nan", "1e20", "-5"] {
        let output = hotspot(&["inspect", path_str(&data), &format!("--t0={t0}")]);
        common::assert_exit(&output, 2, "not a UNIX time");
    }
    // Sync tables with a repeated number, or times that are no UNIX times.
    let sync = file("sync.csv", "sync,t\n100,1780000000\n100,1780000001\n");
    common::assert_exit(&hotspot(&["inspect", path_str(&data), "--sync", path_str(&sync)]), 2, "appears twice");
    let sync = file("sync2.csv", "sync,t\n100,1780000000\n200,1e308\n");
    common::assert_exit(&hotspot(&["inspect", path_str(&data), "--sync", path_str(&sync)]), 2, "sync2.csv, line 3");
    // A runfile whose CTIME is no time.
    let ctime = runfile.lines().find(|l| l.contains("<CTIME>")).unwrap().to_string();
    std::fs::write(d.join("small.dat.run"), runfile.replace(&ctime, "  <CTIME> 1e20")).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&data)]), 2, "small.dat.run: start time");
    // Registers whose product overflows.
    let huge = runfile.replace("<RB cc row_len> 00000092", "<RB cc row_len> 9223372036854775807");
    assert_ne!(huge, runfile, "the fixture has the row_len line");
    std::fs::write(d.join("small.dat.run"), huge).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&data)]), 2, "must lie in 1 .. 1000000");

    // Parquet timestreams whose last time is infinite.
    let streams = hotspot::instrument::Timestreams {
        times: vec![1.78e9, 1.78e9 + 0.01, f64::INFINITY],
        channels: vec!["m0r00c00".into()],
        data: ndarray::Array2::zeros((3, 1)),
    };
    let parquet = d.join("inf.parquet");
    hotspot::instrument::parquet::write_parquet(&parquet, &streams).unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&parquet)]), 2, "sample 2 at inf is not a UNIX time");

    // A layout with one mux position twice would give two channels one name.
    let layout = std::fs::read_to_string(common::fixture("time_channel_map_pol0.csv")).unwrap();
    let mut lines: Vec<&str> = layout.lines().collect();
    let repeated = lines[1];
    lines.push(repeated);
    let layout = file("layout.csv", &(lines.join("\n") + "\n"));
    let out = d.join("channels.csv");
    let output = hotspot(&["channels", "--layout", path_str(&layout), "--out", path_str(&out)]);
    common::assert_exit(&output, 2, "listed twice");
    assert!(!out.exists());

    // A plan with two grid points in one cell.
    let plan = file(
        "plan.csv",
        "flasher_cmds,pos_cmd_0s,pos_cmd_1s,point_id,role,row,col\n1,0.25,0.22,0,grid,0,0\n1,0.27,0.22,1,grid,0,0\n",
    );
    let output = hotspot(&["plan", "check", "--geometry", "K1", "--plan", path_str(&plan)]);
    common::assert_exit(&output, 2, "already taken by point 0");

    // A ZBF holding a NaN, and a surface whose mirror origin is NaN.
    let mut field = SampledField {
        dx: 2e-3,
        dy: 2e-3,
        wavelength: 1e-3,
        data: ndarray::Array2::from_elem((8, 8), Complex64::new(1.0, 0.0)),
        placement: Placement::identity(),
    };
    field.data[[3, 4]] = Complex64::new(f64::NAN, 0.0);
    let zbf = d.join("nan.zbf");
    BeamFile::from_field(&field).write(&zbf).unwrap();
    let surface = "[source]\norigin_m = [0.0, 0.0, 0.0]\n\n[target]\norigin_m = [0.0, 0.0, 0.2]\npoints = [8, 8]\n\
                   pitch_m = [0.004, 0.004]\n\n[output]\nfeed = 0\npol = 0\nmirror_origin_m = [0.29, 0.23]\n";
    let surface_path = file("surface.toml", surface);
    let predicted = d.join("predicted.csv");
    let args = ["predict", "--source", path_str(&zbf), "--surface", path_str(&surface_path)];
    let output = hotspot(&[&args[..], &["--out", path_str(&predicted)]].concat());
    common::assert_exit(&output, 2, "row 3, column 4");
    field.data[[3, 4]] = Complex64::new(1.0, 0.0);
    BeamFile::from_field(&field).write(&zbf).unwrap();
    std::fs::write(&surface_path, surface.replace("[0.29, 0.23]", "[nan, 0.23]")).unwrap();
    let output = hotspot(&[&args[..], &["--out", path_str(&predicted)]].concat());
    common::assert_exit(&output, 2, "output.mirror_origin_m");
    assert!(!predicted.exists(), "nothing written");
}

#[test]
fn wrong_kinds_of_input_are_named_for_what_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A table given as timestreams: named as such, not as an MCE file without a runfile.
    let table = d.join("channels.csv");
    std::fs::write(&table, "channel,mce\nm0r00c00,0\n").unwrap();
    common::assert_exit(&hotspot(&["inspect", path_str(&table)]), 2, "a .csv file holds no timestreams");
    // A TOML value the parser calls "invalid date" is shown with its line.
    let jobs = d.join("jobs.toml");
    std::fs::write(&jobs, "[[job]]\nname = \"K1\"\ntimestreams = [\"a.parquet\"]\npols = 0-1\n").unwrap();
    common::assert_exit(&hotspot(&["batch", path_str(&jobs)]), 2, "jobs.toml, line 4: invalid date");
    common::assert_exit(&hotspot(&["batch", path_str(&jobs)]), 2, "in `pols = 0-1`");
}
