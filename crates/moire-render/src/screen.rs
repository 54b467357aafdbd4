//! Stage 1 — screen radiance: the subpixel raster of each primary, driven by the content through
//! the screen's transfer curve and brightness.
//!
//! Cell coordinates `q = (X/T + W/2, H/2 − Y/T)` count screen pixels from the top-left corner of
//! the active area (column right, row down), `T` the pitch in mm, `W × H` the resolution. Cell
//! `(i, j)` is `[i, i+1] × [j, j+1]`.

use moire_model::{Content, Pattern, Scene, SubpixelRect};
use rayon::prelude::*;

use crate::errors::RenderError;

/// Luminance (cd/m²) that the screen surface reflects from the room's ambient light (a
/// Lambertian reflector of the catalogue's surface reflectance): the sensor meters it, the
/// light stage adds it to the signal.
pub fn reflected_nits(scene: &Scene) -> f64 {
    scene.screen.surface_reflectance * scene.light.ambient_lux / std::f64::consts::PI
}

/// What every screen pixel emits: per primary, the linear relative radiance of its subpixel
/// normalised so that the cell *average* of full white is 1.
#[derive(Debug, Clone)]
pub struct ScreenRadiance {
    /// Resolution `[W, H]` in pixels.
    pub resolution_px: [u32; 2],
    /// Pitch in mm.
    pub pitch_mm: f64,
    /// The emitting rectangle of each primary (index = primary), cell units.
    pub rects: [SubpixelRect; 3],
    /// Per-pixel linear drive `[r, g, b]`, row-major from the top-left; `None` = uniform
    /// `uniform` ([`ScreenRadiance::drive`]).
    drive: Option<Vec<[f32; 3]>>,
    /// Linear drive of every pixel when `drive` is `None`.
    pub uniform: [f32; 3],
    /// Where `drive` changes between neighbouring cells (built with it).
    changes: Option<DriveChanges>,
}

impl ScreenRadiance {
    /// Builds the radiance model of a scene's screen and content.
    ///
    /// # Errors
    /// [`RenderError::ContentImage`] when a content image cannot be read.
    pub fn new(scene: &Scene) -> Result<ScreenRadiance, RenderError> {
        let s = &scene.screen;
        let [w, h] = s.resolution_px;
        let lin = |c: [f64; 3]| c.map(|v| s.transfer.to_linear(v) as f32);
        let (drive, uniform) = match &scene.content {
            Content::Solid(c) => (None, lin(*c)),
            Content::Pattern(p) => {
                let pixel = |i: u32, j: u32| -> [f32; 3] {
                    let on = match *p {
                        Pattern::Game => return lin(game_pixel(i, j, w, h)),
                        Pattern::Natural(n) => return lin(natural_pixel(i, j, [w, h], n)),
                        Pattern::Aruco { id, module_px } => {
                            let (i0, j0) = moire_model::targets::aruco_origin_px([w, h], module_px);
                            let side = (moire_model::targets::ARUCO_MODULES * module_px) as i64;
                            let (di, dj) = (i as i64 - i0, j as i64 - j0);
                            if di < 0 || dj < 0 || di >= side || dj >= side {
                                true
                            } else {
                                moire_model::targets::aruco_module_white(
                                    id,
                                    (di / module_px as i64) as u32,
                                    (dj / module_px as i64) as u32,
                                )
                            }
                        }
                        Pattern::Checkerboard(n) => ((i / n) + (j / n)).is_multiple_of(2),
                        Pattern::StripesH(n) => (j / n).is_multiple_of(2),
                        Pattern::StripesV(n) => (i / n).is_multiple_of(2),
                        Pattern::Gradient => {
                            let g = i as f64 / (w.max(2) - 1) as f64;
                            return lin([g, g, g]);
                        }
                    };
                    if on { [1.0; 3] } else { [0.0; 3] }
                };
                // Rows in parallel: the game and natural pictures cost tens of operations a pixel.
                let v: Vec<[f32; 3]> = (0..h)
                    .into_par_iter()
                    .flat_map_iter(|j| (0..w).map(move |i| pixel(i, j)))
                    .collect();
                (Some(v), [0.0; 3])
            }
            Content::Image(path) => (Some(load_image(path, w, h, &lin)?), [0.0; 3]),
        };
        // A layout whose emitters differ between pixels (PenTile) is a per-pixel drive pattern
        // laid over the content.
        let (drive, uniform) = if s.layout == moire_model::SubpixelLayout::Pentile {
            let mut v = drive.unwrap_or_else(|| vec![uniform; w as usize * h as usize]);
            for j in 0..h {
                for i in 0..w {
                    let g = s.layout_gain(i, j);
                    let d = &mut v[j as usize * w as usize + i as usize];
                    for p in 0..3 {
                        d[p] *= g[p];
                    }
                }
            }
            (Some(v), [0.0; 3])
        } else {
            (drive, uniform)
        };
        let mut radiance = ScreenRadiance {
            resolution_px: s.resolution_px,
            pitch_mm: s.pitch_um * 1e-3,
            rects: s.subpixel_rects(),
            drive: None,
            uniform,
            changes: None,
        };
        radiance.set_drive(drive);
        Ok(radiance)
    }

