//! Nelder–Mead simplex minimisation (reflection 1, expansion 2, contraction ½, shrink ½, the
//! standard coefficients), used by the full-model and centre-pose fits.
//!
//! Besides the usual test on the spread of the vertex costs, the search stops once the simplex
//! has collapsed: when every vertex is within `collapse_tolerance` of the best one in every
//! coordinate, further iterations can move the best vertex by no more than that, yet a
//! cost whose spread never falls below an absolute tolerance (rounding noise in a cost of
//! magnitude 10⁴ is ~10⁻¹²) would keep it running to the iteration cap.

/// When to stop.
#[derive(Debug, Clone, Copy)]
pub struct Stop {
    /// Stop when the sample standard deviation of the vertex costs is below this.
    pub sd_tolerance: f64,
    /// Stop when every vertex lies within this of the best vertex in every coordinate.
    pub collapse_tolerance: f64,
    /// Most iterations.
    pub max_iters: u64,
}

/// The best vertex found.
#[derive(Debug, Clone, Copy)]
pub struct Minimum<const N: usize> {
    /// Parameters of the best vertex.
    pub param: [f64; N],
    /// Its cost.
    pub cost: f64,
    /// Iterations run.
    pub iterations: u64,
}

/// Sorts the vertices by cost, ties (and NaN) keeping their order.
fn sort<const N: usize>(v: &mut [([f64; N], f64)]) {
    v.sort_by(|a, b| a.1.partial_cmp(&b.1).unwrap_or(std::cmp::Ordering::Equal));
}

/// `a + (b − a)·s` per coordinate.
fn lerp<const N: usize>(a: &[f64; N], b: &[f64; N], s: f64) -> [f64; N] {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * s)
}

/// Minimises `cost` from the simplex `start`, `start + steps[k]·e_k`.
pub fn minimise<const N: usize>(
    mut cost: impl FnMut(&[f64; N]) -> f64,
    start: [f64; N],
    steps: [f64; N],
    stop: Stop,
) -> Minimum<N> {
    let mut v: Vec<([f64; N], f64)> = Vec::with_capacity(N + 1);
    v.push((start, 0.0));
    for (k, s) in steps.iter().enumerate() {
        let mut p = start;
        p[k] += s;
        v.push((p, 0.0));
    }
    for (p, c) in v.iter_mut() {
        *c = cost(p);
    }
    sort(&mut v);
    let mut iterations = 0;
    while iterations < stop.max_iters {
        let n = v.len() as f64;
        let mean = v.iter().map(|(_, c)| *c).sum::<f64>() / n;
        let sd = (1.0 / (n - 1.0) * v.iter().map(|(_, c)| (*c - mean).powi(2)).sum::<f64>()).sqrt();
        if sd < stop.sd_tolerance {
            break;
        }
        let best = v[0].0;
        let spread = v
            .iter()
            .flat_map(|(p, _)| p.iter().zip(&best).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        if spread <= stop.collapse_tolerance {
            break;
        }
        iterations += 1;
        // Centroid of all but the worst vertex.
        let mut x0 = v[0].0;
        for (p, _) in &v[1..N] {
            for k in 0..N {
                x0[k] += p[k];
            }
        }
        let inv = 1.0 / N as f64;
        for x in &mut x0 {
            *x *= inv;
        }
        let (best_c, second_worst_c) = (v[0].1, v[N - 1].1);
        let (worst, worst_c) = v[N];
        let xr: [f64; N] = std::array::from_fn(|k| x0[k] + (x0[k] - worst[k]));
        let xr_c = cost(&xr);
        let mut shrink = false;
        if xr_c < second_worst_c && xr_c >= best_c {
            v[N] = (xr, xr_c);
        } else if xr_c < best_c {
            let xe = lerp(&x0, &xr, 2.0);
            let xe_c = cost(&xe);
            v[N] = if xe_c < xr_c { (xe, xe_c) } else { (xr, xr_c) };
        } else if xr_c < worst_c {
            let xc = lerp(&x0, &xr, 0.5);
            let xc_c = cost(&xc);
            if xc_c <= xr_c {
                v[N] = (xc, xc_c);
            } else {
                shrink = true;
            }
        } else {
            let xc = lerp(&x0, &worst, 0.5);
            let xc_c = cost(&xc);
            if xc_c < worst_c {
                v[N] = (xc, xc_c);
            } else {
                shrink = true;
            }
        }
        if shrink {
            for (p, c) in v.iter_mut().skip(1) {
                *p = lerp(&best, p, 0.5);
                *c = cost(p);
            }
        }
        sort(&mut v);
    }
    Minimum {
        param: v[0].0,
        cost: v[0].1,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_minimum_of_a_tilted_quadratic() {
        let f = |p: &[f64; 2]| (p[0] - 1.0).powi(2) + 10.0 * (p[1] + 2.0).powi(2) + p[0] * p[1];
        // Minimum: ∂/∂x = 2(x − 1) + y = 0, ∂/∂y = 20(y + 2) + x = 0, so y = −2 − x/20 and
        // x = 4/1.95.
        let x = 4.0 / 1.95;
        let y = -2.0 - x / 20.0;
        let m = minimise(
            f,
            [0.0, 0.0],
            [0.1, 0.1],
            Stop {
                sd_tolerance: 0.0,
                collapse_tolerance: 1e-12,
                max_iters: 10_000,
            },
        );
        // The cost is flat to rounding within √(ε·|f|/f'') ≈ 2·10⁻⁸ of the minimum: no simplex
        // search can locate it closer.
        assert!(
            (m.param[0] - x).abs() < 1e-7 && (m.param[1] - y).abs() < 1e-7,
            "{m:?}"
        );
        assert!(m.iterations < 10_000, "the collapse test stopped it: {m:?}");
    }
}
