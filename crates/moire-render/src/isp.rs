//! Stage 5 — ISP, every stage switchable: black-level subtraction, exposure normalisation,
//! white balance (screen white, grey world or none), demosaic (bilinear, Malvar–He–Cutler,
//! Hamilton–Adams), colour correction, tone curve, optional unsharp mask, 8-bit quantisation.
//! (JPEG encoding follows in [`crate::jpeg`].)

use moire_model::{Demosaic, Scene, Tone, WhiteBalance};
use nalgebra::Matrix3;
use rayon::prelude::*;

/// A linear RGB image, planar, row-major.
#[derive(Debug, Clone)]
pub struct Planes {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// R, G, B planes.
    pub rgb: [Vec<f32>; 3],
}

/// The mosaic to be processed: values and the filter colour of each pixel.
pub struct Mosaic<'a> {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Linear values, row-major.
    pub values: &'a [f32],
    /// Filter colour (0 R, 1 G, 2 B) of pixel `(x, y)` of this mosaic.
    pub color: &'a (dyn Fn(usize, usize) -> usize + Sync),
    /// Colour cell side (1 Bayer, 2 Quad Bayer).
    pub cell: usize,
}

/// Folds a coordinate into `[0, n)` by whole CFA periods `p`, so the colour at the folded site is
/// unchanged.
#[inline]
fn fold(v: isize, n: isize, p: isize) -> usize {
    let mut v = v;
    while v < 0 {
        v += p;
    }
    while v >= n {
        v -= p;
    }
    v.clamp(0, n - 1) as usize
}

impl Mosaic<'_> {
    /// Value at `(x, y)` with a shift by whole CFA periods that keeps the CFA phase at the borders.
    #[inline]
    fn at(&self, x: isize, y: isize) -> f32 {
        self.plane_at(self.values, x, y)
    }

    /// Value of a full-size plane at `(x, y)`, folded like [`Mosaic::at`].
    #[inline]
    fn plane_at(&self, plane: &[f32], x: isize, y: isize) -> f32 {
        let p = 2 * self.cell as isize;
        let (x, y) = (
            fold(x, self.width as isize, p),
            fold(y, self.height as isize, p),
        );
        plane[y * self.width + x]
    }

    #[inline]
    fn color_wrapped(&self, x: isize, y: isize) -> usize {
        let p = 2 * self.cell as isize;
        (self.color)(x.rem_euclid(p) as usize, y.rem_euclid(p) as usize)
    }
}

/// Normalised-convolution bilinear demosaic: each colour plane is the tent-weighted mean of the
/// same-colour samples around the pixel (the classic bilinear for Bayer; its generalisation with
/// a tent of radius `2·cell` for Quad Bayer).
pub fn demosaic_bilinear(m: &Mosaic<'_>) -> Planes {
    planes_by_rows(m.width, m.height, bilinear_rows(m))
}

/// A demosaic that fills any output row `y` (`[r, g, b]` row slices) from the mosaic alone.
type RowFill<'a> = Box<dyn Fn(usize, [&mut [f32]; 3]) + Sync + 'a>;

/// [`demosaic_bilinear`] as a row filler.
fn bilinear_rows<'a>(m: &'a Mosaic<'_>) -> RowFill<'a> {
    let r = 2 * m.cell as isize;
    let p = r as usize;
    let (w, h) = (m.width, m.height);
    // Per CFA phase (x mod p, y mod p): the taps in the order they are summed, their colours
    // and tent weights, and the weight sum per colour (the same at every pixel of a phase).
    let mut taps: Vec<Vec<(isize, isize, f64, usize)>> = Vec::with_capacity(p * p);
    let mut wsums: Vec<[f64; 3]> = Vec::with_capacity(p * p);
    for py in 0..p as isize {
        for px in 0..p as isize {
            let mut list = Vec::new();
            let mut wsum = [0.0f64; 3];
            for dy in -(r - 1)..r {
                for dx in -(r - 1)..r {
                    let wt = ((r - dx.abs()) * (r - dy.abs())) as f64;
                    let c = m.color_wrapped(px + dx, py + dy);
                    list.push((dx, dy, wt, c));
                    wsum[c] += wt;
                }
            }
            taps.push(list);
            wsums.push(wsum);
        }
    }
    let reach = (r - 1) as usize;
    Box::new(move |y, [rr, gg, bb]| {
        let interior_y = y >= reach && y + reach < h;
        for x in 0..w {
            let phase = (y % p) * p + x % p;
            let mut acc = [0.0f64; 3];
            if interior_y && x >= reach && x + reach < w {
                let t = Direct {
                    v: m.values,
                    i: y * w + x,
                    w,
                };
                for &(dx, dy, wt, c) in &taps[phase] {
                    acc[c] += wt * t.at(dx, dy) as f64;
                }
            } else {
                let t = Folded {
                    m,
                    x: x as isize,
                    y: y as isize,
                };
                for &(dx, dy, wt, c) in &taps[phase] {
                    acc[c] += wt * t.at(dx, dy) as f64;
                }
            }
            let ws = &wsums[phase];
            (rr[x], gg[x], bb[x]) = (
                (acc[0] / ws[0]) as f32,
                (acc[1] / ws[1]) as f32,
                (acc[2] / ws[2]) as f32,
            );
        }
    })
}

