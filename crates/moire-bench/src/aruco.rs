//! Classical baseline: ArUco + PnP (paper Fig. 18's comparison), given only the photo, the
//! camera's published parameters and which marker (`DICT_4X4_50` id, screen pixels per module)
//! the screen shows — never the truth.
//!
//! Detection ([`detect`]):
//! 1. Grey level: the green channel, decoded from sRGB to linear light. Linear, because the
//!    optics blur in linear light (on sRGB values the white surround bleeds ~0.3 px into the black
//!    border); green, because the demosaic samples it twice as densely as red and blue and the
//!    screen raster's colour moiré disturbs it least (over 40 poses of the small-photo probe,
//!    `examples/aruco.rs`, the worst corner error was 0.34 px on green, 1.8 px on the mean of
//!    R, G, B). Box-averaged down by a whole factor so
//!    the short side is about 640 px, then a Gaussian of σ = 1 px.
//! 2. Adaptive threshold at two window sizes (15 px and ⅙ of the short side): a pixel is dark
//!    when it is below 0.35 × the local mean of its window. A ratio in linear light: the
//!    moiré's troughs on the white screen (down to ~0.5 × the mean) stay above it, the black
//!    border (< 0.05 × white) below; inside large black areas the band along their edge is dark,
//!    which is all the outline needs.
//! 3. Connected components (8-connected) of dark pixels that do not touch the image border; the
//!    convex hull of each (from its row extremes); the quadrilateral of its four extreme vertices
//!    (the vertex farthest from the hull's centre, the one farthest from that, and the farthest
//!    on each side of their diagonal), kept when it covers ≥ 85 % of the hull and its sides are
//!    ≥ 24 px at detection scale.
//! 4. Sub-pixel corners on the full-resolution linear green image blurred by σ = 1 px (which
//!    removes the screen raster, ≈ 2 px per screen pixel at the bench's distances): along each
//!    side, away from its corners (12 %–88 %), one normal profile per pixel; on it the steepest
//!    dark → bright rise within the search reach, then the crossing of the mean of the *local*
//!    dark and bright levels (averaged 2.5–4.5 px either side of the rise, because the white
//!    surround is modulated by the moiré over tens of pixels). A total-least-squares line through
//!    these edge points (one round of outlier rejection at 3 × the robust σ), adjacent lines
//!    intersected. Two passes: reach 0.3 module, then 1.5 px.
//! 5. Decoding: the 6 × 6 module grid is sampled through the corner homography (4 × 4 points over
//!    the central 40 % of each module), split into black and white by two-means (rejected when
//!    the two means differ by < 25 % of the white one), the border is checked (≤ 3 of its 20
//!    modules white) and the 4 × 4 bits are matched against the eight dictionary codes in all
//!    four rotations; Hamming distance ≤ 1 is accepted.
//!
//! Pose ([`aruco_pnp`]): the marker's four outer corners on the screen plane (from the screen's
//! pitch and resolution and the marker placement [`moire_model::targets::aruco_origin_px`]) and
//! their detected images give a homography, decomposed and refined by
//! [`crate::baselines`]'s planar pose solver, the one the checkerboard baseline uses.

use image::RgbImage;
use moire_model::targets::{ARUCO_4X4_50, ARUCO_MODULES, ArucoTruth};
use moire_model::{Camera, Screen, Transfer};

use crate::baselines::{BaselinePose, apply, blur, homography, planar_pose};

/// A decoded `DICT_4X4_50` marker in a photo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Marker id (0–7).
    pub id: u32,
    /// Quarter turns clockwise of the marker as it appears in the photo (0–3): the marker's
    /// top-left corner is the `rotation`-th corner, clockwise on the photo, from the corner with
    /// the smallest `x + y`.
    pub rotation: u32,
    /// Outer corners, image px (OpenCV convention: x right, y down, pixel centres at integers),
    /// in OpenCV's order: the marker's top-left, top-right, bottom-right, bottom-left as
    /// displayed.
    pub corners_px: [[f64; 2]; 4],
    /// Bits that differ from the dictionary code (0 or 1).
    pub hamming: u32,
}

