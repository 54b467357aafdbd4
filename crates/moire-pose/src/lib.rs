//! # moire-pose
//!
//! The MoiréPose estimator (MobiCom 2022, `shared/paper/moirepose.md` §5–§7): the camera's
//! 6-DoF pose relative to the screen's virtual origin from the moiré that the camera's colour
//! filter array (CFA) makes with the projected screen raster.
//!
//! Pipeline ([`estimate`]), each step its own function:
//! 1. [`image_ops::centre_part`] (§5.1) and the analysis channel ([`image_ops::Channel`]; the
//!    moiré is chromatic, so the default picks the chroma signal with the strongest peak), with
//!    the paper's optional enhancement [`image_ops::enhance_paper`].
//! 2. [`spectrum`]: Hann-windowed FFT, adaptive binarisation into impulse clusters, sub-bin
//!    refinement on the continuous DTFT ([`spectrum::refine_peak`]).
//! 3. The two clusters `C_v` (X raster, vertical splines) and `C_h` (Y raster, horizontal
//!    splines); the Eq. 14 ambiguity and the X/Y identity resolved by a working-range rule
//!    ([`BranchRule`]) and the measured B-vs-R colour phase ([`geometry::expected_phases_deg`]).
//! 4. POIs `I_U I_D I_L I_R` on the centre part's boundary with their ROIs; distances by Eq. 9
//!    (vector form, thin-lens corrected); multilateration Eq. 10 ([`geometry::multilaterate`]).
//! 5. Roll (Eq. 12, closed form), `u` by Rodrigues (Eq. 13), `v = w × u`.
//! 6. Thumbnail range extension (§6.3, [`thumbnail`]).
//! 7. Optional full-model fit of distance, tilts and roll to local moiré vectors ([`full`]).
//!
//! Conventions: screen frame origin at the active-area centre, X right, Y up, Z toward the
//! viewer, mm; camera frame OpenCV; `(u, v, w) = (x_cv, −y_cv, −z_cv)` in screen axes; image
//! pixel centres at integer `(col, row)`, row down; the photo is assumed to be the full frame or a
//! centred crop (principal point at the image centre). Roll sign as `moire_model::Pose`: positive
//! roll turns `u` toward `v`; for such a roll the raster appears rotated by `−roll` on the
//! displayed image (see [`geometry`]).
//!
//! Confidence (heuristic, in [0, 1]): product of an SNR term `clamp(log10(SNR_min/min_snr)/2, 0,
//! 1)`, a consistency term `exp(−(r/(0.01·d))²)` with `r` the multilateration residual, and a
//! colour term (1 if the colour phase agrees with the chosen branch, 0.7 if inconclusive, 0.4 if
//! it disagrees); in full mode also `exp(−(rms/0.002)²)` of the frequency residual.
#![deny(missing_docs)]

pub mod diagnostics;
pub mod errors;
pub mod full;
pub mod geometry;
pub mod image_ops;
pub mod spectrum;
pub mod thumbnail;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;

use image::RgbImage;
use moire_model::{Axes, Camera, Screen};
use serde::Serialize;

pub use diagnostics::Diagnostics;
pub use errors::EstimateError;
pub use image_ops::{Channel, Rect, centre_part, decode_photo};

use diagnostics::{BranchCandidate, BranchReport, ColourPhaseReport, PeakReport, PoiReport};
use errors::finite;
use geometry::{Optics, Side};
use image_ops::Plane;
use spectrum::{Cluster, Prepared};

/// Which estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The paper's method: four POI distances, multilateration, roll from the centre.
    #[default]
    Paper,
    /// The paper's method as initial value, then a least-squares fit of distance, two tilts and
    /// roll to the local moiré vectors of a grid of ROIs (a screen→image homography).
    Full,
}

