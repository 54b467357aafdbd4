//! Scene files: which screen shows what, which camera sees it from where, and how the photo is
//! made. See `docs/scene-format.md` for every key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::catalog::{
    Catalog, DeviceKind, DeviceSource, clean_serde_message, file_origin, path_segments,
    resolve_device, syntax,
};
use crate::device::{Camera, Screen};
use crate::errors::{ModelError, Origin};
use crate::pose::Pose;

/// What the screen displays.
#[derive(Debug, Clone, PartialEq)]
pub enum Content {
    /// Every pixel shows this colour (sRGB code values in [0, 1]).
    Solid([f64; 3]),
    /// A built-in pattern.
    Pattern(Pattern),
    /// An image file mapped 1:1 onto screen pixels, centred; screen pixels it does not cover are
    /// black.
    Image(PathBuf),
}

/// Built-in screen patterns. Sizes are in screen pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// Black and white squares of the given side; the top-left square is white.
    Checkerboard(u32),
    /// Horizontal black and white bands of the given height.
    StripesH(u32),
    /// Vertical black and white bands of the given width.
    StripesV(u32),
    /// A horizontal grey ramp from black (left) to white (right).
    Gradient,
    /// A procedurally generated game-like picture (sky, sun, hills, platforms, coins, a
    /// character): the paper's "GM" content of Fig. 10(d). Deterministic; no files.
    Game,
    /// Procedural picture number `n` with a photograph's statistics: a 1/f amplitude spectrum
    /// from a quarter of the screen down to 2 pixels, in correlated colour (a luminance
    /// field and two weaker chroma fields). The stand-in for an image on the screen that
    /// needs no file; deterministic.
    Natural(u32),
    /// A 4×4 ArUco marker (`DICT_4X4_50`, see [`crate::targets`]) of `module_px` screen pixels
    /// per module, centred on a white screen.
    Aruco {
        /// Marker id, 0–7.
        id: u32,
        /// Screen pixels per module (the marker is 6 modules wide, border included).
        module_px: u32,
    },
}

const COLOURS: &[(&str, [f64; 3])] = &[
    ("white", [1.0, 1.0, 1.0]),
    ("black", [0.0, 0.0, 0.0]),
    ("gray", [0.5, 0.5, 0.5]),
    ("grey", [0.5, 0.5, 0.5]),
    ("red", [1.0, 0.0, 0.0]),
    ("green", [0.0, 1.0, 0.0]),
    ("blue", [0.0, 0.0, 1.0]),
    ("cyan", [0.0, 1.0, 1.0]),
    ("magenta", [1.0, 0.0, 1.0]),
    ("yellow", [1.0, 1.0, 0.0]),
];

impl Content {
    /// Parses a content string: a colour name, `#rrggbb`, a pattern (`checkerboard[:N]`,
    /// `stripes_h[:N]`, `stripes_v[:N]`, `gradient`), or an image path (relative paths are taken
    /// from `base_dir`, the scene file's folder).
    ///
    /// # Errors
    /// A message naming what is wrong.
    pub fn parse(s: &str, base_dir: &Path) -> Result<Content, String> {
        let t = s.trim();
        if let Some((_, c)) = COLOURS.iter().find(|(n, _)| n.eq_ignore_ascii_case(t)) {
            return Ok(Content::Solid(*c));
        }
        if let Some(hex) = t.strip_prefix('#') {
            if hex.len() != 6 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
                return Err(format!("`{t}` is not a #rrggbb colour"));
            }
            let ch = |i: usize| {
                u8::from_str_radix(&hex[i..i + 2], 16)
                    .map(|v| v as f64 / 255.0)
                    .unwrap_or(0.0)
            };
            return Ok(Content::Solid([ch(0), ch(2), ch(4)]));
        }
        let (name, arg) = match t.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (t, None),
        };
        let size = |default: u32| -> Result<u32, String> {
            match arg {
                None => Ok(default),
                Some(a) => match a.parse::<u32>() {
                    Ok(v) if v > 0 => Ok(v),
                    _ => Err(format!(
                        "`{a}` in `{t}` is not a positive whole number of screen pixels"
                    )),
                },
            }
        };
        if name == "aruco" {
            let mut it = arg.map(|a| a.split(':')).into_iter().flatten();
            let num =
                |v: Option<&str>, default: u32, what: &str, max: u32| -> Result<u32, String> {
                    match v {
                        None => Ok(default),
                        Some(a) => match a.parse::<u32>() {
                            Ok(v) if v <= max => Ok(v),
                            _ => Err(format!("`{a}` in `{t}` is not a valid {what}")),
                        },
                    }
                };
            let id = num(it.next(), 0, "marker id (0–7 of DICT_4X4_50)", 7)?;
            let module_px = num(it.next(), 48, "module size (screen pixels, ≥ 1)", u32::MAX)?;
            if module_px == 0 || it.next().is_some() {
                return Err(format!("`{t}` is not aruco[:ID[:MODULE_PX]]"));
            }
            return Ok(Content::Pattern(Pattern::Aruco { id, module_px }));
        }
        match name {
            "game" if arg.is_none() => return Ok(Content::Pattern(Pattern::Game)),
            "natural" => {
                let n = match arg {
                    None => 0,
                    Some(a) => a.parse::<u32>().map_err(|_| {
                        format!("`{a}` in `{t}` is not a picture number (a whole number ≥ 0)")
                    })?,
                };
                return Ok(Content::Pattern(Pattern::Natural(n)));
            }
            "checkerboard" => return Ok(Content::Pattern(Pattern::Checkerboard(size(64)?))),
            "stripes_h" => return Ok(Content::Pattern(Pattern::StripesH(size(8)?))),
            "stripes_v" => return Ok(Content::Pattern(Pattern::StripesV(size(8)?))),
            "gradient" if arg.is_none() => return Ok(Content::Pattern(Pattern::Gradient)),
            _ => {}
        }
        let lower = t.to_ascii_lowercase();
        if [".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"]
            .iter()
            .any(|e| lower.ends_with(e))
        {
            let p = Path::new(t);
            return Ok(Content::Image(if p.is_absolute() {
                p.to_path_buf()
            } else {
                base_dir.join(p)
            }));
        }
        let names: Vec<&str> = COLOURS.iter().map(|(n, _)| *n).collect();
        Err(format!(
            "`{t}` is not a colour ({}, #rrggbb), a pattern (checkerboard[:N], stripes_h[:N], stripes_v[:N], gradient, game, natural[:N], aruco[:ID[:M]]) or an image file (.png, .jpg, .bmp, .tif)",
            names.join(", ")
        ))
    }
}

