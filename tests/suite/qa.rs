//! Channel QA against injected faults: a bright chopped source is neither a flux jump nor
//! a rail; clipped, jumping, NaN-bearing, constant and absurdly noisy channels are flagged.

use hotspot::reduce::qa::{check_channel, flag_noisy, Flag};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Ten minutes at 100 Hz of white noise σ = `noise`, with dwells of ten 5 Hz flashes of
/// height `chop` (0.1 s on, 0.1 s off) separated by 1 s moves.
fn channel(noise: f64, chop: f64, seed: u64) -> Vec<f32> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let gauss = Normal::new(0.0, noise).unwrap();
    (0..60_000)
        .map(|k| {
            let in_cycle = k % 300; // 2 s of chopping, then 1 s of moving
            let on = in_cycle < 200 && (in_cycle / 10) % 2 == 1;
            (5.0 + if on { chop } else { 0.0 } + gauss.sample(&mut rng)) as f32
        })
        .collect()
}

#[test]
fn a_bright_chopped_source_passes_qa() {
    let qa = check_channel(&channel(1.0, 30.0, 1));
    assert_eq!(qa.flag, None, "{qa:?}");
    assert_eq!(qa.jumps, 0);
    assert!((qa.sigma - 1.0).abs() < 0.1, "robust σ {}", qa.sigma);
}

#[test]
fn a_persistent_step_is_a_flux_jump() {
    let mut series = channel(1.0, 30.0, 2);
    for v in &mut series[31_234..] {
        *v += 60.0;
    }
    let qa = check_channel(&series);
    assert_eq!((qa.flag, qa.jumps), (Some(Flag::FluxJumps), 1), "{qa:?}");
}

#[test]
fn a_channel_clipped_at_its_rail_is_railed() {
    let mut series = channel(1.0, 30.0, 3);
    // The readout saturates: a third of the samples sit at the top of the range.
    let rail = 5.5f32;
    for v in &mut series {
        *v = v.min(rail);
    }
    let qa = check_channel(&series);
    assert_eq!(qa.flag, Some(Flag::Railed), "{qa:?}");
    assert!(qa.railed_fraction > 0.3);
}

#[test]
fn nan_and_constant_channels_are_flagged() {
    let mut series = channel(1.0, 0.0, 4);
    series[100] = f32::NAN;
    assert_eq!(check_channel(&series).flag, Some(Flag::NanBearing));
    assert_eq!(check_channel(&vec![3.0; 60_000]).flag, Some(Flag::Dead));
}

#[test]
fn only_the_absurdly_noisy_channel_of_an_array_is_flagged_noisy() {
    // Forty channels whose noise differs by ±20 %, as detectors do, and one 20× noisier.
    let mut qa: Vec<_> =
        (0..40u32).map(|k| check_channel(&channel(0.8 + 0.01 * f64::from(k), 10.0, 10 + u64::from(k)))).collect();
    qa.push(check_channel(&channel(20.0, 10.0, 99)));
    assert!(qa.iter().all(|q| q.flag.is_none()));
    flag_noisy(&mut qa);
    let noisy: Vec<usize> = (0..qa.len()).filter(|&k| qa[k].flag == Some(Flag::Noisy)).collect();
    assert_eq!(noisy, vec![40]);
}
