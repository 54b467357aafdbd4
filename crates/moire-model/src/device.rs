//! Screens and cameras: the published parameters of each device plus the assumed ones.
//!
//! Frames: screen pixel columns run along screen +X (right), rows along −Y (top row first);
//! sensor columns along camera x (right), rows along camera y (down). All lengths carry their unit
//! in the field name.

use serde::{Deserialize, Serialize};

/// How the light-emitting area of one screen pixel is divided among the R, G and B primaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubpixelLayout {
    /// Three vertical stripes R, G, B from left to right, each `pitch/3` wide including the black
    /// matrix (LCD).
    RgbStripe,
    /// Three vertical stripes B, G, R from left to right (mirrored LCD panels).
    BgrStripe,
    /// Three small square emitters R, G, B side by side at the centre of the cell (LED wall).
    LedCluster,
    /// RGBG PenTile (OLED): every pixel has a G emitter in its right half; R and B emitters,
    /// driven twice as hard, alternate over the pixels' left halves in a checkerboard (R where
    /// column + row is even, B where it is odd).
    Pentile,
}

/// Electro-optical transfer function of the screen: code value → relative luminance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transfer {
    /// The piecewise sRGB curve (IEC 61966-2-1).
    Srgb,
    /// A pure power law with exponent 2.2.
    Gamma22,
    /// Code values are linear.
    Linear,
}

impl Transfer {
    /// Relative luminance in [0, 1] of a code value in [0, 1].
    pub fn to_linear(self, v: f64) -> f64 {
        let v = v.clamp(0.0, 1.0);
        match self {
            Transfer::Srgb => {
                if v <= 0.04045 {
                    v / 12.92
                } else {
                    ((v + 0.055) / 1.055).powf(2.4)
                }
            }
            Transfer::Gamma22 => v.powf(2.2),
            Transfer::Linear => v,
        }
    }
}

/// How the screen sets its brightness.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Dimming {
    /// DC dimming: the emission is constant in time (most LCDs, LED walls driven at high
    /// refresh).
    #[default]
    Dc,
    /// Pulse-width modulation: the panel is fully on for a fraction `duty` of each period
    /// `1/pwm_frequency_hz` and off otherwise (OLED); the time average equals the brightness.
    Pwm,
}

/// Sensor shutter type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Shutter {
    /// Electronic rolling shutter: row `y` starts its exposure `y · row_time_us` after row 0.
    #[default]
    Rolling,
    /// Every row is exposed over the same interval.
    Global,
}

fn default_dimming() -> Dimming {
    Dimming::Dc
}
fn default_pwm_hz() -> f64 {
    240.0
}
fn default_surface_reflectance() -> f64 {
    0.02
}
fn default_dark_current() -> f64 {
    5.0
}
fn default_prnu() -> f64 {
    0.006
}
fn default_dsnu() -> f64 {
    0.5
}
fn default_base_iso() -> f64 {
    50.0
}
fn default_max_iso() -> f64 {
    3200.0
}
fn default_min_exposure() -> f64 {
    0.1
}
fn default_max_exposure() -> f64 {
    33.3
}
fn default_row_time() -> f64 {
    10.0
}
fn default_glare() -> f64 {
    0.01
}

fn default_wavelengths() -> [f64; 3] {
    [612.0, 545.0, 465.0]
}

fn no_assumptions() -> Vec<String> {
    Vec::new()
}

