//! # moire-model
//!
//! Devices (screens, cameras), scenes, poses, frames and units, and ground-truth types shared by
//! the moiré simulator (`moire-render`), the estimator (`moire-pose`) and the bench, with the
//! counter-based random numbers ([`rng`]) and the CPU-independent elementary functions
//! ([`math`]) both use. No rendering and no estimation happen here.
//!
//! Frames and units are documented in `docs/conventions.md`; every length carries its unit in
//! its name.
//!
//! # Example
//! ```
//! use moire_model::Catalog;
//! let c1 = Catalog::builtin().camera("C1").unwrap();
//! assert_eq!(c1.cfa_period_px(), 2);
//! ```
#![deny(missing_docs)]

pub mod catalog;
pub mod device;
pub mod errors;
pub mod files;
pub mod math;
pub mod motion;
pub mod pose;
pub mod rng;
pub mod scene;
pub mod span;
pub mod targets;
pub mod truth;

pub use catalog::{Catalog, DeviceKind, device_from_spec, device_from_table, load_device_file};
pub use device::{
    Camera, CfaPattern, Dimming, MTF_REFERENCE_NM, Screen, Shutter, SubpixelLayout, SubpixelRect,
    Transfer, critical_distance_mm, gaussian_var_for_mtf50, system_mtf,
};
pub use errors::{ModelError, Origin};
pub use motion::{Motion, MotionTruth};
pub use pose::{Axes, Pose};
pub use scene::{
    Autofocus, ChromaSubsampling, Content, Demosaic, Isp, IspPreset, LensModel, Light, Optics,
    PHONE_ISP, Pattern, PhoneIsp, PsfModel, Realism, RelativeIllumination, Render, Scene, Sensor,
    Tone, WhiteBalance, isp_phone_keys, realism_phone_keys,
};
pub use truth::Truth;
