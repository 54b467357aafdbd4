//! Pixel-domain steps: decoding, the centre part (§5.1), colour planes and channel
//! combinations, and the paper's enhancement chain (histogram equalisation, multi-scale Gaussian
//! illumination correction with adaptive gamma, binarisation, median filter).
//!
//! Coordinates: pixel centres at integer `(col, row)`, col to the right, row downward.

use std::io::Cursor;

use image::RgbImage;
use serde::Serialize;

use crate::errors::EstimateError;

/// Largest accepted image side when decoding, in pixels (a 108 MP photo is 12 000 px wide).
pub const MAX_DECODE_SIDE_PX: u32 = 16_384;
/// Largest decoder allocation in bytes.
pub const MAX_DECODE_ALLOC_BYTES: u64 = 1 << 30;

/// Decodes PNG or JPEG bytes into an 8-bit sRGB RGB image.
///
/// Never panics: decoder limits bound the allocation, and a panic inside a decoder (which
/// would be a decoder bug) is caught and reported as [`EstimateError::Decode`].
///
/// # Errors
/// [`EstimateError::Decode`] for anything that is not a decodable image within the limits.
pub fn decode_photo(bytes: &[u8]) -> Result<RgbImage, EstimateError> {
    let result = std::panic::catch_unwind(|| -> Result<RgbImage, EstimateError> {
        let mut reader = image::ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| EstimateError::Decode(e.to_string()))?;
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(MAX_DECODE_SIDE_PX);
        limits.max_image_height = Some(MAX_DECODE_SIDE_PX);
        limits.max_alloc = Some(MAX_DECODE_ALLOC_BYTES);
        reader.limits(limits);
        let img = reader
            .decode()
            .map_err(|e| EstimateError::Decode(e.to_string()))?;
        // An RGB8 decode is moved, not converted (a 48 MP frame is 144 MB).
        Ok(img.into_rgb8())
    });
    match result {
        Ok(r) => r,
        Err(_) => Err(EstimateError::Decode(
            "decoder panicked on malformed input".into(),
        )),
    }
}

/// An axis-aligned pixel rectangle: columns `x0..x0+width`, rows `y0..y0+height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Rect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Rect {
    /// A square of side `side_px` centred on `(cx, cy)` (pixel coordinates), clipped to an image
    /// of `width_px × height_px`. `None` if the clipped rectangle is empty.
    pub fn centred_clipped(
        cx: f64,
        cy: f64,
        side_px: u32,
        width_px: u32,
        height_px: u32,
    ) -> Option<Rect> {
        let half = side_px as f64 / 2.0;
        let x0 = (cx - half + 0.5).floor().max(0.0);
        let y0 = (cy - half + 0.5).floor().max(0.0);
        let x1 = (cx - half + 0.5).floor() + side_px as f64;
        let y1 = (cy - half + 0.5).floor() + side_px as f64;
        let x1 = x1.min(width_px as f64);
        let y1 = y1.min(height_px as f64);
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        Some(Rect {
            x0: x0 as u32,
            y0: y0 as u32,
            width: (x1 - x0) as u32,
            height: (y1 - y0) as u32,
        })
    }

    /// Centre of the rectangle in pixel coordinates (pixel centres at integers).
    pub fn centre(&self) -> [f64; 2] {
        [
            self.x0 as f64 + (self.width as f64 - 1.0) / 2.0,
            self.y0 as f64 + (self.height as f64 - 1.0) / 2.0,
        ]
    }
}

/// Largest side of the centre part, px: about the paper's (one third of a 12 MP phone photo's
/// 3024-px short side). On a 27 or 48 MP photo one third of the short side (1504, 2000 px)
/// spans the same field of view with more pixels: its Cramér–Rao frequency floor is far below
/// what the distance needs (S1 × C6 at 387 mm: 0.0015 mm at 2000 px, 0.0016 mm at 1024 px,
/// against paper-mode errors of 0.1–2 mm), while every pass over it costs 3.8× a 1024-px
/// square's and the wider field adds perspective spread to the one frequency paper mode reads
/// (measured on the bench's S1 × C5 and S1 × C6 photos, docs/performance.md: paper distance
/// error −2.13 → −1.09 mm and −0.36 → −0.12 mm with the cap). The price: the low-frequency
/// floor `min_cycles / side` (6 cycles across the part) is 1/1024 per cycle instead of 1/1504
/// or 1/2000, so the inner working-range edges near `d_c` of those cameras move outward.
pub const MAX_CENTRE_SIDE_PX: u32 = 1024;

