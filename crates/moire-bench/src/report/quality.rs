//! Coverage, wrong poses and σ calibration per estimator × screen and per estimator × camera:
//! the section `report.md` and `ranges.md` both carry, the list of wrong poses, and the
//! calibration plot (empirical CDF of `|distance error| / σ_d` against the half-normal CDF an
//! honest standard error gives).
//!
//! A photo is **in band** when its truth moiré (`truth_moire_cpp`: the faster raster's moiré
//! vector at the image centre, tilt and roll included, cycles/px) lies in the band the moiré
//! estimators resolve with their default options: `[min_cycles / centre-part width,
//! max_thumbnail_frac / P]`, `P` the delivered colour period of the photo's camera, the
//! centre part that of the delivered photo (the catalog camera, or the sensor crop a
//! `camera.resolution_px` override in the row's `overrides` sets).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use moire_model::Catalog;

use super::svg::legend_entry;
use super::{Rec, fmt_tick, is_wrong_pose, svg_frame};
use crate::score::median;

/// Median of `|Z|` for a standard normal `Z` (`√2·erf⁻¹(1/2)`): the median of
/// `|distance error| / σ_d` when σ_d is an honest standard error of a normal error.
pub const HONEST_MEDIAN_RATIO: f64 = 0.674_489_750_196_081_7;

/// `P(|Z| ≤ 1) = erf(1/√2)` for a standard normal `Z`: the share of photos whose
/// `|distance error| / σ_d` is at most 1 when σ_d is honest.
pub const HONEST_SHARE_WITHIN_ONE: f64 = 0.682_689_492_137_085_9;

/// The range the median of `|distance error| / σ_d` is to lie in (below 0.5: σ_d too large,
/// above 1.0: σ_d too small, over-confident).
pub const MEDIAN_RATIO_GOAL: (f64, f64) = (0.5, 1.0);

/// The share of in-band photos an estimator is to answer: 0.98 for `full`, 0.90 for `paper`;
/// `None` for the others (not judged).
pub fn coverage_goal(estimator: &str) -> Option<f64> {
    match estimator {
        "full" => Some(0.98),
        "paper" => Some(0.90),
        _ => None,
    }
}

/// The `[w, h]` of a `camera.resolution_px=[w, h]` key among `;`-separated overrides.
fn resolution_override(overrides: &str) -> Option<[u32; 2]> {
    let v = overrides
        .split(';')
        .find_map(|k| k.trim().strip_prefix("camera.resolution_px="))?;
    let inner = v.trim().strip_prefix('[')?.strip_suffix(']')?;
    let mut it = inner.split(',').map(|t| t.trim().parse::<u32>());
    match (it.next(), it.next(), it.next()) {
        (Some(Ok(w)), Some(Ok(h)), None) => Some([w, h]),
        _ => None,
    }
}

/// The resolvable band of the photo of a row, cycles/px `[low, high]` (see the module
/// documentation); `None` for a camera the catalog does not hold.
pub fn resolvable_band_cpp(r: &Rec) -> Option<[f64; 2]> {
    let mut cam = Catalog::builtin().camera(&r.camera).ok()?;
    if let Some(px) = resolution_override(&r.overrides) {
        cam.resolution_px = px;
    }
    let [w, h] = cam.output_size_px();
    let est = moire_pose::EstimateOptions::default();
    Some([
        est.min_cycles / moire_pose::centre_part(w, h).width as f64,
        est.max_thumbnail_frac / cam.cfa_period_px() as f64,
    ])
}

/// Whether the row's truth moiré lies in its resolvable band ([`resolvable_band_cpp`]);
/// `None` when the truth moiré or the band is unknown.
pub fn band_of(r: &Rec) -> Option<bool> {
    let [lo, hi] = resolvable_band_cpp(r)?;
    let f = r.truth_moire_cpp;
    f.is_finite().then_some(f >= lo && f <= hi)
}

/// `|distance error| / σ_d` of a row; `None` without a positive finite σ_d or a finite error.
pub fn calibration_ratio(r: &Rec) -> Option<f64> {
    let z = r.distance_error_mm.abs() / r.sigma_distance_mm;
    (r.sigma_distance_mm > 0.0 && z.is_finite()).then_some(z)
}