    /// Per-pixel linear drive `[r, g, b]`, row-major from the top-left (`W × H`); `None` for
    /// uniform content (every pixel `uniform`).
    pub fn drive(&self) -> Option<&[[f32; 3]]> {
        self.drive.as_deref()
    }

    /// Replaces the per-pixel drive (`W × H` values, row-major; `None`: uniform content), with
    /// the tables of where it changes that the border pixels consult.
    ///
    /// # Panics
    /// When `drive` does not hold `W × H` values.
    pub fn set_drive(&mut self, drive: Option<Vec<[f32; 3]>>) {
        let [w, h] = self.resolution_px.map(|v| v as usize);
        if let Some(d) = &drive {
            assert_eq!(d.len(), w * h, "one drive value per screen pixel");
        }
        self.changes = drive.as_ref().map(|d| DriveChanges::new(d, w, h));
        self.drive = drive;
    }

    /// Whether primary `p`'s drive over the cells `[i0, i1] × [j0, j1]` (on the screen, not
    /// empty) stays the same along axis `ax`: along each row (0: every row is one value) or down
    /// each column (1: every column is one value). True for uniform content.
    pub(crate) fn constant_along(&self, range: [[i64; 2]; 2], ax: usize, p: usize) -> bool {
        let (Some(d), Some(c)) = (&self.drive, &self.changes) else {
            return true;
        };
        let [[i0, i1], [j0, j1]] = range.map(|r| r.map(|v| v as usize));
        if c.count(ax, [i0, i1], [j0, j1]) == 0 {
            return true;
        }
        if c.together {
            return false;
        }
        // Some change leaves some primary unchanged: look at primary p itself.
        let w = self.resolution_px[0] as usize;
        let row = |j: usize| &d[j * w + i0..=j * w + i1];
        match ax {
            0 => (j0..=j1).all(|j| {
                let r = row(j);
                r.iter().all(|v| v[p] == r[0][p])
            }),
            _ => {
                let first = row(j0);
                (j0 + 1..=j1).all(|j| row(j).iter().zip(first).all(|(a, b)| a[p] == b[p]))
            }
        }
    }

    /// Primary `p`'s drive over the cells `[i0, i1] × [j0, j1]` (on the screen, not empty) when
    /// it is one value there (always, for uniform content: `uniform`).
    pub(crate) fn uniform_over(&self, range: [[i64; 2]; 2], p: usize) -> Option<f32> {
        (self.constant_along(range, 0, p) && self.constant_along(range, 1, p))
            .then(|| self.drive_at(range[0][0], range[1][0])[p])
    }

    /// Linear drive of cell `(i, j)`; zero outside the active area (the bezel is black).
    #[inline]
    pub fn drive_at(&self, i: i64, j: i64) -> [f32; 3] {
        let [w, h] = self.resolution_px;
        if i < 0 || j < 0 || i >= w as i64 || j >= h as i64 {
            return [0.0; 3];
        }
        match &self.drive {
            None => self.uniform,
            Some(v) => v[j as usize * w as usize + i as usize],
        }
    }

    /// Screen-frame point `(X, Y)` in mm → cell coordinates.
    #[inline]
    pub fn to_cell(&self, x_mm: f64, y_mm: f64) -> [f64; 2] {
        let [w, h] = self.resolution_px;
        [
            x_mm / self.pitch_mm + w as f64 / 2.0,
            h as f64 / 2.0 - y_mm / self.pitch_mm,
        ]
    }
}

