//! Clock offsets found by the default (automatic) search, or refused.

use super::*;

#[test]
fn clock_offsets_are_found_or_refused() {
    let (_keep, dir) = workdir("clock");
    let offsets = [0.0, 0.3, 2.5, 25.6, -40.0];
    let results = in_parallel(&offsets, |&offset| {
        // Three spectral channels a feed/pol: the automatic search's cost grows with the
        // channels it refines, and 22 live ones are plenty to find an offset.
        let cfg = Config {
            clock_offset_s: offset,
            specs: vec![5, 28, 50],
            ..Config::small(SEED + 3, 5.0, Tie::OnBeam { feed: 2 })
        };
        let (m, w) = generate(&cfg, &dir.join(format!("offset{offset}")));
        reduce(&m, &w, &w.channels, "reduced", Clock::Default, &[])
    });
    let mut failures = Vec::new();
    for (&offset, reduced) in offsets.iter().zip(&results) {
        let verdict = if reduced.code == Some(0) {
            let text = std::fs::read_to_string(reduced.out.join("provenance.json")).unwrap();
            let record: serde_json::Value = serde_json::from_str(&text).unwrap();
            let found = record["results"]["clock_offset_s"].as_f64().unwrap_or(f64::NAN);
            let error = found - offset;
            if error.abs() > 0.002 || error.is_nan() {
                failures.push(format!("offset {offset:+} s: exit 0 with {found:+.4} s ({:+.1} ms off)", 1e3 * error));
            }
            format!("exit 0, found {found:+.4} s ({:+.2} ms)", 1e3 * error)
        } else {
            // The error, not the progress lines or the summary that prints the offset found.
            let line = reduced.stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string();
            if !line.to_lowercase().contains("clock offset") {
                failures.push(format!(
                    "offset {offset:+} s: exit {:?} without naming the clock offset: {line}",
                    reduced.code
                ));
            }
            format!("exit {:?}: {line}", reduced.code)
        };
        say(format!("clock offset {offset:+6} s: {verdict}"));
    }
    assert!(failures.is_empty(), "{} clock failures:\n{}", failures.len(), failures.join("\n"));
}