/// Point-spread-function model of the lens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PsfModel {
    /// Diffraction-limited for the f-number and each primary's wavelength (Gaussian fit to the
    /// Airy core), plus defocus where the screen is not at the focus distance.
    #[default]
    Diffraction,
    /// No blur: an ideal pinhole image (for tests and comparisons).
    None,
}

/// Lens model beyond diffraction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LensModel {
    /// A perfect lens: diffraction only (the `lab` photo).
    #[default]
    Diffraction,
    /// A phone main camera's lens: diffraction plus a Gaussian aberration term whose variance
    /// grows from the centre to the corner, solved from the camera's measured system MTF50s
    /// (`mtf50_center_cy_per_px`, `mtf50_corner_cy_per_px`).
    Phone,
}

/// Focusing model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Autofocus {
    /// The lens sits exactly at the image distance of the focus distance.
    #[default]
    Exact,
    /// A phone's autofocus: the lens lands off the ideal position by an image-side error drawn
    /// per photo from the scene seed, normal with the camera's `af_error_sigma_um`.
    Phone,
}

/// Relative illumination (vignetting) model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RelativeIllumination {
    /// The natural cos⁴ law of the field angle.
    #[default]
    Cos4,
    /// Uniform.
    None,
}

/// Lens settings of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Optics {
    /// Distance the lens is focused at, mm along the optical axis; default: `pose.distance_mm`
    /// (the phone focused on the screen). With `autofocus = "phone"` this is where the AF
    /// aims; [`Scene::focus_distance_mm`] is where it lands.
    #[serde(default)]
    pub focus_distance_mm: Option<f64>,
    /// Point-spread function.
    #[serde(default)]
    pub psf: PsfModel,
    /// Lens aberrations (needs `psf = "diffraction"`).
    #[serde(default)]
    pub lens: LensModel,
    /// Focus error of the autofocus.
    #[serde(default)]
    pub autofocus: Autofocus,
    /// Extra Gaussian blur of an optical low-pass filter, σ in output pixels (phones have none).
    #[serde(default)]
    pub olpf_sigma_px: f64,
    /// Vignetting model.
    #[serde(default)]
    pub relative_illumination: RelativeIllumination,
}

/// Sensor settings of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Whether photon shot noise and read noise are drawn (off: the expected signal).
    #[serde(default)]
    pub noise: bool,
    /// Exposure time in milliseconds; absent = auto exposure: the mean of the content, seen
    /// through the brightest filter, lands at `auto_exposure_target` of full well (headroom for
    /// the moiré, whose peaks reach several times the mean).
    #[serde(default)]
    pub exposure_ms: Option<f64>,
    /// Fraction of full well that auto exposure aims the brightest channel of full white at.
    #[serde(default = "default_ae_target")]
    pub auto_exposure_target: f64,
    /// Read noise in electrons RMS (used when `noise = true`).
    #[serde(default = "default_read_noise")]
    pub read_noise_e: f64,
    /// ISO (analog gain × the camera's `base_iso`); absent = chosen by auto exposure.
    #[serde(default)]
    pub iso: Option<f64>,
    /// Seed of the fixed-pattern noise (PRNU, DSNU): a property of the camera, not of the shot.
    /// Absent: derived from the camera id, so every scene with one camera shares its pattern.
    #[serde(default)]
    pub fpn_seed: Option<u64>,
}

fn default_ae_target() -> f64 {
    0.3
}

fn default_read_noise() -> f64 {
    2.0
}

impl Default for Sensor {
    fn default() -> Self {
        Sensor {
            noise: false,
            exposure_ms: None,
            auto_exposure_target: default_ae_target(),
            read_noise_e: default_read_noise(),
            iso: None,
            fpn_seed: None,
        }
    }
}

/// Demosaicing algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Demosaic {
    /// Malvar–He–Cutler gradient-corrected bilinear (2004).
    #[default]
    Malvar,
    /// Plain bilinear interpolation of each colour plane.
    Bilinear,
    /// Hamilton–Adams (1997) edge-directed: green interpolated along the direction of the
    /// smaller gradient (with a second-order colour correction), then R and B as colour
    /// differences. Quad Bayer falls back to bilinear.
    HamiltonAdams,
}

/// White balance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WhiteBalance {
    /// Gains that map the screen's white to neutral through the camera's crosstalk matrix.
    #[default]
    Screen,
    /// Unit gains.
    None,
    /// Grey world: gains that make the mean of each colour of the rendered mosaic equal.
    GreyWorld,
}

/// Chroma subsampling of the JPEG photo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum ChromaSubsampling {
    /// 4:2:0 (chroma at half resolution in x and y): what phones save.
    #[default]
    #[serde(rename = "420")]
    S420,
    /// 4:2:2 (half resolution in x).
    #[serde(rename = "422")]
    S422,
    /// 4:4:4 (no subsampling).
    #[serde(rename = "444")]
    S444,
}

/// Output tone curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Tone {
    /// sRGB encoding.
    #[default]
    Srgb,
    /// Linear values scaled to 8 bits.
    Linear,
}

/// ISP preset (`isp.preset`): the defaults of the denoise and sharpening keys. Explicit `[isp]`
/// keys override it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum IspPreset {
    /// No denoise, no sharpening: the mosaic's information as a raw converter keeps it.
    #[default]
    #[serde(rename = "raw-like")]
    RawLike,
    /// A phone ISP's tuning: edge-preserving luma denoise, stronger chroma denoise, an unsharp
    /// mask that weakens at high ISO ([`PHONE_ISP`]).
    #[serde(rename = "phone")]
    Phone,
}

