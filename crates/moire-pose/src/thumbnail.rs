//! Thumbnail-based range extension (§6.3, Eq. 11).
//!
//! A thumbnail of ratio `δ` point-samples the region every `1/δ` pixels; that is the
//! superposition of a sampling grating of frequency `δ` (cycles per original pixel), which
//! aliases a high moiré frequency `f_m` to `f_t = f_m − m·δ` (the paper takes `m = 1`, Eq. 11:
//! `f_m = f_t + δ·R_m` in cycles per side). The ratio is chosen where the Brenner gradient of the
//! thumbnail has a local maximum — for a sinusoid the Brenner gradient `Σ (I(x+2) − I(x))²` is
//! `∝ sin²(2π q)` with `q` the thumbnail frequency in cycles per thumbnail pixel, maximal at
//! `|q| = 1/4`, i.e. where the aliased moiré sits mid-band, well clear of DC and of Nyquist.
//!
//! The alias order `m` is a 2-D integer vector the thumbnail cannot tell; it is resolved by
//! evaluating the full-resolution DTFT power at each candidate `(q + m)·δ`, `m ∈ {−1, 0, 1}²`.

use serde::Serialize;

use crate::image_ops::Plane;
use crate::spectrum::{Fft, Prepared, find_clusters, power_at_many, prepare_in};

/// Thumbnail of ratio `delta` (0 < δ ≤ 1) by bilinear point sampling every `1/δ` pixels.
/// Bilinear (not area) sampling keeps the aliasing that the method relies on while making the
/// Brenner gradient a smooth function of `δ` for the Newton iteration.
pub fn thumbnail(p: &Plane, delta: f64) -> Plane {
    let mut out = Plane::zeros(0, 0);
    thumbnail_into(p, delta, &mut out);
    out
}

/// The sample positions of one axis of a thumbnail: for each output index the two source
/// indices and the weight of the second (the same as [`Plane::bilinear`] computes per sample).
fn taps(len: usize, step: f64, out_len: usize) -> Vec<(usize, usize, f64)> {
    let max = (len - 1) as f64;
    (0..out_len)
        .map(|i| {
            let x = (i as f64 * step).clamp(0.0, max);
            let x0 = x.floor() as usize;
            (x0, (x0 + 1).min(len - 1), x - x0 as f64)
        })
        .collect()
}

/// The sample step (px) and the width and height of the thumbnail of `p` at ratio `delta`.
fn thumbnail_size(p: &Plane, delta: f64) -> (f64, usize, usize) {
    let step = 1.0 / delta;
    let w = ((p.width as f64 - 1.0) / step).floor() as usize + 1;
    let h = ((p.height as f64 - 1.0) / step).floor() as usize + 1;
    (step, w, h)
}

/// [`thumbnail`] into `out`, reusing its allocation.
fn thumbnail_into(p: &Plane, delta: f64, out: &mut Plane) {
    let (step, w, h) = thumbnail_size(p, delta);
    out.width = w;
    out.height = h;
    out.data.clear();
    out.data.resize(w * h, 0.0);
    let (tx, ty) = (taps(p.width, step, w), taps(p.height, step, h));
    for (row, &(y0, y1, fy)) in out.data.chunks_exact_mut(w).zip(&ty) {
        let (r0, r1) = (p.row(y0), p.row(y1));
        for (o, &(x0, x1, fx)) in row.iter_mut().zip(&tx) {
            let top = r0[x0] * (1.0 - fx) + r0[x1] * fx;
            let bot = r1[x0] * (1.0 - fx) + r1[x1] * fx;
            *o = top * (1.0 - fy) + bot * fy;
        }
    }
}

/// Independent partial sums per direction of the Brenner gradient: sample `x` of a row adds
/// to sum `x % BRENNER_LANES` (a single running sum would serialise every add; this many
/// vectorise).
const BRENNER_LANES: usize = 8;