/// The CDF of `|Z|` for a standard normal `Z` (half-normal): `erf(x/√2)` for `x ≥ 0`.
pub fn half_normal_cdf(x: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else {
        libm::erf(x / std::f64::consts::SQRT_2)
    }
}

/// Coverage, wrong poses and σ calibration of one set of rows (skipped rows excluded).
#[derive(Debug, Clone, PartialEq)]
pub struct Quality {
    /// Photos whose truth moiré lies in the resolvable band.
    pub in_band: usize,
    /// In-band photos answered (successes, wrong poses included).
    pub answered_in_band: usize,
    /// In-band successes that are wrong poses ([`is_wrong_pose`]).
    pub wrong_in_band: usize,
    /// Photos whose truth moiré lies beyond the band.
    pub beyond: usize,
    /// Beyond-band photos answered.
    pub answered_beyond: usize,
    /// Beyond-band successes that are wrong poses.
    pub wrong_beyond: usize,
    /// Photos whose band is unknown (no truth moiré, camera not in the catalog): in no count
    /// above.
    pub unknown_band: usize,
    /// `|distance error| / σ_d` of the in-band successes that are not wrong poses (and have a
    /// σ_d), ascending.
    pub ratios: Vec<f64>,
}

impl Quality {
    /// Share of the in-band photos answered (NaN without in-band photos).
    pub fn coverage(&self) -> f64 {
        if self.in_band == 0 {
            f64::NAN
        } else {
            self.answered_in_band as f64 / self.in_band as f64
        }
    }

    /// Median of [`Quality::ratios`] (≈ [`HONEST_MEDIAN_RATIO`] for an honest σ_d; NaN
    /// without any).
    pub fn median_ratio(&self) -> f64 {
        median(&self.ratios)
    }

    /// Share of [`Quality::ratios`] at most 1 (≈ [`HONEST_SHARE_WITHIN_ONE`] for an honest
    /// σ_d; NaN without any).
    pub fn share_within_one(&self) -> f64 {
        if self.ratios.is_empty() {
            f64::NAN
        } else {
            self.ratios.iter().filter(|z| **z <= 1.0).count() as f64 / self.ratios.len() as f64
        }
    }

    /// The goals of `estimator` this set misses: coverage below [`coverage_goal`], any wrong
    /// pose (in band or beyond), median ratio outside [`MEDIAN_RATIO_GOAL`]. A goal without
    /// data (no in-band photo, no ratio) is not judged.
    pub fn missed_goals(&self, estimator: &str) -> Vec<&'static str> {
        let mut out = Vec::new();
        if let Some(g) = coverage_goal(estimator)
            && self.in_band > 0
            && self.coverage() < g
        {
            out.push("coverage");
        }
        if self.wrong_in_band + self.wrong_beyond > 0 {
            out.push("wrong poses");
        }
        let m = self.median_ratio();
        if m.is_finite() && !(MEDIAN_RATIO_GOAL.0..=MEDIAN_RATIO_GOAL.1).contains(&m) {
            out.push("σ");
        }
        out
    }
}

/// [`Quality`] of rows (skipped rows excluded).
pub fn quality(rs: &[&Rec]) -> Quality {
    let mut q = Quality {
        in_band: 0,
        answered_in_band: 0,
        wrong_in_band: 0,
        beyond: 0,
        answered_beyond: 0,
        wrong_beyond: 0,
        unknown_band: 0,
        ratios: Vec::new(),
    };
    for r in rs.iter().filter(|r| !r.skipped) {
        let wrong = is_wrong_pose(r);
        match band_of(r) {
            Some(true) => {
                q.in_band += 1;
                q.answered_in_band += usize::from(r.ok);
                q.wrong_in_band += usize::from(wrong);
                if r.ok && !wrong {
                    q.ratios.extend(calibration_ratio(r));
                }
            }
            Some(false) => {
                q.beyond += 1;
                q.answered_beyond += usize::from(r.ok);
                q.wrong_beyond += usize::from(wrong);
            }
            None => q.unknown_band += 1,
        }
    }
    q.ratios.sort_by(f64::total_cmp);
    q
}

/// How rows are grouped beside the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// One group per estimator.
    All,
    /// Per screen id.
    Screen,
    /// Per camera id.
    Camera,
}