/// Photo realism preset of a scene (top-level `realism`): the defaults of every realism
/// effect's keys. Explicit keys override it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Realism {
    /// The clean photo: every realism effect at its own default (off).
    #[default]
    Lab,
    /// Every realism effect on with its catalog or documented default ([`realism_phone_keys`]).
    Phone,
}

/// The `phone` ISP tuning ([`IspPreset::Phone`]). Sources and assumptions: docs/physics.md, "isp —
/// denoise and sharpening".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhoneIsp {
    /// `isp.denoise`: luma bilateral range σ in units of the luma noise σ.
    pub denoise: f64,
    /// `isp.chroma_denoise`: chroma bilateral range σ in units of the chroma noise σ.
    pub chroma_denoise: f64,
    /// `isp.sharpen`: unsharp-mask amount at base ISO.
    pub sharpen: f64,
    /// `isp.sharpen_radius_px`: unsharp-mask blur radius, px.
    pub sharpen_radius_px: u32,
    /// `isp.sharpen_iso_falloff`: amount × (base ISO / ISO)^falloff.
    pub sharpen_iso_falloff: f64,
}

/// The `phone` ISP tuning, the same for every camera (sources and assumptions in
/// docs/physics.md): bilateral range 2 σ (Zhang & Gunturk 2008: most noise removed from
/// σ_r ≈ 2 σ_n), chroma twice as strong (assumed; cameras denoise chroma far more than luma), an
/// unsharp mask of radius 2 px (Imatest: ±2 px typical of compact cameras) whose amount 0.8 gives
/// a 25 % overshoot on an ideal step at base ISO (Imatest's moderate overshoot), halved every two
/// stops of ISO (assumed).
pub const PHONE_ISP: PhoneIsp = PhoneIsp {
    denoise: 2.0,
    chroma_denoise: 4.0,
    sharpen: 0.8,
    sharpen_radius_px: 2,
    sharpen_iso_falloff: 0.5,
};

/// Keys the `phone` ISP preset sets where `[isp]` leaves them out (relative to `[isp]`).
pub fn isp_phone_keys() -> Vec<(&'static str, toml::Value)> {
    let p = PHONE_ISP;
    vec![
        ("denoise", toml::Value::Float(p.denoise)),
        ("chroma_denoise", toml::Value::Float(p.chroma_denoise)),
        ("sharpen", toml::Value::Float(p.sharpen)),
        (
            "sharpen_radius_px",
            toml::Value::Integer(p.sharpen_radius_px as i64),
        ),
        (
            "sharpen_iso_falloff",
            toml::Value::Float(p.sharpen_iso_falloff),
        ),
    ]
}

/// The one place where every realism effect gets its `phone` default: keys (section, key) that
/// `realism = "phone"` sets where the scene leaves them out. Per-camera defaults (lens MTF,
/// focus) come from the camera's catalog entry through these keys' own defaults.
pub fn realism_phone_keys() -> Vec<([&'static str; 2], toml::Value)> {
    vec![
        // Photon shot noise, read noise and the fixed pattern: what the denoiser works on.
        (["sensor", "noise"], toml::Value::Boolean(true)),
        // ISP denoise and sharpening.
        (["isp", "preset"], toml::Value::String("phone".into())),
        // Lens aberrations across the field, from the camera's MTF50 at centre and corner.
        (["optics", "lens"], toml::Value::String("phone".into())),
        // The autofocus's landing error, drawn per photo with the camera's spread.
        (["optics", "autofocus"], toml::Value::String("phone".into())),
        // Hand shake during the exposure, drawn per photo (spread: `motion.shake_sigma_deg_per_s`).
        (["motion", "hand_shake"], toml::Value::Boolean(true)),
    ]
}

/// Applies the `realism` and `isp.preset` presets to a raw scene table: each preset's keys are
/// inserted where the table leaves them out, so explicit keys (and `--set`) override them.
/// Values that are not preset names are left for deserialisation to report (with their line
/// and column).
fn apply_presets(root: &mut toml::Table) {
    let insert = |root: &mut toml::Table, section: &str, key: &str, v: toml::Value| {
        let entry = root
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(t) = entry {
            t.entry(key.to_string()).or_insert(v);
        }
    };
    if root.get("realism").and_then(toml::Value::as_str) == Some("phone") {
        for ([section, key], v) in realism_phone_keys() {
            insert(root, section, key, v);
        }
    }
    let isp_preset = root
        .get("isp")
        .and_then(|t| t.get("preset"))
        .and_then(toml::Value::as_str);
    if isp_preset == Some("phone") {
        for (key, v) in isp_phone_keys() {
            insert(root, "isp", key, v);
        }
    }
}

/// Image-signal-processor settings of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Isp {
    /// Preset the denoise and sharpening keys default to (`"raw-like"` or `"phone"`).
    #[serde(default)]
    pub preset: IspPreset,
    /// Demosaicing algorithm.
    #[serde(default)]
    pub demosaic: Demosaic,
    /// White balance.
    #[serde(default)]
    pub white_balance: WhiteBalance,
    /// Apply the colour-correction matrix (inverse crosstalk).
    #[serde(default = "yes")]
    pub ccm: bool,
    /// Tone curve.
    #[serde(default)]
    pub tone: Tone,
    /// Subtract the black level before everything else (off: the pedestal stays in the photo).
    #[serde(default = "yes")]
    pub black_level: bool,
    /// Luma denoise: range σ of an edge-preserving 3 × 3 bilateral filter in units of the luma
    /// noise σ that the camera's noise model predicts at the pixel's level and the photo's ISO
    /// (0 = off).
    #[serde(default)]
    pub denoise: f64,
    /// Chroma denoise: range σ of a separable 5-tap bilateral filter of the colour differences
    /// in units of their noise σ (0 = off).
    #[serde(default)]
    pub chroma_denoise: f64,
    /// Unsharp-mask amount on luma after the tone curve at base ISO (0 = off; phones use
    /// ~0.5–1).
    #[serde(default)]
    pub sharpen: f64,
    /// Unsharp-mask blur radius in pixels: 1 (3 × 3 binomial) or 2 (5 × 5 binomial).
    #[serde(default = "one")]
    pub sharpen_radius_px: u32,
    /// ISO dependence of the unsharp mask: amount = `sharpen` × (base ISO / ISO)^falloff
    /// (0 = the same at every ISO).
    #[serde(default)]
    pub sharpen_iso_falloff: f64,
    /// Save the photo as `photo.jpg` (baseline JPEG) instead of `photo.png`; the in-memory photo
    /// is then the decoded JPEG.
    #[serde(default)]
    pub jpeg: bool,
    /// JPEG quality, 1–100 (IJG scaling of the Annex K tables).
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: u32,
    /// JPEG chroma subsampling: `"420"`, `"422"` or `"444"`.
    #[serde(default)]
    pub chroma_subsampling: ChromaSubsampling,
}