/// Planes of `w × h` filled row by row in parallel: `row(y, [r, g, b])` writes row `y`.
fn planes_by_rows(w: usize, h: usize, row: impl Fn(usize, [&mut [f32]; 3]) + Sync) -> Planes {
    let mut planes = Planes {
        width: w,
        height: h,
        rgb: [vec![0.0; w * h], vec![0.0; w * h], vec![0.0; w * h]],
    };
    let [pr, pg, pb] = &mut planes.rgb;
    pr.par_chunks_mut(w)
        .zip(pg.par_chunks_mut(w))
        .zip(pb.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((r, g), b))| row(y, [r, g, b]));
    planes
}

/// Malvar–He–Cutler (ICASSP 2004) gradient-corrected bilinear demosaic, for Bayer mosaics.
/// Quad Bayer mosaics fall back to [`demosaic_bilinear`].
pub fn demosaic_malvar(m: &Mosaic<'_>) -> Planes {
    planes_by_rows(m.width, m.height, malvar_rows(m))
}

/// [`demosaic_malvar`] as a row filler.
fn malvar_rows<'a>(m: &'a Mosaic<'_>) -> RowFill<'a> {
    if m.cell != 1 {
        return bilinear_rows(m);
    }
    let (w, h) = (m.width, m.height);
    let mut colour = [[0usize; 2]; 2];
    for (y, row) in colour.iter_mut().enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            *v = m.color_wrapped(x as isize, y as isize);
        }
    }
    Box::new(move |y, [r, g, b]| {
        let yi = y as isize;
        let interior_y = y >= 2 && y + 2 < h;
        for x in 0..w {
            let xi = x as isize;
            let c = colour[y & 1][x & 1];
            let row_c = colour[y & 1][(x + 1) & 1];
            // The interior reads the mosaic directly, the 2-pixel border through the
            // CFA-preserving fold; both sum the taps in the same order (same bits).
            let out = if interior_y && x >= 2 && x + 2 < w {
                malvar_pixel(
                    &Direct {
                        v: m.values,
                        i: y * w + x,
                        w,
                    },
                    c,
                    row_c,
                )
            } else {
                malvar_pixel(&Folded { m, x: xi, y: yi }, c, row_c)
            };
            (r[x], g[x], b[x]) = (out[0], out[1], out[2]);
        }
    })
}

// Malvar–He–Cutler kernels ×8, indexed [dy + 2][dx + 2].
const G_AT_RB: [[f32; 5]; 5] = [
    [0.0, 0.0, -1.0, 0.0, 0.0],
    [0.0, 0.0, 2.0, 0.0, 0.0],
    [-1.0, 2.0, 4.0, 2.0, -1.0],
    [0.0, 0.0, 2.0, 0.0, 0.0],
    [0.0, 0.0, -1.0, 0.0, 0.0],
];
const RB_AT_G_ROW: [[f32; 5]; 5] = [
    [0.0, 0.0, 0.5, 0.0, 0.0],
    [0.0, -1.0, 0.0, -1.0, 0.0],
    [-1.0, 4.0, 5.0, 4.0, -1.0],
    [0.0, -1.0, 0.0, -1.0, 0.0],
    [0.0, 0.0, 0.5, 0.0, 0.0],
];
const RB_AT_G_COL: [[f32; 5]; 5] = [
    [0.0, 0.0, -1.0, 0.0, 0.0],
    [0.0, -1.0, 4.0, -1.0, 0.0],
    [0.5, 0.0, 5.0, 0.0, 0.5],
    [0.0, -1.0, 4.0, -1.0, 0.0],
    [0.0, 0.0, -1.0, 0.0, 0.0],
];
const RB_AT_BR: [[f32; 5]; 5] = [
    [0.0, 0.0, -1.5, 0.0, 0.0],
    [0.0, 2.0, 0.0, 2.0, 0.0],
    [-1.5, 0.0, 6.0, 0.0, -1.5],
    [0.0, 2.0, 0.0, 2.0, 0.0],
    [0.0, 0.0, -1.5, 0.0, 0.0],
];