/// How to resolve the near/far ambiguity of Eq. 14 (and which cluster is which raster).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BranchRule {
    /// Assume `d < d_c` (the paper's choice, §9).
    #[default]
    Near,
    /// Assume `d > d_c`.
    Far,
    /// Take the hypothesis whose distance lies in `[min_mm, max_mm]`.
    RangeMm {
        /// Lower end of the working range, mm.
        min_mm: f64,
        /// Upper end, mm.
        max_mm: f64,
    },
    /// Decide by the B-vs-R colour phase of the X-raster moiré; falls back to `Near` when the
    /// phase is inconclusive (symmetric layout, or measurement matching no hypothesis).
    ColourPhase,
}

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimateOptions {
    /// Estimator.
    pub mode: Mode,
    /// Thumbnail range extension (§6.3) for moiré above `max_direct_frac · f_c`. When off,
    /// such moiré is [`EstimateError::OutOfBand`].
    pub thumbnail: bool,
    /// Thin-lens correction: the image distance `v = f·d/(d − f)` of a phone focused on the
    /// screen instead of the paper's `f`.
    pub lens_correction: bool,
    /// Sub-bin frequency refinement (off: FFT grid with parabolic interpolation).
    pub subbin: bool,
    /// Convert each POI's depth (what Eq. 8 measures) to the length of its ray,
    /// `Z·√(1 + ρ²/f_px²)`, before Eq. 10 (the paper uses the depth; at its POI spacing that
    /// biases the distance by ≈ 1.3 %).
    pub ray_correction: bool,
    /// Analysis channel ([`Channel::Auto`]: strongest peak among the candidates).
    pub channel: Channel,
    /// Apply the paper's enhancement chain (§5.1) before the FFT.
    pub enhance: bool,
    /// Near/far rule.
    pub branch: BranchRule,
    /// Use the colour phase to tell the X-raster cluster from the Y-raster one when it is
    /// conclusive (otherwise: the hypothesis with the smallest roll).
    pub colour_identification: bool,
    /// Minimum peak-to-background power ratio of a moiré peak.
    pub min_snr: f64,
    /// Cycles of moiré an ROI should span (ROI side = cycles / f, clamped).
    pub roi_cycles: f64,
    /// Smallest ROI side, px (clamped to the centre part's side).
    pub roi_min_side_px: u32,
    /// Fewest moiré cycles across the centre part (sets the band's low edge).
    pub min_cycles: f64,
    /// Upper band edge for direct measurement, fraction of `f_c` (paper: 0.15 cycles/px for
    /// Bayer = 0.3·f_c).
    pub max_direct_frac: f64,
    /// Upper band edge with the thumbnail method, fraction of `f_c` (must stay below the
    /// colour lattice's Nyquist 0.5·f_c).
    pub max_thumbnail_frac: f64,
    /// Full mode: ROIs per side of the grid.
    pub full_grid: usize,
    /// Full mode: side of the ROI grid as a fraction of the image's short side.
    pub full_extent_frac: f64,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            mode: Mode::Paper,
            thumbnail: true,
            lens_correction: true,
            subbin: true,
            ray_correction: true,
            channel: Channel::Auto,
            enhance: false,
            branch: BranchRule::Near,
            colour_identification: true,
            min_snr: 40.0,
            roi_cycles: 16.0,
            roi_min_side_px: 128,
            min_cycles: 6.0,
            max_direct_frac: 0.3,
            max_thumbnail_frac: 0.45,
            full_grid: 5,
            full_extent_frac: 0.6,
        }
    }
}

impl EstimateOptions {
    /// The paper as printed: pinhole of focal length `f`, POI depths used as distances,
    /// enhancement on, grid-bin frequencies.
    pub fn paper_literal() -> Self {
        EstimateOptions {
            lens_correction: false,
            ray_correction: false,
            enhance: true,
            subbin: false,
            ..Default::default()
        }
    }

    fn validate(&self) -> Result<(), EstimateError> {
        let bad = |option: &'static str, message: &str| {
            Err(EstimateError::InvalidOption {
                option,
                message: message.into(),
            })
        };
        if !(self.min_snr.is_finite() && self.min_snr > 1.0) {
            return bad("min_snr", "must be a finite ratio > 1");
        }
        if !(self.roi_cycles.is_finite() && self.roi_cycles >= 2.0) {
            return bad("roi_cycles", "must be ≥ 2");
        }
        if !(self.min_cycles.is_finite() && self.min_cycles >= 1.0) {
            return bad("min_cycles", "must be ≥ 1");
        }
        if !(self.max_direct_frac > 0.0
            && self.max_direct_frac <= self.max_thumbnail_frac
            && self.max_thumbnail_frac < 0.5)
        {
            return bad(
                "max_direct_frac",
                "need 0 < max_direct_frac ≤ max_thumbnail_frac < 0.5",
            );
        }
        if self.full_grid < 2 || !(self.full_extent_frac > 0.0 && self.full_extent_frac <= 1.0) {
            return bad(
                "full_grid",
                "need full_grid ≥ 2 and 0 < full_extent_frac ≤ 1",
            );
        }
        if let BranchRule::RangeMm { min_mm, max_mm } = self.branch
            && !(min_mm.is_finite() && max_mm.is_finite() && min_mm < max_mm)
        {
            return bad("branch", "range needs finite min_mm < max_mm");
        }
        Ok(())
    }
}

/// The estimated pose and how it was obtained.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseEstimate {
    /// Camera optical centre relative to the virtual origin, screen axes, mm.
    pub position_mm: [f64; 3],
    /// Camera axes `u, v, w` in screen axes.
    pub axes: Axes,
    /// Distance from the optical centre to the virtual origin, mm.
    pub distance_mm: f64,
    /// Roll about the optical axis (moire_model::Pose convention), degrees.
    pub roll_deg: f64,
    /// Yaw of the optical axis (moire_model::Pose convention), degrees.
    pub yaw_deg: f64,
    /// Pitch of the optical axis (moire_model::Pose convention), degrees.
    pub pitch_deg: f64,
    /// Estimator used.
    pub mode: Mode,
    /// What was measured and decided.
    pub diagnostics: Diagnostics,
}

/// Smallest accepted short side of the photo, px (centre part ≥ 64 px).
pub const MIN_IMAGE_SIDE_PX: u32 = 192;