fn default_jpeg_quality() -> u32 {
    92
}

fn yes() -> bool {
    true
}

fn one() -> u32 {
    1
}

impl Default for Isp {
    fn default() -> Self {
        Isp {
            demosaic: Demosaic::default(),
            white_balance: WhiteBalance::default(),
            ccm: true,
            tone: Tone::default(),
            black_level: true,
            preset: IspPreset::RawLike,
            denoise: 0.0,
            chroma_denoise: 0.0,
            sharpen: 0.0,
            sharpen_radius_px: 1,
            sharpen_iso_falloff: 0.0,
            jpeg: false,
            jpeg_quality: default_jpeg_quality(),
            chroma_subsampling: ChromaSubsampling::default(),
        }
    }
}

/// Light in the room besides the screen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// Ambient illuminance on the screen surface, lux (0 = dark room; a dim room ≈ 20, a
    /// well-lit office ≈ 500).
    #[serde(default)]
    pub ambient_lux: f64,
    /// Mean diffuse reflectance of the room seen around the screen (sets the stray light that
    /// the surroundings add as veiling glare).
    #[serde(default = "default_room_reflectance")]
    pub room_reflectance: f64,
}

fn default_room_reflectance() -> f64 {
    0.3
}

impl Default for Light {
    fn default() -> Self {
        Light {
            ambient_lux: 0.0,
            room_reflectance: default_room_reflectance(),
        }
    }
}

/// Numerical settings of the renderer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Render {
    /// Gauss–Legendre nodes per axis of the pixel-aperture integral of the PSF-blurred raster
    /// (the convergence knob; without a PSF the integral is exact and this is unused); 1–16.
    #[serde(default = "default_nodes")]
    pub aperture_nodes: u32,
    /// Render only this window of the delivered image, `[x0, y0, width, height]` in delivered
    /// pixels; `x0` and `y0` must be multiples of the CFA period. Absent: the whole image.
    #[serde(default)]
    pub window_px: Option<[u32; 4]>,
}

fn default_nodes() -> u32 {
    4
}

impl Default for Render {
    fn default() -> Self {
        Render {
            aperture_nodes: default_nodes(),
            window_px: None,
        }
    }
}

/// Counter index of the focus-error draw (no pixel or photo has it).
const FOCUS_DRAW_INDEX: u64 = u64::MAX - 0xF0C5;

/// Farthest focus distance a focus error can reach, mm (10 km: the lens's infinity end stop).
pub const FOCUS_INFINITY_MM: f64 = 1e7;

/// The scene file as written: device sections stay raw tables until merged with the catalog.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    realism: Realism,
    screen: toml::Table,
    camera: toml::Table,
    pose: Pose,
    #[serde(default)]
    optics: Optics,
    #[serde(default)]
    sensor: Sensor,
    #[serde(default)]
    isp: Isp,
    #[serde(default)]
    light: Light,
    #[serde(default)]
    render: Render,
    #[serde(default)]
    motion: crate::motion::Motion,
}

/// A fully resolved scene: devices merged with the catalog, defaults filled, values checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Master seed of every random draw.
    pub seed: u64,
    /// The realism preset the scene's defaults came from.
    pub realism: Realism,
    /// The screen.
    pub screen: Screen,
    /// What the screen shows.
    pub content: Content,
    /// The content string as written (for the truth file).
    pub content_spec: String,
    /// Screen brightness as a fraction of its peak luminance, in [0, 1].
    pub brightness: f64,
    /// PWM duty cycle in (0, 1] when the screen dims by PWM; default = `brightness` (pure PWM
    /// dimming: full luminance while on). The time-averaged luminance is always peak × brightness.
    pub pwm_duty: Option<f64>,
    /// PWM phase at the start of row 0's exposure, fraction of a period in [0, 1).
    pub pwm_phase: f64,
    /// The camera.
    pub camera: Camera,
    /// Where the camera is.
    pub pose: Pose,
    /// Lens settings.
    pub optics: Optics,
    /// Sensor settings.
    pub sensor: Sensor,
    /// ISP settings.
    pub isp: Isp,
    /// Ambient light.
    pub light: Light,
    /// Renderer settings.
    pub render: Render,
    /// Camera motion during the exposure (hand shake); default: still.
    pub motion: crate::motion::Motion,
}

/// Keys of `[screen]` that belong to the scene rather than to the screen device.
const SCREEN_SCENE_KEYS: &[&str] = &["content", "brightness", "pwm_duty", "pwm_phase"];

impl Scene {
    /// Loads a scene file and applies `--set key=value` overrides.
    ///
    /// # Errors
    /// [`ModelError`] naming the file (or override), key, line and column.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, ModelError> {
        let text = crate::catalog::read_text(path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Scene::from_toml(&text, &path.display().to_string(), &base, overrides)
    }

    /// Parses scene text. `path` is only used in messages; relative content paths are taken from
    /// `base_dir`.
    ///
    /// # Errors
    /// [`ModelError`] naming the file (or override), key, line and column.
    pub fn from_toml(
        text: &str,
        path: &str,
        base_dir: &Path,
        overrides: &[String],
    ) -> Result<Scene, ModelError> {
        let root: toml::Table = toml::from_str(text).map_err(|e| syntax(path, text, &e))?;
        Scene::from_root(root, path, text, base_dir, overrides)
    }