/// Mosaic values around one pixel, at offsets `(dx, dy)`.
trait Taps {
    fn at(&self, dx: isize, dy: isize) -> f32;
}

/// An interior pixel (index `i`): direct reads.
struct Direct<'a> {
    v: &'a [f32],
    i: usize,
    w: usize,
}

impl Taps for Direct<'_> {
    #[inline(always)]
    fn at(&self, dx: isize, dy: isize) -> f32 {
        self.v[(self.i as isize + dy * self.w as isize + dx) as usize]
    }
}

/// A pixel within 2 of the border: reads folded by whole CFA periods ([`Mosaic::at`]).
struct Folded<'a, 'm> {
    m: &'a Mosaic<'m>,
    x: isize,
    y: isize,
}

impl Taps for Folded<'_, '_> {
    #[inline(always)]
    fn at(&self, dx: isize, dy: isize) -> f32 {
        self.m.at(self.x + dx, self.y + dy)
    }
}

/// One Malvar pixel of filter colour `c` (`row_c`: the colour of its right neighbour).
#[inline(always)]
fn malvar_pixel(t: &impl Taps, c: usize, row_c: usize) -> [f32; 3] {
    let mut out = [0.0f32; 3];
    out[c] = t.at(0, 0);
    if c == 1 {
        // Green: the colour sharing this row, and the other one in the column.
        out[row_c] = malvar_apply(&RB_AT_G_ROW, t);
        out[2 - row_c] = malvar_apply(&RB_AT_G_COL, t);
    } else {
        out[1] = malvar_apply(&G_AT_RB, t);
        out[2 - c] = malvar_apply(&RB_AT_BR, t);
    }
    out
}

/// One kernel's taps summed in row-major order, ÷ 8 (unrolled: the kernels are constants).
#[inline(always)]
fn malvar_apply(k: &[[f32; 5]; 5], t: &impl Taps) -> f32 {
    let mut s = 0.0;
    for (dy, row) in k.iter().enumerate() {
        for (dx, wt) in row.iter().enumerate() {
            if *wt != 0.0 {
                s += wt * t.at(dx as isize - 2, dy as isize - 2);
            }
        }
    }
    s / 8.0
}

/// Hamilton–Adams edge-directed demosaic (US patent 5,629,734, 1997) for Bayer mosaics: green at
/// R/B sites is interpolated along the direction (horizontal or vertical) of the smaller
/// gradient `|ΔG| + |Δ²C|`, with the Laplacian correction `Δ²C/4` of the site's own colour; R and B
/// are then interpolated as colour differences `C − G` (at G sites from the two neighbours of
/// that colour, at B/R sites along the diagonal of the smaller gradient). Exact on signals that
/// are linear in every channel. Quad Bayer mosaics fall back to [`demosaic_bilinear`].
pub fn demosaic_hamilton_adams(m: &Mosaic<'_>) -> Planes {
    if m.cell != 1 {
        return demosaic_bilinear(m);
    }
    let w = m.width;
    let green: Vec<f32> = (0..w * m.height)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let v = m.at(x, y);
            if m.color_wrapped(x, y) == 1 {
                return v;
            }
            let lap_h = 2.0 * v - m.at(x - 2, y) - m.at(x + 2, y);
            let lap_v = 2.0 * v - m.at(x, y - 2) - m.at(x, y + 2);
            let (gl, gr, gu, gd) = (
                m.at(x - 1, y),
                m.at(x + 1, y),
                m.at(x, y - 1),
                m.at(x, y + 1),
            );
            let dh = (gl - gr).abs() + lap_h.abs();
            let dv = (gu - gd).abs() + lap_v.abs();
            let eh = (gl + gr) / 2.0 + lap_h / 4.0;
            let ev = (gu + gd) / 2.0 + lap_v / 4.0;
            if dh < dv {
                eh
            } else if dv < dh {
                ev
            } else {
                (eh + ev) / 2.0
            }
        })
        .collect();
    let g = |x: isize, y: isize| m.plane_at(&green, x, y);
    let diff = |x: isize, y: isize| m.at(x, y) - g(x, y);
    let px: Vec<[f32; 3]> = (0..w * m.height)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let c = m.color_wrapped(x, y);
            let gv = g(x, y);
            let mut out = [0.0; 3];
            out[1] = gv;
            if c == 1 {
                let row_c = m.color_wrapped(x + 1, y);
                out[row_c] = gv + (diff(x - 1, y) + diff(x + 1, y)) / 2.0;
                out[2 - row_c] = gv + (diff(x, y - 1) + diff(x, y + 1)) / 2.0;
            } else {
                out[c] = m.at(x, y);
                let d1 = (m.at(x - 1, y - 1) - m.at(x + 1, y + 1)).abs()
                    + (2.0 * gv - g(x - 1, y - 1) - g(x + 1, y + 1)).abs();
                let d2 = (m.at(x + 1, y - 1) - m.at(x - 1, y + 1)).abs()
                    + (2.0 * gv - g(x + 1, y - 1) - g(x - 1, y + 1)).abs();
                let e1 = gv + (diff(x - 1, y - 1) + diff(x + 1, y + 1)) / 2.0;
                let e2 = gv + (diff(x + 1, y - 1) + diff(x - 1, y + 1)) / 2.0;
                out[2 - c] = if d1 < d2 {
                    e1
                } else if d2 < d1 {
                    e2
                } else {
                    (e1 + e2) / 2.0
                };
            }
            out
        })
        .collect();
    to_planes(w, m.height, &px)
}

