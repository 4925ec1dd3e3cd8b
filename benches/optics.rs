//! Rayleigh–Sommerfeld throughput: source × target pairs per second for a Gaussian field
//! propagated plane to plane, 128² → 128² and 256² → 256², on one thread and on all, with
//! the angular-spectrum propagation of the same field for scale. `cargo bench --bench
//! optics`; `HOTSPOT_BENCH_REPEATS` sets the repeats (default 3, medians reported).

use std::time::Instant;

use hotspot::beam::optics::angular;
use hotspot::beam::optics::field::Placement;
use hotspot::beam::optics::gaussian::GaussianMode;
use hotspot::beam::optics::rs::{propagate, Kernel};
use nalgebra::Vector3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repeats: usize = std::env::var("HOTSPOT_BENCH_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let mode = GaussianMode { waist: 0.02, wavelength: 922e-6 };
    let threads = rayon::current_num_threads();
    for n in [128usize, 256] {
        let pitch = 0.12 / n as f64;
        let source = mode.sampled(n, pitch, 0.0, Placement::identity());
        let targets: Vec<Vector3<f64>> = (0..n * n)
            .map(|k| {
                Vector3::new(((k % n) as f64 - n as f64 / 2.0) * pitch, ((k / n) as f64 - n as f64 / 2.0) * pitch, 0.5)
            })
            .collect();
        let pairs = (n * n * n * n) as f64;
        let mut rates = Vec::new();
        for (label, count) in [("1 thread", 1), ("all threads", threads)] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(count).build().expect("thread pool");
            let seconds = median(
                (0..repeats)
                    .map(|_| {
                        let start = Instant::now();
                        std::hint::black_box(
                            pool.install(|| propagate(&source, &targets, Kernel::Exact, &hotspot::progress::Silent)),
                        );
                        start.elapsed().as_secs_f64()
                    })
                    .collect(),
            );
            println!("RS {n}² → {n}², {label} ({count}): {seconds:.3} s, {:.3e} pairs/s", pairs / seconds);
            rates.push(pairs / seconds);
        }
        let start = Instant::now();
        std::hint::black_box(angular::propagate(&source, 0.5, 2));
        println!(
            "   speed-up on {threads} threads: {:.2}×; angular spectrum {n}² (padded 2×): {:.3} s",
            rates[1] / rates[0],
            start.elapsed().as_secs_f64()
        );
    }
}