/// `acc[x % BRENNER_LANES] += (a[x] − b[x])²` over the common length of `a` and `b`, in `x`
/// order per lane.
fn add_sq_diffs(acc: &mut [f64; BRENNER_LANES], a: &[f64], b: &[f64]) {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut ca = a.chunks_exact(BRENNER_LANES);
    let mut cb = b.chunks_exact(BRENNER_LANES);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..BRENNER_LANES {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    for (l, (x, y)) in ca.remainder().iter().zip(cb.remainder()).enumerate() {
        let d = x - y;
        acc[l] += d * d;
    }
}

/// The Brenner gradient from its partial sums (horizontal, vertical) over `n` terms.
fn brenner_total(s: &[[f64; BRENNER_LANES]; 2], n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        s.iter().flatten().sum::<f64>() / n as f64
    }
}

/// Brenner gradient, normalised per sample: mean of `(I(x+2, y) − I(x, y))²` plus the same
/// along rows (the moiré is 2-D; the paper's 1-D form would miss a vertical moiré).
pub fn brenner(p: &Plane) -> f64 {
    let (w, h) = (p.width, p.height);
    let mut s = [[0.0f64; BRENNER_LANES]; 2];
    for y in 0..h {
        let row = p.row(y);
        if w > 2 {
            add_sq_diffs(&mut s[0], &row[2..], row);
        }
        if y + 2 < h {
            add_sq_diffs(&mut s[1], p.row(y + 2), row);
        }
    }
    brenner_total(&s, h * w.saturating_sub(2) + w * h.saturating_sub(2))
}

/// [`brenner`] of [`thumbnail`]`(p, delta)`, the same sums in the same order, without storing
/// the thumbnail: its rows are made one at a time into a ring of three (the gradient pairs
/// each row with the next but one), so the ratio search's dozens of thumbnails stay in cache.
fn thumbnail_brenner(p: &Plane, delta: f64, bufs: &mut ThumbnailBuffers) -> f64 {
    let (step, w, h) = thumbnail_size(p, delta);
    let (tx, ty) = (taps(p.width, step, w), taps(p.height, step, h));
    let ThumbnailBuffers { ring, rows } = bufs;
    // Source rows interpolated along x, the last two kept: consecutive thumbnail rows share a
    // source row whenever the step is below 2 px.
    rows.iter_mut().for_each(|r| r.0 = usize::MAX);
    // The slot holding source row `y` along x, computed into the slot not holding `keep`.
    let across = |rows: &mut [(usize, Vec<f64>); 2], y: usize, keep: usize| -> usize {
        if let Some(i) = rows.iter().position(|r| r.0 == y) {
            return i;
        }
        let i = usize::from(rows[0].0 == keep);
        let r = p.row(y);
        let (idx, v) = &mut rows[i];
        *idx = y;
        v.clear();
        v.extend(
            tx.iter()
                .map(|&(x0, x1, fx)| r[x0] * (1.0 - fx) + r[x1] * fx),
        );
        i
    };
    let mut s = [[0.0f64; BRENNER_LANES]; 2];
    let horizontal = |s: &mut [[f64; BRENNER_LANES]; 2], row: &[f64]| {
        if w > 2 {
            add_sq_diffs(&mut s[0], &row[2..], row);
        }
    };
    for (y, &(y0, y1, fy)) in ty.iter().enumerate() {
        let mut row = std::mem::take(&mut ring[y % 3]);
        row.clear();
        let i0 = across(rows, y0, y1);
        let i1 = across(rows, y1, y0);
        let (top, bot) = (&rows[i0].1, &rows[i1].1);
        row.extend(
            top.iter()
                .zip(bot)
                .map(|(top, bot)| top * (1.0 - fy) + bot * fy),
        );
        ring[y % 3] = row;
        // Row `y − 2` now has its partner two rows down.
        if y >= 2 {
            let (prev, cur) = (&ring[(y - 2) % 3], &ring[y % 3]);
            horizontal(&mut s, prev);
            add_sq_diffs(&mut s[1], cur, prev);
        }
    }
    // The last two rows have no partner below.
    for y in h.saturating_sub(2)..h {
        horizontal(&mut s, &ring[y % 3]);
    }
    brenner_total(&s, h * w.saturating_sub(2) + w * h.saturating_sub(2))
}

/// Fewest thumbnail rows [`sampled_brenner`] reads.
const SAMPLED_ROWS: usize = 64;