fn to_planes(width: usize, height: usize, px: &[[f32; 3]]) -> Planes {
    let plane = |c: usize| px.iter().map(|p| p[c]).collect::<Vec<f32>>();
    Planes {
        width,
        height,
        rgb: [plane(0), plane(1), plane(2)],
    }
}

/// sRGB encoding of a linear value in [0, 1].
pub fn srgb_encode(v: f64) -> f64 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// The tone curve and 8-bit rounding of [`Isp::encode`] without sharpening, as a lookup: the
/// byte is a non-decreasing step function of the linear value, so it is the number of its 255
/// step thresholds at or below the value. The thresholds are found by bisection over the f32
/// values themselves, so the lookup gives the same bytes as the direct formula for every input
/// (tested).
struct Quantiser {
    tone: Tone,
    /// `thr[n]`: the smallest f32 whose byte is ≥ n (`thr[0]` = 0, `thr[256]` = +∞).
    thr: [f32; 257],
    /// Byte at the start of each of [`Quantiser::BUCKETS`] buckets of [0, 1].
    lut: Vec<u8>,
    /// No bucket holds more than one threshold (the steepest tone slope, sRGB's 12.92 · 255
    /// per unit, is below one step per bucket), so one comparison settles every byte.
    one_step: bool,
}

impl Quantiser {
    const BUCKETS: usize = 4096;

    /// The direct formula of [`Isp::encode`] with no detail term.
    fn direct(tone: Tone, v: f32) -> u8 {
        let v = v as f64;
        let t = (match tone {
            Tone::Srgb => srgb_encode(v),
            Tone::Linear => v.clamp(0.0, 1.0),
        }) as f32;
        ((t + 0.0).clamp(0.0, 1.0) * 255.0).round() as u8
    }

