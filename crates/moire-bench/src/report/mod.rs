//! Aggregating `results.csv`: parsing, working ranges of the bench's grid and summaries (here),
//! `report.md` and the bench's plots ([`markdown`]), the range finder's reports ([`ranges`]),
//! coverage, wrong poses and σ calibration per screen and camera for both ([`quality`]), SVG
//! drawing ([`svg`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use moire_model::Catalog;

pub mod markdown;
pub mod quality;
pub mod ranges;
pub mod svg;

pub(crate) use svg::{esc, fmt_tick, svg_frame};
pub use svg::{svg_bars, svg_plot};

use crate::plan::{critical_distance_mm, distance_for_moire_mm};
use crate::score::median;

/// One parsed row of `results.csv` (the fields the report uses).
#[derive(Debug, Clone)]
pub struct Rec {
    /// Job index.
    pub job: usize,
    /// Sweep name.
    pub sweep: String,
    /// Screen id.
    pub screen: String,
    /// Camera id.
    pub camera: String,
    /// True distance, mm.
    pub distance_mm: f64,
    /// True roll of the camera about its optical axis, degrees.
    pub roll_deg: f64,
    /// Content.
    pub content: String,
    /// Brightness.
    pub brightness: f64,
    /// Further scene keys of the job, `;`-separated.
    pub overrides: String,
    /// Estimator.
    pub estimator: String,
    /// Succeeded.
    pub ok: bool,
    /// Not applicable to this photo (excluded from every statistic).
    pub skipped: bool,
    /// Error message when it failed.
    pub error: String,
    /// Position error, mm.
    pub position_error_mm: f64,
    /// Per-axis position error, mm.
    pub error_xyz_mm: [f64; 3],
    /// Orientation MAE, degrees.
    pub mae_deg: f64,
    /// Per-axis orientation errors, degrees.
    pub error_uvw_deg: [f64; 3],
    /// Distance error, mm.
    pub distance_error_mm: f64,
    /// Roll error, degrees.
    pub roll_error_deg: f64,
    /// Estimator's standard error of distance, mm.
    pub sigma_distance_mm: f64,
    /// Estimator time, ms.
    pub time_ms: f64,
    /// The faster raster moiré at the image centre (truth), cycles/px.
    pub truth_moire_cpp: f64,
}

/// A wrong pose is off by more than this fraction of the true distance in position (the
/// estimator-robustness goal: such a pose is not to be returned; refusing is right).
pub const WRONG_POSE_DISTANCE_FRAC: f64 = 0.05;

/// A wrong pose is off by more than this mean axis error, degrees.
pub const WRONG_POSE_MAE_DEG: f64 = 3.0;

/// Whether a row is a wrong pose: a success off by more than [`WRONG_POSE_DISTANCE_FRAC`] of
/// the distance or [`WRONG_POSE_MAE_DEG`] of posture.
pub fn is_wrong_pose(r: &Rec) -> bool {
    r.ok && !r.skipped
        && (r.position_error_mm > WRONG_POSE_DISTANCE_FRAC * r.distance_mm
            || r.mae_deg > WRONG_POSE_MAE_DEG)
}