/// [`Quality`] per (estimator, group key); the key is `all` for [`Group::All`].
pub fn grouped(recs: &[Rec], group: Group) -> BTreeMap<(String, String), Quality> {
    let mut g: BTreeMap<(String, String), Vec<&Rec>> = BTreeMap::new();
    for r in recs {
        let key = match group {
            Group::All => "all".to_string(),
            Group::Screen => r.screen.clone(),
            Group::Camera => r.camera.clone(),
        };
        g.entry((r.estimator.clone(), key)).or_default().push(r);
    }
    g.into_iter().map(|(k, v)| (k, quality(&v))).collect()
}

/// The wrong poses among the rows (skipped rows excluded), ordered by estimator, screen,
/// camera, distance and job.
pub fn wrong_poses(recs: &[Rec]) -> Vec<&Rec> {
    let mut w: Vec<&Rec> = recs.iter().filter(|r| is_wrong_pose(r)).collect();
    w.sort_by(|a, b| {
        (&a.estimator, &a.screen, &a.camera)
            .cmp(&(&b.estimator, &b.screen, &b.camera))
            .then(a.distance_mm.total_cmp(&b.distance_mm))
            .then(a.job.cmp(&b.job))
    });
    w
}

/// Rows shown in the section's list of wrong poses; the rest are counted.
pub const MAX_LISTED_WRONG_POSES: usize = 40;

fn num(v: f64, p: usize) -> String {
    if v.is_finite() {
        format!("{v:.p$}")
    } else {
        "–".into()
    }
}

fn table(md: &mut String, title: &str, column: &str, rows: &BTreeMap<(String, String), Quality>) {
    let _ = writeln!(
        md,
        "{title}\n\n| estimator | {column} | in band: photos | answered | wrong | beyond: photos | answered | wrong | \\|e\\|/σ_d: n | median | share ≤ 1 | goals |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for ((e, k), q) in rows {
        let missed = q.missed_goals(e);
        let _ = writeln!(
            md,
            "| {e} | {k} | {} | {} ({} %) | {} | {} | {} | {} | {} | {} | {} % | {} |",
            q.in_band,
            q.answered_in_band,
            num(100.0 * q.coverage(), 1),
            q.wrong_in_band,
            q.beyond,
            q.answered_beyond,
            q.wrong_beyond,
            q.ratios.len(),
            num(q.median_ratio(), 2),
            num(100.0 * q.share_within_one(), 0),
            if missed.is_empty() {
                "met".to_string()
            } else {
                format!("missed: {}", missed.join(", "))
            }
        );
    }
    md.push('\n');
}

