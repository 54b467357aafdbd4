//! Stage 4 — sensor: the colour filter array with its crosstalk, exposure, full well, noise and
//! the ADC, around the pixel aperture integral of [`crate::aperture`].
//!
//! The aperture integral itself is its own module, [`crate::aperture`]; this one holds the
//! integral's set-up ([`Setup`]), the noise chain and the ADC ([`Adc`]).

use moire_model::Scene;
use rayon::prelude::*;

use crate::aperture::gauss_legendre;
use crate::errors::RenderError;
use crate::geometry::Projection;
use crate::optics::Optics;
use crate::screen::ScreenRadiance;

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
    /// Expected electrons per cd/m² of scene luminance through an ideal filter at the image
    /// centre, over the exposure (ambient light and glare are scaled by it).
    pub electrons_per_nit: f64,
    /// Mean linear drive per primary over the screen (what the meter reads).
    pub mean_drive: [f64; 3],
    /// Exposure time used, ms.
    pub exposure_ms: f64,
    /// ISO used: analog gain = `iso / camera.base_iso`.
    pub iso: f64,
    /// Full-well capacity, electrons.
    pub full_well_e: f64,
    /// Delivered mosaic colour at `(x, y)` of the full image: `(x / cell, y / cell)` into the
    /// 2×2 pattern.
    pub cfa: moire_model::CfaPattern,
    /// Colour cell side in delivered pixels.
    pub cfa_cell: u32,
    /// Camera motion during the exposure; `None` for a still camera.
    pub motion: Option<crate::motion::ImageMotion>,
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
        // Electrons per ms per cd/m² of scene luminance through an ideal filter.
        let per_ms_per_nit = std::f64::consts::PI / (4.0 * working_n * working_n)
            * PHOTONS_PER_LUX_S_M2
            * pitch_m
            * pitch_m
            * cam.fill_factor
            * cam.quantum_efficiency
            * 1e-3;
        let per_ms = per_ms_per_nit * luminance;
        // Meter the screen: the mean drive of the content through each filter, plus the ambient
        // light its surface reflects; the brightest channel is what auto exposure aims.
        let mean = mean_drive(&screen);
        let reflected_nits = crate::screen::reflected_nits(scene);
        let metered_e_per_ms = (0..3)
            .map(|k| {
                let row = cam.crosstalk[k];
                per_ms * (0..3).map(|p| row[p] * mean[p]).sum::<f64>()
                    + per_ms_per_nit * reflected_nits * row.iter().sum::<f64>()
            })
            .fold(0.0, f64::max);
        let choice = crate::exposure::choose(scene, metered_e_per_ms);
        let exposure_ms = choice.exposure_ms;
        let motion = crate::motion::ImageMotion::new(scene, &proj, exposure_ms);
        Ok(Setup {
            screen,
            proj,
            optics,
            nodes,
            aperture_px: cam.fill_factor.sqrt(),
            window_px: scene.window_px(),
            crosstalk: cam.crosstalk,
            electrons_per_unit: per_ms * exposure_ms,
            electrons_per_nit: per_ms_per_nit * exposure_ms,
            mean_drive: mean,
            exposure_ms,
            iso: choice.iso,
            full_well_e: cam.full_well_e,
            cfa: cam.cfa,
            cfa_cell: cam.output_cfa_cell(),
            motion,
        })
    }

    /// Where full-image pixel position `(x, y)` sees the still image of the truth's pose at
    /// the middle of its row's exposure ([`crate::motion::ImageMotion::mid_px`]); `(x, y)`
    /// itself for a still camera.
    #[inline]
    pub fn mid_exposure_px(&self, x: f64, y: f64) -> [f64; 2] {
        match &self.motion {
            None => [x, y],
            Some(m) => m.mid_px(x, y),
        }
    }

    /// The relative illumination of full-image pixel position `(x, y)`: fixed to the sensor
    /// (the lens's field angle there), so a moving image does not carry it along.
    #[inline]
    pub fn relative_illumination_px(&self, x: f64, y: f64) -> f64 {
        self.optics.relative_illumination(self.proj.cos_field(x, y))
    }

    /// Largest pixel offset of the exposure's time nodes from the mid-exposure point, px (0 for
    /// a still camera).
    pub fn motion_reach_px(&self) -> f64 {
        self.motion.as_ref().map_or(0.0, |m| m.max_offset_px)
    }

    /// Filter colour of full-image pixel `(x, y)`.
    #[inline]
    pub fn color_at(&self, x: u32, y: u32) -> usize {
        self.cfa.color_at(x / self.cfa_cell, y / self.cfa_cell)
    }
}