/// The centre part of §5.1: a centred square whose side is one third of the image's short side
/// (the paper's empirical choice that avoids vignetting and distortion near the edges), at most
/// [`MAX_CENTRE_SIDE_PX`].
pub fn centre_part(width_px: u32, height_px: u32) -> Rect {
    let side = (width_px.min(height_px) / 3).min(MAX_CENTRE_SIDE_PX);
    Rect {
        x0: (width_px - side) / 2,
        y0: (height_px - side) / 2,
        width: side,
        height: side,
    }
}

impl crate::pool::Pool {
    /// Returns the planes' samples for reuse.
    pub fn give_planes(&self, planes: impl IntoIterator<Item = Plane>) {
        for p in planes {
            self.give_real(p.data);
        }
    }
}

/// A real-valued image plane of one region, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width × height` samples, row-major.
    pub data: Vec<f64>,
}

impl Plane {
    /// A plane of zeros.
    pub fn zeros(width: usize, height: usize) -> Plane {
        Plane {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Sample at `(x, y)`.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f64 {
        self.data[y * self.width + x]
    }

    /// Row `y`.
    #[inline]
    pub fn row(&self, y: usize) -> &[f64] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Bilinear sample at continuous `(x, y)`, clamped to the plane.
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        let xm = (self.width - 1) as f64;
        let ym = (self.height - 1) as f64;
        let x = x.clamp(0.0, xm);
        let y = y.clamp(0.0, ym);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bot = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        top * (1.0 - fy) + bot * fy
    }
}

/// Which image signal the spectrum is taken of.
///
/// The CFA moiré is mostly chromatic: the R and B samples sit on their own square lattices of
/// period `P`, G on a quincunx that does not alias the raster fundamental to a low frequency, so
/// the low-frequency moiré lives in R and B (with a relative phase set by the subpixel layout,
/// see [`crate::spectrum::relative_phase_deg`]). Chroma differences also cancel most screen
/// content. [`Channel::ChromaPair`] sums the spectral power of R−G and B−G, which is immune to the
/// R/B phase (R−B cancels where R and B are in phase, R+B where they are in antiphase).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Pick the candidate with the strongest low-frequency peak (peak-to-background ratio).
    Auto,
    /// Rec. 709 luma of the linear planes.
    Luma,
    /// Red.
    Red,
    /// Green.
    Green,
    /// Blue.
    Blue,
    /// R − B.
    RedMinusBlue,
    /// R − G.
    RedMinusGreen,
    /// B − G.
    BlueMinusGreen,
    /// R + B.
    RedPlusBlue,
    /// Two planes, R − G and B − G, whose spectral powers add.
    ChromaPair,
}

impl Channel {
    /// The concrete candidates [`Channel::Auto`] chooses from.
    pub const CANDIDATES: [Channel; 9] = [
        Channel::ChromaPair,
        Channel::RedMinusBlue,
        Channel::RedMinusGreen,
        Channel::BlueMinusGreen,
        Channel::RedPlusBlue,
        Channel::Red,
        Channel::Blue,
        Channel::Green,
        Channel::Luma,
    ];

    /// Linear weights on (R, G, B) of each analysis plane of this channel.
    pub fn weights(self) -> Vec<[f64; 3]> {
        match self {
            Channel::Auto | Channel::ChromaPair => vec![[1.0, -1.0, 0.0], [0.0, -1.0, 1.0]],
            Channel::Luma => vec![[0.2126, 0.7152, 0.0722]],
            Channel::Red => vec![[1.0, 0.0, 0.0]],
            Channel::Green => vec![[0.0, 1.0, 0.0]],
            Channel::Blue => vec![[0.0, 0.0, 1.0]],
            Channel::RedMinusBlue => vec![[1.0, 0.0, -1.0]],
            Channel::RedMinusGreen => vec![[1.0, -1.0, 0.0]],
            Channel::BlueMinusGreen => vec![[0.0, -1.0, 1.0]],
            Channel::RedPlusBlue => vec![[1.0, 0.0, 1.0]],
        }
    }

    /// The analysis planes of this channel built from the R, G, B planes.
    pub fn planes(self, rgb: &[Plane; 3]) -> Vec<Plane> {
        self.planes_in(rgb, &crate::pool::Pool::default())
    }

