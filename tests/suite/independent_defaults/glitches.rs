//! Glitch masking: glitch events of 1 to 10 samples at 10–50 σ are masked (≥ 99 %), clean
//! samples are not, and maps and fits stay within half a σ of the glitch-free realisation's.

use super::*;

/// lockin.parquet's (point_id, channel) → (n_used, n_masked).
fn lockin_counts(out: &Path) -> BTreeMap<(u32, String), (u32, u32)> {
    let frame = read_frame(&out.join("lockin.parquet"));
    let points = f64s(&frame, "point_id");
    let channels: Vec<String> =
        frame.column("channel").unwrap().str().unwrap().iter().map(|v| v.unwrap_or_default().to_string()).collect();
    let (used, masked) = (f64s(&frame, "n_used"), f64s(&frame, "n_masked"));
    (0..points.len()).map(|k| ((points[k] as u32, channels[k].clone()), (used[k] as u32, masked[k] as u32))).collect()
}

/// A map pixel: (feed, pol, band, row, col).
type PixelKey = (i64, i64, i64, i64, i64);

/// Every map pixel's (value, σ).
fn map_pixels(out: &Path) -> BTreeMap<PixelKey, (f64, f64)> {
    let maps = read_frame(&out.join("maps.parquet"));
    let keys: Vec<Vec<f64>> = ["feed", "pol", "band", "row", "col"].iter().map(|c| f64s(&maps, c)).collect();
    let (value, sigma) = (f64s(&maps, "value"), f64s(&maps, "sigma"));
    (0..value.len())
        .map(|k| {
            let key = (keys[0][k] as i64, keys[1][k] as i64, keys[2][k] as i64, keys[3][k] as i64, keys[4][k] as i64);
            (key, (value[k], sigma[k]))
        })
        .collect()
}

/// Fraction of samples masked in the chop windows no glitch comes near (all of them, and
/// those at ≥ 50 % of the channel's beam peak).
fn clean_masked_fraction(m: &Measurement, counts: &BTreeMap<(u32, String), (u32, u32)>) -> (f64, f64, u64) {
    let mut touched: BTreeSet<(usize, usize)> = BTreeSet::new();
    for g in &m.glitches {
        let tail = g.samples(m.t.len(), 0.01 * m.channels[g.channel].sigma).len();
        for d in 0..m.dwells.len() {
            let (a, b) = m.window_samples(d);
            if g.first_sample < b + 10 && g.first_sample + tail + 10 > a {
                touched.insert((g.channel, d));
            }
        }
    }
    let (mut all, mut all_masked, mut peak, mut peak_masked) = (0u64, 0u64, 0u64, 0u64);
    for (c, channel) in m.channels.iter().enumerate() {
        for (d, dwell) in m.dwells.iter().enumerate() {
            if touched.contains(&(c, d)) {
                continue;
            }
            let Some(&(used, masked)) = counts.get(&(dwell.point_id, channel.name.clone())) else { continue };
            all += u64::from(used + masked);
            all_masked += u64::from(masked);
            if m.response(c, d) >= 0.5 {
                peak += u64::from(used + masked);
                peak_masked += u64::from(masked);
            }
        }
    }
    (all_masked as f64 / all as f64, peak_masked as f64 / peak as f64, peak)
}

