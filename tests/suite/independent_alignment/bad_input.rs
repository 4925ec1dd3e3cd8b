//! Bad alignment inputs exit 2 naming what is wrong.

use super::*;

#[test]
fn bad_alignment_inputs_exit_2_naming_what_is_wrong() {
    let test = "bad_alignment_inputs_exit_2_naming_what_is_wrong";
    if !align_available(test) {
        return;
    }
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = workdir();
    let scene = Scene::flat();
    let base = dir.path().join("bad");
    scene.write_optics(&base).unwrap();
    let reduced = base.join("reduced");
    let rows: Vec<(u32, Beam)> = scene.feeds.iter().map(|f| f.0).zip(scene.beams(&Misalignment::default())).collect();
    write_fits(&reduced, &rows, &SIGMAS).unwrap();

    // fits.csv has feeds 0–8; the model only 0–7.
    let model = scene.write_model(&base, "missing_feed.toml", &["dz", "dx"], &(0..8).collect::<Vec<_>>()).unwrap();
    let output = run_align(&reduced, &model, &base.join("out1"));
    eprintln!("missing feed: {}", stderr(&output).trim());
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("missing_feed.toml"), "names the model file: {message}");
    let names_feed = regex::Regex::new(r"(?i)feed\W{0,3}8\b").unwrap();
    assert!(names_feed.is_match(&message), "names feed 8: {message}");

    let indices: Vec<usize> = (0..scene.feeds.len()).collect();
    let model = scene.write_model(&base, "unknown_dof.toml", &["dz", "shear_x"], &indices).unwrap();
    let output = run_align(&reduced, &model, &base.join("out2"));
    eprintln!("unknown dof: {}", stderr(&output).trim());
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let message = stderr(&output);
    assert!(message.contains("unknown_dof.toml"), "names the model file: {message}");
    assert!(message.contains("solve") && message.contains("dof"), "names solve.dof: {message}");
    assert!(message.contains("shear_x"), "names the unknown value: {message}");
}
