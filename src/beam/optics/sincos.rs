//! Batched sine and cosine written so the compiler can vectorise the loop (no calls, no
//! branches on data): Cody–Waite reduction by π/2 in three parts, then the classical
//! minimax polynomials on [−π/4, π/4] (coefficients from fdlibm's kernels), then the
//! quadrant taken from the bits of the rounded quotient. Accurate to a few ulp for
//! |x| < 2²⁰·π/2, the reach of the three-part reduction (phases k·r of millimetre waves
//! over tens of metres are ~10⁵ rad); beyond it the scalar library routine is used.

// The constants carry fdlibm's published digits; each rounds to the intended double.
#![allow(clippy::excessive_precision)]

const FRAC_2_PI: f64 = std::f64::consts::FRAC_2_PI;
/// π/2 = P1 + P2 + P3, P1 and P2 with trailing zero bits so n·P1, n·P2 are exact.
const P1: f64 = 1.570_796_326_734_125_614_17;
const P2: f64 = 6.077_100_506_303_965_976_6e-11;
const P3: f64 = 2.022_266_248_711_166_455_8e-21;
/// Adding 1.5·2⁵² rounds to the nearest integer and leaves it in the low mantissa bits.
const ROUNDER: f64 = 6_755_399_441_055_744.0;
const REACH: f64 = 1_647_099.0;

const S: [f64; 6] = [
    -1.666_666_666_666_663_243_48e-01,
    8.333_333_333_322_489_461_24e-03,
    -1.984_126_982_985_794_931_34e-04,
    2.755_731_370_707_006_767_89e-06,
    -2.505_076_025_340_686_341_95e-08,
    1.589_690_995_211_550_102_21e-10,
];
const C: [f64; 6] = [
    4.166_666_666_666_660_190_37e-02,
    -1.388_888_888_887_410_957_49e-03,
    2.480_158_728_947_672_941_78e-05,
    -2.755_731_435_139_066_330_35e-07,
    2.087_572_321_298_174_827_90e-09,
    -1.135_964_755_778_819_482_65e-11,
];

#[inline(always)]
fn kernel(x: f64) -> (f64, f64) {
    let t = x * FRAC_2_PI + ROUNDER;
    let quadrant = t.to_bits() & 3;
    let n = t - ROUNDER;
    let y = ((x - n * P1) - n * P2) - n * P3;
    let z = y * y;
    let sin = y + y * z * (S[0] + z * (S[1] + z * (S[2] + z * (S[3] + z * (S[4] + z * S[5])))));
    let cos = 1.0 - 0.5 * z + z * z * (C[0] + z * (C[1] + z * (C[2] + z * (C[3] + z * (C[4] + z * C[5])))));
    let (s, c) = if quadrant & 1 == 1 { (cos, -sin) } else { (sin, cos) };
    if quadrant & 2 == 2 {
        (-s, -c)
    } else {
        (s, c)
    }
}

/// Fills `sin[i]`, `cos[i]` with the sine and cosine of `x[i]`. Inlined into its
/// callers so it takes on their target features (the RS sum's AVX2 build).
#[inline(always)]
pub fn sin_cos_batch(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    for ((&x, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = kernel(x);
    }
    if x.iter().any(|v| v.abs() > REACH) {
        for ((&x, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            if x.abs() > REACH {
                (*s, *c) = x.sin_cos();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_library_to_a_few_ulp_across_the_reach() {
        let x: Vec<f64> = (0..200_001).map(|k| (f64::from(k) - 100_000.0) * 7.389_056_098_930_65).collect();
        let (mut s, mut c) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        sin_cos_batch(&x, &mut s, &mut c);
        let worst = x
            .iter()
            .zip(s.iter().zip(&c))
            .map(|(&x, (&s, &c))| {
                let (ls, lc) = x.sin_cos();
                (s - ls).abs().max((c - lc).abs())
            })
            .fold(0.0, f64::max);
        assert!(worst < 4e-16 * 8.0, "worst difference {worst}");
        // Beyond the reach the library value is used.
        let far = [1e7, -3e9];
        let (mut s, mut c) = ([0.0; 2], [0.0; 2]);
        sin_cos_batch(&far, &mut s, &mut c);
        assert_eq!((s[1], c[1]), (-3e9f64).sin_cos());
    }
}
