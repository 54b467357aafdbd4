//! Stage 3 — optics: the lens point-spread function per primary and the relative illumination.
//!
//! The PSF is a Gaussian in the sensor plane whose variance is the sum of three parts: the
//! diffraction Airy core for the working f-number and the primary's wavelength (σ = 0.42·λ·N,
//! the least-squares Gaussian fit of the Airy pattern), the defocus blur circle of diameter
//! `b = (f/N)·|v_sensor − v(z)|/v(z)` for a screen point at depth `z` (a uniform disc has
//! σ = b/4), and an optional optical low-pass filter.

use moire_model::{PsfModel, RelativeIllumination, Scene};

/// The per-scene constants of the PSF and vignetting models.
#[derive(Debug, Clone, Copy)]
pub struct Optics {
    /// Diffraction σ² per primary, px².
    pub diffraction_var_px2: [f64; 3],
    /// OLPF σ², px².
    pub olpf_var_px2: f64,
    /// Whether defocus blur is computed.
    pub defocus: bool,
    /// Nominal focal length, mm.
    pub focal_mm: f64,
    /// Aperture diameter, mm.
    pub aperture_mm: f64,
    /// Lens-to-sensor distance, mm.
    pub sensor_distance_mm: f64,
    /// Delivered pixel pitch, mm.
    pub pitch_mm: f64,
    /// Apply cos⁴ vignetting.
    pub cos4: bool,
}

impl Optics {
    /// The optics of a scene.
    pub fn new(scene: &Scene) -> Optics {
        let cam = &scene.camera;
        let f = cam.focal_length_mm;
        let s = scene.focus_distance_mm();
        let v = cam.image_distance_mm(s);
        let pitch_mm = cam.output_pitch_um() * 1e-3;
        let working_n = cam.f_number * v / f; // N·(1 + m)
        let on = scene.optics.psf == PsfModel::Diffraction;
        let diffraction_var_px2 = scene.screen.primary_wavelength_nm.map(|nm| {
            let sigma_mm = 0.42 * nm * 1e-6 * working_n;
            if on {
                (sigma_mm / pitch_mm).powi(2)
            } else {
                0.0
            }
        });
        Optics {
            diffraction_var_px2,
            olpf_var_px2: scene.optics.olpf_sigma_px.powi(2),
            defocus: on,
            focal_mm: f,
            aperture_mm: f / cam.f_number,
            sensor_distance_mm: v,
            pitch_mm,
            cos4: scene.optics.relative_illumination == RelativeIllumination::Cos4,
        }
    }

    /// PSF σ in pixels of `primary` for a screen point at depth `depth_mm`.
    pub fn sigma_px(&self, primary: usize, depth_mm: f64) -> f64 {
        let mut var = self.diffraction_var_px2[primary] + self.olpf_var_px2;
        if self.defocus {
            let vz = self.focal_mm * depth_mm / (depth_mm - self.focal_mm);
            let blur_mm = self.aperture_mm * (self.sensor_distance_mm - vz).abs() / vz;
            var += (blur_mm / 4.0 / self.pitch_mm).powi(2);
        }
        var.sqrt()
    }

    /// Relative illumination for a ray at `cos_field` to the optical axis.
    pub fn relative_illumination(&self, cos_field: f64) -> f64 {
        if self.cos4 { cos_field.powi(4) } else { 1.0 }
    }
}
