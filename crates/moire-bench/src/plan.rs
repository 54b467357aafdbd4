//! What to render: the photo jobs of a bench run, each fully determined by the run's seed and
//! the job's index.

use crate::BenchError;
use moire_model::{Camera, Catalog, Screen};
use serde::{Deserialize, Serialize};

/// Which sweep a job belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sweep {
    /// A fine distance sweep per pair (working ranges; paper Figs. 12, 13, 16, 17).
    Range,
    /// Screen brightness 100/70/40/10 % (Fig. 14).
    Brightness,
    /// Screen contents (Fig. 15).
    Content,
    /// Moiré vs checkerboard + PnP and ArUco + PnP, on a checkerboard and on a marker at the same
    /// poses, near and far (Fig. 18).
    Baseline,
    /// Dark, dim and well-lit room (§8.8).
    Light,
    /// DC vs PWM dimming photographed by a rolling shutter at several shutter speeds (Fig. 19).
    Display,
    /// The photo delivered as a JPEG, 4:2:0 at quality 92 (a phone camera's default) and 75 (a
    /// video stream's), instead of the lossless PNG of every other sweep.
    Jpeg,
}

impl Sweep {
    /// Name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Sweep::Range => "range",
            Sweep::Brightness => "brightness",
            Sweep::Content => "content",
            Sweep::Baseline => "baseline",
            Sweep::Light => "light",
            Sweep::Display => "display",
            Sweep::Jpeg => "jpeg",
        }
    }
}

/// One photo to render and estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Index in the run (stable: results are keyed by it).
    pub index: usize,
    /// Sweep.
    pub sweep: Sweep,
    /// Screen id.
    pub screen: String,
    /// Camera id.
    pub camera: String,
    /// Optical centre → virtual origin, mm.
    pub distance_mm: f64,
    /// Pose angles, degrees.
    pub yaw_deg: f64,
    /// Pose angles, degrees.
    pub pitch_deg: f64,
    /// Pose angles, degrees.
    pub roll_deg: f64,
    /// Screen content.
    pub content: String,
    /// Screen brightness fraction.
    pub brightness: f64,
    /// Scene seed.
    pub seed: u64,
    /// Further scene keys, `--set` syntax (light, display technology).
    #[serde(default)]
    pub overrides: Vec<String>,
}

impl Job {
    /// A range-sweep photo of a white screen at full brightness: the photo of working-range
    /// probes and contrast measurements. Angles `(yaw, pitch, roll)` in degrees, distance in mm.
    pub fn white_range(
        index: usize,
        (screen, camera): (&str, &str),
        distance_mm: f64,
        (yaw_deg, pitch_deg, roll_deg): (f64, f64, f64),
        seed: u64,
        overrides: Vec<String>,
    ) -> Job {
        Job {
            index,
            sweep: Sweep::Range,
            screen: screen.into(),
            camera: camera.into(),
            distance_mm,
            yaw_deg,
            pitch_deg,
            roll_deg,
            content: "white".into(),
            brightness: 1.0,
            seed,
            overrides,
        }
    }
}

/// The screens of the paper's Table 1.
pub const TABLE1_SCREENS: &[&str] = &["S1", "S2", "S3", "S4"];

/// How large a bench run is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanSpec {
    /// Screen:camera pairs.
    pub pairs: Vec<(String, String)>,
    /// Distances per pair and side of the critical distance in the range sweep.
    pub distances_per_side: usize,
    /// Photos (random poses) per distance.
    pub photos_per_distance: usize,
    /// Photos per level in the factor sweeps (brightness, content, light, display, baseline,
    /// JPEG), on the first pair.
    pub photos_per_factor: usize,
    /// Largest tilt of the optical axis, degrees (paper: ±15°).
    pub max_tilt_deg: f64,
    /// Largest roll, degrees.
    pub max_roll_deg: f64,
    /// Master seed.
    pub seed: u64,
    /// Estimators to run, by name (see `runner::estimators`); empty = all.
    #[serde(default)]
    pub estimators: Vec<String>,
    /// One side of the critical distance per pair instead of both: the near side for the
    /// even pairs of `pairs`, the far side for the odd ones (so that across the matrix every
    /// camera and every screen is seen on both sides).
    #[serde(default)]
    pub alternate_sides: bool,
    /// External estimators run on every photo besides the built-in ones
    /// ([`crate::external`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub externals: Vec<crate::external::External>,
    /// Realism preset of every photo (the scene's top-level `realism` key; `lab` = the clean
    /// photo). A `phone` plan adds `realism="phone"` to every job's overrides, so the results
    /// and each photo's truth record it.
    #[serde(default, skip_serializing_if = "is_lab")]
    pub realism: moire_model::Realism,
}