/// Estimates the camera pose from a photo of the screen.
///
/// # Errors
/// [`EstimateError::ImageTooSmall`], [`EstimateError::InvalidDevice`],
/// [`EstimateError::InvalidOption`], [`EstimateError::NoMoire`], [`EstimateError::OutOfBand`],
/// [`EstimateError::Inconsistent`], [`EstimateError::NonFinite`], [`EstimateError::Solver`].
pub fn estimate(
    image: &RgbImage,
    camera: &Camera,
    screen: &Screen,
    options: &EstimateOptions,
) -> Result<PoseEstimate, EstimateError> {
    options.validate()?;
    camera
        .validate()
        .map_err(|(field, message)| EstimateError::InvalidDevice {
            device: "camera",
            field,
            message,
        })?;
    screen
        .validate()
        .map_err(|(field, message)| EstimateError::InvalidDevice {
            device: "screen",
            field,
            message,
        })?;
    let (w, h) = image.dimensions();
    if w.min(h) < MIN_IMAGE_SIDE_PX {
        return Err(EstimateError::ImageTooSmall {
            width_px: w,
            height_px: h,
            min_side_px: MIN_IMAGE_SIDE_PX,
        });
    }
    let optics = Optics::new(camera, screen);
    let fc = optics.cfa_frequency();
    let centre = centre_part(w, h);
    let principal = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let mut notes = Vec::new();

    // Step 1: centre part, channel.
    let rgb = image_ops::rgb_planes(image, centre);
    let band_lo = options.min_cycles / centre.width as f64;
    let band_hi = options.max_thumbnail_frac * fc;
    let (channel, channel_scores) = select_channel(&rgb, options.channel, band_lo, band_hi);
    let planes = analysis_planes(&rgb, channel, options.enhance);

    // Step 2–3: spectrum of the centre part, the two clusters.
    let centre_meas = measure_centre(&planes, options, band_lo, fc, &mut notes)?;
    let prep_rb = spectrum::prepare(&[rgb[0].clone(), rgb[2].clone()]);
    let expected = geometry::expected_phases_deg(camera, screen);
    let (branch, colour) = resolve_branch(&centre_meas, &prep_rb, expected, &optics, options)?;
    let chosen = branch.candidates[branch.chosen];
    let (k_x, k_y) = (chosen.k_x, chosen.k_y);

    // Distance at the centre (smaller singular value of the projected raster frequencies).
    let gx = optics.lattice_x();
    let gy = optics.lattice_y();
    let fpx = [gx[0] - k_x[0], gx[1] - k_x[1]];
    let fpy = [gy[0] - k_y[0], gy[1] - k_y[1]];
    let (smin, smax) = geometry::centre_singular_values(fpx, fpy);
    let (d0, v) = optics.focused_distance_mm(smin, options.lens_correction);
    finite(d0, "centre distance")?;
    finite(v, "image distance")?;
    let f_px = optics.focal_px(v);
    let sigma_f0 = centre_meas.sigma_f_a.max(centre_meas.sigma_f_b);
    let k_to_mm = v * optics.screen_pitch_mm / optics.pixel_pitch_mm;
    let centre_sigma = if options.lens_correction {
        optics.focal_length_mm * optics.screen_pitch_mm / optics.pixel_pitch_mm * sigma_f0
    } else {
        k_to_mm * sigma_f0
    };
    let centre_tilt_deg = (smin / smax).clamp(-1.0, 1.0).acos().to_degrees();

    // Roll from both vectors (Eq. 12 in vector form), SNR-weighted circular mean.
    let roll_x = geometry::roll_from_moire_x(k_x, fc);
    let roll_y = geometry::roll_from_moire_y(k_y, fc);
    let (wa, wb) = (centre_meas.snr_for(k_x), centre_meas.snr_for(k_y));
    let roll = (wa * roll_x.sin() + wb * roll_y.sin()).atan2(wa * roll_x.cos() + wb * roll_y.cos());
    finite(roll, "roll")?;

    // Step 4: POIs and their distances.
    let side_c = centre.width as f64;
    let rho = side_c / 2.0;
    let pois_px = [
        ("I_U", [principal[0], principal[1] - rho], false),
        ("I_D", [principal[0], principal[1] + rho], false),
        ("I_L", [principal[0] - rho, principal[1]], true),
        ("I_R", [principal[0] + rho, principal[1]], true),
    ];
    let mut pois = Vec::new();
    let mut screen_pts = Vec::new();
    let mut dists = Vec::new();
    for (name, px, horizontal) in pois_px {
        // I_L, I_R: C_h (Y raster, unaffected by left/right perspective); I_U, I_D: C_v.
        let (k_pred, lattice, cluster) = if horizontal {
            (k_y, gy, "C_h")
        } else {
            (k_x, gx, "C_v")
        };
        let roi_side = roi_side_px(k_pred, options, centre.width);
        let rect = Rect::centred_clipped(px[0], px[1], roi_side, w, h).ok_or(
            EstimateError::ImageTooSmall {
                width_px: w,
                height_px: h,
                min_side_px: MIN_IMAGE_SIDE_PX,
            },
        )?;
        let peak = measure_local(
            image,
            rect,
            channel,
            options,
            k_pred,
            band_hi,
            &format!("ROI {name}"),
        )?;
        let f_p = geometry::projected_from_moire(peak.k, lattice);
        let depth = optics.depth_mm(f_p, v);
        let c = rect.centre();
        let rho_i = ((c[0] - principal[0]).powi(2) + (c[1] - principal[1]).powi(2)).sqrt();
        let ray = if options.ray_correction {
            (1.0 + (rho_i / f_px).powi(2)).sqrt()
        } else {
            1.0
        };
        let dist = finite(depth * ray, "POI distance")?;
        // S_i: the paper's cross (0, ±a), (±a, 0), a = d0·ρ/f_px, turned by the roll so that it
        // follows the image directions it was sampled along.
        let a = d0 * rho_i / f_px;
        let dir_img = [
            (c[0] - principal[0]) / rho_i.max(1e-9),
            (c[1] - principal[1]) / rho_i.max(1e-9),
        ];
        // Image (col, row) direction → screen (X, Y) for roll θ: col → (cos θ, sin θ), row → (sin θ, −cos θ).
        let (s, co) = roll.sin_cos();
        let sx = dir_img[0] * co + dir_img[1] * s;
        let sy = dir_img[0] * s - dir_img[1] * co;
        let sp = [a * sx, a * sy, 0.0];
        screen_pts.push(sp);
        dists.push(dist);
        pois.push(PoiReport {
            name: name.into(),
            pixel: c,
            roi: rect,
            cluster: cluster.into(),
            peak,
            depth_mm: depth,
            distance_mm: dist,
            sigma_distance_mm: k_to_mm * peak.sigma_f_cyc_per_px * ray,
            screen_point_mm: sp,
        });
    }
    let (p, ml_residual) = geometry::multilaterate(&screen_pts, &dists, [0.0, 0.0, d0])?;
    let dist = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    finite(dist, "camera distance")?;
    let wv = [p[0] / dist, p[1] / dist, p[2] / dist];

    // Step 5: posture.
    let axes = geometry::axes_from_w_and_roll(wv, roll)?;
    let theta_m = (-k_x[1]).atan2(k_x[0]);
    let roll_eq12 = geometry::roll_from_eq12(theta_m, optics.projected_frequency(dist, v), fc)
        .ok()
        .map(f64::to_degrees);

    let mut diag = Diagnostics {
        image_size_px: [w, h],
        centre_part: centre,
        channel,
        channel_scores,
        enhanced: options.enhance,
        band_cyc_per_px: [
            band_lo,
            if options.thumbnail {
                band_hi
            } else {
                options.max_direct_frac * fc
            },
        ],
        centre_x: centre_meas.report(k_x),
        centre_y: centre_meas.report(k_y),
        centre_clusters: centre_meas.clusters.clone(),
        thumbnail: centre_meas.thumbnail.clone(),
        colour_phase: colour,
        branch,
        image_distance_mm: v,
        critical_distance_mm: optics.critical_distance_mm(options.lens_correction),
        centre_distance_mm: d0,
        centre_sigma_distance_mm: centre_sigma,
        centre_tilt_deg,
        pois,
        multilateration_residual_mm: ml_residual,
        roll_eq12_deg: roll_eq12,
        roll_vectors_deg: [roll_x.to_degrees(), roll_y.to_degrees()],
        full: None,
        confidence: 0.0,
        notes,
    };

    let (position_mm, axes, distance_mm, roll_deg, yaw_deg, pitch_deg) = match options.mode {
        Mode::Paper => {
            let pitch = wv[1].clamp(-1.0, 1.0).asin().to_degrees();
            let yaw = wv[0].atan2(wv[2]).to_degrees();
            (p, axes, dist, roll.to_degrees(), yaw, pitch)
        }
        Mode::Full => {
            let init = moire_model::Pose {
                target_mm: [0.0, 0.0],
                distance_mm: dist,
                yaw_deg: wv[0].atan2(wv[2]).to_degrees(),
                pitch_deg: wv[1].clamp(-1.0, 1.0).asin().to_degrees(),
                roll_deg: roll.to_degrees(),
            };
            let (pose, report) = full::fit(image, camera, &optics, options, channel, init)?;
            diag.full = Some(report);
            let pos = pose.camera_position_rel_mm();
            (
                pos.into(),
                pose.axes(),
                pose.distance_mm,
                pose.roll_deg,
                pose.yaw_deg,
                pose.pitch_deg,
            )
        }
    };
    for v in position_mm {
        finite(v, "position")?;
    }
    diag.confidence = confidence(&diag, options, distance_mm);
    Ok(PoseEstimate {
        position_mm,
        axes,
        distance_mm,
        roll_deg,
        yaw_deg,
        pitch_deg,
        mode: options.mode,
        diagnostics: diag,
    })
}

