//! Elementary functions whose bits do not depend on the CPU or the C library: fdlibm's natural
//! logarithm and the cosine and sine of turns, each with an AVX2 copy that runs four values at
//! once with the same operations in the same order per lane (no fused multiply–add), and the
//! one CPU probe that chooses those copies.
//!
//! The renderer's noise draws ([`crate::rng::normal`]) take a logarithm and a cosine per draw,
//! tens of millions per photo; its pixel aperture rule near content edges takes ten phase
//! factors per pixel ([`sin_cos_turns_in_place`]); the estimator's cluster search takes a
//! logarithm per spectrum bin. The C library's functions are scalar, and their last bit is the
//! library's choice; these are within about an ulp of them (tested), four times wider, and the
//! same everywhere.

/// Whether this CPU has AVX2 (the standard library caches the test): the one test behind
/// every AVX2 copy of a kernel in the project, each of which gives the baseline build's bits.
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Natural logarithm by fdlibm's method (`x = 2^k·m`, `m ∈ [√½, √2)`, `ln m` from `s = f/(2 +
/// f)`, `f = m − 1`, by a degree-14 polynomial in `s`; error below 1 ulp) for positive normal
/// `x`, the standard library's `ln` otherwise. [`ln_in_place`] computes the same values four at
/// a time; both take the same operations in the same order, so the bits do not depend on the
/// CPU.
pub fn ln(x: f64) -> f64 {
    if !(f64::MIN_POSITIVE..=f64::MAX).contains(&x) {
        return x.ln();
    }
    let bits = x.to_bits();
    let m = f64::from_bits((bits & MANTISSA) | ONE_BITS);
    let e = f64::from_bits((bits >> 52) | TWO52_BITS) - TWO52 - 1023.0;
    let big = m > SQRT2;
    let m = if big { m * 0.5 } else { m };
    let k = e + if big { 1.0 } else { 0.0 };
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG[1] + w * (LG[3] + w * LG[5]));
    let t2 = z * (LG[0] + w * (LG[2] + w * (LG[4] + w * LG[6])));
    let r = t2 + t1;
    let hfsq = 0.5 * f * f;
    k * LN2_HI - ((hfsq - (s * (hfsq + r) + k * LN2_LO)) - f)
}

/// [`ln`] of every element, in place.
pub fn ln_in_place(v: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::ln_in_place(v)
        };
        return;
    }
    for x in v {
        *x = ln(*x);
    }
}

/// `cos 2πu` for finite `u` with `|u| < 2⁵⁰` (turns, so that the reduction is exact): `u` less
/// its nearest integer, times 4, split into the nearest quarter turn `n` and the rest `r`
/// (both exact), then fdlibm's sine and cosine kernels at `θ = r·π/2` (`|θ| ≤ π/4`), combined
/// by the quarter: `cos(nπ/2 + θ)`. Within about an ulp of `(2π·u).cos()`, and more accurate
/// than it for large `u` (no rounding of `2π·u`). The lanes of [`crate::rng::fill_normals`]
/// run the same operations.
pub fn cos_turns(u: f64) -> f64 {
    let (n, s, c) = quarter_kernels(u);
    quarter(n, s, c)
}

/// `(sin 2πu, cos 2πu)` by the reduction and kernels of [`cos_turns`] (the cosine is its
/// bits), the sine combined by the quarter as `sin(nπ/2 + θ)`. [`sin_cos_turns_in_place`]
/// computes the same values four at a time.
pub fn sin_cos_turns(u: f64) -> (f64, f64) {
    let (n, s, c) = quarter_kernels(u);
    (quarter_sin(n, s, c), quarter(n, s, c))
}

/// [`sin_cos_turns`] of every `u[i]` into `sin[i]`, `cos[i]` (the shortest of the three
/// lengths), four at a time where the CPU has AVX2 (the same bits).
pub fn sin_cos_turns_in_place(u: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    let len = u.len().min(sin.len()).min(cos.len());
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above); the three slices hold `len` values.
        unsafe {
            done = avx2::sin_cos_turns_in_place(&u[..len], &mut sin[..len], &mut cos[..len])
        };
    }
    for i in done..len {
        (sin[i], cos[i]) = sin_cos_turns(u[i]);
    }
}