/// Splits one CSV line (double-quoted fields may hold commas).
fn split_csv(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// Parses `results.csv` text (header first).
pub fn parse(text: &str) -> Vec<Rec> {
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let cols: Vec<String> = split_csv(header);
    let idx = |name: &str| cols.iter().position(|c| c == name);
    let mut out: Vec<Rec> = Vec::new();
    for l in lines {
        let v = split_csv(l);
        let s = |n: &str| idx(n).and_then(|i| v.get(i)).cloned().unwrap_or_default();
        let f = |n: &str| s(n).parse::<f64>().unwrap_or(f64::NAN);
        let Ok(job) = s("job").parse::<usize>() else {
            continue;
        };
        out.push(Rec {
            job,
            sweep: s("sweep"),
            screen: s("screen"),
            camera: s("camera"),
            distance_mm: f("distance_mm"),
            roll_deg: f("roll_deg"),
            content: s("content"),
            brightness: f("brightness"),
            overrides: s("overrides"),
            estimator: s("estimator"),
            ok: s("status") == "ok",
            skipped: s("status") == "skipped",
            error: s("error"),
            position_error_mm: f("position_error_mm"),
            error_xyz_mm: [f("error_x_mm"), f("error_y_mm"), f("error_z_mm")],
            mae_deg: f("mae_deg"),
            error_uvw_deg: [f("error_u_deg"), f("error_v_deg"), f("error_w_deg")],
            distance_error_mm: f("distance_error_mm"),
            roll_error_deg: f("error_roll_deg"),
            sigma_distance_mm: f("sigma_distance_mm"),
            time_ms: f("time_ms"),
            truth_moire_cpp: f("truth_moire_cpp"),
        });
    }
    out
}

/// The rows that count: applicable estimates.
pub fn applicable(recs: &[Rec]) -> Vec<Rec> {
    recs.iter().filter(|r| !r.skipped).cloned().collect()
}

/// Success criterion of the working range: the photo's estimate succeeded and its position error
/// is at most this fraction of the distance, and its MAE at most [`RANGE_MAX_MAE_DEG`].
pub const RANGE_MAX_REL_POSITION_ERROR: f64 = 0.01;
/// See [`RANGE_MAX_REL_POSITION_ERROR`].
pub const RANGE_MAX_MAE_DEG: f64 = 1.0;

/// A working range of one pair, side and estimator.
#[derive(Debug, Clone)]
pub struct WorkingRange {
    /// Screen id.
    pub screen: String,
    /// Camera id.
    pub camera: String,
    /// `near` or `far` of the critical distance.
    pub side: &'static str,
    /// Estimator.
    pub estimator: String,
    /// Interval of passing distances, mm (`None` when no distance passed).
    pub interval_mm: Option<(f64, f64)>,
    /// Median position error inside the interval, mm.
    pub median_position_error_mm: f64,
    /// Median MAE inside the interval, degrees.
    pub median_mae_deg: f64,
    /// Analytic interval from the paper's resolvable band `f_m ∈ [0.03, 0.15]` cycles/px (Bayer).
    pub predicted_direct_mm: (f64, f64),
    /// Analytic interval with the thumbnail band `[0.03, 0.4]`.
    pub predicted_thumbnail_mm: (f64, f64),
}

/// Working ranges from the range sweep: per (pair, side, estimator) the longest run of
/// consecutive swept distances at which every photo passes (see
/// [`RANGE_MAX_REL_POSITION_ERROR`]).
pub fn working_ranges(recs: &[Rec]) -> Vec<WorkingRange> {
    let cat = Catalog::builtin();
    let mut groups: BTreeMap<(String, String, String), Vec<&Rec>> = BTreeMap::new();
    for r in recs.iter().filter(|r| r.sweep == "range") {
        groups
            .entry((r.screen.clone(), r.camera.clone(), r.estimator.clone()))
            .or_default()
            .push(r);
    }
    let mut out = Vec::new();
    for ((s, c, e), rs) in groups {
        let (Ok(screen), Ok(camera)) = (cat.screen(&s), cat.camera(&c)) else {
            continue;
        };
        let dc = critical_distance_mm(&screen, &camera);
        let scale = 2.0 / camera.cfa_period_px() as f64;
        for (side, sign) in [("near", -1.0), ("far", 1.0)] {
            let mut by_d: BTreeMap<i64, Vec<&Rec>> = BTreeMap::new();
            for r in rs.iter().filter(|r| (r.distance_mm - dc) * sign > 0.0) {
                by_d.entry((r.distance_mm * 1000.0).round() as i64)
                    .or_default()
                    .push(r);
            }
            let pass = |v: &[&Rec]| {
                v.iter().all(|r| {
                    r.ok && r.position_error_mm <= RANGE_MAX_REL_POSITION_ERROR * r.distance_mm
                        && r.mae_deg <= RANGE_MAX_MAE_DEG
                })
            };
            let ds: Vec<(f64, bool, &Vec<&Rec>)> = by_d
                .iter()
                .map(|(k, v)| (*k as f64 / 1000.0, pass(v), v))
                .collect();
            let (mut best, mut cur): (Option<(usize, usize)>, Option<usize>) = (None, None);
            for (i, d) in ds.iter().enumerate() {
                if d.1 {
                    let start = *cur.get_or_insert(i);
                    if best.is_none_or(|(a, b)| b - a < i - start) {
                        best = Some((start, i));
                    }
                } else {
                    cur = None;
                }
            }
            let (interval_mm, pe, mae) = match best {
                Some((a, b)) => {
                    let inside: Vec<&Rec> =
                        ds[a..=b].iter().flat_map(|d| d.2.iter().copied()).collect();
                    (
                        Some((ds[a].0, ds[b].0)),
                        median(
                            &inside
                                .iter()
                                .map(|r| r.position_error_mm)
                                .collect::<Vec<_>>(),
                        ),
                        median(&inside.iter().map(|r| r.mae_deg).collect::<Vec<_>>()),
                    )
                }
                None => (None, f64::NAN, f64::NAN),
            };
            let band = |lo: f64, hi: f64| {
                let a = distance_for_moire_mm(&screen, &camera, lo * scale, sign);
                let b = distance_for_moire_mm(&screen, &camera, hi * scale, sign);
                (a.min(b), a.max(b))
            };
            out.push(WorkingRange {
                screen: s.clone(),
                camera: c.clone(),
                side,
                estimator: e.clone(),
                interval_mm,
                median_position_error_mm: pe,
                median_mae_deg: mae,
                predicted_direct_mm: band(0.03, 0.15),
                predicted_thumbnail_mm: band(0.03, 0.4),
            });
        }
    }
    out
}

/// `working_ranges.csv`.
pub fn working_ranges_csv(wr: &[WorkingRange]) -> String {
    let mut s = String::from(
        "screen,camera,side,estimator,near_mm,far_mm,median_position_error_mm,median_mae_deg,predicted_direct_near_mm,predicted_direct_far_mm,predicted_thumbnail_near_mm,predicted_thumbnail_far_mm\n",
    );
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v:.1}")
        } else {
            String::new()
        }
    };
    let g = |v: f64| {
        if v.is_finite() {
            format!("{v:.4}")
        } else {
            String::new()
        }
    };
    for w in wr {
        let (a, b) = w.interval_mm.unwrap_or((f64::NAN, f64::NAN));
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            w.screen,
            w.camera,
            w.side,
            w.estimator,
            f(a),
            f(b),
            g(w.median_position_error_mm),
            g(w.median_mae_deg),
            f(w.predicted_direct_mm.0),
            f(w.predicted_direct_mm.1),
            f(w.predicted_thumbnail_mm.0),
            f(w.predicted_thumbnail_mm.1)
        );
    }
    s
}

