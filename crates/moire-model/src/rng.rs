//! The counter-based random numbers of the project: sensor noise in the renderer, poses and
//! parameters in the bench and the dataset. A draw depends on `(seed, index, draw)` only, so it
//! is the same on every backend, thread count, shard and resume.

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
}