/// Heuristic confidence (see the crate docs).
fn confidence(d: &Diagnostics, options: &EstimateOptions, distance_mm: f64) -> f64 {
    let snr_min = d
        .pois
        .iter()
        .map(|p| p.peak.snr)
        .chain([d.centre_x.snr, d.centre_y.snr])
        .fold(f64::INFINITY, f64::min);
    let s_snr = ((snr_min / options.min_snr).log10() / 2.0).clamp(0.0, 1.0);
    let s_cons = (-(d.multilateration_residual_mm / (0.01 * distance_mm)).powi(2)).exp();
    let s_col = match d.colour_phase.indicated_side {
        Some(side) if d.colour_phase.conclusive => {
            if side == d.branch.side {
                1.0
            } else {
                0.4
            }
        }
        _ => 0.7,
    };
    let s_full = d.full.as_ref().map_or(1.0, |f| {
        (-(f.residual_rms_cyc_per_px / 0.002).powi(2)).exp()
    });
    let c = s_snr * s_cons * s_col * s_full;
    if c.is_finite() { c } else { 0.0 }
}

/// Chooses the analysis channel: for [`Channel::Auto`] the candidate whose two moiré clusters
/// (strongest and its ≈ 90° partner) have the highest smaller peak-to-background ratio (FFTs of R, G, B once; candidates are
/// linear combinations of them). Returns the channel and the score of each candidate.
pub fn select_channel(
    rgb: &[Plane; 3],
    requested: Channel,
    band_lo: f64,
    band_hi: f64,
) -> (Channel, Vec<(Channel, f64)>) {
    if requested != Channel::Auto {
        return (requested, Vec::new());
    }
    let prep = spectrum::prepare(rgb);
    let (nx, ny) = (prep.width, prep.height);
    let ffts: Vec<_> = prep
        .planes
        .iter()
        .map(|p| spectrum::fft2(p, nx, ny))
        .collect();
    let mut scores = Vec::new();
    for ch in Channel::CANDIDATES {
        let mut power = vec![0.0; nx * ny];
        for wt in ch.weights() {
            for (i, a) in power.iter_mut().enumerate() {
                let c = ffts[0][i] * wt[0] + ffts[1][i] * wt[1] + ffts[2][i] * wt[2];
                *a += c.norm_sqr();
            }
        }
        let grid = spectrum::PowerGrid {
            nx,
            ny,
            power,
            noise_floor: prep.noise_floor_power(),
        };
        let s = spectrum::find_clusters(&grid, band_lo, band_hi, 4.0);
        scores.push((ch, pair_score(&s.clusters)));
    }
    let best = scores
        .iter()
        .copied()
        .fold((Channel::ChromaPair, f64::NEG_INFINITY), |b, s| {
            if s.1 > b.1 { s } else { b }
        });
    (best.0, scores)
}

