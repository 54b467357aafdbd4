//! The inner loops of the DTFT passes over a region, in [`LANES`] independent partial sums,
//! and the cluster search's logarithm, with their AVX2 copies.
//!
//! A DTFT evaluation is a pass over the centre part (a megasample per plane), and the
//! sub-bin refinement and the thumbnail's alias orders make dozens of them per photo. The
//! adds of one sum form a dependency chain, so each moment is summed in [`LANES`] lanes; the
//! baseline x86-64 build runs them two at a time (SSE2). The AVX2 copies run all four lanes
//! in one register with the same operations in the same order per lane (no fused
//! multiply–add), so they give the baseline's bits and an estimate does not depend on the
//! CPU; `avx2_copies_give_the_baseline_bits` checks it.

/// Independent partial sums per accumulated moment in the DTFT loops.
const LANES: usize = 4;

/// Whether this CPU has AVX2 (the standard library caches the test).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The six moments of one row against the kernel `er + i·ei` at offsets `xs`: `Σ v·er`,
/// `Σ v·ei`, `Σ v·er·x`, `Σ v·ei·x`, `Σ v·er·x²`, `Σ v·ei·x²`, each summed in [`LANES`] lanes
/// over the row's whole chunks (lane `l` takes the samples `l mod LANES`), the lanes added in
/// order, then the tail sample by sample.
pub(crate) fn row_moments(row: &[f64], xs: &[f64], er: &[f64], ei: &[f64]) -> [f64; 6] {
    #[cfg(target_arch = "x86_64")]
    let lanes = if has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::row_moments(row, xs, er, ei)
        }
    } else {
        row_moments_lanes(row, xs, er, ei)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let lanes = row_moments_lanes(row, xs, er, ei);
    let mut acc = lanes.map(|l| l.iter().sum::<f64>());
    let n = whole_chunks(&[row.len(), xs.len(), er.len(), ei.len()]);
    for (((&v, &xp), &c), &sn) in row[n..].iter().zip(&xs[n..]).zip(&er[n..]).zip(&ei[n..]) {
        let (a, b) = (v * c, v * sn);
        acc[0] += a;
        acc[1] += b;
        acc[2] += a * xp;
        acc[3] += b * xp;
        acc[4] += a * (xp * xp);
        acc[5] += b * (xp * xp);
    }
    acc
}

/// The two sums `Σ v·er`, `Σ v·ei` of one row, summed as [`row_moments`] sums its moments.
pub(crate) fn row_dtft(row: &[f64], er: &[f64], ei: &[f64]) -> [f64; 2] {
    #[cfg(target_arch = "x86_64")]
    let lanes = if has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            avx2::row_dtft(row, er, ei)
        }
    } else {
        row_dtft_lanes(row, er, ei)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let lanes = row_dtft_lanes(row, er, ei);
    let mut acc = lanes.map(|l| l.iter().sum::<f64>());
    let n = whole_chunks(&[row.len(), er.len(), ei.len()]);
    for ((&v, &c), &sn) in row[n..].iter().zip(&er[n..]).zip(&ei[n..]) {
        acc[0] += v * c;
        acc[1] += v * sn;
    }
    acc
}

/// Whole [`LANES`]-chunks of the shortest of `n` slices, in samples.
fn whole_chunks(lens: &[usize]) -> usize {
    let n = lens.iter().copied().min().unwrap_or(0);
    n - n % LANES
}

/// `v`'s whole [`LANES`]-chunks.
fn chunks(v: &[f64]) -> &[[f64; LANES]] {
    v.as_chunks::<LANES>().0
}

/// [`row_moments`] on the baseline.
fn row_moments_lanes(row: &[f64], xs: &[f64], er: &[f64], ei: &[f64]) -> [[f64; LANES]; 6] {
    let mut lanes = [[0.0f64; LANES]; 6];
    let quads = chunks(row)
        .iter()
        .zip(chunks(xs))
        .zip(chunks(er).iter().zip(chunks(ei)));
    for ((v, xp), (c, sn)) in quads {
        for l in 0..LANES {
            let (a, b) = (v[l] * c[l], v[l] * sn[l]);
            let x2 = xp[l] * xp[l];
            lanes[0][l] += a;
            lanes[1][l] += b;
            lanes[2][l] += a * xp[l];
            lanes[3][l] += b * xp[l];
            lanes[4][l] += a * x2;
            lanes[5][l] += b * x2;
        }
    }
    lanes
}