    /// [`Channel::planes`] into buffers from `pool`.
    pub fn planes_in(self, rgb: &[Plane; 3], pool: &crate::pool::Pool) -> Vec<Plane> {
        let (w, h) = (rgb[0].width, rgb[0].height);
        self.weights()
            .into_iter()
            .map(|wt| {
                let mut data = pool.real(w * h);
                let [r, g, b] = rgb.each_ref().map(|p| &p.data[..w * h]);
                data.extend(
                    r.iter()
                        .zip(g)
                        .zip(b)
                        .map(|((r, g), b)| wt[0] * r + wt[1] * g + wt[2] * b),
                );
                Plane {
                    width: w,
                    height: h,
                    data,
                }
            })
            .collect()
    }
}

/// Histogram equalisation of a plane to [0, 1] (256 levels after min–max normalisation).
pub fn histogram_equalise(p: &Plane) -> Plane {
    let (lo, hi) = p
        .data
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let mut out = Plane::zeros(p.width, p.height);
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return out;
    }
    let level = |v: f64| (((v - lo) / (hi - lo)) * 255.0).round().clamp(0.0, 255.0) as usize;
    let mut hist = [0usize; 256];
    for &v in &p.data {
        hist[level(v)] += 1;
    }
    let mut cdf = [0.0f64; 256];
    let mut acc = 0usize;
    for i in 0..256 {
        acc += hist[i];
        cdf[i] = acc as f64 / p.data.len() as f64;
    }
    for (o, &v) in out.data.iter_mut().zip(&p.data) {
        *o = cdf[level(v)];
    }
    out
}

/// Separable box blur of radius `r_px` with edge clamping (running sums, O(1) per sample) of
/// the `w × h` samples `src` into `out`, `tmp` holding the horizontal pass. The vertical pass
/// keeps one running sum per column and walks the rows in order, so both passes read memory
/// sequentially.
fn box_blur_into(
    src: &[f64],
    w: usize,
    h: usize,
    r_px: usize,
    tmp: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    if r_px == 0 || src.is_empty() {
        out.clear();
        out.extend_from_slice(src);
        return;
    }
    let r = r_px as isize;
    let inv_n = 1.0 / (2 * r_px + 1) as f64;
    let clamp = |i: isize, m: usize| i.clamp(0, m as isize - 1) as usize;
    // Every sample is overwritten: resizing (not clearing) spares a memset of reused buffers.
    tmp.resize(w * h, 0.0);
    for (row, o_row) in src.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        let mut s: f64 = (-r..=r).map(|i| row[clamp(i, w)]).sum();
        for (x, o) in o_row.iter_mut().enumerate() {
            *o = s * inv_n;
            let x = x as isize;
            s += row[clamp(x + r + 1, w)] - row[clamp(x - r, w)];
        }
    }
    out.resize(w * h, 0.0);
    let tmp_row = |y: usize| &tmp[y * w..(y + 1) * w];
    let mut sums = vec![0.0; w];
    for i in -r..=r {
        for (s, v) in sums.iter_mut().zip(tmp_row(clamp(i, h))) {
            *s += v;
        }
    }
    for y in 0..h {
        for (o, s) in out[y * w..(y + 1) * w].iter_mut().zip(&sums) {
            *o = s * inv_n;
        }
        let (add, sub) = (clamp(y as isize + r + 1, h), clamp(y as isize - r, h));
        for ((s, a), b) in sums.iter_mut().zip(tmp_row(add)).zip(tmp_row(sub)) {
            *s += a - b;
        }
    }
}

/// Gaussian blur of standard deviation `sigma_px`, approximated by three box passes (the
/// variance of three boxes of width `2r+1` is `(2r+1)²−1)/4`).
pub fn gaussian_blur(p: &Plane, sigma_px: f64) -> Plane {
    let mut out = Vec::new();
    gaussian_blur_into(&p.data, p.width, p.height, sigma_px, &mut out);
    Plane {
        width: p.width,
        height: p.height,
        data: out,
    }
}