/// Score of a cluster list for channel selection: the smaller SNR of the strongest cluster and
/// its best partner (≈ 90° away, similar magnitude), so that a channel in which one raster's
/// moiré cancels (R+B for the Y raster of an RGB stripe, whose R and B moiré are in antiphase)
/// is not chosen.
fn pair_score(clusters: &[Cluster]) -> f64 {
    let Some(a) = clusters.first() else {
        return 0.0;
    };
    let fa = a.k[0].hypot(a.k[1]);
    let b = clusters.iter().skip(1).find(|c| {
        let f = c.k[0].hypot(c.k[1]);
        line_angle_deg(c.k, a.k) > 60.0 && f > 0.6 * fa && f < fa / 0.6
    });
    b.map_or(0.0, |b| a.snr.min(b.snr))
}

/// The analysis planes of a region: the channel's combinations, optionally enhanced.
pub fn analysis_planes(rgb: &[Plane; 3], channel: Channel, enhance: bool) -> Vec<Plane> {
    let planes = channel.planes(rgb);
    if enhance {
        planes.iter().map(image_ops::enhance_paper).collect()
    } else {
        planes
    }
}

/// ROI side (px) for a moiré of vector `k`: enough for `roi_cycles` cycles, at least
/// `roi_min_side_px`, at most the centre part's side (the paper's tentative ROI). The paper's
/// `R' = 4f'` (Nyquist with margin) would give too few cycles for a sub-bin estimate.
pub fn roi_side_px(k: [f64; 2], options: &EstimateOptions, centre_side_px: u32) -> u32 {
    let f = (k[0] * k[0] + k[1] * k[1]).sqrt().max(1e-6);
    let want = (options.roi_cycles / f).ceil();
    let lo = options.roi_min_side_px.min(centre_side_px) as f64;
    want.clamp(lo, centre_side_px as f64) as u32
}

/// Canonical member of `±k`: `k_col > 0`, or `k_col = 0` and `k_row > 0`.
fn canonical(k: [f64; 2]) -> [f64; 2] {
    if k[0] < 0.0 || (k[0] == 0.0 && k[1] < 0.0) {
        [-k[0], -k[1]]
    } else {
        k
    }
}