/// Target short side of the detection image, px.
const DETECT_SHORT_PX: usize = 640;
/// A pixel is dark when below `DARK_RATIO` × its local mean (linear light: the moiré's troughs
/// on a white screen stay well above it, the black border well below).
const DARK_RATIO: f64 = 0.35;
/// Smallest marker side accepted at detection scale, px (≥ 4 px per module).
const MIN_SIDE_PX: f64 = 24.0;
/// Gaussian blur of the full-resolution grey image for corner refinement and decoding, px: it
/// removes the screen raster (≈ 2 px per screen pixel at the bench's distances) and keeps the
/// marker's edges sharp.
const EDGE_SIGMA_PX: f64 = 1.0;
/// Most border modules read as white on an accepted marker.
const MAX_BORDER_ERRORS: u32 = 3;

/// sRGB code value → linear intensity in [0, 1].
fn linear_lut() -> [f64; 256] {
    std::array::from_fn(|i| Transfer::Srgb.to_linear(i as f64 / 255.0))
}

/// The linear green channel box-averaged by `s` × `s`.
fn grey_down(img: &RgbImage, s: usize) -> (Vec<f64>, usize, usize) {
    let lut = linear_lut();
    let (w, h) = (img.width() as usize / s, img.height() as usize / s);
    let raw = img.as_raw();
    let stride = img.width() as usize * 3;
    let mut out = vec![0.0; w * h];
    let norm = 1.0 / (s * s) as f64;
    for y in 0..h {
        for yy in y * s..(y + 1) * s {
            let row = &raw[yy * stride..];
            for (x, o) in out[y * w..(y + 1) * w].iter_mut().enumerate() {
                let px = &row[x * s * 3..(x + 1) * s * 3];
                *o += px
                    .iter()
                    .skip(1)
                    .step_by(3)
                    .map(|&v| lut[v as usize])
                    .sum::<f64>()
                    * norm;
            }
        }
    }
    (out, w, h)
}

