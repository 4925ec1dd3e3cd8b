//! The channel-map check: channels written under the wrong feed are found.

use super::*;

fn qa_flags(out: &Path) -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(out.join("qa.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (name, flag) =
        (header.iter().position(|h| *h == "channel").unwrap(), header.iter().position(|h| *h == "flag").unwrap());
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| !f.get(flag).unwrap_or(&"").is_empty())
        .map(|f| (f[name].to_string(), f[flag].to_string()))
        .collect()
}

/// The largest |Δ|/σ between two reductions' co-add fits (σ of `reference`), and where.
fn fit_distance(out: &Path, reference: &Path) -> (f64, String) {
    let (a, b) = (coadd_fits(out), coadd_fits(reference));
    let mut worst = (0.0, String::new());
    for (key, row) in &b {
        for name in FIT_PARAMETERS {
            let other = a.get(key).map_or(f64::NAN, |r| num(r, name));
            let d = ((other - num(row, name)) / num(row, &format!("{name}_err"))).abs();
            if d > worst.0 || d.is_nan() {
                worst = (if d.is_nan() { f64::INFINITY } else { d }, format!("feed {} pol {} {name}", key.0, key.1));
            }
        }
    }
    worst
}

#[test]
fn misassigned_channels_are_found() {
    let (_keep, dir) = workdir("channels");
    let cfg = Config { misassigned: 8, ..Config::small(SEED + 5, 5.0, Tie::OnBeam { feed: 2 }) };
    let (m, w) = generate(&cfg, &dir.join("snr5"));
    let dropped = w.dir.join("channels_true_without_moved.csv");
    m.write_channels(&dropped, |c| c.feed, |c| c.written_feed == c.feed).unwrap();
    let moved: Vec<&str> = m.channels.iter().filter(|c| c.written_feed != c.feed).map(|c| c.name.as_str()).collect();
    let dead: BTreeSet<String> = m.channels.iter().filter(|c| c.dead).map(|c| c.name.clone()).collect();
    let low = Config::small(SEED + 6, 2.0, Tie::OnBeam { feed: 2 });
    let (m2, w2) = generate(&low, &dir.join("snr2"));
    let dead2: BTreeSet<String> = m2.channels.iter().filter(|c| c.dead).map(|c| c.name.clone()).collect();

    let jobs: Vec<(&Measurement, &Written, PathBuf, &str)> = vec![
        (&m, &w, w.channels.clone(), "wrong_map"),
        (&m, &w, w.channels_true.clone(), "true_map"),
        (&m, &w, dropped.clone(), "true_map_without_moved"),
        (&m2, &w2, w2.channels_true.clone(), "true_map"),
    ];
    let runs = in_parallel(&jobs, |(m, w, channels, name)| reduce(m, w, channels, name, Clock::Truth, &[]));
    for run in &runs {
        run.expect_ok();
    }
    let (wrong, right, without, right2) = (&runs[0], &runs[1], &runs[2], &runs[3]);

    let mut failures = Vec::new();
    let flags = qa_flags(&wrong.out);
    for name in &moved {
        let c = m.channels.iter().find(|c| c.name == *name).unwrap();
        let flag = flags.get(*name).cloned().unwrap_or_default();
        let warned: Vec<&str> =
            wrong.stdout.lines().filter(|l| l.contains(name) && l.to_lowercase().contains("channel map")).collect();
        say(format!(
            "channel map: {name} (feed {} written as {}): qa flag {flag:?}; stdout warning: {}",
            c.feed,
            c.written_feed,
            warned.first().copied().unwrap_or("none")
        ));
        if !flag.split(|ch: char| !ch.is_alphanumeric() && ch != '_').any(|f| f == "beam_elsewhere") {
            failures.push(format!("{name}: qa.csv flag {flag:?}, not beam_elsewhere"));
        }
        if warned.is_empty() {
            failures.push(format!("{name}: no stdout line names it with the words \"channel map\""));
        }
    }
    let (vs_right, where_right) = fit_distance(&wrong.out, &right.out);
    let (vs_without, where_without) = fit_distance(&wrong.out, &without.out);
    say(format!(
        "channel map: fits with the wrong map vs the correct map: ≤ {vs_right:.2} σ ({where_right}); vs the correct map without the 8 channels: ≤ {vs_without:.2} σ ({where_without})"
    ));
    // Either repair is right: moving the channels back to their feed (= the correct map) or
    // leaving them out (= the correct map without them); a mixture of wrong beams is not.
    if vs_right > 0.5 && vs_without > 0.5 {
        failures.push(format!(
            "fits {vs_right:.2} σ from the correct map's ({where_right}) and {vs_without:.2} σ from it without the moved channels"
        ));
    }
    for (label, run, dead) in [("SNR 5", right, &dead), ("SNR 2", right2, &dead2)] {
        let flags = qa_flags(&run.out);
        let flagged: BTreeSet<String> = flags.keys().cloned().collect();
        say(format!("channel map: correct map at {label}: flagged {flags:?} (dead: {dead:?})"));
        if &flagged != dead {
            failures.push(format!("correct map at {label}: flagged {flags:?}, only the dead {dead:?} should be"));
        }
        let warned: Vec<&str> = run.stdout.lines().filter(|l| l.to_lowercase().contains("channel map")).collect();
        if !warned.is_empty() {
            failures.push(format!("correct map at {label}: stdout warns {warned:?}"));
        }
    }
    assert!(failures.is_empty(), "{} channel-map failures:\n{}", failures.len(), failures.join("\n"));
}