/// The two refined centre clusters.
struct CentreMeasurement {
    k_a: [f64; 2],
    k_b: [f64; 2],
    snr_a: f64,
    snr_b: f64,
    sigma_f_a: f64,
    sigma_f_b: f64,
    clusters: Vec<Cluster>,
    thumbnail: Option<(thumbnail::ThumbnailRatio, Vec<thumbnail::ThumbnailPeak>)>,
}

impl CentreMeasurement {
    fn is_a(&self, k: [f64; 2]) -> bool {
        let da = geometry::dist2(canonical(k), self.k_a);
        let db = geometry::dist2(canonical(k), self.k_b);
        da <= db
    }
    fn snr_for(&self, k: [f64; 2]) -> f64 {
        if self.is_a(k) { self.snr_a } else { self.snr_b }
    }
    fn report(&self, k: [f64; 2]) -> PeakReport {
        let (snr, sigma) = if self.is_a(k) {
            (self.snr_a, self.sigma_f_a)
        } else {
            (self.snr_b, self.sigma_f_b)
        };
        peak_report(k, snr, sigma)
    }
}

fn peak_report(k: [f64; 2], snr: f64, sigma: f64) -> PeakReport {
    PeakReport {
        k,
        f_cyc_per_px: (k[0] * k[0] + k[1] * k[1]).sqrt(),
        theta_deg: (-k[1]).atan2(k[0]).to_degrees(),
        snr,
        sigma_f_cyc_per_px: sigma,
    }
}

/// Angle in degrees between the lines of `a` and `b` (0–90).
fn line_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let d =
        (a[0] * b[0] + a[1] * b[1]).abs() / ((a[0].hypot(a[1])) * (b[0].hypot(b[1]))).max(1e-300);
    d.clamp(0.0, 1.0).acos().to_degrees()
}

/// Spectrum of the centre part, its two moiré clusters, thumbnail path if needed.
fn measure_centre(
    planes: &[Plane],
    options: &EstimateOptions,
    band_lo: f64,
    fc: f64,
    notes: &mut Vec<String>,
) -> Result<CentreMeasurement, EstimateError> {
    let side = planes.first().map_or(0, |p| p.width.min(p.height));
    let band_direct = options.max_direct_frac * fc;
    let band_ext = options.max_thumbnail_frac * fc;
    let prep = spectrum::prepare(planes);
    let grid = spectrum::power_grid(&prep);
    let search = spectrum::find_clusters(&grid, band_lo, band_ext, 4.0);
    let bg = search.background_power;
    let best_snr = search.clusters.first().map_or(0.0, |c| c.snr);
    if best_snr < options.min_snr {
        // Is there a strong peak below the band (too close to the critical distance)?
        let low = spectrum::find_clusters(&grid, 1.5 / side.max(1) as f64, band_lo, 4.0);
        if let Some(c) = low.clusters.first()
            && c.snr >= options.min_snr
        {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: c.k[0].hypot(c.k[1]),
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_ext,
            });
        }
        return Err(EstimateError::NoMoire {
            region: "centre part".into(),
            best_snr,
            min_snr: options.min_snr,
        });
    }
    let a = search.clusters[0];
    let mut candidates: Vec<[f64; 2]> = search.clusters.iter().map(|c| c.k).collect();
    let mut thumb = None;
    let fa = a.k[0].hypot(a.k[1]);
    if fa > band_direct {
        if !options.thumbnail {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: fa,
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_direct,
            });
        }
        let ratio = thumbnail::thumbnail_ratio(planes, 0.2, 0.95);
        let peaks = thumbnail::recover_peaks(planes, &ratio, &prep, band_lo, band_ext, 4);
        if peaks.is_empty() {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: fa,
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_direct,
            });
        }
        notes.push(format!("moiré at {fa:.4} cycles/px is above the direct band ({band_direct:.4}); thumbnail δ = {:.3}", ratio.delta));
        candidates = peaks.iter().map(|p| canonical(p.k)).collect();
        thumb = Some((ratio, peaks));
    }
    let refine = |k: [f64; 2]| {
        if options.subbin {
            spectrum::refine_peak(&prep, k).k
        } else {
            k
        }
    };
    let k_a = canonical(refine(candidates[0]));
    // Partner: the strongest other cluster about 90° away with a similar magnitude.
    let fa = k_a[0].hypot(k_a[1]);
    let partner = candidates.iter().skip(1).copied().find(|k| {
        let f = k[0].hypot(k[1]);
        let ang = line_angle_deg(*k, k_a);
        ang > 60.0 && f > 0.6 * fa && f < 1.0 / 0.6 * fa
    });
    let start_b = match partner {
        Some(k) => k,
        None => {
            notes.push("second cluster predicted from the first (partner reflection)".into());
            canonical(geometry::partner(k_a))
        }
    };
    let k_b = canonical(if options.subbin {
        spectrum::refine_peak(&prep, start_b).k
    } else {
        start_b
    });
    let (pa, pb) = (
        spectrum::power_at(&prep, k_a),
        spectrum::power_at(&prep, k_b),
    );
    let (snr_a, snr_b) = (pa / bg.max(1e-300), pb / bg.max(1e-300));
    if snr_b < options.min_snr / 4.0
        || geometry::dist2(k_a, k_b) < 1e-9
        || line_angle_deg(k_a, k_b) < 45.0
    {
        return Err(EstimateError::Inconsistent(format!(
            "no second moiré cluster ~90° from {k_a:?} (SNR {snr_b:.1})"
        )));
    }
    Ok(CentreMeasurement {
        k_a,
        k_b,
        snr_a,
        snr_b,
        sigma_f_a: spectrum::crb_sigma_frequency(&prep, snr_a),
        sigma_f_b: spectrum::crb_sigma_frequency(&prep, snr_b),
        clusters: search.clusters,
        thumbnail: thumb,
    })
}

