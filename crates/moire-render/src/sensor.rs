//! Stage 4 — sensor: the irradiance integrated over each pixel's aperture, the colour filter
//! array with its crosstalk, exposure, full well, noise and the ADC.
//!
//! **Integration method.** The pixel value is `∫ box(x − x_c) (g ⊛ E)(x) dx`: the irradiance
//! blurred by the Gaussian PSF `g`, integrated over the pixel's square aperture. Over one pixel
//! the map from sensor to screen is affine to within 10⁻⁴ px (the Jacobians of the homography
//! and of the distortion barely change over 1 px), so:
//! - the PSF, pulled back to the screen, is a Gaussian of covariance `σ² J Jᵀ`; its diagonal
//!   (exact for any roll and for tilt about one screen axis, a sub-percent approximation of σ
//!   otherwise) blurs each axis-aligned subpixel rectangle into a product of two erf steps, in
//!   closed form;
//! - that blurred raster is smooth (scale σ), so the aperture integral converges fast under an
//!   `n × n` Gauss–Legendre rule over the box (`render.aperture_nodes = n`, the convergence
//!   knob; see `docs/physics.md` for the measured convergence);
//! - without a PSF (`optics.psf = "none"`) the raster is piecewise constant and the aperture
//!   integral is computed *exactly*: the area of the aperture's parallelogram image clipped
//!   against each subpixel rectangle.

use moire_model::{Scene, SubpixelRect};
use rayon::prelude::*;

use crate::errors::RenderError;
use crate::geometry::Projection;
use crate::optics::Optics;
use crate::screen::ScreenRadiance;
use nalgebra::DMatrix;

/// Photons per second per m² at 1 lux for 555 nm light (1 lux = 1/683 W/m²).
const PHOTONS_PER_LUX_S_M2: f64 = 4.09e15;

/// Everything the per-pixel integral needs, shared by the CPU reference and the GPU twin.
#[derive(Debug, Clone)]
pub struct Setup {
    /// Screen radiance.
    pub screen: ScreenRadiance,
    /// Camera model.
    pub proj: Projection,
    /// Lens model.
    pub optics: Optics,
    /// Gauss–Legendre nodes `(t, w)` on `[−½, ½]` (weights sum to 1) of the aperture integral.
    pub nodes: Vec<(f64, f64)>,
    /// Side of the square light-collecting aperture in delivered pixels (√fill factor).
    pub aperture_px: f64,
    /// Window `[x0, y0, w, h]` of the delivered image.
    pub window_px: [u32; 4],
    /// Crosstalk: filter k's response to primary p.
    pub crosstalk: [[f64; 3]; 3],
    /// Expected electrons for relative radiance 1 through an ideal filter at the image centre.
    pub electrons_per_unit: f64,
    /// Exposure time used, ms.
    pub exposure_ms: f64,
    /// Full-well capacity, electrons.
    pub full_well_e: f64,
    /// Delivered mosaic colour at `(x, y)` of the full image: `(x / cell, y / cell)` into the
    /// 2×2 pattern.
    pub cfa: moire_model::CfaPattern,
    /// Colour cell side in delivered pixels.
    pub cfa_cell: u32,
}

impl Setup {
    /// Builds the integral's constants for a scene.
    ///
    /// # Errors
    /// [`RenderError::ContentImage`] when the content image cannot be read.
    pub fn new(scene: &Scene) -> Result<Setup, RenderError> {
        let screen = ScreenRadiance::new(scene)?;
        let proj = Projection::new(scene);
        let optics = Optics::new(scene);
        let cam = &scene.camera;
        let nodes = gauss_legendre(scene.render.aperture_nodes as usize);
        // Camera equation: image illuminance E = π L / (4 N_w²) lux for luminance L in nits.
        let working_n = cam.f_number * optics.sensor_distance_mm / cam.focal_length_mm;
        let luminance = scene.screen.peak_luminance_nits * scene.brightness;
        let pitch_m = cam.output_pitch_um() * 1e-6;
        let per_ms = std::f64::consts::PI * luminance / (4.0 * working_n * working_n)
            * PHOTONS_PER_LUX_S_M2
            * pitch_m
            * pitch_m
            * cam.fill_factor
            * cam.quantum_efficiency
            * 1e-3;
        let exposure_ms = match scene.sensor.exposure_ms {
            Some(t) => t,
            None => {
                // Meter the mean drive of the content through each filter; the brightest
                // channel lands at the target fraction of full well.
                let mean = mean_drive(&screen);
                let brightest = (0..3)
                    .map(|k| (0..3).map(|p| cam.crosstalk[k][p] * mean[p]).sum::<f64>())
                    .fold(0.0, f64::max);
                if brightest * per_ms > 0.0 {
                    (scene.sensor.auto_exposure_target * cam.full_well_e / (brightest * per_ms))
                        .clamp(0.01, 1000.0)
                } else {
                    1000.0
                }
            }
        };
        Ok(Setup {
            screen,
            proj,
            optics,
            nodes,
            aperture_px: cam.fill_factor.sqrt(),
            window_px: scene.window_px(),
            crosstalk: cam.crosstalk,
            electrons_per_unit: per_ms * exposure_ms,
            exposure_ms,
            full_well_e: cam.full_well_e,
            cfa: cam.cfa,
            cfa_cell: cam.output_cfa_cell(),
        })
    }

