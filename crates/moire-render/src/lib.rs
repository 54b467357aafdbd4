//! # moire-render
//!
//! A physically based renderer of phone photos of screens, one module per stage in the order
//! light travels: [`screen`] (subpixel raster, content, brightness) → [`geometry`] (pose,
//! focused pinhole, distortion) → [`optics`] (PSF, relative illumination) → [`aperture`] (exact
//! pixel-aperture integral, with the camera [`motion`] over the exposure) → [`sensor`] (CFA, [`exposure`]) → [`light`] (PWM × rolling-shutter temporal gain,
//! ambient reflection, veiling glare) → [`sensor::Adc`] (PRNU, dark current, shot noise, DSNU,
//! full well, read noise, ISO gain, ADC) → [`isp`] (black level, WB, demosaic, CCM, tone,
//! sharpening) → [`jpeg`] → [`output`] (PNG or JPEG, raw PNG, [`dng`], truth JSON, BOP JSON).
//!
//! The aperture integral has three backends ([`Backend`]): the f64 CPU reference
//! ([`Setup::expected_electrons_cpu`]), the f32 tile kernel on the CPU cores ([`spectral`]: the
//! same Gauss–Legendre rule as per-tile sums of 2-D screen harmonics, within 1 DN of the
//! reference) and the wgpu twin ([`gpu`]). [`render_timed`] records every stage's wall time
//! ([`Timings`]). Library use needs no files:
//!
//! # Example
//! ```
//! use moire_model::Scene;
//! let text = r#"
//! [screen]
//! id = "S1"
//! [camera]
//! id = "C1"
//! [pose]
//! distance_mm = 400.0
//! [render]
//! window_px = [2000, 1500, 32, 32]
//! "#;
//! let scene = Scene::from_toml(text, "inline.toml", std::path::Path::new("."), &[]).unwrap();
//! let photo = moire_render::render(&scene, moire_render::Backend::Cpu).unwrap();
//! assert_eq!(photo.truth.image_size, [32, 32]);
//! ```
#![deny(missing_docs)]

pub mod aperture;
pub mod dng;
pub mod errors;
pub mod exposure;
pub mod geometry;
pub mod gpu;
pub mod isp;
pub mod jpeg;
pub mod light;
pub mod motion;
pub mod optics;
pub mod output;
pub mod screen;
pub mod sensor;
pub mod spectral;
pub mod timings;

/// The CPU probe behind every AVX2 copy of a kernel (the SIMD integral's lanes, the border
/// pixels' erf lanes, the ISP's finishing pass, the noise draws), each of which gives the
/// baseline build's bits.
pub(crate) use moire_model::math::has_avx2;

/// Test helpers shared by the modules' unit tests.
#[cfg(test)]
pub(crate) mod testutil {
    use crate::Setup;

    /// `scenes/default.toml` with `extra` key overrides.
    pub fn default_scene(extra: &[&str]) -> moire_model::Scene {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scenes/default.toml"
        ))
        .expect("default scene");
        let ov: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        moire_model::Scene::from_toml(&text, "default.toml", std::path::Path::new("."), &ov)
            .expect("scene")
    }

    /// The integral's set-up of `scenes/default.toml` with `extra` key overrides.
    pub fn default_setup(extra: &[&str]) -> Setup {
        Setup::new(&default_scene(extra)).expect("setup")
    }
}

pub use errors::RenderError;
pub use gpu::GpuContext;
pub use output::{Written, write_photo};
pub use sensor::Setup;
pub use timings::Timings;

use moire_model::{Scene, Truth};
use std::sync::OnceLock;