/// Mean linear drive per primary over the screen.
fn mean_drive(s: &ScreenRadiance) -> [f64; 3] {
    match s.drive() {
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

/// Counter-based random numbers keyed by (seed, pixel, draw): the same on every backend,
/// thread count and CPU (the project's one generator, [`moire_model::rng`]).
pub use moire_model::rng::{fill_normal_pairs, fill_normals, fill_uniforms_at, normal, uniform};

/// Poisson draw of mean `lambda`: exact inversion below 30, normal approximation above.
pub fn poisson(lambda: f64, seed: u64, index: u64) -> f64 {
    if lambda < 30.0 {
        poisson_small(lambda, seed, index)
    } else {
        poisson_normal(lambda, normal(seed, index, draw::SHOT))
    }
}

/// [`poisson`]'s normal approximation (means of 30 and above) on the standard normal `z`:
/// `floor(λ + √λ·z + ½)`, at least 0, by truncation of the value's positive part (the same
/// integer, without the libm call `floor` is on baseline x86-64).
#[inline]
fn poisson_normal(lambda: f64, z: f64) -> f64 {
    let x = lambda + lambda.sqrt() * z + 0.5;
    (x.max(0.0) as i64) as f64
}

/// [`poisson`] for `lambda < 30`: inversion of the cumulative distribution on one uniform
/// (0 for `lambda ≤ 0`).
#[inline]
fn poisson_small(lambda: f64, seed: u64, index: u64) -> f64 {
    if lambda <= 0.0 {
        return 0.0;
    }
    invert_poisson(lambda, uniform(seed, index, draw::SMALL_POISSON))
}

/// The inversion of [`poisson_small`] on the uniform `u`: the smallest `k` (at most 200) whose
/// cumulative probability reaches `u`, summed from `k = 0` (`lambda > 0`).
fn invert_poisson(lambda: f64, u: f64) -> f64 {
    let (mut k, mut p) = (0.0, (-lambda).exp());
    let mut cdf = p;
    while u > cdf && k < 200.0 {
        k += 1.0;
        p *= lambda / k;
        cdf += p;
    }
    k
}

/// [`poisson_small`] of the pixels `small` (`(position in k, mean)`) on their
/// uniforms `u`, into `k`: four pixels at a time ([`poisson_small_lanes`]), in AVX2 lanes
/// where the CPU has them (the same bits).
fn invert_small(small: &[(usize, f64)], u: &[f64], k: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if crate::has_avx2() {
        #[allow(unsafe_code)]
        // SAFETY: this CPU has AVX2 (checked just above).
        unsafe {
            invert_small_avx2(small, u, k)
        };
        return;
    }
    invert_small_lanes(small, u, k);
}

/// [`invert_small`] compiled for AVX2.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
unsafe fn invert_small_avx2(small: &[(usize, f64)], u: &[f64], k: &mut [f64]) {
    invert_small_lanes(small, u, k);
}

#[inline(always)]
fn invert_small_lanes(small: &[(usize, f64)], u: &[f64], k: &mut [f64]) {
    for (px, uu) in small.chunks(4).zip(u.chunks(4)) {
        // A short last chunk pads with mean 0, which stops at once (k = 0).
        let mut lam = [0.0; 4];
        let mut ul = [0.5; 4];
        for (l, (p, &v)) in px.iter().zip(uu).enumerate() {
            (lam[l], ul[l]) = (p.1, v);
        }
        let kl = poisson_small_lanes(lam, ul);
        for (p, &kv) in px.iter().zip(&kl) {
            k[p.0] = kv;
        }
    }
}

/// [`poisson_small`] of four means on their uniforms `u`, with the scalar's bits: every
/// lane's probabilities `p` and cumulative sums are the scalar's sequence (the same products
/// and sums, whether the lane has stopped or not), and a lane's count is the number of steps
/// at which its cumulative sum was still below its uniform, which is where the scalar stops
/// because the sum never decreases (at most 200). A mean of 0 or below stops at once (its
/// first term is at least 1).
#[inline(always)]
fn poisson_small_lanes(lambda: [f64; 4], u: [f64; 4]) -> [f64; 4] {
    let mut p = lambda.map(|l| (-l).exp());
    let mut cdf = p;
    let mut k = [0.0f64; 4];
    for j in 1..=200u32 {
        let below = [0, 1, 2, 3].map(|l| u[l] > cdf[l]);
        if below == [false; 4] {
            break;
        }
        let jf = f64::from(j);
        for l in 0..4 {
            k[l] += f64::from(u8::from(below[l]));
            p[l] *= lambda[l] / jf;
            cdf[l] += p[l];
        }
    }
    k
}

/// Draw numbers of the counter-based generator (per pixel); the temporal draws are keyed by
/// the scene seed, the fixed-pattern draws by the camera's `fpn_seed`.
mod draw {
    /// Shot noise's inversion (the uniform of a pixel whose Poisson mean is below 30).
    pub const SMALL_POISSON: u64 = 1000;
    /// Shot noise's normal approximation and read noise (the two normals of one Box–Muller
    /// draw).
    pub const SHOT: u64 = 7;
    /// PRNU (normal, fixed pattern).
    pub const PRNU: u64 = 11;
    /// DSNU (normal, fixed pattern).
    pub const DSNU: u64 = 13;
}

/// The sensor's read-out chain for one scene: everything after the expected signal electrons.
///
/// Per pixel, in order: PRNU gain `1 + prnu·z₁` (fixed pattern), dark current `I_d·t`, photon
/// and dark shot noise (one Poisson draw of the sum), DSNU offset `dsnu·z₂` (fixed pattern),
/// full-well clipping, read noise, conversion gain `K = K₀·ISO/base_iso` with
/// `K₀ = (2^bits − 1 − black)/full_well`, black level, rounding and clipping to the ADC range.
/// With `sensor.noise = false` only the expected signal is converted (no dark signal, no fixed
/// pattern, no draws).
#[derive(Debug, Clone, Copy)]
pub struct Adc {
    /// Electrons → DN (conversion gain at the ISO used).
    pub gain_dn_per_e: f64,
    /// Offset, DN.
    pub black_level_dn: f64,
    /// Largest code.
    pub max_dn: f64,
    /// Full well, electrons.
    pub full_well_e: f64,
    /// Draw noise (temporal and fixed-pattern).
    pub noise: bool,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// Mean dark signal over the exposure, electrons.
    pub dark_e: f64,
    /// PRNU, RMS fraction.
    pub prnu_frac: f64,
    /// DSNU, RMS electrons.
    pub dsnu_e: f64,
    /// Seed of the temporal noise (the scene's).
    pub seed: u64,
    /// Seed of the fixed-pattern noise (the camera's).
    pub fpn_seed: u64,
}

impl Adc {
    /// The read-out chain of a scene at the exposure and ISO chosen in `setup`.
    pub fn new(scene: &Scene, setup: &Setup) -> Adc {
        Adc::with_exposure(scene, setup.exposure_ms, setup.iso)
    }

    /// The read-out chain at an explicit exposure time (ms) and ISO.
    pub fn with_exposure(scene: &Scene, exposure_ms: f64, iso: f64) -> Adc {
        let cam = &scene.camera;
        let max_dn = ((1u64 << cam.adc_bits) - 1) as f64;
        let black = cam.black_level_dn as f64;
        Adc {
            gain_dn_per_e: (max_dn - black) / cam.full_well_e * iso / cam.base_iso,
            black_level_dn: black,
            max_dn,
            full_well_e: cam.full_well_e,
            noise: scene.sensor.noise,
            read_noise_e: scene.sensor.read_noise_e,
            dark_e: cam.dark_current_e_per_s * exposure_ms * 1e-3,
            prnu_frac: cam.prnu_frac,
            dsnu_e: cam.dsnu_e,
            seed: scene.seed,
            fpn_seed: scene.fpn_seed() ^ 0x5EED_F1CE_D0DD_BA11,
        }
    }

    /// Expected signal electrons → DN mosaic. `window` places the values in the full image of
    /// width `image_width`; the noise is keyed by the full-image pixel index, so a window draws
    /// what the full image draws there. Row by row ([`Adc::convert_row`]), the rows in
    /// parallel.
    pub fn convert(&self, electrons: &[f32], window: [u32; 4], image_width: u32) -> Vec<u16> {
        let [x0, y0, w, _] = window;
        let w = (w as usize).max(1);
        let first = |row: usize| (y0 as u64 + row as u64) * image_width as u64 + x0 as u64;
        let fixed = if self.noise {
            FixedPattern::for_window(self.fpn_seed, window, image_width, electrons.len())
        } else {
            None
        };
        let mut out = vec![0u16; electrons.len()];
        out.par_chunks_mut(w)
            .zip(electrons.par_chunks(w))
            .enumerate()
            .for_each_init(Row::default, |scratch, (row, (dn, e))| {
                let kept = fixed.as_ref().map(|t| {
                    let at = row * w;
                    (&t.prnu[at..at + e.len()], &t.dsnu[at..at + e.len()])
                });
                self.convert_row(e, first(row), kept, scratch, dn);
            });
        out
    }

    /// One pixel: expected signal electrons `e` at full-image index `index` → DN (a row of
    /// one, [`Adc::convert_row`]; `e` is taken in f32, as the electron mosaic holds it).
    pub fn pixel(&self, e: f64, index: u64) -> u16 {
        let mut dn = [0u16];
        self.convert_row(&[e as f32], index, None, &mut Row::default(), &mut dn);
        dn[0]
    }

    /// The read-out chain of one row of pixels from full-image index `index0`: the row's
    /// standard normals drawn together ([`fill_normals`], and [`fill_normal_pairs`] for the shot
    /// and read noise, four lanes at a time; the fixed pattern's from `kept` when given), then each step over the whole row, so that the
    /// common path has no branch per pixel and the Poisson inversion (means below 30) runs
    /// only for the pixels that need it.
    fn convert_row(
        &self,
        e: &[f32],
        index0: u64,
        kept: Option<(&[f64], &[f64])>,
        row: &mut Row,
        dn: &mut [u16],
    ) {
        let n = e.len();
        let to_dn = |v: f64| -> u16 {
            round_half_away(self.black_level_dn + v * self.gain_dn_per_e).clamp(0.0, self.max_dn)
                as u16
        };
        if !self.noise {
            for (d, &v) in dn.iter_mut().zip(e) {
                *d = to_dn((v as f64).max(0.0).min(self.full_well_e));
            }
            return;
        }
        row.draw(self, index0, n, kept);
        let (prnu, dsnu) = kept.unwrap_or((&row.prnu, &row.dsnu));
        // PRNU gain and dark signal: the Poisson mean.
        let lam = &mut row.lam;
        lam.clear();
        lam.extend(e.iter().map(|&v| (v as f64).max(0.0)));
        if self.prnu_frac > 0.0 {
            for (l, &z) in lam.iter_mut().zip(&prnu[..n]) {
                *l *= (1.0 + self.prnu_frac * z).max(0.0);
            }
        }
        for l in lam.iter_mut() {
            *l += self.dark_e;
        }
        // Shot noise: the normal approximation over the row, then the inversion where the
        // mean is below 30.
        let k = &mut row.k;
        k.clear();
        k.extend(
            lam.iter()
                .zip(&row.shot)
                .map(|(&l, &z)| poisson_normal(l, z)),
        );
        let small = &mut row.small;
        small.clear();
        small.extend(
            lam.iter()
                .enumerate()
                .filter(|&(_, &l)| l < 30.0)
                .map(|(i, &l)| (i, l)),
        );
        if !small.is_empty() {
            let (idx, u) = (&mut row.small_index, &mut row.small_u);
            idx.clear();
            idx.extend(small.iter().map(|s| index0 + s.0 as u64));
            u.resize(idx.len(), 0.0);
            fill_uniforms_at(self.seed, draw::SMALL_POISSON, idx, u);
            invert_small(small, u, k);
        }
        // DSNU, full-well clipping, read noise, conversion.
        if self.dsnu_e > 0.0 {
            for (kv, &z) in k.iter_mut().zip(&dsnu[..n]) {
                *kv += self.dsnu_e * z;
            }
        }
        for ((d, &kv), &z) in dn.iter_mut().zip(k.iter()).zip(&row.read) {
            *d = to_dn(kv.min(self.full_well_e) + self.read_noise_e * z);
        }
    }
}

/// `x.round()` (half away from zero) for `|x| < 2⁶³`, the values the ADC rounds, without the
/// libm call `round` is on baseline x86-64 and without a branch (noise makes it
/// unpredictable): the truncation, then one step where the dropped fraction (exact) reaches
/// one half.
#[inline(always)]
fn round_half_away(x: f64) -> f64 {
    let t = (x as i64) as f64;
    let f = x - t;
    t + (i64::from(f >= 0.5) - i64::from(f <= -0.5)) as f64
}

/// A thread's buffers for [`Adc::convert_row`], reused from row to row: the row's standard
/// normals (PRNU and DSNU when not kept, shot noise's normal approximation, read noise), the
/// Poisson means and the electron counts, and the pixels whose means take the inversion with
/// their indices and uniforms.
#[derive(Default)]
struct Row {
    prnu: Vec<f64>,
    dsnu: Vec<f64>,
    shot: Vec<f64>,
    read: Vec<f64>,
    lam: Vec<f64>,
    k: Vec<f64>,
    /// The pixels whose mean is below 30: position in the row, mean.
    small: Vec<(usize, f64)>,
    small_index: Vec<u64>,
    small_u: Vec<f64>,
}

impl Row {
    /// The normals of `len` pixels from full-image index `index0` (the fixed pattern's only
    /// when not `kept`, and only the ones the camera has).
    fn draw(&mut self, adc: &Adc, index0: u64, len: usize, kept: Option<(&[f64], &[f64])>) {
        let draw = |buf: &mut Vec<f64>, seed: u64, d: u64, needed: bool| {
            buf.resize(len, 0.0);
            if needed {
                fill_normals(seed, index0, d, buf);
            }
        };
        let fixed = kept.is_none();
        draw(
            &mut self.prnu,
            adc.fpn_seed,
            draw::PRNU,
            fixed && adc.prnu_frac > 0.0,
        );
        draw(
            &mut self.dsnu,
            adc.fpn_seed,
            draw::DSNU,
            fixed && adc.dsnu_e > 0.0,
        );
        // Shot and read noise: the two normals of one Box–Muller draw.
        self.shot.resize(len, 0.0);
        self.read.resize(len, 0.0);
        fill_normal_pairs(adc.seed, index0, draw::SHOT, &mut self.shot, &mut self.read);
    }
}

/// The camera's fixed-pattern draws of one window: the PRNU and DSNU standard normals of every
/// pixel. They are the same numbers in every photo of that camera (keyed by its `fpn_seed`),
/// so a process that renders a window twice (a dataset, a bench, a sweep) keeps them for the
/// renders after: half of the noise chain's draws. The values are the ones [`normal`] gives,
/// so the photo's bytes do not depend on whether they were kept.
pub(crate) struct FixedPattern {
    key: FixedPatternKey,
    prnu: Vec<f64>,
    dsnu: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FixedPatternKey {
    fpn_seed: u64,
    window: [u32; 4],
    image_width: u32,
}

/// The last window's fixed pattern: nothing, its key once seen (a single render keeps nothing),
/// or the draws once the same window comes again.
enum FixedPatternCache {
    Empty,
    Seen(FixedPatternKey),
    Kept(std::sync::Arc<FixedPattern>),
}

static FIXED_PATTERN: std::sync::Mutex<FixedPatternCache> =
    std::sync::Mutex::new(FixedPatternCache::Empty);

impl FixedPattern {
    /// Frames larger than this (px) keep nothing: 16 bytes a pixel would put a 48 MP frame's
    /// render over its memory budget.
    const MAX_PIXELS: usize = 1 << 25;

    /// The kept draws of this window when it was rendered before in this process; `None` the
    /// first time (the draws are then made with the rows).
    fn for_window(
        fpn_seed: u64,
        window: [u32; 4],
        image_width: u32,
        pixels: usize,
    ) -> Option<std::sync::Arc<FixedPattern>> {
        if pixels > Self::MAX_PIXELS {
            return None;
        }
        let key = FixedPatternKey {
            fpn_seed,
            window,
            image_width,
        };
        {
            let mut cache = FIXED_PATTERN.lock().unwrap_or_else(|e| e.into_inner());
            match &*cache {
                FixedPatternCache::Kept(t) if t.key == key => return Some(t.clone()),
                FixedPatternCache::Seen(k) if *k == key => {}
                _ => {
                    *cache = FixedPatternCache::Seen(key);
                    return None;
                }
            }
        }
        let [x0, y0, w, _] = window;
        let w = (w as usize).max(1);
        let draws = |d: u64| -> Vec<f64> {
            let mut v = vec![0.0; pixels];
            v.par_chunks_mut(w).enumerate().for_each(|(row, z)| {
                let index0 = (y0 as u64 + row as u64) * image_width as u64 + x0 as u64;
                fill_normals(fpn_seed, index0, d, z);
            });
            v
        };
        let t = std::sync::Arc::new(FixedPattern {
            key,
            prnu: draws(draw::PRNU),
            dsnu: draws(draw::DSNU),
        });
        *FIXED_PATTERN.lock().unwrap_or_else(|e| e.into_inner()) =
            FixedPatternCache::Kept(t.clone());
        Some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window's fixed pattern, kept for the renders after its first, holds the draws made
    /// inline, so the DN do not depend on whether it was kept.
    #[test]
    fn kept_fixed_pattern_gives_the_inline_bytes() {
        let scene = crate::testutil::default_scene(&[
            "sensor.noise=true",
            "render.window_px=[100,200,64,48]",
        ]);
        let setup = Setup::new(&scene).expect("setup");
        let adc = Adc::new(&scene, &setup);
        assert!(adc.prnu_frac > 0.0 && adc.dsnu_e > 0.0);
        let window = setup.window_px;
        let width = scene.camera.output_size_px()[0];
        let index = |i: usize| (200 + i as u64 / 64) * width as u64 + 100 + i as u64 % 64;
        let electrons: Vec<f32> = (0..64 * 48)
            .map(|i| 20.0 + (i % 97) as f32 * 60.0)
            .collect();
        let inline: Vec<u16> = electrons
            .iter()
            .enumerate()
            .map(|(i, &e)| adc.pixel(e as f64, index(i)))
            .collect();
        // Other tests may take the one-window cache in between: ask until it is kept.
        let mut kept = None;
        for _ in 0..20 {
            assert_eq!(adc.convert(&electrons, window, width), inline);
            kept = FixedPattern::for_window(adc.fpn_seed, window, width, electrons.len());
            if kept.is_some() {
                break;
            }
        }
        let kept = kept.expect("the fixed pattern is kept on the window's second render");
        for i in 0..electrons.len() {
            assert_eq!(kept.prnu[i], normal(adc.fpn_seed, index(i), draw::PRNU));
            assert_eq!(kept.dsnu[i], normal(adc.fpn_seed, index(i), draw::DSNU));
        }
        assert_eq!(adc.convert(&electrons, window, width), inline);
    }

    #[test]
    fn adc_rounding_is_half_away_from_zero() {
        let mut v = vec![
            0.5,
            -0.5,
            1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            1023.5,
            -0.0,
            4.0,
        ];
        v.extend((0..10_000u64).map(|i| (uniform(3, i, 0) - 0.3) * 3000.0));
        v.extend((0..2000).map(|i| i as f64 * 0.25 - 250.0));
        for x in v {
            assert_eq!(round_half_away(x), x.round(), "{x}");
        }
    }

    #[test]
    fn the_lanes_inversion_gives_the_scalar_counts() {
        // Means across the inversion's range (0, tiny, up to just below 30) and uniforms
        // across (0, 1), including the largest one the generator gives (the search may run to
        // its cap there); chunk tails of 1-3 pixels; pixels out of order.
        let u_max = ((1u64 << 53) as f64 - 0.5) / (1u64 << 53) as f64;
        let mut small = Vec::new();
        let mut u = Vec::new();
        for i in 0..4003u64 {
            let lam = match i % 7 {
                0 => 0.0,
                1 => 1e-9,
                2 => 29.999_999,
                _ => 30.0 * uniform(5, i, 1),
            };
            small.push(((i * 37 % 4003) as usize, lam));
            u.push(if i % 11 == 0 { u_max } else { uniform(5, i, 2) });
        }
        for n in [1, 2, 3, 4, 5, 4003] {
            let mut k = vec![-1.0; 4003];
            invert_small(&small[..n], &u[..n], &mut k);
            for (&(at, lam), &uv) in small[..n].iter().zip(&u) {
                let want = if lam <= 0.0 {
                    0.0
                } else {
                    invert_poisson(lam, uv)
                };
                assert_eq!(k[at].to_bits(), want.to_bits(), "λ {lam} u {uv}");
            }
        }
        // And through the row path: the scalar draw of each small mean.
        for (i, lam) in [0.0, 0.5, 7.0, 29.9].into_iter().enumerate() {
            let idx = 1000 + i as u64;
            let mut k = [0.0];
            let uv = uniform(9, idx, draw::SMALL_POISSON);
            invert_small(&[(0, lam)], &[uv], &mut k);
            assert_eq!(k[0], poisson_small(lam, 9, idx), "λ {lam}");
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