    /// A scene from an already parsed table (e.g. a Python dict), with the same checks and
    /// messages as [`Scene::from_toml`]; `label` names the table in messages (which then carry
    /// no line and column), relative content paths are taken from `base_dir`.
    ///
    /// # Errors
    /// [`ModelError`] naming `label` (or the override) and the key.
    pub fn from_table(
        table: toml::Table,
        label: &str,
        base_dir: &Path,
        overrides: &[String],
    ) -> Result<Scene, ModelError> {
        Scene::from_root(table, label, "", base_dir, overrides)
    }

    /// [`Scene::from_toml`] after parsing: `text` (empty for a table) locates keys in messages.
    fn from_root(
        mut root: toml::Table,
        path: &str,
        text: &str,
        base_dir: &Path,
        overrides: &[String],
    ) -> Result<Scene, ModelError> {
        let mut set_keys = BTreeMap::new();
        for arg in overrides {
            let key = apply_override(&mut root, arg)?;
            set_keys.insert(key, arg.clone());
        }
        let origin = |rel: &[String]| -> (Origin, String) {
            let key = rel.join(".");
            match set_keys.iter().find(|(k, _)| {
                key == **k || key.starts_with(&format!("{k}.")) || k.starts_with(&format!("{key}."))
            }) {
                Some((_, a)) if !rel.is_empty() => (Origin::Override(a.clone()), key),
                _ => (file_origin(path, text, rel), key),
            }
        };
        let field = |rel: &[&str], message: String| {
            let rel: Vec<String> = rel.iter().map(|s| s.to_string()).collect();
            let (origin, key) = origin(&rel);
            ModelError::Field {
                origin,
                key,
                message,
            }
        };

        apply_presets(&mut root);
        let file: SceneFile =
            serde_path_to_error::deserialize(toml::Value::Table(root)).map_err(|e| {
                let rel = path_segments(e.path());
                let (origin, key) = origin(&rel);
                let key = if key.is_empty() {
                    "(top level)".into()
                } else {
                    key
                };
                ModelError::Field {
                    origin,
                    key,
                    message: clean_serde_message(&e.inner().to_string()),
                }
            })?;

        // Screen: scene keys first, the rest are device overrides.
        let mut screen_table = file.screen.clone();
        let content_spec = match screen_table.remove("content") {
            None => "white".to_string(),
            Some(toml::Value::String(s)) => s,
            Some(_) => return Err(field(&["screen", "content"], "must be a string".into())),
        };
        let content = Content::parse(&content_spec, base_dir)
            .map_err(|m| field(&["screen", "content"], m))?;
        let mut number = |key: &'static str, what: &str| -> Result<Option<f64>, ModelError> {
            match screen_table.remove(key) {
                None => Ok(None),
                Some(toml::Value::Float(v)) => Ok(Some(v)),
                Some(toml::Value::Integer(v)) => Ok(Some(v as f64)),
                Some(_) => Err(field(&["screen", key], format!("must be a number {what}"))),
            }
        };
        let brightness = number("brightness", "in [0, 1]")?.unwrap_or(1.0);
        let pwm_duty = number("pwm_duty", "in (0, 1]")?;
        let pwm_phase = number("pwm_phase", "in [0, 1)")?.unwrap_or(0.0);
        debug_assert!(
            SCREEN_SCENE_KEYS
                .iter()
                .all(|k| !screen_table.contains_key(*k))
        );
        if !(0.0..=1.0).contains(&brightness) {
            return Err(field(
                &["screen", "brightness"],
                format!("{brightness} is outside [0, 1]"),
            ));
        }
        let cat = Catalog::builtin();
        let src = |section: &str| DeviceSource {
            path,
            text,
            prefix: vec![section.to_string()],
            overrides: &set_keys,
            id: None,
        };
        let screen: Screen =
            resolve_device(cat, DeviceKind::Screen, &screen_table, &src("screen"))?;
        let camera: Camera = resolve_device(cat, DeviceKind::Camera, &file.camera, &src("camera"))?;