    /// Filter colour of full-image pixel `(x, y)`.
    #[inline]
    pub fn color_at(&self, x: u32, y: u32) -> usize {
        self.cfa.color_at(x / self.cfa_cell, y / self.cfa_cell)
    }

    /// Box-and-PSF-filtered relative radiance of the three primaries at full-image pixel
    /// `(x, y)`, and the relative illumination there. `None` when the pixel misses the screen
    /// plane.
    pub fn primaries_at(&self, x: u32, y: u32) -> Option<([f64; 3], f64)> {
        let fp = self.proj.footprint(x as f64, y as f64)?;
        let t = self.screen.pitch_mm;
        let jm = fp.jacobian_mm_per_px;
        // Cell coordinates run along +X and −Y.
        let jq = [
            [jm[(0, 0)] / t, jm[(0, 1)] / t],
            [-jm[(1, 0)] / t, -jm[(1, 1)] / t],
        ];
        let q0 = self.screen.to_cell(fp.point_mm[0], fp.point_mm[1]);
        let a = self.aperture_px;
        let mut out = [0.0; 3];
        for (p, value) in out.iter_mut().enumerate() {
            let rect = self.screen.rects[p];
            let sigma = self.optics.sigma_px(p, fp.depth_mm);
            let acc = if sigma > 0.0 {
                // PSF covariance pulled back to the screen: σ² J Jᵀ (cells²); its diagonal.
                let sx = sigma * (jq[0][0].powi(2) + jq[0][1].powi(2)).sqrt();
                let sy = sigma * (jq[1][0].powi(2) + jq[1][1].powi(2)).sqrt();
                let mut acc = 0.0;
                for &(v, wv) in &self.nodes {
                    for &(u, wu) in &self.nodes {
                        let (du, dv) = (a * u, a * v);
                        let q = [
                            q0[0] + jq[0][0] * du + jq[0][1] * dv,
                            q0[1] + jq[1][0] * du + jq[1][1] * dv,
                        ];
                        acc += wu * wv * self.blurred_raster(q, sx, sy, rect, p);
                    }
                }
                acc
            } else {
                let area_par = (jq[0][0] * jq[1][1] - jq[0][1] * jq[1][0]).abs() * a * a;
                self.box_integral(q0, jq, a / 2.0, rect, p) / area_par
            };
            *value = acc / rect.area();
        }
        Some((out, self.optics.relative_illumination(fp.cos_field)))
    }