/// The reduction of [`cos_turns`]: `u` less its nearest integer, times 4, split into the
/// nearest quarter turn `n` and the rest, and the sine and cosine kernels at `θ = rest·π/2`.
#[inline(always)]
fn quarter_kernels(u: f64) -> (f64, f64, f64) {
    let x = u - u.round_ties_even();
    let y = 4.0 * x;
    let n = y.round_ties_even();
    let theta = (y - n) * FRAC_PI_2;
    (n, kernel_sin(theta), kernel_cos(theta))
}

/// The quarter turn's factors for `n ∈ {−2, …, 2}`: `a = 1 − |n|` and `b = n·(1 − |a|)`, one of
/// them 0 and the other ±1, so that [`quarter`] and [`quarter_sin`] are exact and need no
/// branch.
#[inline(always)]
fn quarter_factors(n: f64) -> (f64, f64) {
    let a = 1.0 - n.abs();
    (a, n * (1.0 - a.abs()))
}

/// `sin(nπ/2 + θ)` from `s = sin θ`, `c = cos θ`: `a·s + b·c` ([`quarter_factors`]).
#[inline(always)]
fn quarter_sin(n: f64, s: f64, c: f64) -> f64 {
    let (a, b) = quarter_factors(n);
    a * s + b * c
}

/// `cos(nπ/2 + θ)` from `s = sin θ`, `c = cos θ`: `a·c − b·s` ([`quarter_factors`]), one of
/// the two products exactly zero and the other `±c` or `±s`, so the sum is exact.
#[inline(always)]
fn quarter(n: f64, s: f64, c: f64) -> f64 {
    let (a, b) = quarter_factors(n);
    a * c + (-b) * s
}

/// `c₀ + z·(c₁ + z·(c₂ + …))`.
#[inline(always)]
fn horner(z: f64, c: &[f64]) -> f64 {
    let mut acc = c[c.len() - 1];
    for &ck in c[..c.len() - 1].iter().rev() {
        acc = ck + z * acc;
    }
    acc
}

/// fdlibm's `__kernel_sin(θ, 0, 0)` on `|θ| ≤ π/4`.
#[inline(always)]
fn kernel_sin(x: f64) -> f64 {
    let z = x * x;
    let v = z * x;
    let r = horner(z, &S[1..]);
    x + v * (S[0] + z * r)
}

/// fdlibm's `__kernel_cos(θ, 0)` on `|θ| ≤ π/4` (the form that keeps `1 − θ²/2` exact).
#[inline(always)]
fn kernel_cos(x: f64) -> f64 {
    let z = x * x;
    let r = z * horner(z, &C);
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + z * r)
}

const MANTISSA: u64 = (1 << 52) - 1;
const ONE_BITS: u64 = 0x3ff0_0000_0000_0000;
const TWO52_BITS: u64 = 0x4330_0000_0000_0000;
const TWO52: f64 = 4_503_599_627_370_496.0;
const SQRT2: f64 = std::f64::consts::SQRT_2;
const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;
/// `ln 2` in two parts (fdlibm's `ln2_hi`, whose products with `k` are exact, and the rest).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
/// fdlibm's `Lg1`–`Lg7`.
const LG: [f64; 7] = [
    f64::from_bits(0x3fe5_5555_5555_5593),
    f64::from_bits(0x3fd9_9999_9997_fa04),
    f64::from_bits(0x3fd2_4924_9422_9359),
    f64::from_bits(0x3fcc_71c5_1d8e_78af),
    f64::from_bits(0x3fc7_4664_96cb_03de),
    f64::from_bits(0x3fc3_9a09_d078_c69f),
    f64::from_bits(0x3fc2_f112_df3e_5244),
];
/// fdlibm's `S1`–`S6` (`k_sin.c`).
const S: [f64; 6] = [
    f64::from_bits(0xbfc5_5555_5555_5549),
    f64::from_bits(0x3f81_1111_1110_f8a6),
    f64::from_bits(0xbf2a_01a0_19c1_61d5),
    f64::from_bits(0x3ec7_1de3_57b1_fe7d),
    f64::from_bits(0xbe5a_e5e6_8a2b_9ceb),
    f64::from_bits(0x3de5_d93a_5acf_d57c),
];
/// fdlibm's `C1`–`C6` (`k_cos.c`).
const C: [f64; 6] = [
    f64::from_bits(0x3fa5_5555_5555_554c),
    f64::from_bits(0xbf56_c16c_16c1_5177),
    f64::from_bits(0x3efa_01a0_19cb_1590),
    f64::from_bits(0xbe92_7e4f_809c_52ad),
    f64::from_bits(0x3e21_ee9e_bdb4_b1c4),
    f64::from_bits(0xbda8_fae9_be88_38d4),
];

