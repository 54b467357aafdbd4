//! The counter-based random numbers of the project: sensor noise in the renderer, poses and
//! parameters in the bench and the dataset. A draw depends on `(seed, index, draw)` only, so it
//! is the same on every backend, thread count, shard and resume.

/// The 64 random bits keyed by `(seed, index, draw)` (a splitmix64-style hash; `index` is a
/// pixel, photo or job, `draw` the quantity drawn).
pub fn bits(seed: u64, index: u64, draw: u64) -> u64 {
    let mut z =
        seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ draw.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// The top 53 of `b`'s bits as a number in (0, 1) (never 0 or 1: a logarithm of it is finite).
pub fn unit(b: u64) -> f64 {
    ((b >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Uniform draw in (0, 1) keyed by `(seed, index, draw)`: [`unit`] of [`bits`].
pub fn uniform(seed: u64, index: u64, draw: u64) -> f64 {
    unit(bits(seed, index, draw))
}

/// Standard normal draw keyed by `(seed, index, draw)`: the ziggurat method (Marsaglia & Tsang
/// 2000) on 256 layers of equal area under `exp(−x²/2)`, the base layer holding the tail beyond
/// `R` (sampled exactly, Marsaglia 1964). About 99 % of draws take one [`bits`] call, a table
/// look-up and a compare, no logarithm or cosine: the sensor draws four normals per pixel, so
/// their cost is most of the noise chain's. The attempts of draw `d` use the draw counters
/// `d·2³² + j`, so distinct draws never share bits.
pub fn normal(seed: u64, index: u64, draw: u64) -> f64 {
    let z = ziggurat();
    let mut counter = draw << 32;
    let mut next = || {
        counter += 1;
        bits(seed, index, counter - 1)
    };
    loop {
        let b = next();
        let layer = (b & 0xFF) as usize;
        let sign = if b & 0x100 == 0 { 1.0 } else { -1.0 };
        // 53 bits disjoint from the layer's and the sign's, in [0, 1).
        let x = (b >> 11) as f64 * (1.0 / (1u64 << 53) as f64) * z.x[layer];
        if x < z.x[layer + 1] {
            return sign * x;
        }
        if layer == 0 {
            loop {
                let a = -unit(next()).ln() / ZIGGURAT_R;
                let c = -unit(next()).ln();
                if 2.0 * c > a * a {
                    return sign * (ZIGGURAT_R + a);
                }
            }
        }
        let y = z.f[layer] + unit(next()) * (z.f[layer + 1] - z.f[layer]);
        if y < (-0.5 * x * x).exp() {
            return sign * x;
        }
    }
}

/// Right edge of the ziggurat's base rectangle (the tail starts there), for 256 layers.
const ZIGGURAT_R: f64 = 3.654_152_885_361_008_8;
/// Area of each layer under `exp(−x²/2)`: `R·exp(−R²/2)` plus the tail's area beyond `R`.
const ZIGGURAT_V: f64 = 4.928_673_233_99e-3;

/// The layers' right edges `x[0] = V/f(R)` (the base layer's width with its tail folded in),
/// `x[1] = R > x[2] > … > x[256] = 0`, and `f(x[i]) = exp(−x[i]²/2)`.
struct Ziggurat {
    x: [f64; 257],
    f: [f64; 257],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLE: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut x = [0.0; 257];
        x[0] = ZIGGURAT_V / f(ZIGGURAT_R);
        x[1] = ZIGGURAT_R;
        // Layer i spans [0, x[i]] × [f(x[i]), f(x[i+1])] with area V.
        for i in 1..255 {
            x[i + 1] = (-2.0 * (ZIGGURAT_V / x[i] + f(x[i])).ln()).sqrt();
        }
        let mut fx = [1.0; 257];
        for i in 0..256 {
            fx[i] = f(x[i]);
        }
        Ziggurat { x, f: fx }
    })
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

    /// The ziggurat's layers close: the top layer, `[0, x[255]] × [f(x[255]), 1]`, has the
    /// area `V` of every other, and the base layer's area is `R·f(R)` plus the tail's.
    #[test]
    fn the_ziggurat_layers_have_equal_areas() {
        let z = ziggurat();
        let top = z.x[255] * (1.0 - z.f[255]);
        assert!((top / ZIGGURAT_V - 1.0).abs() < 1e-6, "top layer {top}");
        for i in 1..255 {
            let area = z.x[i] * (z.f[i + 1] - z.f[i]);
            assert!((area / ZIGGURAT_V - 1.0).abs() < 1e-9, "layer {i}: {area}");
        }
        let tail =
            (std::f64::consts::PI / 2.0).sqrt() * libm::erfc(ZIGGURAT_R / std::f64::consts::SQRT_2);
        let base = ZIGGURAT_R * (-0.5 * ZIGGURAT_R * ZIGGURAT_R).exp() + tail;
        assert!((base / ZIGGURAT_V - 1.0).abs() < 1e-9, "base {base}");
    }

    /// Normal draws follow Φ: a χ² over 64 bins of equal probability (63 degrees of freedom;
    /// the limit is its 0.999 quantile) and the moments.
    #[test]
    fn normal_draws_follow_the_standard_normal_distribution() {
        let n = 4_000_000u64;
        let phi = |x: f64| 0.5 * libm::erfc(-x / std::f64::consts::SQRT_2);
        let bins = 64usize;
        let mut counts = vec![0u64; bins];
        let (mut s1, mut s2, mut s4) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let z = normal(5, i, 3);
            counts[((phi(z) * bins as f64) as usize).min(bins - 1)] += 1;
            s1 += z;
            s2 += z * z;
            s4 += z.powi(4);
        }
        let e = n as f64 / bins as f64;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 103.4, "χ² {chi2} over {bins} bins");
        let m = s1 / n as f64;
        let (v, k) = (s2 / n as f64, s4 / n as f64);
        assert!(
            m.abs() < 0.003 && (v - 1.0).abs() < 0.003,
            "mean {m} var {v}"
        );
        assert!((k - 3.0).abs() < 0.02, "fourth moment {k}");
        assert_eq!(normal(5, 17, 3), normal(5, 17, 3));
        assert_ne!(normal(5, 17, 3), normal(5, 17, 4));
    }

    /// The tail beyond the ziggurat's base comes from its own sampler: its share of the draws
    /// is `2·(1 − Φ(R))` and its mean excess over `R` is the normal tail's,
    /// `φ(R)/(1 − Φ(R)) − R` ≈ 0.233 (an exponential proposal accepted without its rejection
    /// step would give `1/R` ≈ 0.274), each within 4σ.
    #[test]
    fn normal_draws_have_the_normal_tail() {
        let n = 20_000_000u64;
        let (mut count, mut excess, mut excess2) = (0u64, 0.0, 0.0);
        for i in 0..n {
            let z = normal(9, i, 1).abs();
            if z > ZIGGURAT_R {
                count += 1;
                excess += z - ZIGGURAT_R;
                excess2 += (z - ZIGGURAT_R).powi(2);
            }
        }
        let q = 0.5 * libm::erfc(ZIGGURAT_R / std::f64::consts::SQRT_2);
        let want = 2.0 * q * n as f64;
        assert!(
            (count as f64 - want).abs() < 4.0 * want.sqrt(),
            "tail draws {count}, want {want:.0}"
        );
        let density = (-0.5 * ZIGGURAT_R * ZIGGURAT_R).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mean_want = density / q - ZIGGURAT_R;
        let c = count as f64;
        let mean = excess / c;
        let sd = ((excess2 / c - mean * mean) / c).sqrt();
        assert!(
            (mean - mean_want).abs() < 4.0 * sd,
            "mean excess {mean} ± {sd}, want {mean_want}"
        );
    }
}