    /// Radiance of primary `p` at cell point `q` after a Gaussian blur of σ = (`sx`, `sy`)
    /// cells: each axis-aligned subpixel rectangle blurs to a product of two erf steps.
    fn blurred_raster(&self, q: [f64; 2], sx: f64, sy: f64, rect: SubpixelRect, p: usize) -> f64 {
        // Beyond 6σ the erf tails are below 1e-9.
        let reach_x = 6.0 * sx;
        let reach_y = 6.0 * sy;
        let (i0, i1) = (
            (q[0] - reach_x - rect.x1).floor() as i64,
            (q[0] + reach_x - rect.x0).floor() as i64,
        );
        let (j0, j1) = (
            (q[1] - reach_y - rect.y1).floor() as i64,
            (q[1] + reach_y - rect.y0).floor() as i64,
        );
        let step = |lo: f64, hi: f64, t: f64, s: f64| {
            let k = std::f64::consts::FRAC_1_SQRT_2 / s;
            0.5 * (libm::erf((hi - t) * k) - libm::erf((lo - t) * k))
        };
        let hx = |i: i64| step(i as f64 + rect.x0, i as f64 + rect.x1, q[0], sx);
        let hy = |j: i64| step(j as f64 + rect.y0, j as f64 + rect.y1, q[1], sy);
        if self.screen.drive.is_none() {
            // Uniform drive: the double sum separates, except at the screen's border.
            let [w, h] = self.screen.resolution_px;
            let sum_x: f64 = (i0.max(0)..=i1.min(w as i64 - 1)).map(hx).sum();
            let sum_y: f64 = (j0.max(0)..=j1.min(h as i64 - 1)).map(hy).sum();
            return self.screen.uniform[p] as f64 * sum_x * sum_y;
        }
        let hxs: Vec<f64> = (i0..=i1).map(hx).collect();
        let mut acc = 0.0;
        for j in j0..=j1 {
            let vy = hy(j);
            if vy == 0.0 {
                continue;
            }
            for (k, i) in (i0..=i1).enumerate() {
                let d = self.screen.drive_at(i, j)[p] as f64;
                if d != 0.0 {
                    acc += d * hxs[k] * vy;
                }
            }
        }
        acc
    }

    /// `Σ_cells drive · area(parallelogram ∩ subpixel)` for a box of half side `half` px centred
    /// at cell coordinates `c`.
    fn box_integral(
        &self,
        c: [f64; 2],
        jq: [[f64; 2]; 2],
        half: f64,
        rect: SubpixelRect,
        p: usize,
    ) -> f64 {
        // Local origin at the containing cell keeps the clipping arithmetic small.
        let (ox, oy) = (c[0].floor(), c[1].floor());
        let (lx, ly) = (c[0] - ox, c[1] - oy);
        let ex = [jq[0][0] * half, jq[1][0] * half];
        let ey = [jq[0][1] * half, jq[1][1] * half];
        let quad = [
            [lx - ex[0] - ey[0], ly - ex[1] - ey[1]],
            [lx + ex[0] - ey[0], ly + ex[1] - ey[1]],
            [lx + ex[0] + ey[0], ly + ex[1] + ey[1]],
            [lx - ex[0] + ey[0], ly - ex[1] + ey[1]],
        ];
        let rx = ex[0].abs() + ey[0].abs();
        let ry = ex[1].abs() + ey[1].abs();
        let (i0, i1) = ((lx - rx).floor() as i64, (lx + rx).floor() as i64);
        let (j0, j1) = ((ly - ry).floor() as i64, (ly + ry).floor() as i64);
        let mut acc = 0.0;
        for j in j0..=j1 {
            for i in i0..=i1 {
                let drive = self.screen.drive_at(ox as i64 + i, oy as i64 + j)[p] as f64;
                if drive == 0.0 {
                    continue;
                }
                let (x0, x1) = (i as f64 + rect.x0, i as f64 + rect.x1);
                let (y0, y1) = (j as f64 + rect.y0, j as f64 + rect.y1);
                if x1 <= lx - rx || x0 >= lx + rx || y1 <= ly - ry || y0 >= ly + ry {
                    continue;
                }
                acc += drive * clip_area(&quad, x0, y0, x1, y1);
            }
        }
        acc
    }

    /// Expected photo-electrons of every pixel of the window (row-major), before clipping and
    /// noise: the CPU reference of the GPU kernel.
    ///
    /// # Errors
    /// [`RenderError::NotInView`] when a pixel misses the screen plane.
    pub fn expected_electrons_cpu(&self) -> Result<Vec<f32>, RenderError> {
        let [x0, y0, w, h] = self.window_px;
        let mut out = vec![0.0f32; w as usize * h as usize];
        out.par_chunks_mut(w as usize)
            .enumerate()
            .try_for_each(|(r, row)| {
                let y = y0 + r as u32;
                for (i, v) in row.iter_mut().enumerate() {
                    let x = x0 + i as u32;
                    let (prim, ri) = self
                        .primaries_at(x, y)
                        .ok_or(RenderError::NotInView { x, y })?;
                    let k = self.color_at(x, y);
                    let m = self.crosstalk[k];
                    let s = m[0] * prim[0] + m[1] * prim[1] + m[2] * prim[2];
                    *v = (self.electrons_per_unit * ri * s) as f32;
                }
                Ok(())
            })?;
        Ok(out)
    }
}