/// The markdown section: the goals, tables per estimator (overall), per estimator × screen
/// and per estimator × camera, the list of wrong poses, and a link to the calibration plot
/// `plot` (a file name beside the markdown file). No timing enters it: the same rows give the
/// same bytes.
pub fn section(recs: &[Rec], plot: &str) -> String {
    let est = moire_pose::EstimateOptions::default();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "## Coverage, wrong poses and σ calibration\n\nIn band: the photo's truth moiré (the faster raster's moiré vector at the image centre, tilt and roll included) lies in the band the moiré estimators resolve, `[{} cycles across the centre part, {}/P]` cycles/px for the photo's delivered size and colour period `P`. Answered: successes, wrong poses included; a wrong pose is a success off by more than {:.0} % of the distance or {}° of posture (MAE). `|e|/σ_d`: |distance error| over the estimator's own standard error of distance, over the in-band successes that are not wrong poses; for an honest σ_d of a normal error its median is {:.2} and {:.0} % of the photos have it at most 1. Goals: `full` answers ≥ {:.0} % and `paper` ≥ {:.0} % of the in-band photos, no wrong pose in band or beyond, median `|e|/σ_d` within {}–{}. Skipped rows are excluded.\n",
        est.min_cycles,
        est.max_thumbnail_frac,
        100.0 * super::WRONG_POSE_DISTANCE_FRAC,
        super::WRONG_POSE_MAE_DEG,
        HONEST_MEDIAN_RATIO,
        100.0 * HONEST_SHARE_WITHIN_ONE,
        100.0 * coverage_goal("full").unwrap_or(f64::NAN),
        100.0 * coverage_goal("paper").unwrap_or(f64::NAN),
        MEDIAN_RATIO_GOAL.0,
        MEDIAN_RATIO_GOAL.1
    );
    table(
        &mut md,
        "Per estimator:",
        "photos",
        &grouped(recs, Group::All),
    );
    table(
        &mut md,
        "Per screen:",
        "screen",
        &grouped(recs, Group::Screen),
    );
    table(
        &mut md,
        "Per camera:",
        "camera",
        &grouped(recs, Group::Camera),
    );
    let unknown: usize = grouped(recs, Group::All)
        .values()
        .map(|q| q.unknown_band)
        .sum();
    if unknown > 0 {
        let _ = writeln!(
            md,
            "{unknown} rows without a truth moiré or a catalogued camera are in no band count.\n"
        );
    }
    let wrong = wrong_poses(recs);
    if wrong.is_empty() {
        let _ = writeln!(md, "Wrong poses: none.\n");
    } else {
        let _ = writeln!(
            md,
            "Wrong poses ({}):\n\n| estimator | screen | camera | distance (mm) | roll (°) | truth moiré (cycles/px) | band | position error (mm) | MAE (°) |\n|---|---|---|---|---|---|---|---|---|",
            wrong.len()
        );
        for r in wrong.iter().take(MAX_LISTED_WRONG_POSES) {
            let band = match band_of(r) {
                Some(true) => "in",
                Some(false) => "beyond",
                None => "?",
            };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {band} | {} | {} |",
                r.estimator,
                r.screen,
                r.camera,
                num(r.distance_mm, 1),
                num(r.roll_deg, 1),
                num(r.truth_moire_cpp, 4),
                num(r.position_error_mm, 2),
                num(r.mae_deg, 2)
            );
        }
        if wrong.len() > MAX_LISTED_WRONG_POSES {
            let _ = writeln!(
                md,
                "\n… and {} more (`results.csv`).",
                wrong.len() - MAX_LISTED_WRONG_POSES
            );
        }
        md.push('\n');
    }
    let _ = writeln!(
        md,
        "![Calibration of σ_d: CDF of |e|/σ_d against the half-normal]({plot})\n\nThe plot: per estimator the empirical CDF of `|e|/σ_d` (log axis) beside the half-normal CDF `erf(x/√2)` an honest σ_d gives (dashed). A curve right of it: σ_d too small (over-confident); left of it: σ_d too large."
    );
    md
}

