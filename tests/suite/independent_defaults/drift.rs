//! The tie-point drift correction: SNR × tie placement × gain drift, the default against
//! `--no-drift`.

use super::*;

/// A tie point at 15 % of feed 2's pol-0 peak, out along the beam's minor axis.
fn faint_tie() -> Tie {
    let beam = &hotspot_measurement::four_feed_beams()[0];
    let r = (-2.0 * 0.15f64.ln()).sqrt() * beam.fwhm_minor / hotspot_measurement::config::FWHM_PER_SIGMA;
    Tie::At { x: beam.x0 - r * beam.theta.sin(), y: beam.y0 + r * beam.theta.cos() }
}

#[test]
fn drift_correction_defaults() {
    let (_keep, dir) = workdir("drift");
    let mut cells = Vec::new();
    for (i, snr) in [1.0, 2.0, 5.0, 20.0].into_iter().enumerate() {
        for (j, tie) in [Tie::OnBeam { feed: 2 }, Tie::MirrorCentre].into_iter().enumerate() {
            for (k, drift) in [GainDrift::None, GainDrift::Linear { total: 0.10 }].into_iter().enumerate() {
                cells.push((snr, tie, drift, SEED + 100 * i as u64 + 10 * j as u64 + k as u64));
            }
        }
        // Beyond the two placements: a faint tie on a beam's wing (the case), where
        // a correction from a noisy reference must not cost more than it gains.
        if (2.0..=5.0).contains(&snr) {
            cells.push((snr, faint_tie(), GainDrift::None, SEED + 100 * i as u64 + 50));
        }
    }
    let results = in_parallel(&cells, |&(snr, tie, drift, seed)| {
        let cfg = Config { gain_drift: drift, ..Config::small(seed, snr, tie) };
        let cell =
            dir.join(format!("snr{snr}_{}_{}", seed % 100, if drift == GainDrift::None { "flat" } else { "drift" }));
        let (m, w) = generate(&cfg, &cell);
        let default = reduce(&m, &w, &w.channels, "default", Clock::Truth, &[]);
        let no_drift = reduce(&m, &w, &w.channels, "no_drift", Clock::Truth, &["--no-drift"]);
        default.expect_ok();
        no_drift.expect_ok();
        (Score::of(&m, &default.out), Score::of(&m, &no_drift.out))
    });

    say("drift matrix (pulls: rms over 8 beams × x0, y0, FWHMs; pixel pulls: rms over 8 maps × 81 pixels against the");
    say("run-mean-gain amplitude × the true beam; FWHM bias: mean fitted/true − 1 of the major/minor axes)");
    let mut failures = Vec::new();
    let mut pooled: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (&(snr, tie, drift, _), (default, plain)) in cells.iter().zip(&results) {
        let drifting = drift != GainDrift::None;
        let cell = format!("SNR {snr:>2}, tie {}, {}", tie_name(tie), if drifting { "10 % drift" } else { "no drift" });
        say(format!("{cell:<38} default:    {}", default.line()));
        say(format!("{:<38} --no-drift: {}", "", plain.line()));
        let mut fail = |what: String| failures.push(format!("{cell}: {what}"));
        if !default.unconverged.is_empty() {
            fail(format!("fits did not converge: {:?}", default.unconverged));
        }
        // With a drifting gain and a dark tie point nothing in the data measures the drift:
        // honest pulls are not to be had, but the correction must not make things worse.
        let recoverable = !drifting || matches!(tie, Tie::OnBeam { .. });
        if recoverable {
            let pixel = default.pixel_pull_rms();
            if !(0.85..=1.2).contains(&pixel) {
                fail(format!("pixel-pull rms {pixel:.3} outside [0.85, 1.2]"));
            }
            // 32 fit pulls give an rms that scatters by ±0.125 about 1: the band is judged on
            // each SNR's cells pooled (96 pulls); a single cell only fails far outside it.
            pooled.entry(format!("SNR {snr}")).or_default().extend(&default.fit_pulls);
            if default.fit_pull_rms() > 1.6 {
                fail(format!("fit-pull rms {:.3} (> 1.6 even for 32 pulls)", default.fit_pull_rms()));
            }
        }
        if !drifting || matches!(tie, Tie::MirrorCentre) {
            for (what, d, p) in [
                ("fit-pull rms", default.fit_pull_rms(), plain.fit_pull_rms()),
                ("pixel-pull rms", default.pixel_pull_rms(), plain.pixel_pull_rms()),
                ("rms fit error", default.fit_error_rms(), plain.fit_error_rms()),
            ] {
                if d > 1.05 * p {
                    fail(format!("default {what} {d:.4} is worse than --no-drift's {p:.4} by more than 5 %"));
                }
            }
        }
        if drifting && matches!(tie, Tie::OnBeam { .. }) && snr >= 5.0 {
            for (axis, bias) in [("major", mean(&default.fwhm_major)), ("minor", mean(&default.fwhm_minor))] {
                if bias.abs() >= 0.01 {
                    fail(format!("FWHM {axis} bias {:+.2} % (≥ 1 %)", 100.0 * bias));
                }
            }
        }
    }
    for (group, pulls) in &pooled {
        let value = rms(pulls);
        say(format!("pooled fit-pull rms, {group} (recoverable cells, {} pulls): {value:.3}", pulls.len()));
        if !(0.85..=1.2).contains(&value) {
            failures.push(format!("{group}: pooled fit-pull rms {value:.3} outside [0.85, 1.2]"));
        }
    }
    assert!(failures.is_empty(), "{} drift-matrix failures:\n{}", failures.len(), failures.join("\n"));
}