fn is_lab(r: &moire_model::Realism) -> bool {
    *r == moire_model::Realism::Lab
}

impl PlanSpec {
    /// The 28 pairs of the paper's Tables 1 × 2 (screens S1–S4; the catalog's extra OLED screen
    /// S5 is the display-technology factor of §8.7, not part of Table 1).
    pub fn all_pairs() -> Vec<(String, String)> {
        let cat = Catalog::builtin();
        let mut v = Vec::new();
        for s in cat
            .screen_ids()
            .into_iter()
            .filter(|s| TABLE1_SCREENS.contains(&s.as_str()))
        {
            for c in cat.camera_ids() {
                v.push((s.clone(), c));
            }
        }
        v
    }

    /// The full bench: all 28 pairs, 12 distances per side, 2 poses each.
    pub fn full() -> PlanSpec {
        PlanSpec {
            pairs: Self::all_pairs(),
            distances_per_side: 12,
            photos_per_distance: 2,
            photos_per_factor: 6,
            max_tilt_deg: 15.0,
            max_roll_deg: 30.0,
            seed: 1,
            estimators: Vec::new(),
            alternate_sides: false,
            externals: Vec::new(),
            realism: moire_model::Realism::Lab,
        }
    }

    /// `--quick`: every pair at one distance on one side (alternating), no factor sweeps, and
    /// the main estimators only (the paper's pipeline and the full-model fit): 28 photos, ten
    /// minutes on two cores.
    pub fn quick() -> PlanSpec {
        PlanSpec {
            pairs: Self::all_pairs(),
            distances_per_side: 1,
            photos_per_distance: 1,
            photos_per_factor: 0,
            max_tilt_deg: 15.0,
            max_roll_deg: 30.0,
            seed: 1,
            estimators: vec!["paper".into(), "full".into()],
            alternate_sides: true,
            externals: Vec::new(),
            realism: moire_model::Realism::Lab,
        }
    }
}

/// Critical distance of a pair with the lens focused on the screen, mm
/// ([`moire_model::critical_distance_mm`]). The projected raster frequency of a focused thin
/// lens is linear in the distance, `f_p = c·(d − f)/(T_s·f)` cycles/px, so `f_m = |f_p − 1/P|`
/// vanishes at `d_c = f + T_s·f/(c·P)`.
pub fn critical_distance_mm(screen: &Screen, camera: &Camera) -> f64 {
    moire_model::critical_distance_mm(screen, camera, None)
}

/// Distance at which the fronto-parallel moiré frequency at the centre is `f_m` cycles/px, on
/// the near (`-1`) or far (`+1`) side of the critical distance: the chroma lattice's
/// fundamental `(n, m)` (cell `T`, [`Screen::lattice_pitch_um`]) projects to `|(n, m)|·f_p`
/// against the colour lattice point `|(n, m)|/P` of its direction, so
/// `f_p = 1/P ± f_m/|(n, m)|` (PenTile's diagonal fundamentals: `|(n, m)| = √2`).
pub fn distance_for_moire_mm(screen: &Screen, camera: &Camera, f_m: f64, side: f64) -> f64 {
    let f = camera.focal_length_mm;
    let c = camera.output_pitch_um() * 1e-3;
    let ts = screen.lattice_pitch_um() * 1e-3;
    let norm = screen.lattice_fundamental_norm();
    f + ts * f / c * (1.0 / camera.cfa_period_px() as f64 + side * f_m / norm)
}

/// The marker of the baseline sweep's ArUco photos: `DICT_4X4_50` id 0, 48 screen pixels per
/// module (the scene default; 59 mm on S1).
pub const ARUCO_CONTENT: &str = "aruco:0:48";

/// Moiré frequency band the sweep covers, cycles per pixel, for a Bayer camera (scaled by
/// `2/P` for other colour periods): from just off the critical distance to beyond the paper's
/// thumbnail limit.
pub const SWEEP_BAND_CPP: (f64, f64) = (0.015, 0.24);

/// Scene seed of job `idx` of a plan seeded `seed`.
pub(crate) fn job_seed(seed: u64, idx: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(idx as u64)
}