/// Dark mask: below `DARK_RATIO` × the mean over a `win` × `win` window (summed-area table).
fn threshold(g: &[f64], w: usize, h: usize, win: usize) -> Vec<bool> {
    let mut sat = vec![0.0; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut run = 0.0;
        for x in 0..w {
            run += g[y * w + x];
            sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + run;
        }
    }
    let r = win / 2;
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let s = sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0]
                + sat[y0 * (w + 1) + x0];
            let mean = s / ((y1 - y0) * (x1 - x0)) as f64;
            out[y * w + x] = g[y * w + x] < DARK_RATIO * mean;
        }
    }
    out
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up frame.
fn convex_hull(mut p: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in it {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Shoelace area (positive for clockwise order on the image, whose y axis points down).
fn area(p: &[[f64; 2]]) -> f64 {
    (0..p.len())
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % p.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

/// The quadrilateral of a hull's four extreme vertices, clockwise on the image and starting at
/// the corner nearest the image's top-left, or `None` when the hull is not close to one.
fn quad_of_hull(hull: &[[f64; 2]]) -> Option<[[f64; 2]; 4]> {
    if hull.len() < 4 {
        return None;
    }
    let n = hull.len() as f64;
    let c = [
        hull.iter().map(|p| p[0]).sum::<f64>() / n,
        hull.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let far = |from: [f64; 2]| {
        *hull
            .iter()
            .max_by(|a, b| d2(**a, from).total_cmp(&d2(**b, from)))
            .unwrap_or(&from)
    };
    let a = far(c);
    let cc = far(a);
    let side = |q: &[f64; 2]| cross(a, cc, *q);
    let b = *hull.iter().max_by(|p, q| side(p).total_cmp(&side(q)))?;
    let d = *hull.iter().min_by(|p, q| side(p).total_cmp(&side(q)))?;
    if side(&b) <= 0.0 || side(&d) >= 0.0 {
        return None;
    }
    let mut quad = [a, b, cc, d];
    if area(&quad) < 0.0 {
        quad.reverse();
    }
    if area(&quad) < 0.85 * area(hull).abs() {
        return None;
    }
    let sides: Vec<f64> = (0..4)
        .map(|i| d2(quad[i], quad[(i + 1) % 4]).sqrt())
        .collect();
    let (lo, hi) = sides
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), s| (l.min(*s), h.max(*s)));
    if lo < MIN_SIDE_PX || lo < 0.25 * hi {
        return None;
    }
    let k0 = (0..4)
        .min_by(|i, j| (quad[*i][0] + quad[*i][1]).total_cmp(&(quad[*j][0] + quad[*j][1])))
        .unwrap_or(0);
    quad.rotate_left(k0);
    Some(quad)
}

/// Candidate quadrilaterals: hulls of dark components (not touching the border) of `dark`.
fn candidates(dark: &[bool], w: usize, h: usize) -> Vec<[[f64; 2]; 4]> {
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    let mut pix: Vec<(usize, usize)> = Vec::new();
    for start in 0..w * h {
        if !dark[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        pix.clear();
        let mut border = false;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            pix.push((x, y));
            if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                border = true;
                continue;
            }
            for (dx, dy) in [
                (-1isize, -1isize),
                (0, -1),
                (1, -1),
                (-1, 0),
                (1, 0),
                (-1, 1),
                (0, 1),
                (1, 1),
            ] {
                let j = (y as isize + dy) as usize * w + (x as isize + dx) as usize;
                if dark[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if border || (pix.len() as f64) < MIN_SIDE_PX * MIN_SIDE_PX * 0.3 {
            continue;
        }
        // Row extremes bound the component; their pixel corners span its hull.
        let y0 = pix.iter().map(|p| p.1).min().unwrap_or(0);
        let y1 = pix.iter().map(|p| p.1).max().unwrap_or(0);
        let mut ext = vec![(usize::MAX, 0usize); y1 - y0 + 1];
        for &(x, y) in &pix {
            let e = &mut ext[y - y0];
            e.0 = e.0.min(x);
            e.1 = e.1.max(x);
        }
        let mut pts = Vec::with_capacity(4 * ext.len());
        for (k, &(a, b)) in ext.iter().enumerate() {
            let y = (y0 + k) as f64;
            for (x, dy) in [(a as f64 - 0.5, -0.5), (a as f64 - 0.5, 0.5)] {
                pts.push([x, y + dy]);
            }
            for (x, dy) in [(b as f64 + 0.5, -0.5), (b as f64 + 0.5, 0.5)] {
                pts.push([x, y + dy]);
            }
        }
        let hull = convex_hull(pts);
        if let Some(q) = quad_of_hull(&hull) {
            // The dark pixels of a marker cover at least its border (20/36 of it), blurred.
            if pix.len() as f64 >= 0.3 * area(&q) {
                out.push(q);
            }
        }
    }
    out
}

/// A blurred full-resolution grey crop, sampled bilinearly in image coordinates.
struct Patch {
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
    v: Vec<f64>,
}

impl Patch {
    fn new(img: &RgbImage, quad: &[[f64; 2]; 4], margin: f64, sigma: f64) -> Option<Patch> {
        let (iw, ih) = (img.width() as f64, img.height() as f64);
        let lo = |k: usize| quad.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min) - margin;
        let hi = |k: usize| quad.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max) + margin;
        let (x0, y0) = (lo(0).max(0.0) as usize, lo(1).max(0.0) as usize);
        let (x1, y1) = (
            hi(0).min(iw - 1.0) as usize + 1,
            hi(1).min(ih - 1.0) as usize + 1,
        );
        if x1 <= x0 + 4 || y1 <= y0 + 4 {
            return None;
        }
        let (w, h) = (x1 - x0, y1 - y0);
        let lut = linear_lut();
        let mut g = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                g[y * w + x] = lut[img.get_pixel((x0 + x) as u32, (y0 + y) as u32).0[1] as usize];
            }
        }
        let v = blur(&g, w, h, sigma, [0, 0, w, h]);
        Some(Patch { x0, y0, w, h, v })
    }

    fn at(&self, p: [f64; 2]) -> Option<f64> {
        let (x, y) = (p[0] - self.x0 as f64, p[1] - self.y0 as f64);
        if !(x >= 0.0 && y >= 0.0 && x < (self.w - 1) as f64 && y < (self.h - 1) as f64) {
            return None;
        }
        let (xi, yi) = (x as usize, y as usize);
        let (fx, fy) = (x - xi as f64, y - yi as f64);
        let v = |xx: usize, yy: usize| self.v[yy * self.w + xx];
        Some(
            (1.0 - fy) * ((1.0 - fx) * v(xi, yi) + fx * v(xi + 1, yi))
                + fy * ((1.0 - fx) * v(xi, yi + 1) + fx * v(xi + 1, yi + 1)),
        )
    }
}