/// A screen: a rectangular lattice of square pixels, each split into subpixels of the three
/// primaries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Screen {
    /// Catalog id (`S1` … `S4`), or a user-chosen id.
    #[serde(default)]
    pub id: String,
    /// Human-readable model name.
    #[serde(default)]
    pub name: String,
    /// Pixel pitch (distance between pixel centres) in micrometres; Table 1 "pixel size".
    pub pitch_um: f64,
    /// Active area in pixels, `[columns, rows]`.
    pub resolution_px: [u32; 2],
    /// Subpixel geometry.
    pub layout: SubpixelLayout,
    /// Emitting width of one subpixel as a fraction of its slot: `pitch/3` for stripes, the
    /// pitch for LED emitters.
    pub subpixel_width_frac: f64,
    /// Emitting height of one subpixel as a fraction of the pitch.
    pub subpixel_height_frac: f64,
    /// Average luminance of full white at brightness 1, in cd/m².
    pub peak_luminance_nits: f64,
    /// Code value → luminance curve.
    pub transfer: Transfer,
    /// Dominant wavelength of the R, G, B primaries in nanometres (sets the diffraction PSF).
    #[serde(default = "default_wavelengths")]
    pub primary_wavelength_nm: [f64; 3],
    /// How brightness is set: `dc` (constant emission) or `pwm` (on/off at `pwm_frequency_hz`).
    #[serde(default = "default_dimming")]
    pub dimming: Dimming,
    /// PWM frequency in Hz (used when `dimming = "pwm"`).
    #[serde(default = "default_pwm_hz")]
    pub pwm_frequency_hz: f64,
    /// Diffuse (Lambertian) reflectance of the screen surface, in [0, 1): ambient illuminance
    /// `E` lux adds a luminance `ρ·E/π` cd/m² over the active area.
    #[serde(default = "default_surface_reflectance")]
    pub surface_reflectance: f64,
    /// Which values are not from the paper, and where they come from.
    #[serde(default = "no_assumptions")]
    pub assumptions: Vec<String>,
}

/// One emitting rectangle inside a screen pixel cell, in cell units: `x` to the right and `y`
/// downward from the cell's top-left corner, both in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubpixelRect {
    /// Primary: 0 = R, 1 = G, 2 = B.
    pub primary: usize,
    /// Left edge.
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Right edge.
    pub x1: f64,
    /// Bottom edge.
    pub y1: f64,
}

impl SubpixelRect {
    /// Centre `(x, y)` in cell units.
    pub fn centre(&self) -> (f64, f64) {
        ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)
    }

    /// Area in cell units (fraction of the cell).
    pub fn area(&self) -> f64 {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }
}

impl Screen {
    /// Side of the square cell of the lattice on which one chroma primary's (R's, and B's)
    /// emitters repeat, µm: the pixel pitch, except on PenTile, whose R emitters sit on a
    /// checkerboard: the centred square lattice of cell `2·pitch_um` (B's is the same lattice
    /// one pixel over). The moiré the estimator reads is this lattice's alias, so its critical
    /// distance is set by this side.
    pub fn lattice_pitch_um(&self) -> f64 {
        if self.lattice_centred() {
            2.0 * self.pitch_um
        } else {
            self.pitch_um
        }
    }

    /// Whether the chroma lattice of [`Screen::lattice_pitch_um`] is centred (an emitter at the
    /// middle of each cell as well as at its corners, PenTile): its harmonics `(n, m)` of the
    /// cell's frequencies `(n, m)/cell` are then only those with `n + m` even, and its
    /// fundamentals are the diagonals `(1, 1)` and `(1, −1)`, `1/(√2·pitch)` apart from the
    /// origin.
    pub fn lattice_centred(&self) -> bool {
        self.layout == SubpixelLayout::Pentile
    }

    /// The two fundamentals of the chroma lattice as harmonics `(n, m)` of its cell
    /// ([`Screen::lattice_pitch_um`]): `(1, 0)` and `(0, 1)` for a plain lattice, `(1, 1)` and
    /// `(1, −1)` for a centred one.
    pub fn lattice_fundamentals(&self) -> [[i32; 2]; 2] {
        if self.lattice_centred() {
            [[1, 1], [1, -1]]
        } else {
            [[1, 0], [0, 1]]
        }
    }

    /// Length of the chroma lattice's fundamentals, cycles per cell: 1, or √2 for the centred
    /// lattice's diagonals. Fronto-parallel, the moiré frequency is this times
    /// `|f_p − 1/P|` (`f_p` the projected cell frequency, `P` the colour period).
    pub fn lattice_fundamental_norm(&self) -> f64 {
        let [n, m] = self.lattice_fundamentals()[0];
        f64::from(n).hypot(f64::from(m))
    }

    /// Per-primary drive factor of pixel `(i, j)` imposed by the layout: 1 for stripes and LED
    /// clusters; for PenTile 2 or 0 for R and B in a checkerboard (so the screen average is kept).
    pub fn layout_gain(&self, i: u32, j: u32) -> [f32; 3] {
        match self.layout {
            SubpixelLayout::Pentile if (i + j).is_multiple_of(2) => [2.0, 1.0, 0.0],
            SubpixelLayout::Pentile => [0.0, 1.0, 2.0],
            _ => [1.0; 3],
        }
    }