/// Summary metrics of one estimator over a set of rows.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    /// Rows.
    pub n: usize,
    /// Fraction that succeeded (wrong poses included).
    #[serde(deserialize_with = "nan_if_null")]
    pub success_rate: f64,
    /// Successes that are wrong poses ([`is_wrong_pose`]).
    #[serde(default)]
    pub wrong_poses: usize,
    /// Median Euclidean position error of the successes, mm.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_position_error_mm: f64,
    /// 90th percentile of the position error, mm.
    #[serde(deserialize_with = "nan_if_null")]
    pub p90_position_error_mm: f64,
    /// Median MAE, degrees.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_mae_deg: f64,
    /// Median |distance error|, mm.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_abs_distance_error_mm: f64,
    /// Median |roll error|, degrees.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub median_abs_roll_error_deg: f64,
    /// Median of the estimator's own distance standard error, mm.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_sigma_distance_mm: f64,
    /// Median of |distance error| / σ: about 0.67 when σ is an honest standard error of a
    /// normal error, ≫ 1 when it is too small.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub median_abs_z_distance: f64,
    /// Median estimator time, ms.
    #[serde(deserialize_with = "nan_if_null")]
    pub median_time_ms: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// JSON has no NaN: serde_json writes it as `null`, read back here as NaN ("no value").
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// Summary of rows.
pub fn summarize(rs: &[&Rec]) -> Summary {
    let ok: Vec<&&Rec> = rs.iter().filter(|r| r.ok).collect();
    let col = |f: &dyn Fn(&Rec) -> f64| ok.iter().map(|r| f(r)).collect::<Vec<f64>>();
    Summary {
        n: rs.len(),
        success_rate: if rs.is_empty() {
            f64::NAN
        } else {
            ok.len() as f64 / rs.len() as f64
        },
        wrong_poses: rs.iter().filter(|r| is_wrong_pose(r)).count(),
        median_position_error_mm: median(&col(&|r| r.position_error_mm)),
        p90_position_error_mm: quantile(&col(&|r| r.position_error_mm), 0.9),
        median_mae_deg: median(&col(&|r| r.mae_deg)),
        median_abs_distance_error_mm: median(&col(&|r| r.distance_error_mm.abs())),
        median_abs_roll_error_deg: median(&col(&|r| r.roll_error_deg.abs())),
        median_sigma_distance_mm: median(&col(&|r| r.sigma_distance_mm)),
        median_abs_z_distance: median(&col(&|r| {
            if r.sigma_distance_mm > 0.0 {
                r.distance_error_mm.abs() / r.sigma_distance_mm
            } else {
                f64::NAN
            }
        })),
        median_time_ms: median(&rs.iter().map(|r| r.time_ms).collect::<Vec<_>>()),
    }
}

/// Per-estimator summaries.
pub fn by_estimator(recs: &[Rec]) -> BTreeMap<String, Summary> {
    let mut g: BTreeMap<String, Vec<&Rec>> = BTreeMap::new();
    for r in recs {
        g.entry(r.estimator.clone()).or_default().push(r);
    }
    g.into_iter().map(|(k, v)| (k, summarize(&v))).collect()
}

/// Empirical CDF points of values.
pub fn cdf(v: &[f64]) -> Vec<(f64, f64)> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    let n = s.len() as f64;
    s.iter()
        .enumerate()
        .map(|(i, &x)| (x, (i + 1) as f64 / n))
        .collect()
}
