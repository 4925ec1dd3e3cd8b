//! The generator against itself: its geometry, dwells, noise, signal, drift, glitches, clock
//! offset and channel map agree with the truth it writes, before that truth judges hotspot.

use super::*;

/// Welch estimate of a one-sided PSD at frequency `f` (Hann segments of `len`, half overlap).
fn psd_at(samples: &[f64], fs: f64, f: f64, len: usize) -> f64 {
    let window: Vec<f64> =
        (0..len).map(|k| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / len as f64).cos()).collect();
    let norm: f64 = window.iter().map(|w| w * w).sum();
    let (mut total, mut segments) = (0.0, 0);
    let mut start = 0;
    while start + len <= samples.len() {
        let seg = &samples[start..start + len];
        let m = mean(seg);
        let (mut re, mut im) = (0.0, 0.0);
        for (k, (v, w)) in seg.iter().zip(&window).enumerate() {
            let phase = std::f64::consts::TAU * f * k as f64 / fs;
            re += (v - m) * w * phase.cos();
            im -= (v - m) * w * phase.sin();
        }
        total += 2.0 * (re * re + im * im) / (fs * norm);
        segments += 1;
        start += len / 2;
    }
    total / segments as f64
}

#[test]
fn generator_truth_is_self_consistent() {
    let (_keep, dir) = workdir("generator");
    let cfg = Config::small(SEED, 20.0, Tie::OnBeam { feed: 2 });
    let m = Measurement::generate(&cfg);
    let fs = cfg.sample_rate_hz;
    let n = m.t.len();

    // Geometry: the mirror centre is dark for every beam, the on-beam tie sits on feed 2's
    // centre, the raster is a 9 × 9 snake from the NW corner with a tie visit before each row.
    for beam in &cfg.beams {
        let dark = beam.response(cfg.mirror_centre.0, cfg.mirror_centre.1);
        assert!(dark < 1e-3, "feed {} pol {} sees the mirror centre at {dark:.1e}", beam.feed, beam.pol);
    }
    let grid: Vec<_> = m.dwells.iter().filter(|d| d.role == Role::Grid).collect();
    let ties: Vec<_> = m.dwells.iter().filter(|d| d.role == Role::Tie).collect();
    assert_eq!((grid.len(), ties.len()), (81, 10));
    assert_eq!((grid[0].row, grid[0].col, grid[8].col, grid[9].col, grid[9].row), (8, 0, 8, 8, 7));
    assert_eq!((ties[0].x, ties[0].y), cfg.tie_position());
    assert!(m.dwells[0].role == Role::Tie && m.dwells[10].role == Role::Tie && m.dwells[90].role == Role::Tie);
    // Dwells: 8 whole periods starting OFF; moves irregular, longer to and from the tie.
    let gaps: Vec<f64> = m.dwells.windows(2).map(|p| p[1].window().0 - p[0].window().1).collect();
    let touches_tie = |k: usize| m.dwells[k].role == Role::Tie || m.dwells[k + 1].role == Role::Tie;
    let grid_gaps: Vec<f64> = gaps.iter().enumerate().filter(|(k, _)| !touches_tie(*k)).map(|(_, g)| *g).collect();
    let tie_gaps: Vec<f64> = gaps.iter().enumerate().filter(|(k, _)| touches_tie(*k)).map(|(_, g)| *g).collect();
    let spread =
        grid_gaps.iter().cloned().fold(f64::MIN, f64::max) - grid_gaps.iter().cloned().fold(f64::MAX, f64::min);
    say(format!(
        "generator: {} samples at {fs:.2} Hz × {} channels; moves between grid points {:.2} s (spread {spread:.2} s), to/from the tie {:.2} s",
        n,
        m.channels.len(),
        mean(&grid_gaps),
        mean(&tie_gaps)
    ));
    assert!(spread > 0.1 && mean(&tie_gaps) > mean(&grid_gaps) + 1.0);
    for d in &m.dwells {
        assert_eq!(d.edges.len(), 1 + 2 * cfg.periods_per_dwell);
        assert_eq!(d.edges[0].1, 0);
        assert!(((d.t_end() - d.window().0) - cfg.periods_per_dwell as f64 / cfg.chop_hz).abs() < 1e-3);
    }

    // Noise: white σ from first differences off source (outside every chop window), and the
    // 1/f spectrum of the model itself against its knee.
    let mut off = vec![true; n];
    for d in 0..m.dwells.len() {
        let (a, b) = m.window_samples(d);
        off[a.saturating_sub(2)..(b + 10).min(n)].iter_mut().for_each(|v| *v = false);
    }
    let mut worst: f64 = 0.0;
    for (c, channel) in m.channels.iter().enumerate() {
        let data = &m.data[c];
        if channel.dead {
            assert!(data.iter().all(|&v| v == data[0]), "{} is dead but not constant", channel.name);
            continue;
        }
        let diffs: Vec<f64> =
            (1..n).filter(|&k| off[k] && off[k - 1]).map(|k| f64::from(data[k] - data[k - 1])).collect();
        let sigma = rms(&diffs) / 2f64.sqrt();
        worst = worst.max((sigma / channel.sigma - 1.0).abs());
    }
    say(format!("generator: white σ from off-source first differences within {:.2} % of the truth", 100.0 * worst));
    assert!(worst < 0.03);
    let mut probe = m.channels[1].clone();
    probe.knee_hz = 1.0;
    let mut rng = <rand::rngs::SmallRng as rand::SeedableRng>::seed_from_u64(3);
    let noise = hotspot_measurement::detector::noise(&probe, fs, 1 << 17, &mut rng);
    let white_psd = 2.0 * probe.sigma * probe.sigma / fs;
    for f in [0.1, 0.3, 1.0, 30.0] {
        let measured = psd_at(&noise, fs, f, 8192) / white_psd;
        let expected = 1.0 + probe.knee_hz / f;
        say(format!("generator: noise PSD at {f} Hz = {measured:.2} × white (model 1 + f_knee/f = {expected:.2})"));
        assert!((measured / expected - 1.0).abs() < 0.25, "PSD at {f} Hz");
    }

    // Signal: per dwell, the settled ON − OFF difference is amplitude × gain × drift × beam.
    let half = 0.5 / cfg.chop_hz;
    let settle = 8; // samples (≥ 6 τ at the slowest lag)
                    // The least-squares scale of the measured steps on the modelled ones, per channel, and
                    // its error from the white noise alone (1/f adds a little at 5 Hz).
    let (mut slopes, mut pulls) = (Vec::new(), Vec::new());
    for (c, channel) in m.channels.iter().enumerate().filter(|(_, c)| !c.dead) {
        let beam = cfg.beams.iter().find(|b| b.feed == channel.feed && b.pol == channel.pol).unwrap();
        let (mut sxy, mut sxx, mut var) = (0.0, 0.0, 0.0);
        for (d, dwell) in m.dwells.iter().enumerate() {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for (t_edge, state) in &dwell.edges[..dwell.edges.len() - 1] {
                let first = ((t_edge + cfg.clock_offset_s - m.t[0]) * fs).ceil() as usize + settle;
                let last = ((t_edge + half + cfg.clock_offset_s - m.t[0]) * fs).floor() as usize;
                let target = if *state == 1 { &mut on } else { &mut off };
                target.extend((first..last).map(|k| f64::from(m.data[c][k])));
            }
            let step = mean(&on) - mean(&off);
            let model = beam.amplitude * channel.gain * m.dwell_gain[d] * beam.response(dwell.x, dwell.y);
            sxy += step * model;
            sxx += model * model;
            var += model * model * channel.sigma.powi(2) * (1.0 / on.len() as f64 + 1.0 / off.len() as f64);
        }
        slopes.push(sxy / sxx);
        pulls.push((sxy / sxx - 1.0) / (var.sqrt() / sxx));
    }
    let worst = pulls.iter().map(|p| p.abs()).fold(0.0, f64::max);
    say(format!(
        "generator: ON − OFF steps / modelled steps over {} live channels: mean {:.5}, pulls rms {:.2}, worst {worst:.2}",
        slopes.len(),
        mean(&slopes),
        rms(&pulls)
    ));
    assert!((mean(&slopes) - 1.0).abs() < 0.002 && rms(&pulls) < 1.5 && worst < 4.5);

    // Gain drift: 10 % linear, run mean 1, and the same samples otherwise.
    let drifting = Measurement::generate(&Config { gain_drift: GainDrift::Linear { total: 0.10 }, ..cfg.clone() });
    let (g0, g1) = (drifting.dwell_gain[0], drifting.dwell_gain[drifting.dwell_gain.len() - 1]);
    say(format!("generator: 10 % drift from {g0:.4} to {g1:.4}, run mean {:.5}", drifting.run_mean_gain()));
    assert!((g0 - 0.95).abs() < 0.002 && (g1 - 1.05).abs() < 0.002 && (drifting.run_mean_gain() - 1.0).abs() < 0.005);

    // Glitches: the glitched samples differ from the clean realisation by what the truth
    // says (±1 adu of rounding), and nowhere else.
    let glitchy = Measurement::generate(&Config { glitches: Some(Glitches::of_width(3, (10.0, 50.0))), ..cfg.clone() });
    let mut expected = vec![vec![0.0f64; n]; m.channels.len()];
    for g in &glitchy.glitches {
        for (k, added) in g.samples(n, 0.0) {
            expected[g.channel][k] += added;
        }
    }
    let mut worst: f64 = 0.0;
    for ((glitched, clean), added) in glitchy.data.iter().zip(&m.data).zip(&expected) {
        for ((g, c), a) in glitched.iter().zip(clean).zip(added) {
            worst = worst.max((f64::from(g - c) - a).abs());
        }
    }
    let bright = glitchy.glitches_in_windows().iter().filter(|(g, d)| glitchy.response(g.channel, *d) > 0.5).count();
    say(format!(
        "generator: {} glitch events ({} in chop windows, {bright} in dwells at > 50 % of a beam's peak); glitched − clean samples match the truth within {worst} adu",
        glitchy.glitches.len(),
        glitchy.glitches_in_windows().len()
    ));
    assert!(worst <= 1.0 && bright >= 46);

    // Clock offset: a pure shift of the detector's time axis; the run directory is unchanged.
    let shifted = Measurement::generate(&Config { clock_offset_s: 25.6, ..cfg.clone() });
    assert_eq!(shifted.data, m.data);
    assert!(shifted.t.iter().zip(&m.t).all(|(a, b)| (a - b - 25.6).abs() < 1e-6));
    assert_eq!(
        shifted.dwells.iter().map(|d| d.edges.clone()).collect::<Vec<_>>(),
        m.dwells.iter().map(|d| d.edges.clone()).collect::<Vec<_>>()
    );

    // Channel map: K live channels under another feed, the rest under their own.
    let wrong = Measurement::generate(&Config { misassigned: 8, ..cfg.clone() });
    let moved: Vec<_> = wrong.channels.iter().filter(|c| c.written_feed != c.feed).collect();
    assert_eq!(moved.len(), 8);
    assert!(moved.iter().all(|c| !c.dead));
    assert_eq!(wrong.data, m.data);

    // And through hotspot, without the drift correction, at SNR 20: every beam where the
    // truth puts it (this checks the generator's conventions: positions, angles, FWHM, units).
    let written = m.write(&dir).unwrap();
    let reduced = reduce(&m, &written, &written.channels, "reduced", Clock::Truth, &["--no-drift"]);
    reduced.expect_ok();
    let score = Score::of(&m, &reduced.out);
    say(format!("generator: SNR 20, --no-drift: {}", score.line()));
    assert!(score.unconverged.is_empty());
    assert!(score.fit_errors.iter().all(|e| e.abs() < 1.0e-3), "{:?}", score.fit_errors);
    assert!(score.fit_pulls.iter().all(|p| p.abs() < 5.0), "{:?}", score.fit_pulls);
    assert!(score.peak_ratio.iter().all(|r| (r - 1.0).abs() < 0.02), "{:?}", score.peak_ratio);
}
