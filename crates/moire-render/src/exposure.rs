//! Exposure time and ISO: fixed by the scene, or chosen like a phone's auto exposure.
//!
//! The meter reads the screen: the mean of the content (plus the ambient light its surface
//! reflects) through the brightest colour filter, in electrons per ms at base ISO. Auto exposure
//! wants that mean at `sensor.auto_exposure_target` of the ADC range, i.e. an "exposure value"
//! `X = target · full_well / metered` ms at base ISO. Like a phone it first lengthens the
//! exposure within `[min_exposure_ms, max_exposure_ms]` at base ISO, then raises the ISO up to
//! `max_iso`; past that the photo is under-exposed. A fixed `sensor.exposure_ms` leaves the ISO
//! to auto exposure (shutter priority); a fixed `sensor.iso` leaves the time (ISO priority).

use moire_model::Scene;

/// What the exposure program chose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExposureChoice {
    /// Exposure time, ms.
    pub exposure_ms: f64,
    /// ISO; analog gain = `iso / base_iso`.
    pub iso: f64,
}

/// Chooses exposure time and ISO for a metered signal of `metered_e_per_ms` electrons per ms
/// (brightest filter, base ISO).
pub fn choose(scene: &Scene, metered_e_per_ms: f64) -> ExposureChoice {
    let cam = &scene.camera;
    let base = cam.base_iso;
    // Exposure value in ms at base ISO; a black screen gets the longest exposure and top ISO.
    let x = if metered_e_per_ms > 0.0 {
        scene.sensor.auto_exposure_target * cam.full_well_e / metered_e_per_ms
    } else {
        f64::INFINITY
    };
    match (scene.sensor.exposure_ms, scene.sensor.iso) {
        (Some(t), Some(iso)) => ExposureChoice {
            exposure_ms: t,
            iso,
        },
        (Some(t), None) => ExposureChoice {
            exposure_ms: t,
            iso: (base * x / t).clamp(base, cam.max_iso),
        },
        (None, Some(iso)) => ExposureChoice {
            exposure_ms: (x * base / iso).clamp(cam.min_exposure_ms, cam.max_exposure_ms),
            iso,
        },
        (None, None) => {
            let t = x.clamp(cam.min_exposure_ms, cam.max_exposure_ms);
            ExposureChoice {
                exposure_ms: t,
                iso: (base * x / t).clamp(base, cam.max_iso),
            }
        }
    }
}