        let scene = Scene {
            seed: file.seed,
            realism: file.realism,
            screen,
            content,
            content_spec,
            brightness,
            pwm_duty,
            pwm_phase,
            camera,
            pose: file.pose,
            optics: file.optics,
            sensor: file.sensor,
            isp: file.isp,
            light: file.light,
            render: file.render,
            motion: file.motion,
        };
        scene.check().map_err(|(k, m)| field(&k, m))?;
        Ok(scene)
    }

    /// Cross-field checks: the camera in front of the screen, the target on it, settings in range.
    fn check(&self) -> Result<(), (Vec<&'static str>, String)> {
        let p = &self.pose;
        let f = self.camera.focal_length_mm;
        let err = |k: &[&'static str], m: String| Err((k.to_vec(), m));
        for (k, v) in [
            ("target_mm", p.target_mm[0]),
            ("target_mm", p.target_mm[1]),
            ("yaw_deg", p.yaw_deg),
            ("pitch_deg", p.pitch_deg),
            ("roll_deg", p.roll_deg),
            ("distance_mm", p.distance_mm),
        ] {
            if !v.is_finite() {
                return err(&["pose", k], format!("{v} is not a finite number"));
            }
        }
        if p.distance_mm <= 0.0 {
            return err(
                &["pose", "distance_mm"],
                format!("{} mm puts the screen behind the camera", p.distance_mm),
            );
        }
        if p.distance_mm <= 2.0 * f {
            return err(
                &["pose", "distance_mm"],
                format!(
                    "{} mm is closer than twice the focal length ({} mm): the lens cannot image the screen",
                    p.distance_mm, f
                ),
            );
        }
        for (k, v) in [("yaw_deg", p.yaw_deg), ("pitch_deg", p.pitch_deg)] {
            if v.abs() >= 80.0 {
                return err(
                    &["pose", k],
                    format!(
                        "{v}° tilts the optical axis almost into the screen plane (|tilt| must be < 80°)"
                    ),
                );
            }
        }
        let axes = p.axes();
        if axes.w[2] < 0.17 {
            return err(
                &["pose", "yaw_deg"],
                "yaw and pitch together tilt the optical axis more than 80° from the screen normal"
                    .into(),
            );
        }
        let [w, h] = self.screen.size_mm();
        if p.target_mm[0].abs() > w / 2.0 || p.target_mm[1].abs() > h / 2.0 {
            return err(
                &["pose", "target_mm"],
                format!(
                    "[{}, {}] mm is off the screen (active area ±{:.1} × ±{:.1} mm): the screen is not in view at the image centre",
                    p.target_mm[0],
                    p.target_mm[1],
                    w / 2.0,
                    h / 2.0
                ),
            );
        }
        if let Some(s) = self.optics.focus_distance_mm
            && !(s.is_finite() && s > 2.0 * f)
        {
            return err(
                &["optics", "focus_distance_mm"],
                format!("{s} mm must be a finite distance beyond twice the focal length"),
            );
        }
        if self.optics.lens == LensModel::Phone {
            if self.optics.psf != PsfModel::Diffraction {
                return err(
                    &["optics", "lens"],
                    "\"phone\" adds aberrations to the diffraction PSF: it needs psf = \"diffraction\"".into(),
                );
            }
            if self.camera.aberration_var_px2().is_none() {
                return err(
                    &["optics", "lens"],
                    format!(
                        "camera {} has no measured mtf50_center_cy_per_px and mtf50_corner_cy_per_px",
                        self.camera.id
                    ),
                );
            }
        }
        if self.optics.autofocus == Autofocus::Phone && self.camera.af_error_sigma_um.is_none() {
            return err(
                &["optics", "autofocus"],
                format!("camera {} has no af_error_sigma_um", self.camera.id),
            );
        }
        if !(self.optics.olpf_sigma_px.is_finite()
            && (0.0..=5.0).contains(&self.optics.olpf_sigma_px))
        {
            return err(
                &["optics", "olpf_sigma_px"],
                format!("{} is outside [0, 5] px", self.optics.olpf_sigma_px),
            );
        }
        if let Some(t) = self.sensor.exposure_ms
            && !(t.is_finite() && t > 0.0 && t <= 60_000.0)
        {
            return err(
                &["sensor", "exposure_ms"],
                format!(
                    "{t} ms must be in (0, 60000] (a fixed exposure turns auto exposure off; leave the key out for auto exposure)"
                ),
            );
        }
        if !(self.sensor.auto_exposure_target > 0.0 && self.sensor.auto_exposure_target <= 1.0) {
            return err(
                &["sensor", "auto_exposure_target"],
                format!("{} must be in (0, 1]", self.sensor.auto_exposure_target),
            );
        }
        if !(self.sensor.read_noise_e.is_finite() && self.sensor.read_noise_e >= 0.0) {
            return err(
                &["sensor", "read_noise_e"],
                format!(
                    "{} must be a non-negative number of electrons",
                    self.sensor.read_noise_e
                ),
            );
        }
        if let Some(iso) = self.sensor.iso {
            let c = &self.camera;
            if !(iso.is_finite() && iso >= c.base_iso && iso <= 16.0 * c.max_iso) {
                return err(
                    &["sensor", "iso"],
                    format!(
                        "{iso} is outside the camera's ISO range [{}, {}] (base ISO to 16 × max_iso)",
                        c.base_iso,
                        16.0 * c.max_iso
                    ),
                );
            }
        }
        if let Some(d) = self.pwm_duty
            && !(d.is_finite() && d > 0.0 && d <= 1.0)
        {
            return err(
                &["screen", "pwm_duty"],
                format!("{d} is not a duty cycle in (0, 1]"),
            );
        }
        if !(self.pwm_phase.is_finite() && (0.0..1.0).contains(&self.pwm_phase)) {
            return err(
                &["screen", "pwm_phase"],
                format!("{} is not a phase in [0, 1) periods", self.pwm_phase),
            );
        }
        if let Err((k, m)) = self.motion.check() {
            return err(&["motion", k], m);
        }
        if !(1..=100).contains(&self.isp.jpeg_quality) {
            return err(
                &["isp", "jpeg_quality"],
                format!("{} is outside 1–100", self.isp.jpeg_quality),
            );
        }
        if !(self.isp.sharpen.is_finite() && (0.0..=5.0).contains(&self.isp.sharpen)) {
            return err(
                &["isp", "sharpen"],
                format!("{} is outside [0, 5]", self.isp.sharpen),
            );
        }
        for (k, v) in [
            ("denoise", self.isp.denoise),
            ("chroma_denoise", self.isp.chroma_denoise),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return err(&["isp", k], format!("{v} is outside [0, 10] noise σ"));
            }
        }
        if !(1..=2).contains(&self.isp.sharpen_radius_px) {
            return err(
                &["isp", "sharpen_radius_px"],
                format!("{} is not 1 or 2 px", self.isp.sharpen_radius_px),
            );
        }
        if !(self.isp.sharpen_iso_falloff.is_finite()
            && (0.0..=2.0).contains(&self.isp.sharpen_iso_falloff))
        {
            return err(
                &["isp", "sharpen_iso_falloff"],
                format!("{} is outside [0, 2]", self.isp.sharpen_iso_falloff),
            );
        }
        if !(self.light.ambient_lux.is_finite()
            && (0.0..=200_000.0).contains(&self.light.ambient_lux))
        {
            return err(
                &["light", "ambient_lux"],
                format!(
                    "{} lux is outside [0, 200000] (0 dark room, ~20 dim, ~500 office, ~100000 sunlight)",
                    self.light.ambient_lux
                ),
            );
        }
        if !(self.light.room_reflectance.is_finite()
            && (0.0..=1.0).contains(&self.light.room_reflectance))
        {
            return err(
                &["light", "room_reflectance"],
                format!("{} is outside [0, 1]", self.light.room_reflectance),
            );
        }
        if let Some([x0, y0, ww, hh]) = self.render.window_px
            && self.isp.jpeg
            && (ww > 65_535 || hh > 65_535)
        {
            return err(
                &["isp", "jpeg"],
                format!("JPEG cannot hold {ww}×{hh} (≤ 65535) — window at ({x0}, {y0})"),
            );
        }
        if !(1..=16).contains(&self.render.aperture_nodes) {
            return err(
                &["render", "aperture_nodes"],
                format!("{} is outside 1–16", self.render.aperture_nodes),
            );
        }
        if let Some([x0, y0, ww, hh]) = self.render.window_px {
            let [iw, ih] = self.camera.output_size_px();
            let period = self.camera.cfa_period_px();
            if ww == 0
                || hh == 0
                || x0 as u64 + ww as u64 > iw as u64
                || y0 as u64 + hh as u64 > ih as u64
            {
                return err(
                    &["render", "window_px"],
                    format!(
                        "[{x0}, {y0}, {ww}, {hh}] is not a non-empty window inside the {iw}×{ih} image"
                    ),
                );
            }
            if x0 % period != 0 || y0 % period != 0 {
                return err(
                    &["render", "window_px"],
                    format!(
                        "x0 and y0 must be multiples of the CFA period ({period} px) so the mosaic keeps its phase"
                    ),
                );
            }
        }
        Ok(())
    }

    /// Distance the autofocus aims at, mm: `optics.focus_distance_mm`, else the pose distance.
    pub fn intended_focus_distance_mm(&self) -> f64 {
        self.optics
            .focus_distance_mm
            .unwrap_or(self.pose.distance_mm)
    }

    /// This photo's image-side focus error, µm (lens farther from the sensor than the ideal
    /// position is positive: focused nearer): zero with `autofocus = "exact"`, else a normal draw
    /// of standard deviation `camera.af_error_sigma_um` keyed by the scene seed.
    pub fn focus_error_um(&self) -> f64 {
        match (self.optics.autofocus, self.camera.af_error_sigma_um) {
            (Autofocus::Phone, Some(sd)) => {
                let u1 = crate::rng::uniform(self.seed, FOCUS_DRAW_INDEX, 0);
                let u2 = crate::rng::uniform(self.seed, FOCUS_DRAW_INDEX, 1);
                sd * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            }
            _ => 0.0,
        }
    }

    /// Distance the lens is focused at in this photo, mm: the intended focus distance moved by
    /// the focus error ([`Scene::focus_error_um`]) through the thin-lens equation, `s' = f·v'/(v'−f)`
    /// with `v' = v(s) + Δv`; an error past infinity stops at the lens's infinity end stop
    /// ([`FOCUS_INFINITY_MM`]). Everything that depends on focus (the image distance and so the
    /// truth's K, defocus blur, the truth's focus distance) uses this value.
    pub fn focus_distance_mm(&self) -> f64 {
        let s = self.intended_focus_distance_mm();
        let dv_mm = self.focus_error_um() * 1e-3;
        if dv_mm == 0.0 {
            return s;
        }
        let f = self.camera.focal_length_mm;
        let v = self.camera.image_distance_mm(s) + dv_mm;
        let v_min = f * FOCUS_INFINITY_MM / (FOCUS_INFINITY_MM - f);
        let v = v.max(v_min);
        f * v / (v - f)
    }

    /// Seed of the camera's fixed-pattern noise: `sensor.fpn_seed`, else a hash (FNV-1a) of the
    /// camera id.
    pub fn fpn_seed(&self) -> u64 {
        self.sensor.fpn_seed.unwrap_or_else(|| {
            self.camera
                .id
                .bytes()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                    (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
                })
        })
    }

    /// The PWM duty cycle actually used: `screen.pwm_duty`, else the brightness (1 for a black
    /// screen, whose duty does not matter).
    pub fn pwm_duty(&self) -> f64 {
        self.pwm_duty.unwrap_or(if self.brightness > 0.0 {
            self.brightness
        } else {
            1.0
        })
    }

    /// Delivered window `[x0, y0, width, height]` (the whole image unless set).
    pub fn window_px(&self) -> [u32; 4] {
        let [w, h] = self.camera.output_size_px();
        self.render.window_px.unwrap_or([0, 0, w, h])
    }

    /// The resolved scene as TOML-like JSON, with devices written out in full.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = serde_json::json!({
            "seed": self.seed,
            "realism": self.realism,
            "screen": {
                "device": self.screen,
                "content": self.content_spec,
                "brightness": self.brightness,
                "pwm_duty": self.pwm_duty,
                "pwm_phase": self.pwm_phase,
            },
            "camera": self.camera,
            "pose": self.pose,
            "optics": self.optics,
            "sensor": self.sensor,
            "isp": self.isp,
            "light": self.light,
            "render": self.render,
        });
        // A still camera writes no section, so a still scene's truth keeps its bytes.
        if !self.motion.is_default() {
            v["motion"] = serde_json::json!(self.motion);
        }
        v
    }
}