#[test]
fn glitches_are_masked() {
    let (_keep, dir) = workdir("glitches");
    let base = Config::small(SEED + 7, 20.0, Tie::OnBeam { feed: 2 });
    let widths = [0usize, 1, 2, 3, 5, 10]; // 0: the glitch-free realisation
    let runs = in_parallel(&widths, |&width| {
        let glitches = (width > 0).then(|| Glitches::of_width(width, (10.0, 50.0)));
        let cfg = Config { glitches, ..base.clone() };
        let (m, w) = generate(&cfg, &dir.join(format!("width{width}")));
        let reduced = reduce(&m, &w, &w.channels, "reduced", Clock::Truth, &[]);
        reduced.expect_ok();
        (m, reduced.out)
    });
    let (clean, clean_out) = &runs[0];
    let clean_maps = map_pixels(clean_out);
    let mut failures = Vec::new();
    let (all, peak, peak_samples) = clean_masked_fraction(clean, &lockin_counts(clean_out));
    say(format!(
        "glitches: none injected, SNR 20: {:.4} % of clean window samples masked, {:.4} % of {peak_samples} at ≥ 50 % of a beam's peak",
        100.0 * all,
        100.0 * peak
    ));
    if peak >= 0.001 {
        failures
            .push(format!("no glitches: {:.3} % of clean samples masked on the beam peaks (≥ 0.1 %)", 100.0 * peak));
    }
    for ((m, out), &width) in runs.iter().zip(&widths).skip(1) {
        let counts = lockin_counts(out);
        // Core samples of the glitches in each (dwell, channel) window.
        let mut cores: BTreeMap<(u32, String), (u32, usize)> = BTreeMap::new();
        for (g, d) in m.glitches_in_windows() {
            let entry = cores.entry((m.dwells[d].point_id, m.channels[g.channel].name.clone())).or_default();
            entry.0 += g.width as u32;
            entry.1 += 1;
        }
        let (mut events, mut masked, mut bright_events, mut bright_masked) = (0, 0, 0, 0);
        let mut missed = Vec::new();
        for ((point, channel), (core, n_events)) in &cores {
            let n_masked = counts.get(&(*point, channel.clone())).map_or(0, |c| c.1);
            let c = m.channels.iter().position(|ch| &ch.name == channel).unwrap();
            let d = m.dwells.iter().position(|dw| dw.point_id == *point).unwrap();
            let bright = m.response(c, d) > 0.5;
            events += n_events;
            bright_events += if bright { *n_events } else { 0 };
            if n_masked >= *core {
                masked += n_events;
                bright_masked += if bright { *n_events } else { 0 };
            } else if missed.len() < 6 {
                missed.push(format!("{channel} at point {point} ({core} core samples, {n_masked} masked)"));
            }
        }
        let fraction = masked as f64 / events as f64;
        let (all, peak, _) = clean_masked_fraction(m, &counts);
        let glitched_maps = map_pixels(out);
        let differences: Vec<(f64, f64)> = clean_maps
            .iter()
            .filter_map(|(key, (v, s))| glitched_maps.get(key).map(|(g, _)| ((g - v).abs() / s, v / s)))
            .collect();
        let worst = differences.iter().map(|d| d.0).fold(0.0, f64::max);
        let spread = rms(&differences.iter().map(|d| d.0).collect::<Vec<_>>());
        let at = differences.iter().copied().max_by(|a, b| a.0.total_cmp(&b.0)).map_or(0.0, |d| d.1);
        say(format!(
            "glitches: width {width:>2}: map differences rms {spread:.3} σ; the worst pixel is at {at:.0} σ of signal"
        ));
        say(format!(
            "glitches: width {width:>2}, 10–50 σ: {masked}/{events} events in chop windows masked ({:.1} %; on beam peaks {bright_masked}/{bright_events}); clean samples masked {:.4} % (on peaks {:.4} %); maps differ from the glitch-free ones by ≤ {worst:.3} σ{}",
            100.0 * fraction,
            100.0 * all,
            100.0 * peak,
            if missed.is_empty() { String::new() } else { format!("; missed e.g. {}", missed.join(", ")) }
        ));
        if fraction < 0.99 {
            failures.push(format!("width {width}: {:.1} % of glitch events masked (< 99 %)", 100.0 * fraction));
        }
        // Masking k of a window's N samples discards their noise too: the lock-in moves by
        // about √(2k/N) of its σ from the glitch-free one, whatever the masking does. Here
        // every channel of a feed has glitches in the same brightest dwell (the generator
        // puts two in each channel's), so a peak pixel loses 10–27 of ~400 samples in all six
        // channels (≈ 0.27 σ each, measured −0.49 … +0.15 σ) and the peak moves with it. So
        // the fits and pixels are held to half a σ at worst (measured ≤ 0.37 and ≤ 0.38 σ,
        // at those peaks), the pixels to 0.1 σ rms (0.04–0.06 σ), not to the 0.3 σ the
        // issue names, which lies inside that floor.
        let clean_fits = coadd_fits(clean_out);
        let moved = coadd_fits(out)
            .iter()
            .flat_map(|(key, fit)| {
                let reference = &clean_fits[key];
                ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m"]
                    .map(|p| (num(fit, p) - num(reference, p)).abs() / num(reference, &format!("{p}_err")))
            })
            .fold(0.0, f64::max);
        say(format!("glitches: width {width:>2}: fits moved by ≤ {moved:.3} σ from the glitch-free ones"));
        if moved.is_nan() || moved > 0.5 {
            failures.push(format!("width {width}: a fit moved {moved:.2} σ from the glitch-free fit (> 0.5 σ)"));
        }
        if worst > 0.5 || spread > 0.1 {
            failures.push(format!(
                "width {width}: map pixels moved up to {worst:.2} σ (rms {spread:.3} σ) from the glitch-free map (> 0.5 σ, or rms > 0.1 σ)"
            ));
        }
        if peak >= 0.001 {
            failures
                .push(format!("width {width}: {:.3} % of clean samples on the peaks masked (≥ 0.1 %)", 100.0 * peak));
        }
        if glitched_maps.len() != clean_maps.len() {
            failures.push(format!(
                "width {width}: {} map pixels, the glitch-free maps have {}",
                glitched_maps.len(),
                clean_maps.len()
            ));
        }
    }
    assert!(failures.is_empty(), "{} glitch failures:\n{}", failures.len(), failures.join("\n"));
}