/// Gauss–Legendre nodes and weights on `[−½, ½]`, weights summing to 1 (Golub–Welsch).
pub fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let n = n.max(1);
    let mut j = DMatrix::<f64>::zeros(n, n);
    for k in 1..n {
        let b = k as f64 / ((4 * k * k - 1) as f64).sqrt();
        j[(k - 1, k)] = b;
        j[(k, k - 1)] = b;
    }
    let eig = j.symmetric_eigen();
    let mut nodes: Vec<(f64, f64)> = (0..n)
        .map(|i| (eig.eigenvalues[i] / 2.0, eig.eigenvectors[(0, i)].powi(2)))
        .collect();
    nodes.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Symmetrise against round-off so a symmetric pixel stays exactly symmetric.
    for i in 0..n / 2 {
        let (t, w) = (
            (nodes[n - 1 - i].0 - nodes[i].0) / 2.0,
            (nodes[i].1 + nodes[n - 1 - i].1) / 2.0,
        );
        nodes[i] = (-t, w);
        nodes[n - 1 - i] = (t, w);
    }
    if n % 2 == 1 {
        nodes[n / 2].0 = 0.0;
    }
    let total: f64 = nodes.iter().map(|x| x.1).sum();
    nodes.iter().map(|&(t, w)| (t, w / total)).collect()
}

/// Mean linear drive per primary over the screen.
fn mean_drive(s: &ScreenRadiance) -> [f64; 3] {
    match &s.drive {
        None => s.uniform.map(f64::from),
        Some(v) => {
            let mut m = [0.0; 3];
            for d in v {
                for p in 0..3 {
                    m[p] += d[p] as f64;
                }
            }
            m.map(|x| x / v.len().max(1) as f64)
        }
    }
}

/// Area of a convex quadrilateral ∩ the axis-aligned rectangle `[x0, x1] × [y0, y1]`
/// (Sutherland–Hodgman clipping, then the shoelace formula).
pub fn clip_area(quad: &[[f64; 2]; 4], x0: f64, y0: f64, x1: f64, y1: f64) -> f64 {
    let mut a = [[0.0; 2]; 8];
    let mut b = [[0.0; 2]; 8];
    a[..4].copy_from_slice(quad);
    let mut n = 4;
    // (axis, bound, keep-below?)
    for (axis, bound, below) in [
        (0usize, x0, false),
        (0, x1, true),
        (1, y0, false),
        (1, y1, true),
    ] {
        let inside = |p: &[f64; 2]| {
            if below {
                p[axis] <= bound
            } else {
                p[axis] >= bound
            }
        };
        let mut m = 0;
        for k in 0..n {
            let cur = a[k];
            let prev = a[(k + n - 1) % n];
            let (ci, pi) = (inside(&cur), inside(&prev));
            if ci != pi {
                let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
                b[m] = [
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ];
                b[m][axis] = bound;
                m += 1;
            }
            if ci {
                b[m] = cur;
                m += 1;
            }
        }
        n = m;
        if n == 0 {
            return 0.0;
        }
        std::mem::swap(&mut a, &mut b);
    }
    let mut s = 0.0;
    for k in 0..n {
        let (p, q) = (a[k], a[(k + 1) % n]);
        s += p[0] * q[1] - q[0] * p[1];
    }
    (s / 2.0).abs()
}

