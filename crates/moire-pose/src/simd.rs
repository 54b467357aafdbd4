//! The inner loops of the DTFT passes over a region, in [`LANES`] independent partial sums,
//! with their AVX2 copies (the cluster search's logarithm is [`moire_model::math::ln`]).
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

use moire_model::math::has_avx2;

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

/// The AVX2 copies: one `__m256d` per moment, the lanes' operations of the baseline.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::LANES;
    use super::whole_chunks;
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_setzero_pd, _mm256_storeu_pd,
    };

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