/// Applies one `key=value` override to the raw table; returns the dotted key.
fn apply_override(root: &mut toml::Table, arg: &str) -> Result<String, ModelError> {
    let bad = |m: &str| ModelError::BadOverride {
        arg: arg.to_string(),
        message: m.to_string(),
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected key=value, e.g. pose.distance_mm=350"))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts
        .iter()
        .any(|p| p.is_empty() || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
    {
        return Err(bad("the key must be dotted words, e.g. camera.f_number"));
    }
    // A value is TOML; a bare word that is not TOML is taken as a string (shells eat quotes).
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("empty value"))?,
        Err(_) => {
            let r = raw.trim();
            if r.is_empty() || r.starts_with('[') || r.starts_with('{') || r.starts_with('"') {
                return Err(bad(&format!("`{raw}` is not a TOML value")));
            }
            toml::Value::String(r.to_string())
        }
    };
    let mut table = root;
    for p in &parts[..parts.len() - 1] {
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = match entry {
            toml::Value::Table(t) => t,
            _ => return Err(bad(&format!("`{p}` is a value, not a table"))),
        };
    }
    if let Some(last) = parts.last() {
        table.insert(last.to_string(), value);
    }
    Ok(key.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "seed = 4\n[screen]\nid = \"S2\"\ncontent = \"checkerboard:8\"\n\
                        [camera]\nid = \"C3\"\n[pose]\ndistance_mm = 300.0\nyaw_deg = 5.0\n";

    #[test]
    fn a_table_resolves_like_the_same_text() {
        let base = Path::new(".");
        let set = ["pose.roll_deg=2".to_string()];
        let from_text = Scene::from_toml(TEXT, "s.toml", base, &set).expect("text");
        let table: toml::Table = toml::from_str(TEXT).expect("toml");
        let from_table = Scene::from_table(table, "<scene dict>", base, &set).expect("table");
        assert_eq!(from_table, from_text);
        assert_eq!(from_table.pose.roll_deg, 2.0);
    }

    /// `realism = "phone"` turns the noise and the phone ISP on; `isp.preset = "phone"` fills
    /// the ISP tuning; explicit keys (in the file or by `--set`) override both; `lab` and
    /// `raw-like` are the defaults, so a scene without them resolves to the same settings.
    #[test]
    fn presets_fill_only_the_keys_left_out() {
        let base = Path::new(".");
        let load = |text: &str, set: &[&str]| {
            let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            Scene::from_toml(text, "s.toml", base, &set).expect("scene")
        };
        let plain = load(TEXT, &[]);
        assert_eq!(plain.realism, Realism::Lab);
        assert_eq!(plain.isp, Isp::default());
        let lab = load(
            &format!("realism = \"lab\"\n{TEXT}"),
            &["isp.preset=\"raw-like\""],
        );
        assert_eq!((lab.isp, lab.sensor), (plain.isp, plain.sensor));
        let phone = load(&format!("realism = \"phone\"\n{TEXT}"), &[]);
        let p = PHONE_ISP;
        assert_eq!(phone.realism, Realism::Phone);
        assert!(phone.sensor.noise);
        assert_eq!(phone.isp.preset, IspPreset::Phone);
        assert_eq!(
            (
                phone.isp.denoise,
                phone.isp.chroma_denoise,
                phone.isp.sharpen
            ),
            (p.denoise, p.chroma_denoise, p.sharpen)
        );
        assert_eq!(
            (phone.isp.sharpen_radius_px, phone.isp.sharpen_iso_falloff),
            (p.sharpen_radius_px, p.sharpen_iso_falloff)
        );
        // Explicit keys win: in the file, and by --set.
        let text =
            format!("realism = \"phone\"\n{TEXT}[sensor]\nnoise = false\n[isp]\nsharpen = 0.3\n");
        let mixed = load(&text, &["isp.denoise=0"]);
        assert!(!mixed.sensor.noise);
        assert_eq!((mixed.isp.sharpen, mixed.isp.denoise), (0.3, 0.0));
        assert_eq!(mixed.isp.chroma_denoise, p.chroma_denoise);
        // The ISP preset alone leaves the sensor alone; realism phone with a raw-like ISP keeps
        // the noise but no ISP tuning.
        let isp_only = load(TEXT, &["isp.preset=phone"]);
        assert!(!isp_only.sensor.noise && isp_only.isp.denoise == p.denoise);
        let raw = load(
            &format!("realism = \"phone\"\n{TEXT}"),
            &["isp.preset=raw-like"],
        );
        assert!(raw.sensor.noise && raw.isp.denoise == 0.0 && raw.isp.sharpen == 0.0);
        assert_eq!(raw.to_json()["realism"], "phone");
    }

    /// Bad preset names are typed errors naming the file, the key, its line and column (or the
    /// `--set` argument), and the names allowed.
    #[test]
    fn bad_preset_names_are_located_errors() {
        let base = Path::new(".");
        let text = format!("realism = \"studio\"\n{TEXT}");
        let err = Scene::from_toml(&text, "s.toml", base, &[]).expect_err("bad realism");
        match &err {
            ModelError::Field {
                origin: Origin::File { path, line, column },
                key,
                message,
            } => {
                assert_eq!((path.as_str(), key.as_str()), ("s.toml", "realism"));
                assert_eq!((*line, *column), (Some(1), Some(1)), "{err}");
                assert!(
                    message.contains("lab") && message.contains("phone"),
                    "{message}"
                );
            }
            other => panic!("not a located field error: {other}"),
        }
        let text = format!("{TEXT}[isp]\npreset = \"vivid\"\n");
        let err = Scene::from_toml(&text, "s.toml", base, &[]).expect_err("bad isp preset");
        let line = text
            .lines()
            .position(|l| l.starts_with("preset"))
            .expect("line")
            + 1;
        match &err {
            ModelError::Field {
                origin: Origin::File {
                    line: l, column, ..
                },
                key,
                message,
            } => {
                assert_eq!(
                    (key.as_str(), *l, *column),
                    ("isp.preset", Some(line), Some(1)),
                    "{err}"
                );
                assert!(
                    message.contains("raw-like") && message.contains("phone"),
                    "{message}"
                );
            }
            other => panic!("not a located field error: {other}"),
        }
        let set = ["isp.preset=vivid".to_string()];
        let err = Scene::from_toml(TEXT, "s.toml", base, &set).expect_err("bad --set");
        assert!(
            matches!(&err, ModelError::Field { origin: Origin::Override(a), key, .. }
                if a == "isp.preset=vivid" && key == "isp.preset"),
            "{err}"
        );
        let err = Scene::from_toml(TEXT, "s.toml", base, &["isp.sharpen_radius_px=3".into()])
            .expect_err("radius 3");
        assert!(err.to_string().contains("sharpen_radius_px"), "{err}");
    }

    #[test]
    fn table_errors_name_the_label_and_key_without_a_line() {
        let mut table: toml::Table = toml::from_str(TEXT).expect("toml");
        table.insert("bogus".into(), toml::Value::Integer(1));
        let err = Scene::from_table(table, "<scene dict>", Path::new("."), &[]).expect_err("bad");
        assert!(
            matches!(
                &err,
                ModelError::Field {
                    origin: Origin::File { path, line: None, column: None },
                    key,
                    ..
                } if path == "<scene dict>" && key == "bogus"
            ),
            "{err}"
        );
    }
}