/// The bench's random pose number `key` of a run seeded `seed`: tilt of the optical axis
/// uniform in `[0, max_tilt_deg]` in a uniformly random direction, roll uniform in
/// `±max_roll_deg`. Returns `(yaw_deg, pitch_deg, roll_deg)`.
pub fn draw_pose(seed: u64, key: u64, max_tilt_deg: f64, max_roll_deg: f64) -> (f64, f64, f64) {
    let rnd = |draw: u64| moire_model::rng::uniform(seed, key, draw);
    let tilt = max_tilt_deg * rnd(1);
    let az = 2.0 * std::f64::consts::PI * rnd(2);
    (
        tilt * az.cos(),
        tilt * az.sin(),
        max_roll_deg * (2.0 * rnd(3) - 1.0),
    )
}

/// The content sweep's levels after the JPEG sweep (so the jobs before them keep their
/// indices): grey, the two-primary colours (magenta lights red and blue; cyan and yellow leave
/// one of them dark), checkerboards and stripes finer and coarser than the first levels' (2 to
/// 128 screen pixels), where the content's own spectrum overlaps the moiré band differently,
/// and a picture with a photograph's 1/f spectrum (`natural`, the last).
pub const LATER_CONTENTS: [&str; 9] = [
    "gray",
    "magenta",
    "cyan",
    "yellow",
    "checkerboard:16",
    "checkerboard:128",
    "stripes_h:2",
    "stripes_v:32",
    "natural",
];

/// Most poses a factor-sweep photo draws before it takes the last one with its roll set to 0
/// ([`jobs`]).
const FACTOR_POSE_DRAWS: u64 = 64;