/// Which implementation integrates the per-pixel irradiance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// The f64 CPU reference (rayon): exact, slow.
    Cpu,
    /// The f32 tile kernel on the CPU cores ([`spectral`]): the reference's aperture rule as a
    /// per-tile sum of 2-D harmonics, within 1 DN of [`Backend::Cpu`].
    Simd,
    /// The wgpu compute twin (any Vulkan adapter, e.g. Mesa lavapipe); see [`gpu`].
    Gpu,
    /// [`Backend::Gpu`] on a hardware Vulkan adapter (discrete, integrated or virtual GPU),
    /// else [`Backend::Simd`] (on a CPU-only machine lavapipe runs the same cores slower).
    Auto,
}

impl Backend {
    /// The backend [`Backend::Auto`] stands for on this machine (others are returned as they
    /// are). Looks for a hardware Vulkan adapter without opening a device.
    pub fn resolve(self) -> Backend {
        match self {
            Backend::Auto if gpu::hardware_adapter_present() => Backend::Gpu,
            Backend::Auto => Backend::Simd,
            b => b,
        }
    }
}

/// A rendered photo with its ground truth, in memory.
#[derive(Debug, Clone)]
pub struct Photo {
    /// The 8-bit sRGB pixels ([`Photo::rgb`]); for a JPEG photo decoded from `jpeg` on first
    /// use, so a caller that only writes the file (a dataset) never pays for the decode.
    rgb: OnceLock<Vec<u8>>,
    /// The JPEG file's bytes when `isp.jpeg` is on.
    pub jpeg: Option<Vec<u8>>,
    /// CFA mosaic in DN, row-major.
    pub raw_dn: Vec<u16>,
    /// Expected photo-electrons per pixel from the screen's time-averaged emission (the
    /// backend's output), before the temporal gain, ambient light, noise and quantisation.
    pub electrons: Vec<f32>,
    /// Expected signal electrons per pixel entering the noise chain: `electrons` × the row's
    /// PWM/shutter gain + ambient reflection + veiling glare.
    pub signal_e: Vec<f32>,
    /// Ground truth.
    pub truth: Truth,
}

impl Photo {
    /// A photo from its parts. `rgb` is the 8-bit sRGB photo, row-major RGB,
    /// `truth.image_size`; with `jpeg` it may be `None`, and [`Photo::rgb`] then decodes the
    /// JPEG bytes.
    pub fn new(
        rgb: Option<Vec<u8>>,
        jpeg: Option<Vec<u8>>,
        raw_dn: Vec<u16>,
        electrons: Vec<f32>,
        signal_e: Vec<f32>,
        truth: Truth,
    ) -> Photo {
        Photo {
            rgb: rgb.map(OnceLock::from).unwrap_or_default(),
            jpeg,
            raw_dn,
            electrons,
            signal_e,
            truth,
        }
    }

    /// The 8-bit sRGB photo, row-major RGB, `truth.image_size`: what a reader of the photo
    /// file sees (with `isp.jpeg`, the decoded JPEG, decoded on the first call).
    ///
    /// # Errors
    /// [`RenderError::Decode`] when the JPEG bytes cannot be decoded (or the photo was built
    /// with neither pixels nor JPEG bytes).
    pub fn rgb(&self) -> Result<&[u8], RenderError> {
        if let Some(rgb) = self.rgb.get() {
            return Ok(rgb);
        }
        let rgb = self.decode()?;
        Ok(self.rgb.get_or_init(|| rgb))
    }

    /// [`Photo::rgb`], moved out of the photo (its other buffers stay; a later
    /// [`Photo::rgb`] decodes the JPEG bytes again, or fails without them).
    ///
    /// # Errors
    /// As [`Photo::rgb`].
    pub fn take_rgb(&mut self) -> Result<Vec<u8>, RenderError> {
        match self.rgb.take() {
            Some(rgb) => Ok(rgb),
            None => self.decode(),
        }
    }

    fn decode(&self) -> Result<Vec<u8>, RenderError> {
        let bytes = self.jpeg.as_deref().ok_or_else(|| RenderError::Decode {
            path: "photo".into(),
            reason: "the photo has neither pixels nor JPEG bytes".into(),
        })?;
        jpeg::decode_rgb8(bytes).map_err(|reason| RenderError::Decode {
            path: "photo.jpg".into(),
            reason,
        })
    }
}