/// Lower and upper edge of the calibration plot's ratio axis (values beyond are drawn at the
/// edge).
pub const PLOT_RANGE: (f64, f64) = (0.01, 100.0);

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// The calibration plot: per estimator the empirical CDF of `|e|/σ_d` over its in-band
/// successes that are not wrong poses, on a log axis over [`PLOT_RANGE`], with the half-normal
/// CDF (dashed) and the honest median [`HONEST_MEDIAN_RATIO`] (dotted) for reference.
pub fn calibration_svg(recs: &[Rec]) -> String {
    let (w, h, l, r, t, b) = (700.0, 420.0, 60.0, 230.0, 30.0, 50.0);
    let (lx0, lx1) = (PLOT_RANGE.0.log10(), PLOT_RANGE.1.log10());
    let px = |x: f64| {
        l + (x.clamp(PLOT_RANGE.0, PLOT_RANGE.1).log10() - lx0) / (lx1 - lx0) * (w - l - r)
    };
    let py = |y: f64| h - b - y.clamp(0.0, 1.0) * (h - t - b);
    let mut s = svg_frame(
        "Calibration of σ_d: CDF of |distance error| / σ_d (in band)",
        (w, h),
        (l, r, t, b),
    );
    for k in (lx0 as i32)..=(lx1 as i32) {
        let v = 10f64.powi(k);
        let x = px(v);
        let _ = writeln!(
            s,
            "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{t}\" y2=\"{}\" stroke=\"#ddd\"/><text x=\"{x:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            h - b,
            h - b + 16.0,
            fmt_tick(v)
        );
    }
    for k in 0..=4 {
        let v = k as f64 / 4.0;
        let y = py(v);
        let _ = writeln!(
            s,
            "<line x1=\"{l}\" x2=\"{}\" y1=\"{y:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            w - r,
            l - 4.0,
            y + 4.0,
            fmt_tick(v)
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">|distance error| / σ_d (log; outside {}–{} drawn at the edge)</text>",
        (w - r + l) / 2.0,
        h - 12.0,
        PLOT_RANGE.0,
        PLOT_RANGE.1
    );
    let _ = writeln!(
        s,
        "<text transform=\"translate(16,{}) rotate(-90)\" text-anchor=\"middle\">fraction of photos</text>",
        (h - b + t) / 2.0
    );
    // Reference: the half-normal CDF and its median.
    let n_ref = 120;
    let reference: Vec<String> = (0..=n_ref)
        .map(|i| {
            let x = 10f64.powf(lx0 + (lx1 - lx0) * i as f64 / n_ref as f64);
            format!("{:.1},{:.1}", px(x), py(half_normal_cdf(x)))
        })
        .collect();
    let _ = writeln!(
        s,
        "<polyline fill=\"none\" stroke=\"black\" stroke-width=\"1.5\" stroke-dasharray=\"6,4\" points=\"{}\"/>",
        reference.join(" ")
    );
    let xm = px(HONEST_MEDIAN_RATIO);
    let _ = writeln!(
        s,
        "<line x1=\"{xm:.1}\" x2=\"{xm:.1}\" y1=\"{t}\" y2=\"{}\" stroke=\"black\" stroke-dasharray=\"2,3\"/>",
        h - b
    );
    let legend = |s: &mut String, i: usize, colour: &str, dash: &str, text: &str| {
        legend_entry(s, w - r, t, i, colour, dash, text);
    };
    legend(
        &mut s,
        0,
        "black",
        " stroke-dasharray=\"6,4\"",
        "half-normal (honest σ_d)",
    );
    legend(
        &mut s,
        1,
        "black",
        " stroke-dasharray=\"2,3\"",
        &format!("its median {HONEST_MEDIAN_RATIO:.3}"),
    );
    for (i, ((e, _), q)) in grouped(recs, Group::All).iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let n = q.ratios.len();
        if n > 0 {
            let mut pts = vec![format!("{:.1},{:.1}", px(PLOT_RANGE.0), py(0.0))];
            for (j, z) in q.ratios.iter().enumerate() {
                let x = px(*z);
                pts.push(format!("{x:.1},{:.1}", py(j as f64 / n as f64)));
                pts.push(format!("{x:.1},{:.1}", py((j + 1) as f64 / n as f64)));
            }
            pts.push(format!("{:.1},{:.1}", px(PLOT_RANGE.1), py(1.0)));
            let _ = writeln!(
                s,
                "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"1.5\" points=\"{}\"/>",
                pts.join(" ")
            );
        }
        legend(
            &mut s,
            i + 2,
            c,
            "",
            &format!("{e}: n {n}, median {}", num(q.median_ratio(), 2)),
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A row of S1 × C1 (12 MP Bayer: band [6/1008, 0.49/2] = [0.00595, 0.245] cycles/px).
    fn rec(est: &str, screen: &str, camera: &str, moire: f64) -> Rec {
        Rec {
            job: 0,
            sweep: "range".into(),
            screen: screen.into(),
            camera: camera.into(),
            distance_mm: 300.0,
            roll_deg: 5.0,
            content: "white".into(),
            brightness: 1.0,
            overrides: String::new(),
            estimator: est.into(),
            ok: true,
            skipped: false,
            error: String::new(),
            position_error_mm: 0.1,
            error_xyz_mm: [0.0; 3],
            mae_deg: 0.01,
            error_uvw_deg: [0.0; 3],
            distance_error_mm: 0.1,
            roll_error_deg: 0.0,
            sigma_distance_mm: 0.2,
            time_ms: 1.0,
            truth_moire_cpp: moire,
        }
    }

    fn failed(mut r: Rec) -> Rec {
        r.ok = false;
        r.error = "no_moire: none".into();
        r.position_error_mm = f64::NAN;
        r.mae_deg = f64::NAN;
        r.distance_error_mm = f64::NAN;
        r
    }

    fn wrong(mut r: Rec) -> Rec {
        r.position_error_mm = 0.06 * r.distance_mm;
        r.distance_error_mm = 18.0;
        r
    }

    #[test]
    fn the_band_follows_the_camera_and_its_crop() {
        let r = rec("full", "S1", "C1", 0.1);
        let [lo, hi] = resolvable_band_cpp(&r).expect("C1 is catalogued");
        let cam = Catalog::builtin().camera("C1").expect("C1");
        let [w, h] = cam.output_size_px();
        let est = moire_pose::EstimateOptions::default();
        assert_eq!(
            lo,
            est.min_cycles / moire_pose::centre_part(w, h).width as f64
        );
        assert_eq!(hi, est.max_thumbnail_frac / cam.cfa_period_px() as f64);
        assert!(lo < 0.01 && hi > 0.2, "{lo} {hi}");
        // A quarter of the sensor's side: a centre part a quarter as wide, a low edge 4× higher.
        let mut cropped = r.clone();
        cropped.overrides = format!("camera.resolution_px=[{}, {}]", w / 4, h / 4);
        let [lo4, hi4] = resolvable_band_cpp(&cropped).expect("cropped C1");
        assert!((lo4 / lo - 4.0).abs() < 0.05, "{lo4} vs {lo}");
        assert_eq!(hi4, hi);
        assert_eq!(band_of(&rec("full", "S1", "C1", 0.5 * hi)), Some(true));
        assert_eq!(band_of(&rec("full", "S1", "C1", 1.01 * hi)), Some(false));
        assert_eq!(band_of(&rec("full", "S1", "C1", 0.5 * lo)), Some(false));
        assert_eq!(band_of(&rec("full", "S1", "C1", f64::NAN)), None);
        assert_eq!(band_of(&rec("full", "S1", "C99", 0.1)), None);
        // Just above the uncropped low edge: in band uncropped, beyond when cropped.
        let mut near_lo = rec("full", "S1", "C1", 2.0 * lo);
        assert_eq!(band_of(&near_lo), Some(true));
        near_lo.overrides = format!(
            "realism=\"phone\";camera.resolution_px=[{}, {}]",
            w / 4,
            h / 4
        );
        assert_eq!(band_of(&near_lo), Some(false));
    }

    #[test]
    fn counts_per_screen_and_camera_split_by_band_and_wrong_poses() {
        let (inb, out) = (0.1, 0.4);
        let mut recs = vec![
            rec("full", "S1", "C1", inb),
            rec("full", "S1", "C1", inb),
            failed(rec("full", "S1", "C1", inb)),
            wrong(rec("full", "S1", "C2", inb)),
            rec("full", "S2", "C1", out),
            wrong(rec("full", "S2", "C2", out)),
            failed(rec("full", "S2", "C2", out)),
            rec("paper", "S1", "C1", inb),
        ];
        let mut skipped = rec("full", "S1", "C1", inb);
        skipped.skipped = true;
        skipped.ok = false;
        recs.push(skipped);
        let by_screen = grouped(&recs, Group::Screen);
        let s1 = &by_screen[&("full".to_string(), "S1".to_string())];
        assert_eq!(
            (s1.in_band, s1.answered_in_band, s1.wrong_in_band, s1.beyond),
            (4, 3, 1, 0),
            "the skipped row is out, the wrong pose is answered and wrong"
        );
        // The wrong pose gives no ratio: two right answers only.
        assert_eq!(s1.ratios.len(), 2);
        let s2 = &by_screen[&("full".to_string(), "S2".to_string())];
        assert_eq!(
            (s2.in_band, s2.beyond, s2.answered_beyond, s2.wrong_beyond),
            (0, 3, 2, 1)
        );
        assert!(s2.coverage().is_nan() && s2.ratios.is_empty());
        let by_camera = grouped(&recs, Group::Camera);
        let c1 = &by_camera[&("full".to_string(), "C1".to_string())];
        let c2 = &by_camera[&("full".to_string(), "C2".to_string())];
        assert_eq!((c1.in_band, c1.answered_in_band, c1.beyond), (3, 2, 1));
        assert_eq!(
            (c2.in_band, c2.wrong_in_band, c2.beyond, c2.wrong_beyond),
            (1, 1, 2, 1)
        );
        assert_eq!(
            by_camera[&("paper".to_string(), "C1".to_string())].in_band,
            1
        );
        assert_eq!(by_screen.len(), 3);
        // Goals: S1 answers 3/4 < 98 % and holds a wrong pose.
        assert_eq!(s1.missed_goals("full"), vec!["coverage", "wrong poses"]);
        assert!(s1.missed_goals("paper-literal").contains(&"wrong poses"));
        let md = section(&recs, "calibration.svg");
        assert!(
            md.contains("| full | S1 | 4 | 3 (75.0 %) | 1 | 0 | 0 | 0 | 2 |"),
            "{md}"
        );
        assert!(md.contains("Wrong poses (2):"), "{md}");
        assert!(
            md.contains("| full | S1 | C2 | 300.0 | 5.0 | 0.1000 | in | 18.00 | 0.01 |"),
            "{md}"
        );
        assert!(
            md.contains("| full | S2 | C2 | 300.0 | 5.0 | 0.4000 | beyond |"),
            "{md}"
        );
        assert!(md.contains("](calibration.svg)"));
    }

    #[test]
    fn the_ratio_median_and_share_within_one_on_a_known_set() {
        // Ratios 0.25, 0.5, 1.0, 2.0, 4.0 (error / σ with σ = 2 mm), one without σ.
        let mut recs: Vec<Rec> = [0.5, 1.0, 2.0, 4.0, 8.0]
            .iter()
            .map(|e| {
                let mut r = rec("full", "S1", "C1", 0.1);
                r.sigma_distance_mm = 2.0;
                r.distance_error_mm = -e;
                r
            })
            .collect();
        let mut no_sigma = rec("full", "S1", "C1", 0.1);
        no_sigma.sigma_distance_mm = f64::NAN;
        recs.push(no_sigma);
        let q = &grouped(&recs, Group::All)[&("full".to_string(), "all".to_string())];
        assert_eq!(q.ratios, vec![0.25, 0.5, 1.0, 2.0, 4.0]);
        assert_eq!(q.median_ratio(), 1.0);
        assert_eq!(q.share_within_one(), 0.6);
        assert!(
            q.missed_goals("full").is_empty(),
            "median 1.0 is inside 0.5–1.0"
        );
        // σ ten times too small: median 10 misses the goal.
        for r in &mut recs {
            r.sigma_distance_mm /= 10.0;
        }
        let q = &grouped(&recs, Group::All)[&("full".to_string(), "all".to_string())];
        assert_eq!(q.median_ratio(), 10.0);
        assert_eq!(q.share_within_one(), 0.0);
        assert_eq!(q.missed_goals("full"), vec!["σ"]);
    }

    #[test]
    fn the_half_normal_reference_has_its_known_quantiles() {
        assert!((half_normal_cdf(HONEST_MEDIAN_RATIO) - 0.5).abs() < 1e-12);
        assert!((half_normal_cdf(1.0) - HONEST_SHARE_WITHIN_ONE).abs() < 1e-12);
        assert!((half_normal_cdf(1.959_963_984_540_054) - 0.95).abs() < 1e-12);
        assert_eq!(half_normal_cdf(0.0), 0.0);
        // Ratios drawn from an honest σ (quantiles of |Z|) meet the goal and track the CDF.
        let recs: Vec<Rec> = (1..=99)
            .map(|k| {
                let p = k as f64 / 100.0;
                // Invert the CDF by bisection.
                let (mut a, mut b) = (0.0, 10.0);
                for _ in 0..80 {
                    let m = 0.5 * (a + b);
                    if half_normal_cdf(m) < p { a = m } else { b = m }
                }
                let mut r = rec("paper", "S3", "C4", 0.1);
                r.sigma_distance_mm = 1.0;
                r.distance_error_mm = 0.5 * (a + b);
                r
            })
            .collect();
        let q = quality(&recs.iter().collect::<Vec<_>>());
        assert!((q.median_ratio() - HONEST_MEDIAN_RATIO).abs() < 1e-9);
        assert!((q.share_within_one() - 0.68).abs() < 0.011);
        assert!(q.missed_goals("paper").is_empty());
    }

    #[test]
    fn the_plot_draws_each_estimator_and_the_reference_the_same_way_each_time() {
        let recs = vec![
            rec("full", "S1", "C1", 0.1),
            rec("paper", "S1", "C1", 0.1),
            failed(rec("paper", "S1", "C1", 0.1)),
        ];
        let svg = calibration_svg(&recs);
        assert_eq!(svg, calibration_svg(&recs));
        assert_eq!(svg.matches("<polyline").count(), 3, "{svg}");
        assert!(svg.contains("full: n 1, median 0.50"), "{svg}");
        assert!(svg.contains("paper: n 1, median 0.50"), "{svg}");
        assert!(svg.trim_end().ends_with("</svg>"));
        // Decade ticks 0.01 … 100.
        for t in ["0.010", "0.100", "1.00", "10.00", ">100<"] {
            assert!(svg.contains(t), "{t}");
        }
    }
}