    fn new(tone: Tone) -> Quantiser {
        let mut thr = [f32::INFINITY; 257];
        thr[0] = 0.0;
        for n in 1..=255u8 {
            // Positive f32 order = bit-pattern order: bisect on the bits in [0, 2.0].
            let (mut lo, mut hi) = (0u32, 2.0f32.to_bits());
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if Self::direct(tone, f32::from_bits(mid)) >= n {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            thr[n as usize] = f32::from_bits(lo);
        }
        let lut: Vec<u8> = (0..=Self::BUCKETS)
            .map(|i| Self::direct(tone, i as f32 / Self::BUCKETS as f32))
            .collect();
        let one_step = (0..Self::BUCKETS).all(|i| {
            let end = (i + 1) as f32 / Self::BUCKETS as f32;
            let b = lut[i] as usize;
            b >= 254 || thr[b + 2] >= end
        });
        Quantiser {
            tone,
            thr,
            lut,
            one_step,
        }
    }

    #[inline]
    fn byte(&self, v: f32) -> u8 {
        if !(v > 0.0) {
            // Zero, negative, NaN: rare, and the formula settles them.
            return Self::direct(self.tone, v);
        }
        let i = ((v * Self::BUCKETS as f32) as usize).min(Self::BUCKETS);
        let mut b = self.lut[i];
        if self.one_step {
            // Branch-free: noisy photos make the comparison unpredictable.
            return b.saturating_add((v >= self.thr[b as usize + 1]) as u8);
        }
        while b < 255 && v >= self.thr[b as usize + 1] {
            b += 1;
        }
        b
    }
}

/// Linear output level of the cell-average of full white. Below 1 so that the moiré, whose
/// extremes reach about twice the mean on a white screen, is not clipped in the photo.
pub const MEAN_WHITE_LINEAR: f64 = 0.5;

/// The ISP constants of a scene.
#[derive(Debug, Clone)]
pub struct Isp {
    /// Settings.
    pub settings: moire_model::Isp,
    /// Black level, DN (subtracted when `settings.black_level`).
    pub black_dn: f32,
    /// DN that maps to linear 1.0: the brightest channel's mean response to full white maps to
    /// [`MEAN_WHITE_LINEAR`].
    pub white_dn: f32,
    /// White-balance gains per filter for [`WhiteBalance::Screen`] (the calibration the CCM
    /// assumes); [`WhiteBalance::GreyWorld`] replaces them per image.
    pub wb: [f32; 3],
    /// Colour-correction matrix (white-balanced camera RGB → screen primaries), calibrated for
    /// the screen-white balance.
    pub ccm: Matrix3<f64>,
}

impl Isp {
    /// Builds the ISP for a scene whose full white yields `electrons_per_unit` electrons per unit
    /// drive, read out at `gain_dn_per_e`.
    pub fn new(scene: &Scene, electrons_per_unit: f64, gain_dn_per_e: f64) -> Isp {
        let m = Matrix3::from_fn(|r, c| scene.camera.crosstalk[r][c]);
        let white = m * nalgebra::Vector3::new(1.0, 1.0, 1.0);
        let max = white.max();
        let wb_ref = [0, 1, 2].map(|k| (max / white[k]) as f32);
        let ccm = if scene.isp.ccm {
            let g_inv =
                Matrix3::from_diagonal(&nalgebra::Vector3::from_fn(|k, _| 1.0 / wb_ref[k] as f64));
            m.try_inverse()
                .map(|mi| mi * g_inv * max)
                .unwrap_or_else(Matrix3::identity)
        } else {
            Matrix3::identity()
        };
        Isp {
            settings: scene.isp,
            black_dn: scene.camera.black_level_dn as f32,
            white_dn: (electrons_per_unit * max * gain_dn_per_e / MEAN_WHITE_LINEAR) as f32,
            wb: wb_ref,
            ccm,
        }
    }

    /// White-balance gains for this mosaic (linear values, colours given by `color`).
    fn gains(
        &self,
        lin: &[f32],
        width: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
    ) -> [f32; 3] {
        match self.settings.white_balance {
            WhiteBalance::Screen => self.wb,
            WhiteBalance::None => [1.0; 3],
            WhiteBalance::GreyWorld => {
                let mut sum = [0.0f64; 3];
                let mut n = [0u64; 3];
                for (i, &v) in lin.iter().enumerate() {
                    let c = color(i % width, i / width);
                    sum[c] += v as f64;
                    n[c] += 1;
                }
                let mean = [0, 1, 2].map(|c| sum[c] / n[c].max(1) as f64);
                let top = mean.iter().cloned().fold(0.0, f64::max);
                [0, 1, 2].map(|c| {
                    if mean[c] > 0.0 {
                        (top / mean[c]) as f32
                    } else {
                        1.0
                    }
                })
            }
        }
    }

    /// DN mosaic → linear RGB planes after black level, normalisation, demosaic, WB and CCM.
    pub fn linear(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
    ) -> Planes {
        self.with_mosaic(dn, width, height, color, cell, |mosaic, wb| {
            let mut planes = match self.settings.demosaic {
                Demosaic::Malvar => demosaic_malvar(mosaic),
                Demosaic::Bilinear => demosaic_bilinear(mosaic),
                Demosaic::HamiltonAdams => demosaic_hamilton_adams(mosaic),
            };
            let ccm = self.ccm.cast::<f32>();
            let [r, g, b] = &mut planes.rgb;
            r.par_iter_mut()
                .zip(g.par_iter_mut())
                .zip(b.par_iter_mut())
                .for_each(|((r, g), b)| [*r, *g, *b] = correct(&ccm, wb, [*r, *g, *b]));
            planes
        })
    }