/// The AVX2 copies: the lanes' operations of the scalar functions, in the same order.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(crate) mod avx2 {
    use super::{
        C, FRAC_PI_2, LG, LN2_HI, LN2_LO, MANTISSA, ONE_BITS, S, SQRT2, TWO52, TWO52_BITS,
    };
    use std::arch::x86_64::{
        __m256d, _CMP_GE_OQ, _CMP_GT_OQ, _CMP_LE_OQ, _MM_FROUND_NO_EXC, _MM_FROUND_TO_NEAREST_INT,
        _mm256_add_pd, _mm256_and_pd, _mm256_and_si256, _mm256_andnot_pd, _mm256_blendv_pd,
        _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_div_pd, _mm256_loadu_pd,
        _mm256_movemask_pd, _mm256_mul_pd, _mm256_or_si256, _mm256_round_pd, _mm256_set1_epi64x,
        _mm256_set1_pd, _mm256_srli_epi64, _mm256_storeu_pd, _mm256_sub_pd, _mm256_xor_pd,
    };

    const LANES: usize = 4;

    /// [`super::ln_in_place`]: four at a time where all four are positive normal numbers,
    /// [`super::ln`] one by one otherwise.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn ln_in_place(v: &mut [f64]) {
        let c = _mm256_set1_pd;
        let n = v.len() - v.len() % LANES;
        for i in (0..n).step_by(LANES) {
            // SAFETY: `i + LANES <= n <= v.len()`.
            let x = unsafe { _mm256_loadu_pd(v.as_ptr().add(i)) };
            let normal = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(x, c(f64::MIN_POSITIVE)),
                _mm256_cmp_pd::<_CMP_LE_OQ>(x, c(f64::MAX)),
            );
            if _mm256_movemask_pd(normal) != 0b1111 {
                for y in &mut v[i..i + LANES] {
                    *y = super::ln(*y);
                }
                continue;
            }
            let y = ln_normal(x);
            // SAFETY: `i + LANES <= v.len()`.
            unsafe { _mm256_storeu_pd(v.as_mut_ptr().add(i), y) };
        }
        for y in &mut v[n..] {
            *y = super::ln(*y);
        }
    }

    /// [`super::ln`] of four positive normal numbers.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn ln_normal(x: __m256d) -> __m256d {
        let c = _mm256_set1_pd;
        let (add, mul, sub) = (_mm256_add_pd, _mm256_mul_pd, _mm256_sub_pd);
        let bits = _mm256_castpd_si256(x);
        let m = _mm256_castsi256_pd(_mm256_or_si256(
            _mm256_and_si256(bits, _mm256_set1_epi64x(MANTISSA as i64)),
            _mm256_set1_epi64x(ONE_BITS as i64),
        ));
        let e = sub(
            sub(
                _mm256_castsi256_pd(_mm256_or_si256(
                    _mm256_srli_epi64::<52>(bits),
                    _mm256_set1_epi64x(TWO52_BITS as i64),
                )),
                c(TWO52),
            ),
            c(1023.0),
        );
        let big = _mm256_cmp_pd::<_CMP_GT_OQ>(m, c(SQRT2));
        let m = _mm256_blendv_pd(m, mul(m, c(0.5)), big);
        let k = add(e, _mm256_and_pd(big, c(1.0)));
        let f = sub(m, c(1.0));
        let s = _mm256_div_pd(f, add(c(2.0), f));
        let z = mul(s, s);
        let w = mul(z, z);
        let t1 = mul(w, add(c(LG[1]), mul(w, add(c(LG[3]), mul(w, c(LG[5]))))));
        let t2 = mul(
            z,
            add(
                c(LG[0]),
                mul(w, add(c(LG[2]), mul(w, add(c(LG[4]), mul(w, c(LG[6])))))),
            ),
        );
        let r = add(t2, t1);
        let hfsq = mul(mul(c(0.5), f), f);
        let inner = sub(hfsq, add(mul(s, add(hfsq, r)), mul(k, c(LN2_LO))));
        sub(mul(k, c(LN2_HI)), sub(inner, f))
    }

    /// [`super::cos_turns`] of four values.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn cos_turns(u: __m256d) -> __m256d {
        let (n, sn, cs) = quarter_kernels(u);
        let (a, b) = quarter_factors(n);
        quarter(a, b, sn, cs)
    }

    /// [`super::sin_cos_turns`] of four values.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn sin_cos_turns(u: __m256d) -> (__m256d, __m256d) {
        let (n, sn, cs) = quarter_kernels(u);
        let (a, b) = quarter_factors(n);
        let sin = _mm256_add_pd(_mm256_mul_pd(a, sn), _mm256_mul_pd(b, cs));
        (sin, quarter(a, b, sn, cs))
    }

    /// [`super::quarter`] per lane from the factors `a`, `b`: `a·c + (−b)·s`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn quarter(a: __m256d, b: __m256d, sn: __m256d, cs: __m256d) -> __m256d {
        let neg_b = _mm256_xor_pd(b, _mm256_set1_pd(-0.0));
        _mm256_add_pd(_mm256_mul_pd(a, cs), _mm256_mul_pd(neg_b, sn))
    }

    /// [`super::sin_cos_turns_in_place`] over whole groups of four; returns how many it did.
    ///
    /// # Safety
    /// The CPU has AVX2; the three slices have the same length.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn sin_cos_turns_in_place(
        u: &[f64],
        sin: &mut [f64],
        cos: &mut [f64],
    ) -> usize {
        let n4 = u.len() - u.len() % LANES;
        for i in (0..n4).step_by(LANES) {
            // SAFETY: `i + LANES <= n4 <= u.len()`, and the outputs are as long.
            unsafe {
                let (sv, cv) = sin_cos_turns(_mm256_loadu_pd(u.as_ptr().add(i)));
                _mm256_storeu_pd(sin.as_mut_ptr().add(i), sv);
                _mm256_storeu_pd(cos.as_mut_ptr().add(i), cv);
            }
        }
        n4
    }

    /// [`super::quarter_kernels`] per lane: the quarter `n` and the two kernels.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn quarter_kernels(u: __m256d) -> (__m256d, __m256d, __m256d) {
        let c = _mm256_set1_pd;
        let (add, mul, sub) = (_mm256_add_pd, _mm256_mul_pd, _mm256_sub_pd);
        const NEAREST: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
        let x = sub(u, _mm256_round_pd::<NEAREST>(u));
        let y = mul(c(4.0), x);
        let n = _mm256_round_pd::<NEAREST>(y);
        let x = mul(sub(y, n), c(FRAC_PI_2));
        let z = mul(x, x);
        // kernel_sin
        let v = mul(z, x);
        let r = horner(z, &S[1..]);
        let sn = add(x, mul(v, add(c(S[0]), mul(z, r))));
        // kernel_cos
        let r = mul(z, horner(z, &C));
        let hz = mul(c(0.5), z);
        let w = sub(c(1.0), hz);
        let cs = add(w, add(sub(sub(c(1.0), w), hz), mul(z, r)));
        (n, sn, cs)
    }

    /// [`super::quarter_factors`] per lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn quarter_factors(n: __m256d) -> (__m256d, __m256d) {
        let c = _mm256_set1_pd;
        let a = _mm256_sub_pd(c(1.0), _mm256_andnot_pd(c(-0.0), n));
        let b = _mm256_mul_pd(n, _mm256_sub_pd(c(1.0), _mm256_andnot_pd(c(-0.0), a)));
        (a, b)
    }

    /// [`super::horner`] per lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn horner(z: __m256d, c: &[f64]) -> __m256d {
        let mut acc = _mm256_set1_pd(c[c.len() - 1]);
        for &ck in c[..c.len() - 1].iter().rev() {
            acc = _mm256_add_pd(_mm256_set1_pd(ck), _mm256_mul_pd(z, acc));
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::uniform;

    /// The distance of `a` from `b` in ulps of `b`.
    fn ulps(a: f64, b: f64) -> f64 {
        let ulp = f64::from_bits(b.abs().to_bits() + 1) - b.abs();
        (a - b).abs() / ulp
    }

    #[test]
    fn ln_is_within_an_ulp_and_the_same_on_both_paths() {
        // Values of every magnitude, near √2 and powers of two, and the special values.
        let mut v: Vec<f64> = (0..20_000u64)
            .map(|i| {
                let mant = 1.0 + uniform(5, i, 0);
                mant * 2f64.powi((uniform(5, i, 1) * 1200.0) as i32 - 600)
            })
            .collect();
        for e in -1020..1020 {
            let p = 2f64.powi(e);
            v.extend([
                p,
                p * SQRT2,
                p * SQRT2 * (1.0 + f64::EPSILON),
                p * (1.0 - f64::EPSILON),
            ]);
        }
        v.extend([
            0.0,
            -1.0,
            f64::INFINITY,
            f64::NAN,
            1e-310,
            f64::MAX,
            f64::MIN_POSITIVE,
            1.0,
        ]);
        let scalar: Vec<f64> = v.iter().map(|&x| ln(x)).collect();
        let mut batch = v.clone();
        ln_in_place(&mut batch);
        for ((&x, &a), &b) in v.iter().zip(&scalar).zip(&batch) {
            assert_eq!(a.to_bits(), b.to_bits(), "ln({x:e}): {a:e} vs {b:e}");
            let reference = x.ln();
            if reference.is_finite() && reference != 0.0 {
                assert!(
                    ulps(a, reference) <= 1.0,
                    "ln({x:e}) = {a:e}, std {reference:e}"
                );
            } else {
                assert!(
                    a == reference || (a.is_nan() && reference.is_nan()),
                    "ln({x:e})"
                );
            }
        }
    }

    #[test]
    fn cos_turns_is_the_cosine_of_whole_turns() {
        // Exact at the quarter turns, even, and 1-periodic without rounding.
        for (u, c) in [
            (0.0, 1.0),
            (0.25, 0.0),
            (0.5, -1.0),
            (0.75, 0.0),
            (1.0, 1.0),
        ] {
            assert_eq!(cos_turns(u), c, "cos_turns({u})");
        }
        for i in 0..100_000u64 {
            let u = uniform(9, i, 0);
            let c = cos_turns(u);
            assert_eq!(c.to_bits(), cos_turns(-u).to_bits(), "even at {u}");
            let dyadic = (i % 4096) as f64 / 4096.0;
            assert_eq!(
                cos_turns(dyadic + 3.0).to_bits(),
                cos_turns(dyadic).to_bits()
            );
            // Against libm in radians: its own argument 2πu carries an absolute error of up
            // to half an ulp of the product (4.4e-16) plus 2π's rounding times u (2.4e-16·u),
            // which moves the cosine by as much.
            let reference = (std::f64::consts::TAU * u).cos();
            let tol = 4.5e-16 + 2.5e-16 * u + 2.0 * f64::EPSILON * reference.abs();
            assert!(
                (c - reference).abs() <= tol,
                "cos_turns({u}) = {c:e}, libm {reference:e}"
            );
        }
        // Where the cosine is far from zero the two agree to within about an ulp.
        let mut worst: f64 = 0.0;
        for i in 0..100_000u64 {
            let u = 0.1 * uniform(10, i, 0) - 0.05;
            worst = worst.max(ulps(cos_turns(u), (std::f64::consts::TAU * u).cos()));
        }
        assert!(worst <= 1.0, "worst {worst} ulp");
    }

    #[test]
    fn avx2_cos_turns_gives_the_scalar_bits() {
        #[cfg(target_arch = "x86_64")]
        {
            if !has_avx2() {
                eprintln!("skipped: this CPU has no AVX2");
                return;
            }
            use std::arch::x86_64::{_mm256_loadu_pd, _mm256_storeu_pd};
            let mut v: Vec<f64> = (0..40_000u64).map(|i| uniform(11, i, 0)).collect();
            v.extend([
                0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0, 1e-300,
            ]);
            v.extend([-0.3, 7.75, 1e6 + 0.1, 2f64.powi(-60)]);
            while !v.len().is_multiple_of(4) {
                v.push(0.5);
            }
            for chunk in v.chunks(4) {
                let mut out = [0.0; 4];
                #[allow(unsafe_code)]
                // SAFETY: the CPU has AVX2 (checked above); `chunk` and `out` hold 4 values.
                unsafe {
                    let y = avx2::cos_turns(_mm256_loadu_pd(chunk.as_ptr()));
                    _mm256_storeu_pd(out.as_mut_ptr(), y);
                }
                for (&u, o) in chunk.iter().zip(out) {
                    assert_eq!(o.to_bits(), cos_turns(u).to_bits(), "cos_turns({u:e})");
                }
            }
        }
    }

    #[test]
    fn sin_cos_turns_is_the_sine_and_cosine_of_whole_turns_on_both_paths() {
        // Exact at the quarter turns, odd and even, the cosine that of `cos_turns`.
        for (u, sn, cs) in [
            (0.0f64, 0.0, 1.0),
            (0.25, 1.0, 0.0),
            (0.5, 0.0, -1.0),
            (0.75, -1.0, 0.0),
            (-0.25, -1.0, 0.0),
        ] {
            let (a, b) = sin_cos_turns(u);
            assert!(a == sn && b == cs, "sin_cos_turns({u}) = ({a}, {b})");
        }
        let mut u: Vec<f64> = (0..40_000u64)
            .map(|i| 8.0 * uniform(12, i, 0) - 4.0)
            .collect();
        u.extend([
            0.125,
            0.375,
            0.625,
            0.875,
            1e-300,
            -0.3,
            7.75,
            1e6 + 0.1,
            2f64.powi(-60),
        ]);
        let (mut sin, mut cos) = (vec![0.0; u.len()], vec![0.0; u.len()]);
        sin_cos_turns_in_place(&u, &mut sin, &mut cos);
        for ((&x, &a), &b) in u.iter().zip(&sin).zip(&cos) {
            let (sa, ca) = sin_cos_turns(x);
            assert_eq!(
                (a.to_bits(), b.to_bits()),
                (sa.to_bits(), ca.to_bits()),
                "{x:e}"
            );
            assert_eq!(ca.to_bits(), cos_turns(x).to_bits(), "{x:e}");
            assert_eq!(
                sa.to_bits(),
                (-sin_cos_turns(-x).0).to_bits(),
                "odd at {x:e}"
            );
            // Against libm in radians, as for the cosine: the rounding of its argument 2πu
            // (half an ulp of the product, and 2π's own rounding times u) moves both.
            let arg = std::f64::consts::TAU * x;
            let (rs, rc) = arg.sin_cos();
            let half_ulp = 0.5 * (f64::from_bits(arg.abs().to_bits() + 1) - arg.abs());
            let tol = half_ulp + 2.5e-16 * x.abs() + 2.0 * f64::EPSILON;
            assert!((a - rs).abs() <= tol, "sin({x:e}) {a:e} vs {rs:e}");
            assert!((b - rc).abs() <= tol, "cos({x:e}) {b:e} vs {rc:e}");
        }
    }
}