    /// The emitting rectangles of one pixel cell, one per primary and indexed by it, in cell
    /// units.
    pub fn subpixel_rects(&self) -> [SubpixelRect; 3] {
        let h = self.subpixel_height_frac;
        let (y0, y1) = (0.5 - h / 2.0, 0.5 + h / 2.0);
        let stripe = |slot: usize, primary: usize| {
            let w = self.subpixel_width_frac / 3.0;
            let c = (slot as f64 + 0.5) / 3.0;
            SubpixelRect {
                primary,
                x0: c - w / 2.0,
                y0,
                x1: c + w / 2.0,
                y1,
            }
        };
        match self.layout {
            SubpixelLayout::RgbStripe => [stripe(0, 0), stripe(1, 1), stripe(2, 2)],
            SubpixelLayout::BgrStripe => [stripe(2, 0), stripe(1, 1), stripe(0, 2)],
            SubpixelLayout::Pentile => {
                // R and B share the left slot (the checkerboard is in the drive); G the right.
                let slot = |c: f64, primary: usize| {
                    let w = self.subpixel_width_frac / 2.0;
                    SubpixelRect {
                        primary,
                        x0: c - w / 2.0,
                        y0,
                        x1: c + w / 2.0,
                        y1,
                    }
                };
                [slot(0.25, 0), slot(0.75, 1), slot(0.25, 2)]
            }
            SubpixelLayout::LedCluster => {
                // Dies of side `w` with a gap of w/4 between them, centred in the cell.
                let w = self.subpixel_width_frac;
                let step = 1.25 * w;
                let rect = |k: usize| {
                    let c = 0.5 + (k as f64 - 1.0) * step;
                    SubpixelRect {
                        primary: k,
                        x0: c - w / 2.0,
                        y0,
                        x1: c + w / 2.0,
                        y1,
                    }
                };
                [rect(0), rect(1), rect(2)]
            }
        }
    }

    /// Width and height of the active area in millimetres.
    pub fn size_mm(&self) -> [f64; 2] {
        [
            self.resolution_px[0] as f64 * self.pitch_um * 1e-3,
            self.resolution_px[1] as f64 * self.pitch_um * 1e-3,
        ]
    }

    /// Checks physical plausibility; `Err((field, message))` names the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        positive("pitch_um", self.pitch_um)?;
        if self.resolution_px[0] == 0 || self.resolution_px[1] == 0 {
            return Err(("resolution_px", "both entries must be at least 1".into()));
        }
        fraction("subpixel_width_frac", self.subpixel_width_frac)?;
        fraction("subpixel_height_frac", self.subpixel_height_frac)?;
        if self.layout == SubpixelLayout::LedCluster && self.subpixel_width_frac > 0.3 {
            return Err((
                "subpixel_width_frac",
                format!(
                    "{} is too wide for three LED dies side by side in one cell (at most 0.3)",
                    self.subpixel_width_frac
                ),
            ));
        }
        positive("peak_luminance_nits", self.peak_luminance_nits)?;
        positive("pwm_frequency_hz", self.pwm_frequency_hz)?;
        if !(self.surface_reflectance.is_finite() && (0.0..1.0).contains(&self.surface_reflectance))
        {
            return Err((
                "surface_reflectance",
                format!("{} is outside [0, 1)", self.surface_reflectance),
            ));
        }
        for w in self.primary_wavelength_nm {
            if !(300.0..=1100.0).contains(&w) {
                return Err((
                    "primary_wavelength_nm",
                    format!("{w} nm is outside 300–1100 nm"),
                ));
            }
        }
        Ok(())
    }
}

/// The 2×2 phase of a Bayer colour filter array, named by its top-left 2×2 block read row by row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CfaPattern {
    /// R G / G B.
    Rggb,
    /// B G / G R.
    Bggr,
    /// G R / B G.
    Grbg,
    /// G B / R G.
    Gbrg,
}