    /// `f` of the normalised mosaic ([`Isp::normalise`]) and its white-balance gains.
    fn with_mosaic<T>(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
        f: impl FnOnce(&Mosaic<'_>, [f32; 3]) -> T,
    ) -> T {
        let lin = self.normalise(dn);
        let wb = self.gains(&lin, width, color);
        let mosaic = Mosaic {
            width,
            height,
            values: &lin,
            color,
            cell,
        };
        f(&mosaic, wb)
    }

    /// DN → linear values: black level subtracted, exposure normalised.
    fn normalise(&self, dn: &[u16]) -> Vec<f32> {
        let scale = 1.0 / self.white_dn.max(1e-6);
        let black = if self.settings.black_level {
            self.black_dn
        } else {
            0.0
        };
        dn.par_iter().map(|&v| (v as f32 - black) * scale).collect()
    }

    /// [`Isp::linear`] then [`Isp::encode`] one row at a time, for the settings where every
    /// output row depends on the mosaic alone (a row-local demosaic, no unsharp mask): the same
    /// arithmetic in the same order, so the same bytes, without the three full-frame planes.
    /// Only for settings where [`Isp::by_rows`] holds.
    fn process_by_rows(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
    ) -> Vec<u8> {
        self.with_mosaic(dn, width, height, color, cell, |mosaic, wb| {
            let fill = match self.settings.demosaic {
                Demosaic::Malvar => malvar_rows(mosaic),
                _ => bilinear_rows(mosaic),
            };
            let ccm = self.ccm.cast::<f32>();
            let q = Quantiser::new(self.settings.tone);
            let mut out = vec![0u8; width * height * 3];
            out.par_chunks_mut(3 * width).enumerate().for_each_init(
                || {
                    [
                        vec![0.0f32; width],
                        vec![0.0f32; width],
                        vec![0.0f32; width],
                    ]
                },
                |[r, g, b], (y, row)| {
                    fill(y, [r, g, b]);
                    for (x, px) in row.chunks_exact_mut(3).enumerate() {
                        let o = correct(&ccm, wb, [r[x], g[x], b[x]]);
                        for k in 0..3 {
                            px[k] = q.byte(o[k]);
                        }
                    }
                },
            );
            out
        })
    }

    /// Whether every output row depends on the mosaic alone: a row-local demosaic and no
    /// unsharp mask.
    fn by_rows(&self) -> bool {
        self.settings.sharpen <= 0.0 && self.settings.demosaic != Demosaic::HamiltonAdams
    }

    /// Linear planes → 8-bit RGB (row-major): tone curve, optional unsharp mask on luma,
    /// rounding.
    pub fn encode(&self, planes: &Planes) -> Vec<u8> {
        let (w, h) = (planes.width, planes.height);
        let tone = self.settings.tone;
        if self.settings.sharpen <= 0.0 {
            // No unsharp mask: each byte is a monotone step function of its linear value.
            let q = Quantiser::new(tone);
            let mut out = vec![0u8; w * h * 3];
            out.par_chunks_mut(3 * w).enumerate().for_each(|(y, row)| {
                for (x, px) in row.chunks_exact_mut(3).enumerate() {
                    for k in 0..3 {
                        px[k] = q.byte(planes.rgb[k][y * w + x]);
                    }
                }
            });
            return out;
        }
        let toned: Vec<[f32; 3]> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                [0, 1, 2].map(|k| {
                    let v = planes.rgb[k][i] as f64;
                    (match tone {
                        Tone::Srgb => srgb_encode(v),
                        Tone::Linear => v.clamp(0.0, 1.0),
                    }) as f32
                })
            })
            .collect();
        let amount = self.settings.sharpen as f32;
        let luma = |p: &[f32; 3]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
        let detail: Option<Vec<f32>> = (amount > 0.0).then(|| {
            let y: Vec<f32> = toned.iter().map(luma).collect();
            let at = |x: isize, yy: isize| {
                let x = x.clamp(0, w as isize - 1) as usize;
                let yy = yy.clamp(0, h as isize - 1) as usize;
                y[yy * w + x]
            };
            (0..w * h)
                .into_par_iter()
                .map(|i| {
                    let (x, yy) = ((i % w) as isize, (i / w) as isize);
                    // 3×3 binomial blur: [1 2 1]ᵀ[1 2 1]/16.
                    let mut b = 0.0;
                    for (dy, wy) in [(-1, 1.0), (0, 2.0), (1, 1.0)] {
                        for (dx, wx) in [(-1, 1.0), (0, 2.0), (1, 1.0)] {
                            b += wx * wy * at(x + dx, yy + dy);
                        }
                    }
                    y[i] - b / 16.0
                })
                .collect()
        });
        let mut out = vec![0u8; w * h * 3];
        out.par_chunks_mut(3).enumerate().for_each(|(i, px)| {
            let d = detail.as_ref().map_or(0.0, |d| amount * d[i]);
            for k in 0..3 {
                px[k] = ((toned[i][k] + d).clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        });
        out
    }

    /// [`Isp::process`], recording the wall time of its stages in `tm`.
    pub fn process_timed(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
        tm: &mut crate::Timings,
    ) -> Vec<u8> {
        if self.by_rows() {
            return tm.time(
                "isp: black level, demosaic, WB, CCM, tone, 8-bit (by rows)",
                || self.process_by_rows(dn, width, height, color, cell),
            );
        }
        let planes = tm.time("isp: black level, demosaic, WB, CCM", || {
            self.linear(dn, width, height, color, cell)
        });
        tm.time("isp: tone curve, sharpening, 8-bit", || {
            self.encode(&planes)
        })
    }

    /// DN mosaic → 8-bit RGB photo (row-major): [`Isp::linear`] then [`Isp::encode`] (row by
    /// row where the settings allow, with the same bytes).
    pub fn process(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
    ) -> Vec<u8> {
        if self.by_rows() {
            self.process_by_rows(dn, width, height, color, cell)
        } else {
            self.encode(&self.linear(dn, width, height, color, cell))
        }
    }
}

/// White balance then colour correction of one camera-RGB pixel.
#[inline(always)]
fn correct(ccm: &Matrix3<f32>, wb: [f32; 3], rgb: [f32; 3]) -> [f32; 3] {
    let cam = nalgebra::Vector3::new(rgb[0] * wb[0], rgb[1] * wb[1], rgb[2] * wb[2]);
    let o = ccm * cam;
    [o[0], o[1], o[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tone lookup gives the direct formula's byte for every input: around each step
    /// threshold, on a fine sweep of [−0.1, 1.2], and for the special values.
    #[test]
    fn quantiser_matches_the_formula() {
        for tone in [Tone::Srgb, Tone::Linear] {
            let q = Quantiser::new(tone);
            let mut checked = 0u64;
            let mut check = |v: f32| {
                assert_eq!(q.byte(v), Quantiser::direct(tone, v), "{tone:?} at {v:e}");
                checked += 1;
            };
            for &t in &q.thr[1..256] {
                let b = t.to_bits();
                for d in 0..4 {
                    check(f32::from_bits(b + d));
                    check(f32::from_bits(b - d));
                }
            }
            for i in 0..2_000_000 {
                check(-0.1 + 1.3 * i as f32 / 2e6);
            }
            for v in [
                0.0,
                -0.0,
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                1.0,
                1e-30,
            ] {
                check(v);
            }
            assert!(checked > 2_000_000);
            assert!(q.one_step, "{tone:?}: a bucket holds two thresholds");
        }
    }

    /// The row-by-row path gives the bytes of the full-frame planes path, for both row-local
    /// demosaics, Bayer and Quad Bayer, both tone curves, with and without black level, on a
    /// mosaic with saturated, negative-after-black and mid-grey values.
    #[test]
    fn rows_path_matches_planes_path() {
        let (w, h) = (37usize, 23usize);
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let dn: Vec<u16> = (0..w * h)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x % 1100) as u16
            })
            .collect();
        let ccm = Matrix3::new(1.6, -0.4, -0.2, -0.3, 1.5, -0.2, -0.1, -0.5, 1.6);
        for (cell, color) in [
            (1usize, &rggb as &(dyn Fn(usize, usize) -> usize + Sync)),
            (2, &|x: usize, y: usize| rggb(x / 2, y / 2)),
        ] {
            for demosaic in [Demosaic::Malvar, Demosaic::Bilinear] {
                for tone in [Tone::Srgb, Tone::Linear] {
                    for black_level in [true, false] {
                        let isp = Isp {
                            settings: moire_model::Isp {
                                demosaic,
                                white_balance: WhiteBalance::Screen,
                                ccm: true,
                                tone,
                                black_level,
                                sharpen: 0.0,
                                jpeg: false,
                                jpeg_quality: 92,
                                chroma_subsampling: Default::default(),
                            },
                            black_dn: 64.0,
                            white_dn: 700.0,
                            wb: [1.9, 1.0, 1.6],
                            ccm,
                        };
                        assert!(isp.by_rows());
                        let rows = isp.process(&dn, w, h, color, cell);
                        let planes = isp.encode(&isp.linear(&dn, w, h, color, cell));
                        assert_eq!(rows, planes, "{demosaic:?} {tone:?} cell {cell}");
                    }
                }
            }
        }
    }