/// sRGB code values of pixel `(i, j)` of procedural picture `n` with a photograph's
/// statistics on a screen of `size_px` pixels ([`moire_model::Pattern::Natural`]).
///
/// Octaves of smooth value noise (a random value per lattice node, interpolated with a
/// smoothstep) whose lattice cell halves from a quarter of the screen's longer side down to 2
/// pixels, all of the same variance: with as much power in every octave the amplitude
/// spectrum falls as 1/f, as photographs' do, and the picture is as rough at every scale.
/// Three fields: luminance, and two chroma fields at a third of its amplitude (a photograph's
/// colours are mostly its luminance). The octaves are rotated against each other so that no
/// lattice axis dominates.
pub fn natural_pixel(i: u32, j: u32, size_px: [u32; 2], n: u32) -> [f64; 3] {
    let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
    let mut field = [0.0f64; 3];
    let mut weight = 0.0f64;
    let mut cell = f64::from(size_px[0].max(size_px[1])) / 4.0;
    let mut octave = 0u64;
    while cell >= 2.0 {
        // Rotate each octave by an irrational multiple of a turn about the screen's origin.
        let (s, c) = (octave as f64 * 2.399_963).sin_cos();
        let (u, v) = ((c * x - s * y) / cell, (s * x + c * y) / cell);
        let (u0, v0) = (u.floor(), v.floor());
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let (fu, fv) = (smooth(u - u0), smooth(v - v0));
        for (k, f) in field.iter_mut().enumerate() {
            let node = |du: i64, dv: i64| {
                let key = [
                    u64::from(n),
                    octave,
                    k as u64,
                    (u0 as i64 + du) as u64,
                    (v0 as i64 + dv) as u64,
                ];
                lattice_value(key)
            };
            let top = node(0, 0) * (1.0 - fu) + node(1, 0) * fu;
            let bottom = node(0, 1) * (1.0 - fu) + node(1, 1) * fu;
            *f += top * (1.0 - fv) + bottom * fv;
        }
        weight += 1.0;
        cell /= 2.0;
        octave += 1;
    }
    let [l, a, b] = field.map(|f| f / weight.max(1e-12));
    // Each octave's interpolated value noise has a standard deviation of about 0.4, their
    // mean over the 8–9 octaves about 0.14: the luminance spans the code values around mid
    // grey (σ ≈ 0.22), a few per cent of it clipped.
    let lum = 0.5 + 1.6 * l;
    let (ca, cb) = (0.45 * a, 0.45 * b);
    [lum + ca, lum - 0.5 * (ca + cb), lum + cb].map(|v| v.clamp(0.0, 1.0))
}