impl CfaPattern {
    /// Filter colour (0 = R, 1 = G, 2 = B) of the 2×2 block position `(col % 2, row % 2)`.
    pub fn color_at(self, col: u32, row: u32) -> usize {
        let (c, r) = ((col & 1) as usize, (row & 1) as usize);
        let table: [[usize; 2]; 2] = match self {
            CfaPattern::Rggb => [[0, 1], [1, 2]],
            CfaPattern::Bggr => [[2, 1], [1, 0]],
            CfaPattern::Grbg => [[1, 0], [2, 1]],
            CfaPattern::Gbrg => [[1, 2], [0, 1]],
        };
        table[r][c]
    }

    /// The four colours of the 2×2 block row by row, as a string such as `"RGGB"`.
    pub fn name(self) -> &'static str {
        match self {
            CfaPattern::Rggb => "RGGB",
            CfaPattern::Bggr => "BGGR",
            CfaPattern::Grbg => "GRBG",
            CfaPattern::Gbrg => "GBRG",
        }
    }
}

/// A phone's main camera: lens and image sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Catalog id (`C1` … `C7`), or a user-chosen id.
    #[serde(default)]
    pub id: String,
    /// Human-readable model name.
    #[serde(default)]
    pub name: String,
    /// Nominal (infinity-focus) focal length in millimetres; Table 2.
    pub focal_length_mm: f64,
    /// Photosite pitch in micrometres (native, before binning).
    pub pixel_pitch_um: f64,
    /// Native photosite array, `[columns, rows]`.
    pub resolution_px: [u32; 2],
    /// Lens f-number N (aperture diameter = f/N).
    pub f_number: f64,
    /// Bayer phase of the colour filter array.
    pub cfa: CfaPattern,
    /// Photosites per colour cell side: 1 = Bayer, 2 = Quad Bayer (4-cell).
    pub cfa_cell: u32,
    /// Side of the same-colour block summed into one delivered pixel: 1 = full resolution.
    pub binning: u32,
    /// Fraction of the pixel area that collects light (after microlenses), in (0, 1].
    pub fill_factor: f64,
    /// Brown–Conrady distortion `[k1, k2, p1, p2, k3]` on normalised coordinates (OpenCV).
    pub distortion: [f64; 5],
    /// Response of the sensor's R, G, B filters (rows) to the screen's R, G, B primaries
    /// (columns), relative to an ideal filter.
    pub crosstalk: [[f64; 3]; 3],
    /// Peak quantum efficiency (electrons per photon) of the filtered photosite.
    pub quantum_efficiency: f64,
    /// Full-well capacity of one delivered pixel in electrons.
    pub full_well_e: f64,
    /// ADC resolution in bits.
    pub adc_bits: u32,
    /// ADC offset in digital numbers.
    pub black_level_dn: u32,
    /// Mean dark current of one delivered pixel, electrons per second (it accumulates over the
    /// exposure and adds its shot noise).
    #[serde(default = "default_dark_current")]
    pub dark_current_e_per_s: f64,
    /// Photo-response non-uniformity: RMS of the per-pixel gain deviation, fraction (fixed per
    /// camera: keyed by `sensor.fpn_seed`).
    #[serde(default = "default_prnu")]
    pub prnu_frac: f64,
    /// Dark-signal non-uniformity: RMS of the per-pixel fixed offset, electrons.
    #[serde(default = "default_dsnu")]
    pub dsnu_e: f64,
    /// ISO at unit analog gain, where the full well maps to the top ADC code.
    #[serde(default = "default_base_iso")]
    pub base_iso: f64,
    /// Highest ISO auto exposure may choose (analog gain `max_iso / base_iso`).
    #[serde(default = "default_max_iso")]
    pub max_iso: f64,
    /// Shortest exposure time, ms.
    #[serde(default = "default_min_exposure")]
    pub min_exposure_ms: f64,
    /// Longest exposure time auto exposure chooses (hand-held limit), ms; beyond it the ISO rises.
    #[serde(default = "default_max_exposure")]
    pub max_exposure_ms: f64,
    /// Rolling-shutter line time: delay between the exposure starts of consecutive delivered
    /// rows, µs.
    #[serde(default = "default_row_time")]
    pub row_time_us: f64,
    /// Shutter type.
    #[serde(default)]
    pub shutter: Shutter,
    /// Veiling glare: fraction of the mean image-plane irradiance that stray light in the lens
    /// spreads uniformly over the sensor.
    #[serde(default = "default_glare")]
    pub veiling_glare: f64,
    /// System MTF50 on the optical axis, cycles per delivered pixel: the frequency where the
    /// lens (diffraction and aberrations, best focus, green light at [`MTF_REFERENCE_NM`]) times
    /// the pixel aperture transmits half the contrast, as a slanted-edge test on the raw green
    /// sites measures it. Used by `optics.lens = "phone"`; absent: the camera has no measured
    /// lens (only `"diffraction"` is possible).
    #[serde(default)]
    pub mtf50_center_cy_per_px: Option<f64>,
    /// System MTF50 at the image corner (image height = half the sensor diagonal), cycles per
    /// delivered pixel; as [`Camera::mtf50_center_cy_per_px`]. Between centre and corner the
    /// aberration variance grows with the square of the image height (see `docs/physics.md`).
    #[serde(default)]
    pub mtf50_corner_cy_per_px: Option<f64>,
    /// Standard deviation of the autofocus error in image space (lens-to-sensor distance),
    /// micrometres: the spread of `optics.autofocus = "phone"`. Absent: no AF model.
    #[serde(default)]
    pub af_error_sigma_um: Option<f64>,
    /// Which values are not from the paper, and where they come from.
    #[serde(default = "no_assumptions")]
    pub assumptions: Vec<String>,
}

