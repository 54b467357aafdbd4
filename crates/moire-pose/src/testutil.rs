//! A small pure-Rust forward model for the tests: a pinhole camera (thin lens focused on the
//! virtual origin) point-samples a screen raster whose R, G, B subpixels have smooth
//! (fundamental-only) profiles at their layout positions, onto an RGGB mosaic, which is then
//! bilinearly demosaiced and sRGB-encoded. Independent of the estimator's code paths except for
//! `moire_model::Pose`'s frame conventions.

use image::{Rgb, RgbImage};
use moire_model::{Camera, Pose, Screen};
use nalgebra::Vector3;

/// Renders a `width × height` photo of `screen` from `pose` (target must be the origin).
pub fn render(
    camera: &Camera,
    screen: &Screen,
    pose: Pose,
    width: u32,
    height: u32,
    noise: f64,
) -> RgbImage {
    let v = camera.image_distance_mm(pose.distance_mm);
    let f_px = v / (camera.output_pitch_um() * 1e-3);
    let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let r_c2w = pose.r_w2c().transpose();
    let c = pose.camera_center_mm();
    let pitch = screen.pitch_um * 1e-3;
    let rects = screen.subpixel_rects();
    // `subpixel_rects` returns one rectangle per primary, indexed by primary.
    let centre = |prim: usize| rects[prim].centre();
    let sub = [centre(0), centre(1), centre(2)];
    let tau = std::f64::consts::TAU;
    let (w, h) = (width as usize, height as usize);
    let mut mosaic = vec![0.0f64; w * h];
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    for row in 0..h {
        for col in 0..w {
            let d = r_c2w * Vector3::new((col as f64 - cx) / f_px, (row as f64 - cy) / f_px, 1.0);
            let t = -c.z / d.z;
            let s = c + d * t;
            // Cell coordinates: x right along screen X, y downward (screen −Y).
            let (u, q) = (s.x / pitch, -s.y / pitch);
            let k = camera.color_at(col as u32, row as u32);
            let (xk, yk) = sub[k];
            let val = (0.5 + 0.4 * (tau * (u - xk)).cos()) * (0.6 + 0.35 * (tau * (q - yk)).cos());
            mosaic[row * w + col] = 0.05 + 0.8 * val + noise * rng.gauss();
        }
    }
    // Bilinear demosaic: weighted mean of same-colour samples in the 3×3 neighbourhood with
    // weights [1 2 1]⊗[1 2 1] (reduces to the standard bilinear kernels on a Bayer mosaic).
    let mut img = RgbImage::new(width, height);
    for row in 0..h {
        for col in 0..w {
            let mut acc = [0.0f64; 3];
            let mut wt = [0.0f64; 3];
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    let (x, y) = (col as isize + dx, row as isize + dy);
                    if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                        continue;
                    }
                    let k = camera.color_at(x as u32, y as u32);
                    let wgt = ((2 - dx.abs()) * (2 - dy.abs())) as f64;
                    acc[k] += wgt * mosaic[y as usize * w + x as usize];
                    wt[k] += wgt;
                }
            }
            let own = camera.color_at(col as u32, row as u32);
            let mut px = [0u8; 3];
            for k in 0..3 {
                let lin = if k == own {
                    mosaic[row * w + col]
                } else {
                    acc[k] / wt[k].max(1e-12)
                };
                px[k] = encode_srgb(lin);
            }
            img.put_pixel(col as u32, row as u32, Rgb(px));
        }
    }
    img
}

fn encode_srgb(v: f64) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let e = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Xorshift64 generator for the fuzz-style tests and noise.
pub struct XorShift(pub u64);

impl XorShift {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn gauss(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