/// Renders a scene.
///
/// # Errors
/// [`RenderError`] when the content cannot be read or a pixel misses the screen plane.
pub fn render(scene: &Scene, backend: Backend) -> Result<Photo, RenderError> {
    render_timed(scene, backend, &mut Timings::default())
}

/// [`render`], recording the wall time of every stage in `tm`.
///
/// # Errors
/// As [`render`].
pub fn render_timed(
    scene: &Scene,
    backend: Backend,
    tm: &mut Timings,
) -> Result<Photo, RenderError> {
    let backend = tm.time("backend choice (adapter scan)", || backend.resolve());
    let setup = tm.time("setup (screen drive, projection, exposure)", || {
        Setup::new(scene)
    })?;
    let electrons = match backend {
        Backend::Cpu => tm.time("integral: f64 reference", || setup.expected_electrons_cpu())?,
        Backend::Gpu => {
            let ctx = tm.time(
                "gpu: instance, adapter, device, shader module",
                GpuContext::new,
            )?;
            integrate_gpu(&ctx, &setup, tm)?
        }
        _ => {
            let (e, st) = spectral::expected_electrons_timed(&setup)?;
            tm.add(
                "integral: tiles, harmonics, border pixels (simd)",
                st.total_s,
            );
            e
        }
    };
    finish_timed(scene, &setup, electrons, tm)
}

/// Renders a scene on an existing [`GpuContext`] (create it once for many renders).
///
/// # Errors
/// As [`render`].
pub fn render_with(scene: &Scene, ctx: &GpuContext) -> Result<Photo, RenderError> {
    render_with_timed(scene, ctx, &mut Timings::default())
}

/// [`render_with`], recording the wall time of every stage in `tm` (the GPU stages as
/// [`render_timed`]'s, without the device set-up that `ctx` already paid).
///
/// # Errors
/// As [`render`].
pub fn render_with_timed(
    scene: &Scene,
    ctx: &GpuContext,
    tm: &mut Timings,
) -> Result<Photo, RenderError> {
    let setup = tm.time("setup (screen drive, projection, exposure)", || {
        Setup::new(scene)
    })?;
    let electrons = integrate_gpu(ctx, &setup, tm)?;
    finish_timed(scene, &setup, electrons, tm)
}

fn integrate_gpu(
    ctx: &GpuContext,
    setup: &Setup,
    tm: &mut Timings,
) -> Result<Vec<f32>, RenderError> {
    let (e, g) = ctx.expected_electrons_timed(setup)?;
    tm.add("gpu: pipeline builds", g.compile_s);
    tm.add("gpu: tile records and classification (CPU)", g.tiles_s);
    tm.add("gpu: uploads", g.upload_s);
    tm.add("gpu: kernel", g.kernel_s);
    tm.add("gpu: readback", g.readback_s);
    Ok(e)
}

/// The stages after the irradiance integral, shared by every backend, in data-path order:
/// display/shutter temporal gain and ambient light ([`light::apply`]) → noise and ADC
/// ([`sensor::Adc`]) → ISP ([`isp::Isp`]) → JPEG ([`jpeg`]) → truth.
///
/// # Errors
/// [`RenderError::Encode`] when the JPEG cannot be encoded or decoded.
pub fn finish(scene: &Scene, setup: &Setup, electrons: Vec<f32>) -> Result<Photo, RenderError> {
    finish_timed(scene, setup, electrons, &mut Timings::default())
}