    fn rggb(x: usize, y: usize) -> usize {
        moire_model::CfaPattern::Rggb.color_at(x as u32, y as u32)
    }

    #[test]
    fn demosaics_reproduce_a_linear_ramp() {
        // A ramp that is linear in x and y in every channel is reproduced exactly by both
        // methods away from the border (Malvar's corrections vanish on linear signals).
        let (w, h) = (16, 12);
        let f = |c: usize, x: usize, y: usize| {
            0.1 + 0.02 * x as f32 + 0.01 * y as f32 + 0.05 * c as f32
        };
        let vals: Vec<f32> = (0..w * h)
            .map(|i| f(rggb(i % w, i / w), i % w, i / w))
            .collect();
        for planes in [
            demosaic_bilinear(&Mosaic {
                width: w,
                height: h,
                values: &vals,
                color: &rggb,
                cell: 1,
            }),
            demosaic_malvar(&Mosaic {
                width: w,
                height: h,
                values: &vals,
                color: &rggb,
                cell: 1,
            }),
            demosaic_hamilton_adams(&Mosaic {
                width: w,
                height: h,
                values: &vals,
                color: &rggb,
                cell: 1,
            }),
        ] {
            // Beyond each kernel's reach of the border (Hamilton–Adams: 3 px).
            for y in 3..h - 3 {
                for x in 3..w - 3 {
                    for c in 0..3 {
                        let got = planes.rgb[c][y * w + x];
                        assert!(
                            (got - f(c, x, y)).abs() < 1e-5,
                            "c{c} ({x},{y}) {got} vs {}",
                            f(c, x, y)
                        );
                    }
                }
            }
        }
    }