/// The jobs of a plan, in index order.
///
/// Range-sweep photos take the pose drawn for their index ([`draw_pose`]), whatever moiré it
/// makes: the range report classes each photo by its truth moiré (in band or beyond). A
/// factor-sweep photo measures a factor, not the band: its pose is drawn again (draw `k` of
/// index `i` under key `i + k·2³²`) until the truth moiré at the image centre
/// ([`moire_render::centre_moire_cpp`]) lies inside the sweep band's top,
/// [`SWEEP_BAND_CPP`]`.1` (scaled for the colour period), as the paper's factor photos lay
/// inside each pair's working range. Roll is what moves it: at the sweeps' `f_m = 0.08`
/// (Bayer) a roll beyond about 23° turns the moiré past 0.24 cycles/px. After
/// [`FACTOR_POSE_DRAWS`] draws the last one is taken with its roll set to 0.
///
/// # Errors
/// An unknown screen or camera id, or a factor job that does not make a valid scene.
pub fn jobs(spec: &PlanSpec) -> Result<Vec<Job>, BenchError> {
    let cat = Catalog::builtin();
    let mut out = Vec::new();
    let realism = match spec.realism {
        moire_model::Realism::Lab => None,
        moire_model::Realism::Phone => Some("realism=\"phone\"".to_string()),
    };
    // `max_moire_cpp`: `None` for a range photo, the band's top for a factor photo.
    let push_with = |out: &mut Vec<Job>,
                     sweep,
                     s: &str,
                     c: &str,
                     d: f64,
                     content: &str,
                     brightness: f64,
                     overrides: &[&str],
                     max_moire_cpp: Option<f64>|
     -> Result<(), BenchError> {
        let idx = out.len();
        let job_with = |(yaw_deg, pitch_deg, roll_deg): (f64, f64, f64)| Job {
            index: idx,
            sweep,
            screen: s.into(),
            camera: c.into(),
            distance_mm: d,
            yaw_deg,
            pitch_deg,
            roll_deg,
            content: content.into(),
            brightness,
            seed: job_seed(spec.seed, idx),
            overrides: overrides
                .iter()
                .map(|o| o.to_string())
                .chain(realism.clone())
                .collect(),
        };
        let draw = |k: u64| {
            let key = idx as u64 + (k << 32);
            job_with(draw_pose(
                spec.seed,
                key,
                spec.max_tilt_deg,
                spec.max_roll_deg,
            ))
        };
        let mut job = draw(0);
        if let Some(hi) = max_moire_cpp {
            let mut k = 0;
            while moire_render::centre_moire_cpp(&crate::runner::scene(&job)?) > hi {
                k += 1;
                if k == FACTOR_POSE_DRAWS {
                    job.roll_deg = 0.0;
                    break;
                }
                job = draw(k);
            }
        }
        out.push(job);
        Ok(())
    };
    for (pair, (s, c)) in spec.pairs.iter().enumerate() {
        let screen = cat.screen(s).map_err(BenchError::Device)?;
        let camera = cat.camera(c).map_err(BenchError::Device)?;
        let scale = 2.0 / camera.cfa_period_px() as f64;
        let (lo, hi) = (SWEEP_BAND_CPP.0 * scale, SWEEP_BAND_CPP.1 * scale);
        let sides: &[f64] = match (spec.alternate_sides, pair % 2) {
            (false, _) => &[-1.0, 1.0],
            (true, 0) => &[-1.0],
            (true, _) => &[1.0],
        };
        for &side in sides {
            for k in 0..spec.distances_per_side {
                // Midpoints of equal steps in moiré frequency (linear in distance).
                let t = (k as f64 + 0.5) / spec.distances_per_side as f64;
                let fm = lo + (hi - lo) * t;
                let d = distance_for_moire_mm(&screen, &camera, fm, side);
                if d <= 3.0 * camera.focal_length_mm {
                    continue;
                }
                for _ in 0..spec.photos_per_distance {
                    push_with(&mut out, Sweep::Range, s, c, d, "white", 1.0, &[], None)?;
                }
            }
        }
    }
    // Factor sweeps on the first pair, on the far side at a comfortable moiré frequency.
    if let Some((s, c)) = spec.pairs.first() {
        let screen = cat.screen(s).map_err(BenchError::Device)?;
        let camera = cat.camera(c).map_err(BenchError::Device)?;
        let period = camera.cfa_period_px() as f64;
        let band_top_cpp = SWEEP_BAND_CPP.1 * 2.0 / period;
        // The sweeps' moiré frequency: 0.08 cycles/px on a Bayer camera.
        let fm = 0.08 * 2.0 / period;
        let d = distance_for_moire_mm(&screen, &camera, fm, 1.0);
        // One factor level: `photos_per_factor` photos of the first pair.
        let level = |out: &mut Vec<Job>,
                     sweep,
                     d: f64,
                     content: &str,
                     brightness: f64,
                     overrides: &[&str]|
         -> Result<(), BenchError> {
            for _ in 0..spec.photos_per_factor {
                let top = Some(band_top_cpp);
                push_with(out, sweep, s, c, d, content, brightness, overrides, top)?;
            }
            Ok(())
        };
        for b in [1.0, 0.7, 0.4, 0.1] {
            level(&mut out, Sweep::Brightness, d, "white", b, &[])?;
        }
        for content in [
            "white",
            "red",
            "green",
            "blue",
            "stripes_h:8",
            "stripes_v:8",
            "checkerboard:64",
            "gradient",
        ] {
            level(&mut out, Sweep::Content, d, content, 1.0, &[])?;
        }
        for lux in ["0", "20", "500"] {
            let key = format!("light.ambient_lux={lux}");
            level(&mut out, Sweep::Light, d, "white", 1.0, &[&key])?;
        }
        // Fig. 19: a PWM-dimmed backlight (240 Hz, 40 % duty) against DC dimming at the same
        // brightness, at three shutter speeds.
        for ms in ["1.0", "4.0", "16.0"] {
            let t = format!("sensor.exposure_ms={ms}");
            for dimming in ["\"dc\"", "\"pwm\""] {
                let dim = format!("screen.dimming={dimming}");
                let keys = [dim.as_str(), "screen.pwm_frequency_hz=240.0", &t];
                level(&mut out, Sweep::Display, d, "white", 0.4, &keys)?;
            }
        }
        // The classical baselines, near and far of the critical distance: photos of a
        // checkerboard, then photos of an ArUco marker at the same poses (the moiré estimators
        // run on both).
        let first = out.len();
        for side in [-1.0, 1.0] {
            let d = distance_for_moire_mm(&screen, &camera, fm, side);
            level(&mut out, Sweep::Baseline, d, "checkerboard:64", 1.0, &[])?;
        }
        for k in first..out.len() {
            let idx = out.len();
            out.push(Job {
                index: idx,
                content: ARUCO_CONTENT.into(),
                seed: job_seed(spec.seed, idx),
                ..out[k].clone()
            });
        }
        // Sweeps added later come last, so the jobs above keep their indices, poses and seeds
        // (and a stored run's photos).
        level(&mut out, Sweep::Content, d, "game", 1.0, &[])?;
        for quality in ["92", "75"] {
            let q = format!("isp.jpeg_quality={quality}");
            let keys = ["isp.jpeg=true", "isp.chroma_subsampling=\"420\"", &q];
            level(&mut out, Sweep::Jpeg, d, "white", 1.0, &keys)?;
        }
        for content in LATER_CONTENTS {
            level(&mut out, Sweep::Content, d, content, 1.0, &[])?;
        }
    }
    Ok(out)
}