/// The Brenner gradient of [`thumbnail`]`(p, delta)` estimated from every `stride`-th row,
/// `stride = max(1, ⌊height/SAMPLED_ROWS⌋)` (each sampled row's horizontal pairs and its pairs with
/// the row two below), normalised per term like [`brenner`]: the coarse scan of
/// [`thumbnail_ratio`] only compares ratios 0.02 apart, and the moiré is periodic over the
/// whole region, so a few dozen rows rank them as the whole thumbnail does at a fraction of the
/// interpolation.
fn sampled_brenner(p: &Plane, delta: f64, bufs: &mut ThumbnailBuffers) -> f64 {
    let (step, w, h) = thumbnail_size(p, delta);
    let (tx, ty) = (taps(p.width, step, w), taps(p.height, step, h));
    let stride = (h / SAMPLED_ROWS).max(1);
    // Thumbnail row `y`, as `thumbnail_into` makes it.
    let row_at = |y: usize, out: &mut Vec<f64>| {
        let (y0, y1, fy) = ty[y];
        let (r0, r1) = (p.row(y0), p.row(y1));
        out.clear();
        out.extend(tx.iter().map(|&(x0, x1, fx)| {
            let top = r0[x0] * (1.0 - fx) + r0[x1] * fx;
            let bot = r1[x0] * (1.0 - fx) + r1[x1] * fx;
            top * (1.0 - fy) + bot * fy
        }));
    };
    let [a, b, _] = &mut bufs.ring;
    let mut s = [[0.0f64; BRENNER_LANES]; 2];
    let mut n = 0;
    for y in (0..h).step_by(stride) {
        row_at(y, a);
        if w > 2 {
            add_sq_diffs(&mut s[0], &a[2..], a);
            n += w - 2;
        }
        if y + 2 < h {
            row_at(y + 2, b);
            add_sq_diffs(&mut s[1], b, a);
            n += w;
        }
    }
    brenner_total(&s, n)
}

/// The rows [`thumbnail_brenner`] works in.
#[derive(Default)]
struct ThumbnailBuffers {
    /// The last three thumbnail rows.
    ring: [Vec<f64>; 3],
    /// The last two source rows interpolated along x, with their row index.
    rows: [(usize, Vec<f64>); 2],
}

fn brenner_planes(planes: &[Plane], delta: f64) -> f64 {
    let mut bufs = ThumbnailBuffers::default();
    planes
        .iter()
        .map(|p| thumbnail_brenner(p, delta, &mut bufs))
        .sum()
}

/// [`sampled_brenner`] summed over planes.
fn sampled_brenner_planes(planes: &[Plane], delta: f64) -> f64 {
    let mut bufs = ThumbnailBuffers::default();
    planes
        .iter()
        .map(|p| sampled_brenner(p, delta, &mut bufs))
        .sum()
}

/// The chosen thumbnail ratio.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ThumbnailRatio {
    /// Ratio `δ` (thumbnail side / original side).
    pub delta: f64,
    /// Brenner gradient at `δ`.
    pub brenner: f64,
    /// Inexact-Newton iterations after the coarse scan.
    pub newton_iterations: usize,
}

/// Finds the thumbnail ratio: a coarse scan of `δ ∈ [delta_min, delta_max]` in steps of 0.02
/// (on sampled rows, [`sampled_brenner`]) brackets the best local maximum of the Brenner
/// gradient; an inexact Newton iteration on the whole thumbnails (first and second derivatives
/// by central differences, step clamped to the bracket) refines it.
pub fn thumbnail_ratio(planes: &[Plane], delta_min: f64, delta_max: f64) -> ThumbnailRatio {
    let mut best = (delta_min, f64::NEG_INFINITY);
    let mut d = delta_min;
    while d <= delta_max + 1e-12 {
        let b = sampled_brenner_planes(planes, d);
        if b > best.1 {
            best = (d, b);
        }
        d += 0.02;
    }
    let (lo, hi) = (
        (best.0 - 0.02).max(delta_min),
        (best.0 + 0.02).min(delta_max),
    );
    let mut delta = best.0;
    let mut b = brenner_planes(planes, delta);
    let h = 0.002;
    let mut it = 0;
    while it < 8 {
        it += 1;
        let bp = brenner_planes(planes, (delta + h).min(1.0));
        let bm = brenner_planes(planes, delta - h);
        let g = (bp - bm) / (2.0 * h);
        let c = (bp - 2.0 * b + bm) / (h * h);
        if c.is_nan() || c >= 0.0 || !g.is_finite() {
            break;
        }
        let next = (delta - g / c).clamp(lo, hi);
        let bn = brenner_planes(planes, next);
        if bn < b || (next - delta).abs() < 1e-5 {
            if bn >= b {
                delta = next;
                b = bn;
            }
            break;
        }
        delta = next;
        b = bn;
    }
    ThumbnailRatio {
        delta,
        brenner: b,
        newton_iterations: it,
    }
}