/// Total-least-squares line through `pts`: (point, unit direction).
fn fit_line(pts: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let m = [
        pts.iter().map(|p| p[0]).sum::<f64>() / n,
        pts.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p[0] - m[0], p[1] - m[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some((m, [theta.cos(), theta.sin()]))
}

/// Edge points of side `a → b` of a clockwise quadrilateral: on the normal profile, the steepest
/// dark → bright rise within `±reach` px, then the crossing of the mean of the local levels, each
/// averaged over `band = (inner, outer)` px on its side of that rise (local, because the white
/// surround is modulated by the moiré over tens of pixels).
fn edge_points(
    patch: &Patch,
    a: [f64; 2],
    b: [f64; 2],
    reach: f64,
    band: (f64, f64),
) -> Vec<[f64; 2]> {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let d = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
    // Outward normal of a clockwise (on the image) quadrilateral.
    let nrm = [d[1], -d[0]];
    let step = 0.25;
    let m = ((reach + band.1) / step).ceil() as isize;
    let (k_reach, k_in, k_out) = (
        (reach / step).round() as usize,
        (band.0 / step).round() as usize,
        (band.1 / step).round() as usize,
    );
    let samples = (0.76 * len).max(8.0) as usize;
    let mut out = Vec::with_capacity(samples);
    let mut prof = Vec::with_capacity(2 * m as usize + 1);
    for k in 0..samples {
        let t = 0.12 + 0.76 * (k as f64 + 0.5) / samples as f64;
        let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        prof.clear();
        let ok = (-m..=m).all(|i| {
            let tau = i as f64 * step;
            patch
                .at([p[0] + tau * nrm[0], p[1] + tau * nrm[1]])
                .map(|v| prof.push(v))
                .is_some()
        });
        if !ok {
            continue;
        }
        let c = m as usize;
        let Some(kmax) = (c - k_reach..=c + k_reach)
            .max_by(|i, j| (prof[i + 1] - prof[i - 1]).total_cmp(&(prof[j + 1] - prof[j - 1])))
        else {
            continue;
        };
        let mean = |r: std::ops::RangeInclusive<usize>| {
            let n = r.clone().count() as f64;
            r.map(|i| prof[i]).sum::<f64>() / n
        };
        let dark = mean(kmax - k_out..=kmax - k_in);
        let bright = mean(kmax + k_in..=kmax + k_out);
        if bright - dark < 0.02 || bright - dark < 0.3 * bright {
            continue;
        }
        let level = 0.5 * (dark + bright);
        let crossing = (kmax - k_in..kmax + k_in)
            .filter(|&i| (prof[i] - level) * (prof[i + 1] - level) <= 0.0 && prof[i] != prof[i + 1])
            .min_by_key(|&i| i.abs_diff(kmax));
        if let Some(i) = crossing {
            let f = (level - prof[i]) / (prof[i + 1] - prof[i]);
            let tau = (i as f64 + f - m as f64) * step;
            out.push([p[0] + tau * nrm[0], p[1] + tau * nrm[1]]);
        }
    }
    out
}

/// Refines a clockwise quadrilateral's corners to the intersections of lines fitted to its
/// sides' edge points.
fn refine_corners(
    patch: &Patch,
    q: &[[f64; 2]; 4],
    reach: f64,
    band: (f64, f64),
) -> Option<[[f64; 2]; 4]> {
    let mut lines = Vec::with_capacity(4);
    for i in 0..4 {
        let mut pts = edge_points(patch, q[i], q[(i + 1) % 4], reach, band);
        let side =
            ((q[(i + 1) % 4][0] - q[i][0]).powi(2) + (q[(i + 1) % 4][1] - q[i][1]).powi(2)).sqrt();
        if (pts.len() as f64) < (0.3 * side).max(5.0) {
            return None;
        }
        let (m, d) = fit_line(&pts)?;
        let dist = |p: &[f64; 2]| ((p[0] - m[0]) * d[1] - (p[1] - m[1]) * d[0]).abs();
        let mut r: Vec<f64> = pts.iter().map(dist).collect();
        r.sort_by(f64::total_cmp);
        let cut = (3.0 * 1.4826 * r[r.len() / 2]).max(0.5);
        pts.retain(|p| dist(p) <= cut);
        lines.push(fit_line(&pts)?);
    }
    let mut out = [[0.0; 2]; 4];
    for (i, o) in out.iter_mut().enumerate() {
        let ((p, u), (r, v)) = (lines[(i + 3) % 4], lines[i]);
        let det = u[0] * v[1] - u[1] * v[0];
        if det.abs() < 1e-6 {
            return None;
        }
        let s = ((r[0] - p[0]) * v[1] - (r[1] - p[1]) * v[0]) / det;
        *o = [p[0] + s * u[0], p[1] + s * u[1]];
        if ((o[0] - q[i][0]).powi(2) + (o[1] - q[i][1]).powi(2)).sqrt() > (2.0 * reach).max(3.0) {
            return None;
        }
    }
    Some(out)
}

/// Module means of the 6 × 6 grid, row by row, sampling the central 40 % of each module.
fn module_means(patch: &Patch, q: &[[f64; 2]; 4]) -> Option<[[f64; 6]; 6]> {
    let n = ARUCO_MODULES as f64;
    let h = homography(&[[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]], q)?;
    let mut g = [[0.0; 6]; 6];
    for (row, gr) in g.iter_mut().enumerate() {
        for (col, v) in gr.iter_mut().enumerate() {
            let mut s = 0.0;
            for a in 0..4 {
                for b in 0..4 {
                    let (u, w) = (0.3 + 0.4 * a as f64 / 3.0, 0.3 + 0.4 * b as f64 / 3.0);
                    s += patch.at(apply(&h, [col as f64 + u, row as f64 + w]))?;
                }
            }
            *v = s / 16.0;
        }
    }
    Some(g)
}

/// The grid as sampled with the next corner (clockwise) as top-left.
fn turn(g: &[[bool; 6]; 6]) -> [[bool; 6]; 6] {
    let mut o = [[false; 6]; 6];
    for (r, row) in o.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = g[c][5 - r];
        }
    }
    o
}

