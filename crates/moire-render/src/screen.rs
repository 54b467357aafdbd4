//! Stage 1 — screen radiance: the subpixel raster of each primary, driven by the content through
//! the screen's transfer curve and brightness.
//!
//! Cell coordinates `q = (X/T + W/2, H/2 − Y/T)` count screen pixels from the top-left corner of
//! the active area (column right, row down), `T` the pitch in mm, `W × H` the resolution. Cell
//! `(i, j)` is `[i, i+1] × [j, j+1]`.

use moire_model::{Content, Pattern, Scene, SubpixelRect};

use crate::errors::RenderError;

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
    /// `uniform`.
    pub drive: Option<Vec<[f32; 3]>>,
    /// Linear drive of every pixel when `drive` is `None`.
    pub uniform: [f32; 3],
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
                let mut v = Vec::with_capacity(w as usize * h as usize);
                for j in 0..h {
                    for i in 0..w {
                        let on = match *p {
                            Pattern::Checkerboard(n) => ((i / n) + (j / n)) % 2 == 0,
                            Pattern::StripesH(n) => (j / n) % 2 == 0,
                            Pattern::StripesV(n) => (i / n) % 2 == 0,
                            Pattern::Gradient => {
                                let g = i as f64 / (w.max(2) - 1) as f64;
                                v.push(lin([g, g, g]));
                                continue;
                            }
                        };
                        v.push(if on { [1.0; 3] } else { [0.0; 3] });
                    }
                }
                (Some(v), [0.0; 3])
            }
            Content::Image(path) => (Some(load_image(path, w, h, &lin)?), [0.0; 3]),
        };
        Ok(ScreenRadiance {
            resolution_px: s.resolution_px,
            pitch_mm: s.pitch_um * 1e-3,
            rects: s.subpixel_rects(),
            drive,
            uniform,
        })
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