/// [`finish`], recording the wall time of every stage in `tm`.
///
/// # Errors
/// As [`finish`].
pub fn finish_timed(
    scene: &Scene,
    setup: &Setup,
    electrons: Vec<f32>,
    tm: &mut Timings,
) -> Result<Photo, RenderError> {
    let [x0, y0, w, h] = setup.window_px;
    let signal_e = tm.time("light: temporal gain, ambient, glare", || {
        light::apply(scene, setup, &electrons)
    });
    let adc = sensor::Adc::new(scene, setup);
    let full_w = scene.camera.output_size_px()[0];
    let raw_dn = tm.time("sensor: noise and ADC", || {
        adc.convert(&signal_e, setup.window_px, full_w)
    });
    let isp = isp::Isp::new(
        scene,
        setup.electrons_per_unit,
        adc.gain_dn_per_e,
        setup.iso,
    );
    let color = |x: usize, y: usize| setup.color_at(x0 + x as u32, y0 + y as u32);
    let rgb = isp.process_timed(
        &raw_dn,
        w as usize,
        h as usize,
        &color,
        setup.cfa_cell as usize,
        tm,
    );
    // A JPEG photo keeps its bytes only: the pixels a reader sees are decoded when asked for
    // (`Photo::rgb`).
    let (rgb, jpeg) = if scene.isp.jpeg {
        let bytes = tm
            .time("jpeg: encode", || {
                jpeg::encode_rgb8(
                    &rgb,
                    w,
                    h,
                    scene.isp.jpeg_quality,
                    scene.isp.chroma_subsampling,
                )
            })
            .map_err(|reason| RenderError::Encode {
                path: "photo.jpg".into(),
                reason,
            })?;
        (None, Some(bytes))
    } else {
        (Some(rgb), None)
    };
    let mut truth = tm.time("truth", || truth(scene, setup));
    truth.conversion_gain_dn_per_e = adc.gain_dn_per_e;
    Ok(Photo::new(rgb, jpeg, raw_dn, electrons, signal_e, truth))
}

/// Ground truth of a scene as rendered by `setup`.
pub fn truth(scene: &Scene, setup: &Setup) -> Truth {
    let [x0, y0, w, h] = setup.window_px;
    let p = &setup.proj;
    let mut k = p.k_matrix();
    k[(0, 2)] -= x0 as f64;
    k[(1, 2)] -= y0 as f64;
    let m3 = |m: nalgebra::Matrix3<f64>| [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]));
    let pose = &scene.pose;
    let cam = &scene.camera;
    let period = cam.cfa_period_px() as f64;
    let ts_mm = scene.screen.pitch_um * 1e-3;
    // For this photo's focus setting (the truth's K).
    let critical =
        moire_model::critical_distance_mm(&scene.screen, cam, Some(scene.focus_distance_mm()));
    let v3 = |v: nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    let cfa_at_origin = {
        let cell = setup.cfa_cell;
        let names = ['R', 'G', 'B'];
        let c = |dx: u32, dy: u32| names[setup.color_at(x0 + dx * cell, y0 + dy * cell)];
        format!("{}{}{}{}", c(0, 0), c(1, 0), c(0, 1), c(1, 1))
    };
    Truth {
        program: "moire".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        screen_id: scene.screen.id.clone(),
        camera_id: cam.id.clone(),
        image_size: [w, h],
        window_px: setup.window_px,
        K: m3(k),
        distortion: cam.distortion,
        R_w2c: m3(pose.r_w2c()),
        t_w2c_mm: v3(pose.t_w2c_mm()),
        virtual_origin_mm: v3(pose.virtual_origin_mm()),
        camera_position_mm: v3(pose.camera_position_rel_mm()),
        axes: pose.axes(),
        distance_mm: pose.distance_mm,
        roll_deg: pose.roll_deg,
        focal_length_nominal_mm: cam.focal_length_mm,
        image_distance_mm: setup.optics.sensor_distance_mm,
        focus_distance_mm: scene.focus_distance_mm(),
        pixel_pitch_um: cam.output_pitch_um(),
        cfa_pattern: cfa_at_origin,
        cfa_period_px: cam.cfa_period_px(),
        screen_pitch_um: scene.screen.pitch_um,
        critical_distance_mm: critical,
        moire_frequency_cpp: centre_moire_frequency(
            &scene.screen,
            pose.distance_mm,
            p.f_px[0],
            period,
        ),
        moire_vectors_cpp: centre_moire_vectors(p, &scene.screen, period),
        exposure_ms: setup.exposure_ms,
        iso: setup.iso,
        conversion_gain_dn_per_e: sensor::Adc::new(scene, setup).gain_dn_per_e,
        black_level_dn: cam.black_level_dn,
        white_level_dn: ((1u64 << cam.adc_bits) - 1) as u32,
        aruco: match scene.content {
            moire_model::Content::Pattern(moire_model::Pattern::Aruco { id, module_px }) => {
                Some(moire_model::targets::ArucoTruth::new(
                    id,
                    module_px,
                    ts_mm,
                    scene.screen.resolution_px,
                ))
            }
            _ => None,
        },
        checkerboard: match scene.content {
            moire_model::Content::Pattern(moire_model::Pattern::Checkerboard(n)) => Some(
                moire_model::targets::CheckerboardTruth::new(n, ts_mm, scene.screen.resolution_px),
            ),
            _ => None,
        },
        motion: setup.motion.as_ref().map(|m| m.truth(y0)),
        scene: scene.to_json(),
    }
}