/// A full-resolution frequency recovered through the thumbnail (Eq. 11).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ThumbnailPeak {
    /// Thumbnail frequency `f_t`, cycles per **original** pixel (`q·δ`).
    pub f_t: [f64; 2],
    /// Alias order `m` chosen.
    pub order: [i32; 2],
    /// Recovered `f_m = f_t + m·δ`, cycles/px.
    pub k: [f64; 2],
    /// Full-resolution DTFT power at `k`.
    pub power: f64,
}

/// Detects up to `max_peaks` thumbnail clusters and maps each back to full resolution by Eq. 11,
/// choosing the alias order whose frequency lies in `[band_lo, band_hi]` and has the largest
/// full-resolution DTFT power in `full` (the prepared full-resolution region).
pub fn recover_peaks(
    fft: &Fft,
    planes: &[Plane],
    ratio: &ThumbnailRatio,
    full: &Prepared,
    band_lo: f64,
    band_hi: f64,
    max_peaks: usize,
) -> Vec<ThumbnailPeak> {
    // In the estimator's pooled buffers (fresh megasample arrays are page-faulted in).
    let thumbs: Vec<Plane> = planes
        .iter()
        .map(|p| {
            let (_, w, h) = thumbnail_size(p, ratio.delta);
            let mut t = Plane {
                width: w,
                height: h,
                data: fft.pool.real(w * h),
            };
            thumbnail_into(p, ratio.delta, &mut t);
            t
        })
        .collect();
    let prep = prepare_in(&thumbs, &fft.pool);
    fft.pool.give_planes(thumbs);
    let grid = fft.power_grid(&prep);
    fft.pool.give_prepared(prep);
    // Thumbnail band in cycles per thumbnail pixel: exclude DC and the content near it.
    let search = find_clusters(&grid, (band_lo / ratio.delta).min(0.05), 0.5, 4.0);
    fft.pool.give_real(grid.power);
    // Each cluster's in-band alias orders, their full-resolution powers in one pass.
    let mut cands: Vec<(usize, [i32; 2], [f64; 2])> = Vec::new();
    for (ci, c) in search.clusters.iter().take(max_peaks).enumerate() {
        for mx in -1..=1 {
            for my in -1..=1 {
                let k = [
                    (c.k[0] + mx as f64) * ratio.delta,
                    (c.k[1] + my as f64) * ratio.delta,
                ];
                let m = (k[0] * k[0] + k[1] * k[1]).sqrt();
                if m >= band_lo && m <= band_hi {
                    cands.push((ci, [mx, my], k));
                }
            }
        }
    }
    let ks: Vec<[f64; 2]> = cands.iter().map(|c| c.2).collect();
    let powers = power_at_many(full, &ks);
    let mut out: Vec<ThumbnailPeak> = Vec::new();
    let mut current: Option<(usize, ThumbnailPeak)> = None;
    for (&(ci, order, k), &p) in cands.iter().zip(&powers) {
        let c = search.clusters[ci];
        let peak = ThumbnailPeak {
            f_t: [c.k[0] * ratio.delta, c.k[1] * ratio.delta],
            order,
            k,
            power: p,
        };
        match &mut current {
            Some((i, best)) if *i == ci => {
                if p > best.power {
                    *best = peak;
                }
            }
            _ => {
                if let Some((_, best)) = current.replace((ci, peak)) {
                    out.push(best);
                }
            }
        }
    }
    out.extend(current.map(|(_, best)| best));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectrum::{prepare, refine_peak};
    use std::f64::consts::PI;

    #[test]
    fn fused_thumbnail_gradient_is_the_stored_ones() {
        let (w, h) = (37, 29);
        let mut p = Plane::zeros(w, h);
        for (i, v) in p.data.iter_mut().enumerate() {
            *v = ((i * 7919) % 101) as f64 / 101.0 + (0.3 * i as f64).sin();
        }
        for delta in [0.2, 0.37, 0.5, 0.81, 0.95, 1.0] {
            let stored = brenner(&thumbnail(&p, delta));
            let fused = brenner_planes(std::slice::from_ref(&p), delta);
            assert_eq!(stored.to_bits(), fused.to_bits(), "δ = {delta}");
        }
    }

    #[test]
    fn sampled_gradient_is_the_whole_one_on_small_thumbnails_and_ranks_ratios_alike() {
        // Below 2·SAMPLED_ROWS thumbnail rows every row is read: the same sums in the same order.
        let (w, h) = (37, 29);
        let mut p = Plane::zeros(w, h);
        for (i, v) in p.data.iter_mut().enumerate() {
            *v = ((i * 7919) % 101) as f64 / 101.0 + (0.3 * i as f64).sin();
        }
        let mut bufs = ThumbnailBuffers::default();
        for delta in [0.2, 0.5, 0.95] {
            let whole = brenner(&thumbnail(&p, delta));
            assert_eq!(
                whole.to_bits(),
                sampled_brenner(&p, delta, &mut bufs).to_bits()
            );
        }
        // A 2-D moiré with noise on 600² px: the coarse scan's best ratio is the whole
        // thumbnails' one.
        let n = 600;
        let mut p = Plane::zeros(n, n);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for y in 0..n {
            for x in 0..n {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                let (xf, yf) = (x as f64, y as f64);
                p.data[y * n + x] = (2.0 * PI * (0.181 * xf + 0.043 * yf)).cos()
                    + 0.8 * (2.0 * PI * (-0.047 * xf + 0.176 * yf)).cos()
                    + 0.3 * noise;
            }
        }
        let argmax = |f: &dyn Fn(f64) -> f64| {
            (0..38)
                .map(|i| 0.2 + 0.02 * i as f64)
                .map(|d| (d, f(d)))
                .fold(
                    (0.0, f64::NEG_INFINITY),
                    |b, x| if x.1 > b.1 { x } else { b },
                )
                .0
        };
        let whole = argmax(&|d| brenner(&thumbnail(&p, d)));
        let sampled = argmax(&|d| sampled_brenner(&p, d, &mut ThumbnailBuffers::default()));
        assert_eq!(whole, sampled);
    }

    #[test]
    fn brenner_peaks_where_the_thumbnail_frequency_is_a_quarter() {
        let k = 0.2;
        let n = 240;
        let mut p = Plane::zeros(n, n);
        for y in 0..n {
            for x in 0..n {
                p.data[y * n + x] = (2.0 * PI * k * x as f64).cos();
            }
        }
        let r = thumbnail_ratio(std::slice::from_ref(&p), 0.2, 0.95);
        // |k/δ − m| = 1/4 at δ = 0.8 (m = 0) or δ ≈ 0.267 (m = 1).
        assert!(
            (r.delta - 0.8).abs() < 0.02 || (r.delta - 0.2667).abs() < 0.02,
            "{r:?}"
        );
        let full = prepare(std::slice::from_ref(&p));
        let peaks = recover_peaks(
            &Fft::default(),
            std::slice::from_ref(&p),
            &r,
            &full,
            0.02,
            0.24,
            2,
        );
        let first = peaks.first().copied().expect("peak");
        let refined = refine_peak(&full, first.k);
        assert!(
            (refined.k[0].abs() - k).abs() < 1e-5 && refined.k[1].abs() < 1e-5,
            "{refined:?}"
        );
    }
}