/// [`row_dtft`] on the baseline.
fn row_dtft_lanes(row: &[f64], er: &[f64], ei: &[f64]) -> [[f64; LANES]; 2] {
    let mut lanes = [[0.0f64; LANES]; 2];
    for (v, (c, sn)) in chunks(row).iter().zip(chunks(er).iter().zip(chunks(ei))) {
        for l in 0..LANES {
            lanes[0][l] += v[l] * c[l];
            lanes[1][l] += v[l] * sn[l];
        }
    }
    lanes
}

/// Natural logarithm by fdlibm's method (`x = 2^k·m`, `m ∈ [√½, √2)`, `ln m` from `s = f/(2 +
/// f)`, `f = m − 1`, by a degree-14 polynomial in `s`; error below 1 ulp) for positive normal
/// `x`, the standard library's `ln` otherwise. [`ln_in_place`] computes the same values four at
/// a time; both take the same operations in the same order, so the bits do not depend on the
/// CPU.
pub(crate) fn ln(x: f64) -> f64 {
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
pub(crate) fn ln_in_place(v: &mut [f64]) {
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

const MANTISSA: u64 = (1 << 52) - 1;
const ONE_BITS: u64 = 0x3ff0_0000_0000_0000;
const TWO52_BITS: u64 = 0x4330_0000_0000_0000;
const TWO52: f64 = 4_503_599_627_370_496.0;
const SQRT2: f64 = std::f64::consts::SQRT_2;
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

/// The AVX2 copies: one `__m256d` per moment, the lanes' operations of the baseline.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::whole_chunks;
    use super::{LANES, LG, LN2_HI, LN2_LO, MANTISSA, ONE_BITS, SQRT2, TWO52, TWO52_BITS};
    use std::arch::x86_64::{
        __m256d, _CMP_GE_OQ, _CMP_GT_OQ, _CMP_LE_OQ, _mm256_add_pd, _mm256_and_pd,
        _mm256_and_si256, _mm256_blendv_pd, _mm256_castpd_si256, _mm256_castsi256_pd,
        _mm256_cmp_pd, _mm256_div_pd, _mm256_loadu_pd, _mm256_movemask_pd, _mm256_mul_pd,
        _mm256_or_si256, _mm256_set1_epi64x, _mm256_set1_pd, _mm256_setzero_pd, _mm256_srli_epi64,
        _mm256_storeu_pd, _mm256_sub_pd,
    };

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
            let x = unsafe { load(v, i) };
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
            let bits = _mm256_castpd_si256(x);
            let m = _mm256_castsi256_pd(_mm256_or_si256(
                _mm256_and_si256(bits, _mm256_set1_epi64x(MANTISSA as i64)),
                _mm256_set1_epi64x(ONE_BITS as i64),
            ));
            let e = _mm256_sub_pd(
                _mm256_sub_pd(
                    _mm256_castsi256_pd(_mm256_or_si256(
                        _mm256_srli_epi64::<52>(bits),
                        _mm256_set1_epi64x(TWO52_BITS as i64),
                    )),
                    c(TWO52),
                ),
                c(1023.0),
            );
            let big = _mm256_cmp_pd::<_CMP_GT_OQ>(m, c(SQRT2));
            let m = _mm256_blendv_pd(m, _mm256_mul_pd(m, c(0.5)), big);
            let k = _mm256_add_pd(e, _mm256_and_pd(big, c(1.0)));
            let f = _mm256_sub_pd(m, c(1.0));
            let s = _mm256_div_pd(f, _mm256_add_pd(c(2.0), f));
            let z = _mm256_mul_pd(s, s);
            let w = _mm256_mul_pd(z, z);
            let (add, mul) = (_mm256_add_pd, _mm256_mul_pd);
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
            let inner = _mm256_sub_pd(hfsq, add(mul(s, add(hfsq, r)), mul(k, c(LN2_LO))));
            let y = _mm256_sub_pd(mul(k, c(LN2_HI)), _mm256_sub_pd(inner, f));
            // SAFETY: `i + LANES <= v.len()`.
            unsafe { _mm256_storeu_pd(v.as_mut_ptr().add(i), y) };
        }
        for y in &mut v[n..] {
            *y = super::ln(*y);
        }
    }

    /// Lanes `i..i + LANES` of `v`.
    ///
    /// # Safety
    /// `i + LANES <= v.len()`, and the CPU has AVX2.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn load(v: &[f64], i: usize) -> __m256d {
        debug_assert!(i + LANES <= v.len());
        // SAFETY: the caller keeps `i + LANES` within `v`.
        unsafe { _mm256_loadu_pd(v.as_ptr().add(i)) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(v: __m256d) -> [f64; LANES] {
        let mut out = [0.0; LANES];
        // SAFETY: `out` holds LANES f64.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        out
    }

    /// [`super::row_moments`].
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn row_moments(
        row: &[f64],
        xs: &[f64],
        er: &[f64],
        ei: &[f64],
    ) -> [[f64; LANES]; 6] {
        let n = whole_chunks(&[row.len(), xs.len(), er.len(), ei.len()]);
        let z = _mm256_setzero_pd();
        let mut s = [z; 6];
        for i in (0..n).step_by(LANES) {
            // SAFETY: `i + LANES <= n`, within every slice.
            let (v, xp, c, sn) = unsafe { (load(row, i), load(xs, i), load(er, i), load(ei, i)) };
            let (a, b) = (_mm256_mul_pd(v, c), _mm256_mul_pd(v, sn));
            let x2 = _mm256_mul_pd(xp, xp);
            s[0] = _mm256_add_pd(s[0], a);
            s[1] = _mm256_add_pd(s[1], b);
            s[2] = _mm256_add_pd(s[2], _mm256_mul_pd(a, xp));
            s[3] = _mm256_add_pd(s[3], _mm256_mul_pd(b, xp));
            s[4] = _mm256_add_pd(s[4], _mm256_mul_pd(a, x2));
            s[5] = _mm256_add_pd(s[5], _mm256_mul_pd(b, x2));
        }
        s.map(|v| store(v))
    }

    /// [`super::row_dtft`].
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn row_dtft(row: &[f64], er: &[f64], ei: &[f64]) -> [[f64; LANES]; 2] {
        let n = whole_chunks(&[row.len(), er.len(), ei.len()]);
        let z = _mm256_setzero_pd();
        let (mut sa, mut sb) = (z, z);
        for i in (0..n).step_by(LANES) {
            // SAFETY: `i + LANES <= n`, within every slice.
            let (v, c, sn) = unsafe { (load(row, i), load(er, i), load(ei, i)) };
            sa = _mm256_add_pd(sa, _mm256_mul_pd(v, c));
            sb = _mm256_add_pd(sb, _mm256_mul_pd(v, sn));
        }
        [store(sa), store(sb)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_is_within_an_ulp_and_the_same_on_both_paths() {
        // Powers of every magnitude a spectrum holds, values near √2 and powers of two, and
        // the special values.
        let mut v: Vec<f64> = Vec::new();
        let mut rng = crate::testutil::XorShift(0x2545_f491_4f6c_dd1d);
        for _ in 0..20_000 {
            let mant = 1.0 + rng.uniform();
            v.push(mant * 2f64.powi((rng.next_u64() % 1200) as i32 - 600));
        }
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
                let ulp = f64::from_bits(reference.abs().to_bits() + 1) - reference.abs();
                assert!(
                    (a - reference).abs() <= ulp,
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
    fn avx2_copies_give_the_baseline_bits() {
        if !has_avx2() {
            eprintln!("skipped: this CPU has no AVX2");
            return;
        }
        // Odd lengths (a tail summed after the lanes), values of every magnitude and sign.
        for w in [1usize, 4, 7, 37, 1008] {
            let noise = |seed: u64| -> Vec<f64> {
                let mut rng = crate::testutil::XorShift(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15));
                (0..w)
                    .map(|_| (rng.uniform() - 0.5) * 10f64.powi((rng.next_u64() % 7) as i32 - 3))
                    .collect()
            };
            let (row, xs, er, ei) = (noise(1), noise(2), noise(3), noise(4));
            #[allow(unsafe_code)]
            // SAFETY: the CPU has AVX2 (checked above).
            let (m, d) = unsafe {
                (
                    avx2::row_moments(&row, &xs, &er, &ei),
                    avx2::row_dtft(&row, &er, &ei),
                )
            };
            let bits =
                |v: &[[f64; LANES]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&m),
                bits(&row_moments_lanes(&row, &xs, &er, &ei)),
                "w = {w}"
            );
            assert_eq!(bits(&d), bits(&row_dtft_lanes(&row, &er, &ei)), "w = {w}");
        }
    }
}