/// Counter-based random numbers keyed by (seed, pixel, draw): the same on every backend and
/// thread count.
pub fn uniform(seed: u64, index: u64, draw: u64) -> f64 {
    let mut z =
        seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ draw.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Standard normal draw (Box–Muller on two counter-based uniforms).
pub fn normal(seed: u64, index: u64, draw: u64) -> f64 {
    let u1 = uniform(seed, index, 2 * draw);
    let u2 = uniform(seed, index, 2 * draw + 1);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Poisson draw of mean `lambda`: exact inversion below 30, normal approximation above.
pub fn poisson(lambda: f64, seed: u64, index: u64) -> f64 {
    if lambda <= 0.0 {
        return 0.0;
    }
    if lambda < 30.0 {
        let u = uniform(seed, index, 1000);
        let (mut k, mut p) = (0.0, (-lambda).exp());
        let mut cdf = p;
        while u > cdf && k < 200.0 {
            k += 1.0;
            p *= lambda / k;
            cdf += p;
        }
        k
    } else {
        (lambda + lambda.sqrt() * normal(seed, index, 7) + 0.5)
            .floor()
            .max(0.0)
    }
}

/// Sensor read-out settings of a scene.
#[derive(Debug, Clone, Copy)]
pub struct Adc {
    /// Electrons → DN.
    pub gain_dn_per_e: f64,
    /// Offset, DN.
    pub black_level_dn: f64,
    /// Largest code.
    pub max_dn: f64,
    /// Full well, electrons.
    pub full_well_e: f64,
    /// Draw noise.
    pub noise: bool,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// Seed.
    pub seed: u64,
}

impl Adc {
    /// The read-out chain of a scene; the full well maps to the top code.
    pub fn new(scene: &Scene) -> Adc {
        let cam = &scene.camera;
        let max_dn = ((1u64 << cam.adc_bits) - 1) as f64;
        let black = cam.black_level_dn as f64;
        Adc {
            gain_dn_per_e: (max_dn - black) / cam.full_well_e,
            black_level_dn: black,
            max_dn,
            full_well_e: cam.full_well_e,
            noise: scene.sensor.noise,
            read_noise_e: scene.sensor.read_noise_e,
            seed: scene.seed,
        }
    }

    /// Expected electrons → DN mosaic: shot noise, full-well clipping, read noise, quantisation.
    /// `index0` is the pixel index of the first value in the full image's row-major order
    /// (keys the noise so that a window draws what the full image draws there).
    pub fn convert(&self, electrons: &[f32], window: [u32; 4], image_width: u32) -> Vec<u16> {
        let [x0, y0, w, _] = window;
        electrons
            .par_iter()
            .enumerate()
            .map(|(i, &e)| {
                let (x, y) = (
                    x0 as u64 + (i as u64 % w as u64),
                    y0 as u64 + (i as u64 / w as u64),
                );
                let index = y * image_width as u64 + x;
                let mut e = e as f64;
                if self.noise {
                    e = poisson(e, self.seed, index);
                }
                e = e.min(self.full_well_e);
                if self.noise {
                    e += self.read_noise_e * normal(self.seed, index, 3);
                }
                (self.black_level_dn + e * self.gain_dn_per_e)
                    .round()
                    .clamp(0.0, self.max_dn) as u16
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_area_of_unit_square_pieces() {
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert!((clip_area(&sq, -1.0, -1.0, 2.0, 2.0) - 1.0).abs() < 1e-15);
        assert!((clip_area(&sq, 0.25, 0.0, 0.75, 0.5) - 0.25).abs() < 1e-15);
        assert_eq!(clip_area(&sq, 2.0, 2.0, 3.0, 3.0), 0.0);
        // A diamond of area 2 centred at (1, 1): the right half of [0,2]x[0,2] holds half of it.
        let d = [[1.0, 0.0], [2.0, 1.0], [1.0, 2.0], [0.0, 1.0]];
        assert!((clip_area(&d, 1.0, 0.0, 2.0, 2.0) - 1.0).abs() < 1e-15);
        assert!((clip_area(&d, 0.0, 0.0, 1.0, 1.0) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in 1..10 {
            let q = gauss_legendre(n);
            for p in 0..(2 * n as i32) {
                // ∫_{−½}^{½} t^p dt.
                let exact = if p % 2 == 1 {
                    0.0
                } else {
                    2.0 * 0.5f64.powi(p + 1) / (p + 1) as f64
                };
                let got: f64 = q.iter().map(|&(t, w)| w * t.powi(p)).sum();
                assert!((got - exact).abs() < 1e-13, "n={n} p={p}: {got} vs {exact}");
            }
        }
    }

    #[test]
    fn noise_draws_have_the_right_moments() {
        let n = 200_000u64;
        let (mut s, mut s2) = (0.0, 0.0);
        for i in 0..n {
            let z = normal(7, i, 0);
            s += z;
            s2 += z * z;
        }
        let (m, v) = (s / n as f64, s2 / n as f64 - (s / n as f64).powi(2));
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01, "mean {m} var {v}");
        for lambda in [3.0, 12.0, 80.0] {
            let (mut s, mut s2) = (0.0, 0.0);
            for i in 0..n {
                let k = poisson(lambda, 11, i);
                s += k;
                s2 += k * k;
            }
            let (m, v) = (s / n as f64, s2 / n as f64 - (s / n as f64).powi(2));
            assert!((m / lambda - 1.0).abs() < 0.01, "λ={lambda} mean {m}");
            assert!((v / lambda - 1.0).abs() < 0.03, "λ={lambda} var {v}");
        }
    }
}