/// Decodes a refined quadrilateral: `(id, rotation, hamming)`.
fn decode(means: &[[f64; 6]; 6]) -> Option<(u32, u32, u32)> {
    let all: Vec<f64> = means.iter().flatten().copied().collect();
    let (lo, hi) = all
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), v| (l.min(*v), h.max(*v)));
    let mut thr = 0.5 * (lo + hi);
    let (mut m0, mut m1) = (lo, hi);
    for _ in 0..10 {
        let (b, w): (Vec<f64>, Vec<f64>) = all.iter().partition(|v| **v < thr);
        if b.is_empty() || w.is_empty() {
            return None;
        }
        m0 = b.iter().sum::<f64>() / b.len() as f64;
        m1 = w.iter().sum::<f64>() / w.len() as f64;
        thr = 0.5 * (m0 + m1);
    }
    if m1 - m0 < 0.25 * m1 {
        return None;
    }
    let mut g = [[false; 6]; 6];
    for (r, row) in g.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = means[r][c] >= thr;
        }
    }
    let border = (0..36)
        .filter(|k| {
            let (r, c) = (k / 6, k % 6);
            (r == 0 || r == 5 || c == 0 || c == 5) && g[r][c]
        })
        .count() as u32;
    if border > MAX_BORDER_ERRORS {
        return None;
    }
    let mut best: Option<(u32, u32, u32)> = None;
    for rot in 0..4u32 {
        let mut bits = 0u16;
        for row in &g[1..5] {
            for &v in &row[1..5] {
                bits = (bits << 1) | v as u16;
            }
        }
        for (id, code) in ARUCO_4X4_50.iter().enumerate() {
            let dist = (bits ^ u16::from_be_bytes(*code)).count_ones();
            if best.is_none_or(|b| dist < b.2) {
                best = Some((id as u32, rot, dist));
            }
        }
        g = turn(&g);
    }
    best.filter(|b| b.2 <= 1)
}