impl Camera {
    /// Pitch of one delivered pixel in micrometres (photosite pitch × binning).
    pub fn output_pitch_um(&self) -> f64 {
        self.pixel_pitch_um * self.binning as f64
    }

    /// Delivered image size `[width, height]` in pixels.
    pub fn output_size_px(&self) -> [u32; 2] {
        [
            self.resolution_px[0] / self.binning,
            self.resolution_px[1] / self.binning,
        ]
    }

    /// Side of a colour cell of the delivered mosaic, in delivered pixels (1 = Bayer,
    /// 2 = Quad Bayer).
    pub fn output_cfa_cell(&self) -> u32 {
        (self.cfa_cell / self.binning).max(1)
    }

    /// Period of the colour lattice of the delivered mosaic, in delivered pixels
    /// (2 for Bayer, 4 for Quad Bayer): the grating that makes the low-frequency moiré.
    pub fn cfa_period_px(&self) -> u32 {
        2 * self.output_cfa_cell()
    }

    /// Filter colour (0 = R, 1 = G, 2 = B) of delivered pixel `(col, row)`.
    pub fn color_at(&self, col: u32, row: u32) -> usize {
        let cell = self.output_cfa_cell();
        self.cfa.color_at(col / cell, row / cell)
    }

    /// Image distance in millimetres of a thin lens focused at `focus_distance_mm`:
    /// `f·s/(s − f)`. This, not `f`, is the pinhole focal length of a focused phone camera.
    pub fn image_distance_mm(&self, focus_distance_mm: f64) -> f64 {
        let f = self.focal_length_mm;
        f * focus_distance_mm / (focus_distance_mm - f)
    }

    /// Diffraction σ of the reference green light at the nominal f-number, in delivered pixels
    /// (the Gaussian fit of the Airy core, σ = 0.42·λ·N).
    pub fn reference_diffraction_sigma_px(&self) -> f64 {
        0.42 * MTF_REFERENCE_NM * 1e-6 * self.f_number / (self.output_pitch_um() * 1e-3)
    }

    /// Gaussian aberration variance, px², at the centre and at the corner: what the measured
    /// system MTF50s ([`Camera::mtf50_center_cy_per_px`], [`Camera::mtf50_corner_cy_per_px`])
    /// leave after diffraction ([`Camera::reference_diffraction_sigma_px`]) and the pixel
    /// aperture. `None` when the camera has no measured MTF50s or one of them is beyond what
    /// diffraction and the aperture allow.
    pub fn aberration_var_px2(&self) -> Option<[f64; 2]> {
        let (c, k) = (self.mtf50_center_cy_per_px?, self.mtf50_corner_cy_per_px?);
        let a = self.fill_factor.sqrt();
        let d2 = self.reference_diffraction_sigma_px().powi(2);
        let ab = |f50: f64| Some(gaussian_var_for_mtf50(f50, a)? - d2).filter(|v| *v >= 0.0);
        Some([ab(c)?, ab(k)?])
    }

