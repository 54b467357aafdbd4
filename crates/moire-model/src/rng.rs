//! The counter-based random numbers of the project: sensor noise in the renderer, poses and
//! parameters in the bench and the dataset. A draw depends on `(seed, index, draw)` only, so it
//! is the same on every backend, thread count, shard and resume, and on every CPU: the
//! normals' logarithm and cosine are the project's own ([`crate::math`]), and
//! [`fill_normals`]' four-lane copy gives the bits of [`normal`].

use crate::math;

/// Uniform draw in (0, 1) keyed by `(seed, index, draw)` (a splitmix64-style hash; `index` is
/// a pixel, photo or job, `draw` the quantity drawn).
pub fn uniform(seed: u64, index: u64, draw: u64) -> f64 {
    let mut z =
        seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ draw.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Standard normal draw keyed by `(seed, index, draw)`: Box–Muller,
/// `√(−2 ln u₁) · cos 2πu₂`, on the uniforms of draws `2·draw` and `2·draw + 1`.
pub fn normal(seed: u64, index: u64, draw: u64) -> f64 {
    let (r, u2) = box_muller(seed, index, draw);
    r * math::cos_turns(u2)
}

/// The Box–Muller radius `√(−2 ln u₁)` and angle `u₂` (turns) of draw `(seed, index, draw)`.
#[inline(always)]
fn box_muller(seed: u64, index: u64, draw: u64) -> (f64, f64) {
    let u1 = uniform(seed, index, 2 * draw);
    let u2 = uniform(seed, index, 2 * draw + 1);
    ((-2.0 * math::ln(u1)).sqrt(), u2)
}

/// The two standard normals of one Box–Muller draw keyed by `(seed, index, draw)`:
/// `(√(−2 ln u₁) · cos 2πu₂, √(−2 ln u₁) · sin 2πu₂)`, independent; the first is
/// [`normal`]'s bits. Two quantities drawn per pixel take one logarithm and one reduction.
pub fn normal_pair(seed: u64, index: u64, draw: u64) -> (f64, f64) {
    let (r, u2) = box_muller(seed, index, draw);
    let (s, c) = math::sin_cos_turns(u2);
    (r * c, r * s)
}

/// `(first[i], second[i]) = normal_pair(seed, first_index + i, draw)` over the shorter of the
/// two slices, four at a time where the CPU has AVX2 (the same bits).
pub fn fill_normal_pairs(
    seed: u64,
    first_index: u64,
    draw: u64,
    first: &mut [f64],
    second: &mut [f64],
) {
    let len = first.len().min(second.len());
    let (first, second) = (&mut first[..len], &mut second[..len]);
    #[cfg(target_arch = "x86_64")]
    if math::has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::fill_normal_pairs(seed, first_index, draw, first, second)
        };
        return;
    }
    for (i, (a, b)) in first.iter_mut().zip(second.iter_mut()).enumerate() {
        (*a, *b) = normal_pair(seed, first_index + i as u64, draw);
    }
}

/// `out[i] = uniform(seed, indices[i], draw)` over the shorter of the two slices: four at a
/// time where the CPU has AVX2 (the same bits). For draws at scattered indices (the pixels of
/// a row that need one).
pub fn fill_uniforms_at(seed: u64, draw: u64, indices: &[u64], out: &mut [f64]) {
    let len = indices.len().min(out.len());
    let (indices, out) = (&indices[..len], &mut out[..len]);
    #[cfg(target_arch = "x86_64")]
    if math::has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::fill_uniforms_at(seed, draw, indices, out)
        };
        return;
    }
    for (u, &i) in out.iter_mut().zip(indices) {
        *u = uniform(seed, i, draw);
    }
}

/// `out[i] = normal(seed, first_index + i, draw)`: four at a time where the CPU has AVX2 (the
/// same bits), one by one otherwise. A row of pixels in one call.
pub fn fill_normals(seed: u64, first_index: u64, draw: u64, out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if math::has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::fill_normals(seed, first_index, draw, out)
        };
        return;
    }
    for (i, z) in out.iter_mut().enumerate() {
        *z = normal(seed, first_index + i as u64, draw);
    }
}