/// Measures the moiré vector near `k_pred` in the ROI `rect`: FFT, the strongest bin within
/// `0.4·|k_pred| + 4 bins` of the prediction, then sub-bin refinement.
/// A moiré coarser than `options.min_cycles` across the ROI is [`EstimateError::OutOfBand`]
/// (`band_hi` is only reported).
pub(crate) fn measure_local(
    image: &RgbImage,
    rect: Rect,
    channel: Channel,
    options: &EstimateOptions,
    k_pred: [f64; 2],
    band_hi: f64,
    region: &str,
) -> Result<PeakReport, EstimateError> {
    let rgb = image_ops::rgb_planes(image, rect);
    let planes = analysis_planes(&rgb, channel, options.enhance);
    let prep = spectrum::prepare(&planes);
    let grid = spectrum::power_grid(&prep);
    let (nx, ny) = (grid.nx, grid.ny);
    let f_pred = k_pred[0].hypot(k_pred[1]);
    let radius = 0.4 * f_pred + 4.0 / nx.min(ny) as f64;
    let mut best = (f64::NEG_INFINITY, k_pred);
    let mut band = Vec::new();
    let lo = 2.0 / nx.min(ny) as f64;
    for j in 0..ny {
        for i in 0..nx {
            let k = [
                spectrum::bin_frequency(i, nx),
                spectrum::bin_frequency(j, ny),
            ];
            let p = grid.power[j * nx + i];
            let m = k[0].hypot(k[1]);
            if m >= lo {
                band.push(p);
            }
            if geometry::dist2(k, k_pred) <= radius && m >= lo && p > best.0 {
                best = (p, k);
            }
        }
    }
    band.sort_by(f64::total_cmp);
    let bg = band
        .get(band.len() / 2)
        .copied()
        .unwrap_or(0.0)
        .max(grid.noise_floor)
        .max(1e-300);
    let k = if options.subbin {
        spectrum::refine_peak(&prep, best.1).k
    } else {
        best.1
    };
    let power = spectrum::power_at(&prep, k);
    let snr = power / bg;
    let f = k[0].hypot(k[1]);
    let f_lo = options.min_cycles / nx.min(ny) as f64;
    if f < f_lo && snr >= options.min_snr {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: f,
            min_cyc_per_px: f_lo,
            max_cyc_per_px: band_hi,
        });
    }
    if snr.is_nan() || snr < options.min_snr {
        return Err(EstimateError::NoMoire {
            region: region.into(),
            best_snr: snr,
            min_snr: options.min_snr,
        });
    }
    Ok(peak_report(
        k,
        snr,
        spectrum::crb_sigma_frequency(&prep, snr),
    ))
}

