//! Shared helpers of the cross-crate tests: scene construction and an independent spectral
//! peak estimator (windowed 2-D DFT with sub-bin refinement).
#![allow(missing_docs)]

use std::path::Path;

use moire_model::Scene;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

/// Root of the repository (for `scenes/`).
pub fn repo_root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// A scene from inline TOML text plus overrides.
pub fn scene(text: &str, overrides: &[&str]) -> Scene {
    let ov: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    match Scene::from_toml(text, "inline.toml", repo_root(), &ov) {
        Ok(s) => s,
        Err(e) => panic!("test scene invalid: {e}"),
    }
}

/// The samples of filter colour `color` of a mosaic, on its own lattice: every `period`-th pixel
/// starting at the first site of that colour. Returns (values, width, height).
pub fn sublattice(
    values: &[f32],
    w: usize,
    h: usize,
    period: usize,
    offset: (usize, usize),
) -> (Vec<f64>, usize, usize) {
    let (sw, sh) = ((w - offset.0) / period, (h - offset.1) / period);
    let mut out = Vec::with_capacity(sw * sh);
    for j in 0..sh {
        for i in 0..sw {
            out.push(values[(offset.1 + j * period) * w + offset.0 + i * period] as f64);
        }
    }
    (out, sw, sh)
}

/// Hann-windowed, mean-removed copy.
fn windowed(v: &[f64], w: usize, h: usize) -> Vec<f64> {
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let han = |i: usize, n: usize| {
        0.5 - 0.5 * (2.0 * std::f64::consts::PI * (i as f64 + 0.5) / n as f64).cos()
    };
    (0..w * h)
        .map(|k| (v[k] - mean) * han(k % w, w) * han(k / w, h))
        .collect()
}

/// |DTFT| of a windowed image at frequency (fx, fy) in cycles per sample.
fn dtft(win: &[f64], w: usize, h: usize, fx: f64, fy: f64) -> f64 {
    let tau = 2.0 * std::f64::consts::PI;
    let ex: Vec<Complex<f64>> = (0..w)
        .map(|x| Complex::from_polar(1.0, -tau * fx * x as f64))
        .collect();
    let mut acc = Complex::new(0.0, 0.0);
    for y in 0..h {
        let ey = Complex::from_polar(1.0, -tau * fy * y as f64);
        let mut row = Complex::new(0.0, 0.0);
        for x in 0..w {
            row += ex[x] * win[y * w + x];
        }
        acc += row * ey;
    }
    acc.norm()
}

/// Strongest spectral peak whose frequency magnitude lies in `[fmin, fmax]` cycles per sample
/// and whose direction satisfies `keep`, refined to sub-bin precision. Returns (fx, fy, |F|).
pub fn spectral_peak(
    v: &[f64],
    w: usize,
    h: usize,
    fmin: f64,
    fmax: f64,
    keep: &dyn Fn(f64, f64) -> bool,
) -> (f64, f64, f64) {
    let win = windowed(v, w, h);
    let pad = 4;
    let (pw, ph) = (w * pad, h * pad);
    let mut buf = vec![Complex::new(0.0, 0.0); pw * ph];
    for y in 0..h {
        for x in 0..w {
            buf[y * pw + x] = Complex::new(win[y * w + x], 0.0);
        }
    }
    let mut planner = FftPlanner::new();
    let fr = planner.plan_fft_forward(pw);
    for row in buf.chunks_mut(pw) {
        fr.process(row);
    }
    let fc = planner.plan_fft_forward(ph);
    let mut col = vec![Complex::new(0.0, 0.0); ph];
    for x in 0..pw {
        for y in 0..ph {
            col[y] = buf[y * pw + x];
        }
        fc.process(&mut col);
        for y in 0..ph {
            buf[y * pw + x] = col[y];
        }
    }
    let freq = |k: usize, n: usize| {
        if k <= n / 2 {
            k as f64 / n as f64
        } else {
            k as f64 / n as f64 - 1.0
        }
    };
    let mut best = (0.0, 0.0, -1.0);
    for y in 0..ph {
        for x in 0..pw {
            let (fx, fy) = (freq(x, pw), freq(y, ph));
            let r = (fx * fx + fy * fy).sqrt();
            if r < fmin || r > fmax || !keep(fx, fy) {
                continue;
            }
            let m = buf[y * pw + x].norm();
            if m > best.2 {
                best = (fx, fy, m);
            }
        }
    }
    // Coordinate-wise golden-section refinement of |DTFT| around the padded-FFT maximum.
    let (mut fx, mut fy) = (best.0, best.1);
    let mut step = 1.0 / (pw as f64);
    for _ in 0..4 {
        fx = golden(|t| -dtft(&win, w, h, t, fy), fx - step, fx + step);
        fy = golden(|t| -dtft(&win, w, h, fx, t), fy - step, fy + step);
        step *= 0.5;
    }
    (fx, fy, dtft(&win, w, h, fx, fy))
}

fn golden(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let g = 0.618_033_988_75;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..40 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    (a + b) / 2.0
}