/// The larger centre moiré frequency of `scene`'s photo, cycles/px
/// ([`moire_model::Truth::centre_moire_cpp`] of the photo it renders), computed from the
/// geometry alone: what a plan needs to keep a drawn pose inside a pair's band without
/// rendering it.
pub fn centre_moire_cpp(scene: &Scene) -> f64 {
    let p = geometry::Projection::new(scene);
    let period = scene.camera.cfa_period_px() as f64;
    moire_model::truth::max_norm_cpp(&centre_moire_vectors(&p, &scene.screen, period))
}

/// Fronto-parallel moiré frequency at the image centre, cycles/px: the chroma lattice's
/// fundamental `|(n, m)|·s_z/(T·f_x)` ([`moire_model::Screen::lattice_pitch_um`] `T`, and
/// `|(n, m)| = √2` for PenTile's diagonal fundamentals) against the colour lattice point of the
/// same direction, `|(n, m)|/P`.
fn centre_moire_frequency(
    screen: &moire_model::Screen,
    distance_mm: f64,
    f_px: f64,
    period: f64,
) -> f64 {
    let lattice_mm = screen.lattice_pitch_um() * 1e-3;
    screen.lattice_fundamental_norm() * (distance_mm / (lattice_mm * f_px) - 1.0 / period).abs()
}

/// The chroma lattice's two fundamentals' moiré vectors at the image centre, cycles/px (the X
/// and Y rasters' on stripes, the two diagonals' on PenTile: [`moire_model::Screen::lattice_fundamentals`]):
/// the projected fundamental `Jᵀ·(n, m)/T` (J = d(X, Y)/d(col, row) of the centre pixel's
/// footprint, T the lattice cell; image rows run down, screen Y up) reduced by its nearest
/// colour-lattice point `(1/P)·ℤ²`. Zero vectors when the centre does not see the screen plane.
fn centre_moire_vectors(
    p: &geometry::Projection,
    screen: &moire_model::Screen,
    period: f64,
) -> [[f64; 2]; 2] {
    let Some(fp) = p.footprint(p.c_px[0], p.c_px[1]) else {
        return [[0.0; 2]; 2];
    };
    let j = fp.jacobian_mm_per_px;
    let cell_mm = screen.lattice_pitch_um() * 1e-3;
    let alias = |f: [f64; 2]| f.map(|v| v - (v * period).round() / period);
    screen.lattice_fundamentals().map(|[n, m]| {
        let (n, m) = (f64::from(n), f64::from(m));
        alias([
            (n * j[(0, 0)] + m * j[(1, 0)]) / cell_mm,
            (n * j[(0, 1)] + m * j[(1, 1)]) / cell_mm,
        ])
    })
}