/// [`gaussian_blur`] of the `w × h` samples `src` into `out` (whose allocation is reused).
pub fn gaussian_blur_into(src: &[f64], w: usize, h: usize, sigma_px: f64, out: &mut Vec<f64>) {
    let r = gaussian_box_radius_px(sigma_px);
    // The intermediate passes live in per-thread buffers: the spectrum search blurs a
    // megasample plane per channel candidate, and fresh allocations of that size are
    // page-faulted in each time.
    thread_local! {
        static BUFFERS: std::cell::RefCell<(Vec<f64>, Vec<f64>)> = Default::default();
    }
    BUFFERS.with(|b| {
        let (tmp, mid) = &mut *b.borrow_mut();
        box_blur_into(src, w, h, r, tmp, out);
        box_blur_into(out, w, h, r, tmp, mid);
        box_blur_into(mid, w, h, r, tmp, out);
    });
}

/// Radius of each of the three box passes of [`gaussian_blur`] for `sigma_px` (three boxes of
/// radius `r` have variance `r(r + 1)`); the blur reads `3r` samples either side.
pub fn gaussian_box_radius_px(sigma_px: f64) -> usize {
    (((4.0 * sigma_px * sigma_px + 1.0).sqrt() - 1.0) / 2.0)
        .round()
        .max(0.0) as usize
}

/// Multi-scale Gaussian illumination estimate and adaptive gamma correction: the illumination
/// `L` is the mean of Gaussian blurs at 1.5 %, 8 % and 25 % of the plane side; each sample is
/// raised to `γ = 0.5^((m − L)/m)` (`m` = mean of `L`), which brightens dark corners
/// (vignetting) and darkens bright ones. Input and output in [0, 1].
pub fn illumination_correct(p: &Plane) -> Plane {
    let side = p.width.min(p.height) as f64;
    let scales = [0.015 * side, 0.08 * side, 0.25 * side];
    let mut illum = Plane::zeros(p.width, p.height);
    for s in scales {
        let b = gaussian_blur(p, s.max(1.0));
        for (a, v) in illum.data.iter_mut().zip(&b.data) {
            *a += v / scales.len() as f64;
        }
    }
    let m = illum.data.iter().sum::<f64>() / illum.data.len() as f64;
    let mut out = Plane::zeros(p.width, p.height);
    if m <= 0.0 {
        return out;
    }
    for i in 0..p.data.len() {
        let gamma = 0.5f64.powf((m - illum.data[i]) / m);
        out.data[i] = p.data[i].clamp(0.0, 1.0).powf(gamma);
    }
    out
}

/// Binarises at the median: 1 above, 0 otherwise.
pub fn binarise(p: &Plane) -> Plane {
    let mut sorted = p.data.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
    Plane {
        width: p.width,
        height: p.height,
        data: p
            .data
            .iter()
            .map(|&v| if v > median { 1.0 } else { 0.0 })
            .collect(),
    }
}

/// 3×3 median filter (edge-clamped) to remove isolated specks after binarisation.
pub fn median3(p: &Plane) -> Plane {
    let (w, h) = (p.width, p.height);
    let mut out = Plane::zeros(w, h);
    let mut win = [0.0f64; 9];
    for y in 0..h {
        for x in 0..w {
            let mut k = 0;
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                    let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                    win[k] = p.at(xx, yy);
                    k += 1;
                }
            }
            win.sort_by(f64::total_cmp);
            out.data[y * w + x] = win[4];
        }
    }
    out
}

/// The paper's enhancement chain (§5.1, Fig. 4): histogram equalisation → multi-scale Gaussian
/// illumination correction with gamma → binarisation → 3×3 median filter. It keeps the moiré's
/// frequency and discards its amplitude; binarisation adds odd harmonics (at 3·f_m), which the
/// band limits keep out of the peak search.
pub fn enhance_paper(p: &Plane) -> Plane {
    median3(&binarise(&illumination_correct(&histogram_equalise(p))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_part_is_a_third_of_the_short_side_up_to_the_cap_and_centred() {
        // 12 MP: one third (1008 px), below the cap.
        let c = centre_part(4032, 3024);
        assert_eq!((c.width, c.height, c.x0, c.y0), (1008, 1008, 1512, 1008));
        // 27 and 48 MP: capped, still centred on the image centre.
        for (w, h) in [(6016u32, 4512u32), (8000, 6000)] {
            let c = centre_part(w, h);
            assert_eq!(
                (c.width, c.height),
                (MAX_CENTRE_SIDE_PX, MAX_CENTRE_SIDE_PX)
            );
            let centre = c.centre();
            assert_eq!(centre, [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0]);
        }
    }
}