    /// Checks physical plausibility; `Err((field, message))` names the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        positive("focal_length_mm", self.focal_length_mm)?;
        positive("pixel_pitch_um", self.pixel_pitch_um)?;
        if self.resolution_px[0] < 2 || self.resolution_px[1] < 2 {
            return Err(("resolution_px", "both entries must be at least 2".into()));
        }
        positive("f_number", self.f_number)?;
        if !matches!(self.cfa_cell, 1 | 2) {
            return Err((
                "cfa_cell",
                format!("{} is not 1 (Bayer) or 2 (Quad Bayer)", self.cfa_cell),
            ));
        }
        if !(self.binning == 1 || self.binning == self.cfa_cell) {
            return Err((
                "binning",
                format!(
                    "{} must be 1 or equal to cfa_cell ({}): binning sums one same-colour block",
                    self.binning, self.cfa_cell
                ),
            ));
        }
        if !self.resolution_px[0].is_multiple_of(2 * self.cfa_cell)
            || !self.resolution_px[1].is_multiple_of(2 * self.cfa_cell)
        {
            return Err((
                "resolution_px",
                format!(
                    "must be a multiple of the CFA period ({} photosites)",
                    2 * self.cfa_cell
                ),
            ));
        }
        fraction("fill_factor", self.fill_factor)?;
        for (i, k) in self.distortion.iter().enumerate() {
            if !k.is_finite() || k.abs() > 10.0 {
                return Err((
                    "distortion",
                    format!("entry {i} = {k} is not a plausible coefficient"),
                ));
            }
        }
        for row in &self.crosstalk {
            for v in row {
                if !v.is_finite() || *v < 0.0 || *v > 2.0 {
                    return Err(("crosstalk", format!("{v} is outside [0, 2]")));
                }
            }
        }
        fraction("quantum_efficiency", self.quantum_efficiency)?;
        positive("full_well_e", self.full_well_e)?;
        if !(8..=16).contains(&self.adc_bits) {
            return Err(("adc_bits", format!("{} is outside 8–16", self.adc_bits)));
        }
        if self.black_level_dn as f64 >= (1u64 << self.adc_bits) as f64 / 2.0 {
            return Err((
                "black_level_dn",
                "must be below half of the ADC range".into(),
            ));
        }
        non_negative("dark_current_e_per_s", self.dark_current_e_per_s)?;
        non_negative("dsnu_e", self.dsnu_e)?;
        if !(self.prnu_frac.is_finite() && (0.0..0.5).contains(&self.prnu_frac)) {
            return Err((
                "prnu_frac",
                format!("{} is outside [0, 0.5)", self.prnu_frac),
            ));
        }
        positive("base_iso", self.base_iso)?;
        positive("max_iso", self.max_iso)?;
        if self.max_iso < self.base_iso {
            return Err((
                "max_iso",
                format!("{} is below base_iso ({})", self.max_iso, self.base_iso),
            ));
        }
        positive("min_exposure_ms", self.min_exposure_ms)?;
        positive("max_exposure_ms", self.max_exposure_ms)?;
        if self.max_exposure_ms < self.min_exposure_ms {
            return Err((
                "max_exposure_ms",
                format!(
                    "{} ms is below min_exposure_ms ({} ms)",
                    self.max_exposure_ms, self.min_exposure_ms
                ),
            ));
        }
        non_negative("row_time_us", self.row_time_us)?;
        if !(self.veiling_glare.is_finite() && (0.0..0.5).contains(&self.veiling_glare)) {
            return Err((
                "veiling_glare",
                format!("{} is outside [0, 0.5)", self.veiling_glare),
            ));
        }
        for (name, v) in [
            ("mtf50_center_cy_per_px", self.mtf50_center_cy_per_px),
            ("mtf50_corner_cy_per_px", self.mtf50_corner_cy_per_px),
        ] {
            let Some(f50) = v else { continue };
            positive(name, f50)?;
            let a = self.fill_factor.sqrt();
            let d2 = self.reference_diffraction_sigma_px().powi(2);
            if gaussian_var_for_mtf50(f50, a).is_none_or(|s2| s2 < d2) {
                return Err((
                    name,
                    format!(
                        "{f50} cy/px is sharper than diffraction at f/{} and the pixel aperture allow",
                        self.f_number
                    ),
                ));
            }
        }
        if let (Some(c), Some(k)) = (self.mtf50_center_cy_per_px, self.mtf50_corner_cy_per_px)
            && k > c
        {
            return Err((
                "mtf50_corner_cy_per_px",
                format!("{k} cy/px is sharper than the centre ({c} cy/px)"),
            ));
        }
        if let Some(s) = self.af_error_sigma_um
            && !(s.is_finite() && (0.0..=100.0).contains(&s))
        {
            return Err(("af_error_sigma_um", format!("{s} µm is outside [0, 100]")));
        }
        Ok(())
    }
}