/// A value in [−1, 1) determined by `key` (splitmix64 over its words).
fn lattice_value(key: [u64; 5]) -> f64 {
    let mut h = 0x9E37_79B9_7F4A_7C15u64;
    for w in key {
        h ^= w;
        h = h.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = h;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h = z ^ (z >> 31);
    }
    (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// sRGB code values of pixel `(i, j)` of the procedural game picture on a `w × h` screen: a sky
/// gradient, a sun, clouds, two layers of hills, brick ground, floating platforms, a row of coins
/// and a blocky character. Everything is placed in fractions of the screen, so every resolution
/// shows the same picture.
pub fn game_pixel(i: u32, j: u32, w: u32, h: u32) -> [f64; 3] {
    let (u, v) = ((i as f64 + 0.5) / w as f64, (j as f64 + 0.5) / h as f64);
    let aspect = w as f64 / h as f64;
    let tau = std::f64::consts::TAU;
    let disc = |cu: f64, cv: f64, r: f64| ((u - cu) * aspect).powi(2) + (v - cv).powi(2) < r * r;
    let in_rect = |u0: f64, v0: f64, u1: f64, v1: f64| u >= u0 && u < u1 && v >= v0 && v < v1;
    // Character: a 6 × 8 block sprite standing on the ground.
    const SPRITE: [&str; 8] = [
        "..RRR.", ".RRRRR", ".SSKS.", "SSSSSS", ".BBBB.", "BBRRBB", "BB..BB", "KK..KK",
    ];
    let (su, sv, cell) = (0.22, 0.70, 0.012);
    let (cu, cv) = (((u - su) * aspect) / cell, (v - sv) / cell);
    if (0.0..6.0).contains(&cu) && (0.0..8.0).contains(&cv) {
        let c = SPRITE[cv as usize].as_bytes()[cu as usize];
        match c {
            b'R' => return [0.85, 0.1, 0.1],
            b'S' => return [0.98, 0.78, 0.6],
            b'K' => return [0.15, 0.1, 0.05],
            b'B' => return [0.15, 0.25, 0.85],
            _ => {}
        }
    }
    // Coins along an arc.
    for k in 0..7 {
        let cu = 0.40 + 0.06 * k as f64;
        let cv = 0.42 + 0.10 * ((k as f64 - 3.0) / 3.0).powi(2);
        if disc(cu, cv, 0.022) {
            return if disc(cu, cv, 0.012) {
                [1.0, 0.95, 0.45]
            } else {
                [0.95, 0.7, 0.05]
            };
        }
    }
    // Floating brick platforms.
    for (u0, v0, u1) in [(0.35, 0.55, 0.55), (0.62, 0.40, 0.80), (0.05, 0.45, 0.18)] {
        if in_rect(u0, v0, u1, v0 + 0.04) {
            let brick =
                ((u - u0) * aspect / 0.03).floor() as i64 + ((v - v0) / 0.02).floor() as i64;
            let mortar = ((v - v0) / 0.02).fract() < 0.15;
            return if mortar {
                [0.35, 0.2, 0.1]
            } else if brick % 2 == 0 {
                [0.75, 0.42, 0.2]
            } else {
                [0.68, 0.36, 0.16]
            };
        }
    }
    // Ground: grass then bricks.
    let grass = 0.80 + 0.01 * (tau * 5.0 * u).sin();
    if v > grass + 0.03 {
        let row = ((v - grass) / 0.04).floor() as i64;
        let col = ((u * aspect + 0.5 * (row % 2) as f64 * 0.06) / 0.06).floor() as i64;
        let edge = ((v - grass) / 0.04).fract() < 0.1
            || ((u * aspect + 0.5 * (row % 2) as f64 * 0.06) / 0.06).fract() < 0.06;
        return if edge {
            [0.3, 0.17, 0.08]
        } else if (row + col) % 3 == 0 {
            [0.62, 0.35, 0.18]
        } else {
            [0.55, 0.31, 0.15]
        };
    }
    if v > grass {
        return [0.2, 0.72, 0.18];
    }
    // Hills: near and far.
    if v > 0.66 + 0.06 * (tau * 2.0 * u + 0.7).sin() {
        return [0.12, 0.55, 0.22];
    }
    if v > 0.58 + 0.08 * (tau * 1.3 * u + 2.0).sin() {
        return [0.45, 0.7, 0.5];
    }
    // Sun, clouds, sky.
    if disc(0.82, 0.16, 0.07) {
        return [1.0, 0.92, 0.35];
    }
    for (cu, cv) in [(0.15, 0.15), (0.5, 0.1), (0.62, 0.25)] {
        if disc(cu, cv, 0.04)
            || disc(cu + 0.04, cv + 0.01, 0.035)
            || disc(cu - 0.04, cv + 0.01, 0.03)
        {
            return [0.97, 0.98, 1.0];
        }
    }
    let t = (v / 0.6).clamp(0.0, 1.0);
    [0.30 + 0.40 * t, 0.55 + 0.30 * t, 0.95 + 0.05 * t]
}

/// Loads an image and centres it on a `w × h` screen (cropping or padding with black).
fn load_image(
    path: &std::path::Path,
    w: u32,
    h: u32,
    lin: &dyn Fn([f64; 3]) -> [f32; 3],
) -> Result<Vec<[f32; 3]>, RenderError> {
    let err = |reason: String| RenderError::ContentImage {
        path: path.display().to_string(),
        reason,
    };
    let img = image::open(path).map_err(|e| err(e.to_string()))?.to_rgb8();
    let (iw, ih) = img.dimensions();
    let ox = (w as i64 - iw as i64) / 2;
    let oy = (h as i64 - ih as i64) / 2;
    let mut v = vec![[0.0f32; 3]; w as usize * h as usize];
    for j in 0..h as i64 {
        let sj = j - oy;
        if sj < 0 || sj >= ih as i64 {
            continue;
        }
        for i in 0..w as i64 {
            let si = i - ox;
            if si < 0 || si >= iw as i64 {
                continue;
            }
            let p = img.get_pixel(si as u32, sj as u32).0;
            v[j as usize * w as usize + i as usize] = lin([
                p[0] as f64 / 255.0,
                p[1] as f64 / 255.0,
                p[2] as f64 / 255.0,
            ]);
        }
    }
    Ok(v)
}

/// Where a patterned drive changes between neighbouring cells: summed-area tables of the
/// changes along the rows and down the columns (in any primary), so that whether a rectangle of
/// cells is one value, one value per row or one value per column costs four lookups instead of
/// a scan of the rectangle. The border pixels of the SIMD backend ask that per pixel and
/// primary over their reach.
#[derive(Debug, Clone)]
struct DriveChanges {
    /// Table row length, `W + 1`.
    stride: usize,
    /// Per axis, `[(j + 1)·stride + i + 1]`: the changes at the cells `(i', j')` with `i' ≤ i`,
    /// `j' ≤ j`; a change along the rows at `(i', j')` is `d(i', j') ≠ d(i' − 1, j')`, down the
    /// columns `d(i', j') ≠ d(i', j' − 1)`.
    sums: [Vec<u32>; 2],
    /// Every change changes all three primaries (as in content whose primaries share one
    /// drive), so a change in the tables is a change in each primary.
    together: bool,
}

impl DriveChanges {
    fn new(drive: &[[f32; 3]], w: usize, h: usize) -> DriveChanges {
        let stride = w + 1;
        // Whether two cells differ, and whether in some primaries only.
        let change = |a: &[f32; 3], b: &[f32; 3]| -> (u32, bool) {
            let n = (a[0] != b[0]) as u32 + (a[1] != b[1]) as u32 + (a[2] != b[2]) as u32;
            (u32::from(n > 0), n == 1 || n == 2)
        };
        // Each row's running counts (rows in parallel), then the sums down the columns.
        let mut sums = [vec![0u32; stride * (h + 1)], vec![0u32; stride * (h + 1)]];
        let [along, down] = &mut sums;
        let partial = along[stride..]
            .par_chunks_mut(stride)
            .zip(down[stride..].par_chunks_mut(stride))
            .enumerate()
            .map(|(j, (ra, rd))| {
                let row = &drive[j * w..(j + 1) * w];
                let above = (j > 0).then(|| &drive[(j - 1) * w..j * w]);
                let (mut na, mut nd, mut partial) = (0u32, 0u32, false);
                for i in 0..w {
                    if i > 0 {
                        let (c, part) = change(&row[i], &row[i - 1]);
                        na += c;
                        partial |= part;
                    }
                    if let Some(up) = above {
                        let (c, part) = change(&row[i], &up[i]);
                        nd += c;
                        partial |= part;
                    }
                    ra[i + 1] = na;
                    rd[i + 1] = nd;
                }
                partial
            })
            .reduce(|| false, |a, b| a || b);
        for t in &mut sums {
            for j in 1..=h {
                let (done, rest) = t.split_at_mut(j * stride);
                let prev = &done[(j - 1) * stride..];
                for (v, &u) in rest[..stride].iter_mut().zip(prev) {
                    *v += u;
                }
            }
        }
        DriveChanges {
            stride,
            sums,
            together: !partial,
        }
    }

    /// The changes along axis `ax` inside `[i0, i1] × [j0, j1]`: between the cells of each
    /// row (ax 0) or of each column (ax 1).
    fn count(&self, ax: usize, [i0, i1]: [usize; 2], [j0, j1]: [usize; 2]) -> u32 {
        // The changes counted at a cell are with its left (upper) neighbour, so the first
        // column (row) of the rectangle holds none of its own.
        let (i0, j0) = if ax == 0 { (i0 + 1, j0) } else { (i0, j0 + 1) };
        if i0 > i1 || j0 > j1 {
            return 0;
        }
        let t = &self.sums[ax];
        let at = |i: usize, j: usize| t[j * self.stride + i];
        at(i1 + 1, j1 + 1)
            .wrapping_add(at(i0, j0))
            .wrapping_sub(at(i0, j1 + 1))
            .wrapping_sub(at(i1 + 1, j0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The natural picture is as rough at every scale as a 1/f amplitude spectrum makes it:
    /// each octave adds the same variance, so its luminance's mean squared difference at lag
    /// `d` grows as `log d` — from lag 4 to 32 px about 2.3× (every octave up to the lag
    /// saturates: 2 of them at 4 px, 5 at 32 px, plus the next ones' tails). White noise gives
    /// 1×, a picture smooth at these scales 64× (amplitude falling as 1/f²: 44× measured
    /// here). Its pictures are deterministic and differ by number.
    #[test]
    fn the_natural_picture_has_a_one_over_f_spectrum() {
        let size = [1920, 1080];
        let lum = |i: u32, j: u32, n: u32| natural_pixel(i, j, size, n).iter().sum::<f64>() / 3.0;
        let structure = |d: u32| {
            let (mut sum, mut count) = (0.0, 0.0);
            for j in (300..812).step_by(4) {
                for i in (700..1212).step_by(2) {
                    sum += (lum(i + d, j, 0) - lum(i, j, 0)).powi(2);
                    count += 1.0;
                }
            }
            sum / count
        };
        let ratio = structure(32) / structure(4);
        assert!((1.6..3.5).contains(&ratio), "D(32)/D(4) = {ratio:.2}");
        assert_eq!(
            natural_pixel(901, 433, size, 3),
            natural_pixel(901, 433, size, 3)
        );
        let differ = (0..64).filter(|&k| lum(600 + 7 * k, 500, 0) != lum(600 + 7 * k, 500, 1));
        assert!(differ.count() > 60);
    }

    /// The tables answer as a scan of the rectangle does, for every primary and axis: content
    /// whose primaries change together, and content where a change may leave a primary as it
    /// was (then the tables only settle the rectangles without any change).
    #[test]
    fn change_tables_answer_as_a_scan() {
        let scene = crate::testutil::default_scene(&["screen.content=\"checkerboard:4\""]);
        let mut screen = ScreenRadiance::new(&scene).expect("screen");
        let [w, h] = screen.resolution_px.map(|v| v as usize);
        let rnd = |i: u64, d: u64| moire_model::rng::uniform(17, i, d);
        // Blocks of a few cells, so that most small rectangles are uniform or nearly so.
        let level = |i: usize, j: usize, d: u64| {
            (rnd(((j / 3) * w + i / 5) as u64, d) * 3.0).floor() as f32 / 2.0
        };
        let together: Vec<[f32; 3]> = (0..w * h).map(|n| [level(n % w, n / w, 0); 3]).collect();
        let apart: Vec<[f32; 3]> = (0..w * h)
            .map(|n| [0, 1, 2].map(|p| level(n % w, n / w, p)))
            .collect();
        for (name, drive) in [("together", together), ("apart", apart)] {
            screen.set_drive(Some(drive.clone()));
            assert_eq!(
                screen.changes.as_ref().map(|c| c.together),
                Some(name == "together")
            );
            let (mut yes, mut no) = (0, 0);
            for k in 0..4000u64 {
                let i0 = (rnd(k, 10) * (w - 12) as f64) as i64;
                let j0 = (rnd(k, 11) * (h - 12) as f64) as i64;
                let (i1, j1) = (
                    i0 + (rnd(k, 12) * 11.0) as i64,
                    j0 + (rnd(k, 13) * 11.0) as i64,
                );
                let range = [[i0, i1], [j0, j1]];
                #[allow(clippy::needless_range_loop)]
                for p in 0..3 {
                    let at = |i: i64, j: i64| drive[j as usize * w + i as usize][p];
                    let rows = (j0..=j1).all(|j| (i0..=i1).all(|i| at(i, j) == at(i0, j)));
                    let cols = (i0..=i1).all(|i| (j0..=j1).all(|j| at(i, j) == at(i, j0)));
                    assert_eq!(
                        screen.constant_along(range, 0, p),
                        rows,
                        "{name} {range:?} {p}"
                    );
                    assert_eq!(
                        screen.constant_along(range, 1, p),
                        cols,
                        "{name} {range:?} {p}"
                    );
                    let one = (rows && cols).then(|| at(i0, j0));
                    assert_eq!(screen.uniform_over(range, p), one, "{name} {range:?} {p}");
                    if rows && cols {
                        yes += 1;
                    } else {
                        no += 1;
                    }
                }
            }
            // Both answers occur often enough to be tested.
            assert!(yes > 1000 && no > 1000, "{name}: {yes} uniform, {no} not");
        }
    }
}