/// Resolves which centre cluster is the X raster (`C_v`) and the signs of both moiré vectors
/// (Eq. 14's near/far ambiguity), and reports the colour-phase evidence.
///
/// Hypotheses: the X-raster vector is `±k_a` or `±k_b`; the Y-raster vector is the other cluster
/// with the sign that matches the partner reflection. Each implies a side, a roll and a
/// distance. The working-range rule filters them; among the survivors the colour phase decides
/// when conclusive (expected B−R phase: `±Δ₀` for the X raster, `Δ_Y` for the Y raster), else the
/// smallest `|roll|`. For [`BranchRule::ColourPhase`] the phase chooses among all hypotheses.
fn resolve_branch(
    m: &CentreMeasurement,
    prep_rb: &Prepared,
    expected: (f64, f64),
    optics: &Optics,
    options: &EstimateOptions,
) -> Result<(BranchReport, ColourPhaseReport), EstimateError> {
    let fc = optics.cfa_frequency();
    let (gx, gy) = (optics.lattice_x(), optics.lattice_y());
    let (ph_a, ratio_a) = spectrum::relative_phase_deg(prep_rb, m.k_a);
    let (ph_b, ratio_b) = spectrum::relative_phase_deg(prep_rb, m.k_b);
    let wrap = |d: f64| geometry::wrap_pi(d.to_radians()).to_degrees();
    let mut cands = Vec::new();
    for x_is_a in [true, false] {
        for s in [1.0, -1.0] {
            let (kx0, ky0, phx0, phy0) = if x_is_a {
                (m.k_a, m.k_b, ph_a, ph_b)
            } else {
                (m.k_b, m.k_a, ph_b, ph_a)
            };
            let k_x = [s * kx0[0], s * kx0[1]];
            let p = geometry::partner(k_x);
            let t = if p[0] * ky0[0] + p[1] * ky0[1] >= 0.0 {
                1.0
            } else {
                -1.0
            };
            let k_y = [t * ky0[0], t * ky0[1]];
            let fpx = [gx[0] - k_x[0], gx[1] - k_x[1]];
            let fpy = [gy[0] - k_y[0], gy[1] - k_y[1]];
            let mean_fp = (fpx[0].hypot(fpx[1]) + fpy[0].hypot(fpy[1])) / 2.0;
            let side = if mean_fp < fc { Side::Near } else { Side::Far };
            let (smin, _) = geometry::centre_singular_values(fpx, fpy);
            let distance_mm = optics.focused_distance_mm(smin, options.lens_correction).0;
            let rx = geometry::roll_from_moire_x(k_x, fc);
            let ry = geometry::roll_from_moire_y(k_y, fc);
            let roll_deg = ((rx.sin() + ry.sin()).atan2(rx.cos() + ry.cos())).to_degrees();
            let phase_error_deg =
                wrap(s * phx0 - expected.0).abs() + wrap(t * phy0 - expected.1).abs();
            cands.push(BranchCandidate {
                k_x,
                k_y,
                side,
                roll_deg,
                distance_mm,
                phase_error_deg,
            });
        }
    }
    // Is the colour phase informative for this layout, and does some hypothesis fit it?
    let layout_tells_xy = wrap(expected.0 - expected.1).abs() > 30.0;
    let layout_tells_side = expected.0.to_radians().sin().abs() > 0.3;
    let best_phase = (0..cands.len())
        .min_by(|&i, &j| {
            cands[i]
                .phase_error_deg
                .total_cmp(&cands[j].phase_error_deg)
        })
        .unwrap_or(0);
    let fits = cands[best_phase].phase_error_deg < 70.0;
    let conclusive = layout_tells_xy && layout_tells_side && fits;
    let indicated_side = if conclusive {
        Some(cands[best_phase].side)
    } else {
        None
    };

    let allowed = |c: &BranchCandidate, rule: BranchRule| match rule {
        BranchRule::Near => c.side == Side::Near,
        BranchRule::Far => c.side == Side::Far,
        BranchRule::RangeMm { min_mm, max_mm } => {
            c.distance_mm >= min_mm && c.distance_mm <= max_mm
        }
        BranchRule::ColourPhase => true,
    };
    let mut rule = options.branch;
    let mut decided_by = "working range";
    if rule == BranchRule::ColourPhase && !conclusive {
        rule = BranchRule::Near;
        decided_by = "working range (colour phase inconclusive, near side assumed)";
    }
    let pool: Vec<usize> = (0..cands.len())
        .filter(|&i| allowed(&cands[i], rule))
        .collect();
    if pool.is_empty() {
        return Err(EstimateError::Inconsistent(format!(
            "no hypothesis satisfies the working-range rule {:?}",
            options.branch
        )));
    }
    let use_colour = conclusive
        && (options.colour_identification || options.branch == BranchRule::ColourPhase)
        && layout_tells_xy;
    let chosen = if use_colour {
        if options.branch == BranchRule::ColourPhase {
            decided_by = "colour phase";
        }
        pool.iter().copied().min_by(|&i, &j| {
            cands[i]
                .phase_error_deg
                .total_cmp(&cands[j].phase_error_deg)
        })
    } else {
        if pool.len() > 1 {
            decided_by = "working range + minimum roll";
        }
        pool.iter()
            .copied()
            .min_by(|&i, &j| cands[i].roll_deg.abs().total_cmp(&cands[j].roll_deg.abs()))
    }
    .unwrap_or(pool[0]);
    let c = cands[chosen];
    let same_as_a =
        geometry::dist2(canonical(c.k_x), m.k_a) < geometry::dist2(canonical(c.k_x), m.k_b);
    let (mx, my, rx) = if same_as_a {
        (ph_a, ph_b, ratio_a)
    } else {
        (ph_b, ph_a, ratio_b)
    };
    let sx = if geometry::dist2(c.k_x, canonical(c.k_x)) < 1e-15 {
        1.0
    } else {
        -1.0
    };
    let sy = if geometry::dist2(c.k_y, canonical(c.k_y)) < 1e-15 {
        1.0
    } else {
        -1.0
    };
    let colour = ColourPhaseReport {
        measured_x_deg: wrap(sx * mx),
        measured_y_deg: wrap(sy * my),
        amplitude_ratio_x: rx,
        expected_near_x_deg: expected.0,
        expected_y_deg: expected.1,
        conclusive,
        indicated_side,
    };
    let report = BranchReport {
        rule: format!("{:?}", options.branch),
        side: c.side,
        decided_by: decided_by.into(),
        candidates: cands,
        chosen,
    };
    Ok((report, colour))
}