/// Wavelength, nm, at which the catalog's MTF50s are taken to be measured (the green raw
/// channel under white light) and at which the aberration term is solved.
pub const MTF_REFERENCE_NM: f64 = 550.0;

/// The MTF model of the lens and pixel: a Gaussian OTF `exp(−2π²σ²f²)` times the pixel
/// aperture's `sinc(a·f)` (aperture side `a` px, `sinc(x) = sin(πx)/(πx)`), at spatial
/// frequency `f` cycles/px along a pixel axis.
pub fn system_mtf(sigma_px: f64, aperture_px: f64, f_cy_per_px: f64) -> f64 {
    let x = std::f64::consts::PI * aperture_px * f_cy_per_px;
    let sinc = if x == 0.0 { 1.0 } else { x.sin() / x };
    (-2.0 * std::f64::consts::PI.powi(2) * (sigma_px * f_cy_per_px).powi(2)).exp() * sinc
}

/// The Gaussian variance σ², px², for which [`system_mtf`] is ½ at `mtf50_cy_per_px`:
/// `σ² = ln(2·sinc(a·f50)) / (2π² f50²)`. `None` when the pixel aperture alone is already at or
/// below ½ there (no Gaussian can reach that MTF50).
pub fn gaussian_var_for_mtf50(mtf50_cy_per_px: f64, aperture_px: f64) -> Option<f64> {
    let box_mtf = system_mtf(0.0, aperture_px, mtf50_cy_per_px);
    (box_mtf > 0.5).then(|| {
        (2.0 * box_mtf).ln() / (2.0 * std::f64::consts::PI.powi(2) * mtf50_cy_per_px.powi(2))
    })
}

/// Critical distance of a screen–camera pair, mm: the distance at which the projected screen
/// pitch equals the CFA colour period at the image centre (zero moiré frequency,
/// fronto-parallel), `d = f_eff·T_s/(P·c)`, with `T_s` the chroma lattice's cell
/// ([`Screen::lattice_pitch_um`]: twice the pixel pitch on PenTile). Focused on the screen (`focus_distance_mm = None`),
/// `f_eff = f·d/(d − f)` and `d_c = f·(1 + T_s/(P·c))`; with a fixed focus distance `s`,
/// `d_c = f·s/(s − f) · T_s/(P·c)`.
pub fn critical_distance_mm(
    screen: &Screen,
    camera: &Camera,
    focus_distance_mm: Option<f64>,
) -> f64 {
    let k = screen.lattice_pitch_um() / (camera.cfa_period_px() as f64 * camera.output_pitch_um());
    match focus_distance_mm {
        Some(s) => camera.image_distance_mm(s) * k,
        None => camera.focal_length_mm * (1.0 + k),
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), (&'static str, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((field, format!("{v} must be a positive finite number")))
    }
}

fn non_negative(field: &'static str, v: f64) -> Result<(), (&'static str, String)> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err((field, format!("{v} must be a non-negative finite number")))
    }
}

fn fraction(field: &'static str, v: f64) -> Result<(), (&'static str, String)> {
    if v.is_finite() && v > 0.0 && v <= 1.0 {
        Ok(())
    } else {
        Err((field, format!("{v} must be in (0, 1]")))
    }
}