    /// Mean false-colour energy `(R − G)² + (B − G)²` of a demosaiced grey zone plate
    /// `0.5 + 0.4·cos(π r²/(2R))` (local frequency rising to 0.5 cycles/px at radius R), away from
    /// the border (all of it: up to 0.5 cycles/px), and restricted to local frequencies below
    /// `f_max` cycles/px.
    fn zone_plate_false_colour(demosaic: fn(&Mosaic<'_>) -> Planes, f_max: f64) -> (f64, f64) {
        let n = 128usize;
        let r_max = 64.0;
        let c = (n as f64 - 1.0) / 2.0;
        let f = |x: usize, y: usize| {
            let r2 = (x as f64 - c).powi(2) + (y as f64 - c).powi(2);
            (0.5 + 0.4 * (std::f64::consts::PI * r2 / (2.0 * r_max)).cos()) as f32
        };
        let vals: Vec<f32> = (0..n * n).map(|i| f(i % n, i / n)).collect();
        let p = demosaic(&Mosaic {
            width: n,
            height: n,
            values: &vals,
            color: &rggb,
            cell: 1,
        });
        let (mut all, mut low, mut n_all, mut n_low) = (0.0, 0.0, 0usize, 0usize);
        for y in 4..n - 4 {
            for x in 4..n - 4 {
                let i = y * n + x;
                let e = ((p.rgb[0][i] - p.rgb[1][i]) as f64).powi(2)
                    + ((p.rgb[2][i] - p.rgb[1][i]) as f64).powi(2);
                let r = ((x as f64 - c).powi(2) + (y as f64 - c).powi(2)).sqrt();
                // Local frequency of cos(π r²/(2R)): r/(2R) cycles/px.
                all += e;
                n_all += 1;
                if r / (2.0 * r_max) < f_max {
                    low += e;
                    n_low += 1;
                }
            }
        }
        (all / n_all as f64, low / n_low as f64)
    }

    #[test]
    fn zone_plate_false_colour_ranks_the_demosaics() {
        for f_max in [0.15, 0.25] {
            let (bil, bil_low) = zone_plate_false_colour(demosaic_bilinear, f_max);
            let (mal, mal_low) = zone_plate_false_colour(demosaic_malvar, f_max);
            let (ha, ha_low) = zone_plate_false_colour(demosaic_hamilton_adams, f_max);
            eprintln!(
                "zone plate false colour (all / below {f_max} c/px): bilinear {bil:.2e} / {bil_low:.2e}, \
                 malvar {mal:.2e} / {mal_low:.2e}, hamilton-adams {ha:.2e} / {ha_low:.2e}"
            );
            // Bilinear aliases the most colour; near Nyquist every method aliases, but below it
            // the gradient-corrected and edge-directed methods make several times less.
            assert!(bil_low > 1e-3, "bilinear false colour {bil_low}");
            assert!(ha < 0.9 * bil && mal < 0.9 * bil, "{bil} {mal} {ha}");
            assert!(
                ha_low < 0.5 * bil_low && mal_low < 0.5 * bil_low,
                "{bil_low} {mal_low} {ha_low}"
            );
        }
    }
}