/// Detects and decodes the `DICT_4X4_50` markers (ids 0–7) in a photo.
///
/// Looks at the whole photo (black areas, such as the bench's frame around its rendered window,
/// are fine). Markers need ≥ 4 px per module after the downscale to a ~640 px short side, and a
/// light surround.
pub fn detect(img: &RgbImage) -> Vec<Detection> {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    if iw < 16 || ih < 16 {
        return Vec::new();
    }
    let s = (iw.min(ih) / DETECT_SHORT_PX).max(1);
    let (g0, w, h) = grey_down(img, s);
    let g = blur(&g0, w, h, 1.0, [0, 0, w, h]);
    let mut quads = Vec::new();
    for win in [15, (w.min(h) / 6) | 1] {
        quads.extend(candidates(&threshold(&g, w, h, win), w, h));
    }
    let scale = |p: [f64; 2]| [(p[0] + 0.5) * s as f64 - 0.5, (p[1] + 0.5) * s as f64 - 0.5];
    let mut out: Vec<Detection> = Vec::new();
    for q in quads {
        let mut q = q.map(scale);
        let side = (0..4)
            .map(|i| {
                ((q[(i + 1) % 4][0] - q[i][0]).powi(2) + (q[(i + 1) % 4][1] - q[i][1]).powi(2))
                    .sqrt()
            })
            .sum::<f64>()
            / 4.0;
        let module = side / ARUCO_MODULES as f64;
        if out.iter().any(|d| {
            d.corners_px
                .iter()
                .any(|c| ((c[0] - q[0][0]).powi(2) + (c[1] - q[0][1]).powi(2)).sqrt() < module)
        }) {
            continue;
        }
        let band = ((0.2 * module).min(2.5), (0.35 * module).min(4.5));
        let Some(patch) = Patch::new(
            img,
            &q,
            module + band.1 + 4.0 * EDGE_SIGMA_PX,
            EDGE_SIGMA_PX,
        ) else {
            continue;
        };
        let mut ok = true;
        for reach in [0.3 * module, 1.5] {
            match refine_corners(&patch, &q, reach, band) {
                Some(r) => q = r,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        let Some((id, rot, hamming)) = module_means(&patch, &q).and_then(|m| decode(&m)) else {
            continue;
        };
        let mut corners = q;
        corners.rotate_left(rot as usize);
        out.push(Detection {
            id,
            rotation: rot,
            corners_px: corners,
            hamming,
        });
    }
    out
}

/// ArUco + PnP pose from a photo of `aruco:id:module_px` content (a `DICT_4X4_50` marker of
/// `module_px` screen pixels per module, centred on the screen).
///
/// The marker's outer corners on the screen plane come from the screen's published pitch and
/// resolution (screen frame: X right, Y up, mm, Z = 0); the pose is the same convention as the
/// moiré estimators' (camera relative to the virtual origin, screen axes, mm).
///
/// # Errors
/// A reason when marker `id` is not found or the pose is degenerate.
pub fn aruco_pnp(
    img: &RgbImage,
    camera: &Camera,
    screen: &Screen,
    id: u32,
    module_px: u32,
) -> Result<BaselinePose, String> {
    let found = detect(img);
    let best = found
        .iter()
        .filter(|d| d.id == id)
        .max_by(|a, b| area(&a.corners_px).total_cmp(&area(&b.corners_px)))
        .ok_or_else(|| {
            format!(
                "aruco: marker {id} not found ({} other markers decoded)",
                found.len()
            )
        })?;
    // The displayed marker's geometry (published screen parameters only).
    let shown = ArucoTruth::new(id, module_px, screen.pitch_um * 1e-3, screen.resolution_px);
    let board: Vec<[f64; 2]> = shown.corners_mm.iter().map(|c| [c[0], c[1]]).collect();
    planar_pose(
        &board,
        &best.corners_px,
        camera,
        [img.width(), img.height()],
    )
}