/// The lanes of [`fill_normals`]: the hash in 64-bit integer lanes (the products from 32-bit
/// halves, exact), the conversion to `f64` from the two halves (exact below 2⁵³), then the
/// scalar's floating-point operations.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use crate::math::avx2::{cos_turns, ln_normal, sin_cos_turns};
    use std::arch::x86_64::{
        __m256d, __m256i, _mm256_add_epi64, _mm256_add_pd, _mm256_and_si256, _mm256_castsi256_pd,
        _mm256_mul_epu32, _mm256_mul_pd, _mm256_or_si256, _mm256_set_epi64x, _mm256_set1_epi64x,
        _mm256_set1_pd, _mm256_slli_epi64, _mm256_sqrt_pd, _mm256_srli_epi64, _mm256_storeu_pd,
        _mm256_sub_pd, _mm256_xor_si256,
    };

    /// The low 64 bits of `a · b` per lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn mul64(a: __m256i, b: __m256i) -> __m256i {
        let lo = _mm256_mul_epu32(a, b);
        let cross = _mm256_add_epi64(
            _mm256_mul_epu32(_mm256_srli_epi64::<32>(a), b),
            _mm256_mul_epu32(a, _mm256_srli_epi64::<32>(b)),
        );
        _mm256_add_epi64(lo, _mm256_slli_epi64::<32>(cross))
    }

    /// [`super::uniform`] of four indices.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn uniform(seed: u64, index: __m256i, draw: u64) -> __m256d {
        let k = |v: u64| _mm256_set1_epi64x(v as i64);
        let xor = _mm256_xor_si256;
        let mut z = xor(
            k(seed ^ draw.wrapping_mul(0xD1B5_4A32_D192_ED03)),
            mul64(index, k(0x9E37_79B9_7F4A_7C15)),
        );
        for _ in 0..2 {
            z = _mm256_add_epi64(z, k(0x9E37_79B9_7F4A_7C15));
            z = mul64(xor(z, _mm256_srli_epi64::<30>(z)), k(0xBF58_476D_1CE4_E5B9));
            z = mul64(xor(z, _mm256_srli_epi64::<27>(z)), k(0x94D0_49BB_1331_11EB));
            z = xor(z, _mm256_srli_epi64::<31>(z));
        }
        let x = _mm256_srli_epi64::<11>(z);
        // x < 2⁵³ as f64: each 32-bit half through the 2⁵² bias, then hi·2³² + lo (exact).
        let bias = _mm256_set1_pd(4_503_599_627_370_496.0);
        let half = |h: __m256i| {
            _mm256_sub_pd(
                _mm256_castsi256_pd(_mm256_or_si256(h, k(0x4330_0000_0000_0000))),
                bias,
            )
        };
        let hi = half(_mm256_srli_epi64::<32>(x));
        let lo = half(_mm256_and_si256(x, k(0xFFFF_FFFF)));
        let f = _mm256_add_pd(_mm256_mul_pd(hi, _mm256_set1_pd(4_294_967_296.0)), lo);
        _mm256_mul_pd(
            _mm256_add_pd(f, _mm256_set1_pd(0.5)),
            _mm256_set1_pd(1.0 / (1u64 << 53) as f64),
        )
    }

    /// [`super::box_muller`] of the four indices from `first`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn box_muller(seed: u64, first: u64, draw: u64) -> (__m256d, __m256d) {
        let b = first as i64;
        let index = _mm256_set_epi64x(b + 3, b + 2, b + 1, b);
        let u1 = uniform(seed, index, 2 * draw);
        let u2 = uniform(seed, index, 2 * draw + 1);
        let r = _mm256_sqrt_pd(_mm256_mul_pd(_mm256_set1_pd(-2.0), ln_normal(u1)));
        (r, u2)
    }

    /// [`super::fill_uniforms_at`].
    ///
    /// # Safety
    /// The CPU has AVX2; `indices` and `out` have the same length.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn fill_uniforms_at(seed: u64, draw: u64, indices: &[u64], out: &mut [f64]) {
        let n = out.len() - out.len() % 4;
        for i in (0..n).step_by(4) {
            let ix = |k: usize| indices[i + k] as i64;
            let u = uniform(seed, _mm256_set_epi64x(ix(3), ix(2), ix(1), ix(0)), draw);
            // SAFETY: `i + 4 <= n <= out.len()`.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr().add(i), u) };
        }
        for i in n..out.len() {
            out[i] = super::uniform(seed, indices[i], draw);
        }
    }

    /// [`super::fill_normals`].
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn fill_normals(seed: u64, first_index: u64, draw: u64, out: &mut [f64]) {
        let n = out.len() - out.len() % 4;
        for i in (0..n).step_by(4) {
            let (r, u2) = box_muller(seed, first_index.wrapping_add(i as u64), draw);
            let z = _mm256_mul_pd(r, cos_turns(u2));
            // SAFETY: `i + 4 <= n <= out.len()`.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr().add(i), z) };
        }
        for (i, z) in out.iter_mut().enumerate().skip(n) {
            *z = super::normal(seed, first_index + i as u64, draw);
        }
    }

    /// [`super::fill_normal_pairs`].
    ///
    /// # Safety
    /// The CPU has AVX2; `first` and `second` have the same length.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn fill_normal_pairs(
        seed: u64,
        first_index: u64,
        draw: u64,
        first: &mut [f64],
        second: &mut [f64],
    ) {
        let n = first.len() - first.len() % 4;
        for i in (0..n).step_by(4) {
            let (r, u2) = box_muller(seed, first_index.wrapping_add(i as u64), draw);
            let (s, c) = sin_cos_turns(u2);
            // SAFETY: `i + 4 <= n <= first.len() == second.len()`.
            unsafe {
                _mm256_storeu_pd(first.as_mut_ptr().add(i), _mm256_mul_pd(r, c));
                _mm256_storeu_pd(second.as_mut_ptr().add(i), _mm256_mul_pd(r, s));
            }
        }
        for i in n..first.len() {
            (first[i], second[i]) = super::normal_pair(seed, first_index + i as u64, draw);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_uniform_keyed_and_never_zero_or_one() {
        let n = 20_000;
        let v: Vec<f64> = (0..n).map(|i| uniform(3, i, 1)).collect();
        assert!(v.iter().all(|x| *x > 0.0 && *x < 1.0));
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.003, "{var}");
        assert_eq!(uniform(3, 7, 1), uniform(3, 7, 1));
        assert_ne!(uniform(3, 7, 1), uniform(3, 7, 2));
        assert_ne!(uniform(3, 7, 1), uniform(4, 7, 1));
    }

    #[test]
    fn scattered_uniforms_give_the_bits_of_single_draws() {
        // Tails past the four-lane chunks, indices out of order and across 2³².
        for len in [1usize, 4, 7, 37] {
            let idx: Vec<u64> = (0..len as u64)
                .map(|i| (i * 7919) ^ (i << 33) ^ u64::MAX.wrapping_mul(i & 1))
                .collect();
            let mut out = vec![0.0; len];
            fill_uniforms_at(0xDEAD_BEEF, 1000, &idx, &mut out);
            for (u, &i) in out.iter().zip(&idx) {
                assert_eq!(
                    u.to_bits(),
                    uniform(0xDEAD_BEEF, i, 1000).to_bits(),
                    "index {i}"
                );
            }
        }
    }

    #[test]
    fn row_normals_give_the_bits_of_single_draws() {
        // Lengths with and without a tail past the four-lane chunks; an index range that
        // crosses 2³² (the lanes' 64-bit products are built from 32-bit halves).
        for (first, len) in [
            (0u64, 1usize),
            (5, 7),
            (1 << 32 | 3, 37),
            (u64::MAX - 20, 16),
        ] {
            let mut row = vec![0.0; len];
            fill_normals(0xDEAD_BEEF, first, 3, &mut row);
            for (i, z) in row.iter().enumerate() {
                let one = normal(0xDEAD_BEEF, first.wrapping_add(i as u64), 3);
                assert_eq!(z.to_bits(), one.to_bits(), "index {first} + {i}");
            }
        }
    }

    #[test]
    fn normal_pairs_are_two_independent_normals_with_the_bits_of_single_draws() {
        for (first, len) in [
            (0u64, 1usize),
            (5, 7),
            (1 << 32 | 3, 37),
            (u64::MAX - 20, 16),
        ] {
            let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
            fill_normal_pairs(0xDEAD_BEEF, first, 3, &mut a, &mut b);
            for i in 0..len {
                let idx = first.wrapping_add(i as u64);
                let (c, s) = normal_pair(0xDEAD_BEEF, idx, 3);
                assert_eq!(a[i].to_bits(), c.to_bits(), "index {first} + {i}");
                assert_eq!(b[i].to_bits(), s.to_bits(), "index {first} + {i}");
                assert_eq!(c.to_bits(), normal(0xDEAD_BEEF, idx, 3).to_bits());
            }
        }
        // The sine half: unit variance, zero mean, uncorrelated with the cosine half
        // (n = 200 000: standard errors 0.0022 for the mean and the correlation, 0.0032 for
        // the variance).
        let n = 200_000u64;
        let (mut s, mut s2, mut sc) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let (c, z) = normal_pair(9, i, 2);
            s += z;
            s2 += z * z;
            sc += z * c;
        }
        let nf = n as f64;
        let (m, v, corr) = (s / nf, s2 / nf - (s / nf).powi(2), sc / nf);
        assert!(m.abs() < 0.01, "mean {m}");
        assert!((v - 1.0).abs() < 0.015, "variance {v}");
        assert!(corr.abs() < 0.01, "correlation {corr}");
    }

    #[test]
    fn normals_are_the_libm_box_muller_to_round_off() {
        // The same draws as Box–Muller with the C library's ln and cos, to round-off: a
        // photo's DN, rounded from them, come out the same unless a value lies within
        // ~1e-14 of a rounding boundary. The C library's cosine takes 2πu rounded, an
        // absolute error of up to 4.4e-16 + 2.4e-16·u in the angle, which the radius r
        // scales.
        let mut worst: f64 = 0.0;
        let (mut s, mut s2) = (0.0, 0.0);
        let n = 200_000u64;
        for i in 0..n {
            let (u1, u2) = (uniform(1, i, 8), uniform(1, i, 9));
            let libm = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            let z = normal(1, i, 4);
            let r = (-2.0 * u1.ln()).sqrt();
            let tol = r * (4.5e-16 + 2.5e-16 * u2) + 4.0 * f64::EPSILON * libm.abs();
            worst = worst.max((z - libm).abs() / tol);
            s += z;
            s2 += z * z;
        }
        assert!(worst <= 1.0, "worst difference {worst} of the tolerance");
        let (m, v) = (s / n as f64, s2 / n as f64 - (s / n as f64).powi(2));
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01, "mean {m} var {v}");
    }
}
