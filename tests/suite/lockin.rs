//! The complex lock-in as a library function, against injected square waves of known
//! step: the in-phase amplitude is unbiased with an honest σ, σ at bright dwells is the
//! noise (the square wave's harmonics are fitted), and the modulus is biased at low SNR.

/// Time the chop has been on between 0 and `t` (on during the first `duty` of each period).
fn on_time(t: f64, chop_hz: f64, duty: f64) -> f64 {
    let period = 1.0 / chop_hz;
    let cycles = (t / period).floor();
    cycles * duty * period + (t - cycles * period).clamp(0.0, duty * period)
}

/// Many independent dwells of a 0/`step` square wave of the given duty chopped at 5 Hz for 10 periods, sampled
/// at 100 Hz on a detector clock unrelated to the chop, with 5 % of frames dropped, a
/// sloping baseline and white noise of `noise` per sample. Returns (I, |Z|, reported σ) per dwell.
fn lockin_trials(step: f64, duty: f64, noise: f64, trials: usize, seed: u64) -> Vec<(f64, f64, f64)> {
    use hotspot::reduce::lockin::{demodulate, FitSpec};
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let gauss = Normal::new(0.0, noise).unwrap();
    let (chop_hz, periods) = (5.0, 10.0);
    let spec = FitSpec { omega: 2.0 * std::f64::consts::PI * chop_hz, t_on: 0.0, order: 1, duty, harmonics: 9 };
    (0..trials)
        .map(|_| {
            let first_frame: f64 = rng.random_range(0.0..0.01);
            let (mut t, mut y) = (Vec::new(), Vec::new());
            let mut time = first_frame;
            while time < periods / chop_hz {
                if rng.random::<f64>() > 0.05 {
                    // Each sample integrates the source over the 10 ms around it, as a
                    // detector does; edges then show at their true, not quantised, times.
                    let lit = (on_time(time + 0.005, chop_hz, duty) - on_time(time - 0.005, chop_hz, duty)) / 0.01;
                    let baseline = 3.0 + 0.4 * time;
                    t.push(time);
                    y.push((baseline + step * lit + gauss.sample(&mut rng)) as f32);
                }
                time += 0.01;
            }
            let fit = demodulate(&t, &y, &spec, 0).unwrap();
            (fit.i, fit.amplitude(), fit.sigma)
        })
        .collect()
}

#[test]
fn in_phase_amplitudes_are_unbiased_at_per_dwell_snr_10_and_their_sigma_is_honest() {
    // 190 samples: σ_I ≈ noise · √(2/190) · π/2 ≈ 0.16 noise, so noise 0.62 gives SNR ≈ 10.
    let trials = lockin_trials(1.0, 0.5, 0.62, 3000, 41);
    let n = trials.len() as f64;
    let mean_i = trials.iter().map(|t| t.0).sum::<f64>() / n;
    let scatter = (trials.iter().map(|t| (t.0 - mean_i).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let reported = trials.iter().map(|t| t.2).sum::<f64>() / n;
    let snr = 1.0 / scatter;
    assert!((8.0..12.0).contains(&snr), "per-dwell SNR {snr}");
    assert!((mean_i - 1.0).abs() < 0.01, "amplitude bias {:+.4} (± {:.4})", mean_i - 1.0, scatter / n.sqrt());
    assert!((reported / scatter - 1.0).abs() < 0.05, "reported σ {reported} vs scatter {scatter}");
}

#[test]
fn at_bright_dwells_sigma_is_the_noise_not_the_square_wave_harmonics() {
    // Per-dwell SNR ≈ 300: the square wave's power beyond its fundamental (0.22 of the
    // step, rms) is 11× the noise; fitted as harmonics it leaves σ to the noise alone, so
    // σ matches that of noise-only dwells, whose scatter it reproduces.
    // At 50 % duty the square wave carries only odd harmonics; at 30 % the even ones too,
    // and they must be fitted as well.
    let mean = |values: &[f64]| values.iter().sum::<f64>() / values.len() as f64;
    for (duty, seed) in [(0.5, 47), (0.3, 57)] {
        let bright = lockin_trials(1.0, duty, 0.02, 1000, seed);
        let dark = lockin_trials(0.0, duty, 0.02, 1000, seed + 1);
        let sigma_bright = mean(&bright.iter().map(|t| t.2).collect::<Vec<_>>());
        let sigma_dark = mean(&dark.iter().map(|t| t.2).collect::<Vec<_>>());
        let scatter_dark = (mean(&dark.iter().map(|t| t.0 * t.0).collect::<Vec<_>>())).sqrt();
        assert!(
            (sigma_bright / sigma_dark - 1.0).abs() < 0.03,
            "duty {duty}: σ bright {sigma_bright} vs dark {sigma_dark}"
        );
        assert!(
            (sigma_dark / scatter_dark - 1.0).abs() < 0.05,
            "duty {duty}: σ {sigma_dark} vs scatter {scatter_dark}"
        );
        // The 10 ms integration passes the 5 Hz fundamental with sinc(π·5 Hz·10 ms).
        let x = std::f64::consts::PI * 5.0 * 0.01;
        let mean_i = mean(&bright.iter().map(|t| t.0).collect::<Vec<_>>());
        assert!((mean_i - x.sin() / x).abs() < 1e-3, "duty {duty}: in-phase mean {mean_i} vs {}", x.sin() / x);
    }
}

#[test]
fn at_low_snr_the_modulus_is_biased_and_the_in_phase_value_is_not() {
    // Per-dwell SNR ≈ 1.5: E|Z| ≈ A + σ²/(2A) noticeably above A; the in-phase mean stays at A.
    let trials = lockin_trials(1.0, 0.5, 4.1, 3000, 43);
    let n = trials.len() as f64;
    let mean_i = trials.iter().map(|t| t.0).sum::<f64>() / n;
    let mean_modulus = trials.iter().map(|t| t.1).sum::<f64>() / n;
    let sigma = trials.iter().map(|t| t.2).sum::<f64>() / n;
    assert!((mean_i - 1.0).abs() < 4.0 * sigma / n.sqrt(), "in-phase mean {mean_i} ± {}", sigma / n.sqrt());
    assert!(mean_modulus > 1.0 + 0.25 * sigma * sigma, "|Z| mean {mean_modulus} with σ {sigma}");
}
