//! The range finder's reports: `ranges.csv`, `ranges.md` (the paper's Table 3 layout: rows
//! C1–C7, columns S1–S4, cm for the near-field screens S1–S3, mm for the LED wall S4; after the
//! edges, coverage, wrong poses and σ calibration per screen and camera over every probe photo,
//! [`super::quality`]), `ranges.svg` (a bar per pair on a distance axis, one panel per screen)
//! and `ranges_calibration.svg` (the σ calibration plot).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use super::{Rec, esc, fmt_tick, quality, svg_frame};
use crate::ranges::{Criterion, Edge, EdgeStatus, RangeResult, RangeSpec};
use crate::{BenchError, write_atomic};

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.1}")
    } else {
        String::new()
    }
}

/// `ranges.csv`: one line per pair, side and estimator.
pub fn ranges_csv(results: &[RangeResult], criterion: &Criterion) -> String {
    let mut s = String::from(
        "screen,camera,side,estimator,near_mm,far_mm,near_uncertainty_mm,far_uncertainty_mm,near_edge,far_edge,probes,criterion,critical_distance_mm,direct_band_near_mm,direct_band_far_mm,thumbnail_band_near_mm,thumbnail_band_far_mm\n",
    );
    let e = |x: &Option<Edge>| {
        x.map_or((String::new(), String::new(), "none"), |e| {
            (num(e.distance_mm), num(e.uncertainty_mm), e.status.name())
        })
    };
    for r in results {
        let (n, nu, ns) = e(&r.near);
        let (f, fu, fs) = e(&r.far);
        let _ = writeln!(
            s,
            "{},{},{},{},{n},{f},{nu},{fu},{ns},{fs},{},{},{},{},{},{},{}",
            r.screen,
            r.camera,
            r.side,
            r.estimator,
            r.probes,
            criterion.label(),
            num(r.critical_distance_mm),
            num(r.direct_band_mm.0),
            num(r.direct_band_mm.1),
            num(r.thumbnail_band_mm.0),
            num(r.thumbnail_band_mm.1)
        );
    }
    s
}

/// Millimetres shown in the screen's unit: cm for the near-field screens, mm for the LED wall.
fn in_unit(screen: &str, mm: f64) -> String {
    if screen == "S4" {
        format!("{mm:.0}")
    } else {
        format!("{:.1}", mm / 10.0)
    }
}

fn unit_of(screen: &str) -> &'static str {
    if screen == "S4" { "mm" } else { "cm" }
}

/// A measured interval in the table: `a–b`, a censored edge marked `≤`/`≥`.
fn interval(r: &RangeResult) -> String {
    match (r.near, r.far) {
        (Some(n), Some(f)) => format!(
            "{}{}–{}{}",
            if n.status == EdgeStatus::Censored {
                "≤"
            } else {
                ""
            },
            in_unit(&r.screen, n.distance_mm),
            if f.status == EdgeStatus::Censored {
                "≥"
            } else {
                ""
            },
            in_unit(&r.screen, f.distance_mm)
        ),
        _ => "none".into(),
    }
}

/// The Table 3 layout: rows are cameras, columns screens; `cell` gives one pair's text.
fn table3(
    md: &mut String,
    screens: &[String],
    cameras: &[String],
    cell: &dyn Fn(&str, &str) -> Option<String>,
) {
    let _ = write!(md, "| camera |");
    for s in screens {
        let _ = write!(md, " {s} ({}) |", unit_of(s));
    }
    let _ = write!(md, "\n|---|");
    for _ in screens {
        let _ = write!(md, "---|");
    }
    md.push('\n');
    for c in cameras {
        let _ = write!(md, "| {c} |");
        for s in screens {
            let _ = write!(md, " {} |", cell(s, c).unwrap_or_else(|| "·".into()));
        }
        md.push('\n');
    }
}

/// `ranges.md`; `recs`: the rows of `results.csv` (every probe photo × estimator), for the
/// coverage, wrong-pose and calibration section.
pub fn ranges_md(
    spec: &RangeSpec,
    criterion: &Criterion,
    results: &[RangeResult],
    photos: usize,
    recs: &[Rec],
) -> String {
    let screens: Vec<String> = results
        .iter()
        .map(|r| r.screen.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let cameras: Vec<String> = results
        .iter()
        .map(|r| r.camera.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let pairs: BTreeSet<(&str, &str)> = results
        .iter()
        .map(|r| (r.screen.as_str(), r.camera.as_str()))
        .collect();
    let find = |s: &str, c: &str, side: &str, e: &str| {
        results
            .iter()
            .find(|r| r.screen == s && r.camera == c && r.side == side && r.estimator == e)
    };
    let names = spec.names();
    let mut md = String::new();
    let _ = writeln!(md, "# Working ranges\n");
    let _ = writeln!(
        md,
        "{} pairs × 2 sides of the critical distance × {} estimators ({}); {} photos. A probe distance passes when all of its {} photos (tilt ≤ {}° in a random direction, roll ±{}°; the same poses at every distance of a pair and side) meet the criterion: {}. Edges by bracketing and bisection from the analytic band, to {} % of the distance. Sensor {} % of each side of the catalogued array (centred crop), seed {}.\n",
        pairs.len(),
        names.len(),
        names.join(", "),
        photos,
        spec.poses,
        spec.max_tilt_deg,
        spec.max_roll_deg,
        criterion.describe(),
        100.0 * spec.edge_tolerance,
        spec.resolution_pct,
        spec.seed
    );
    let _ = writeln!(
        md,
        "Cells: near side / far side of the critical distance, cm for S1–S3 and mm for S4; `≤`/`≥` marks an edge whose last bracketing step still passed (the range reaches at least that far), `none` a side where no starting probe passed, `·` a pair not run.\n"
    );
    for e in &names {
        let _ = writeln!(md, "## Measured: `{e}`\n");
        table3(&mut md, &screens, &cameras, &|s, c| {
            let n = find(s, c, "near", e)?;
            let f = find(s, c, "far", e)?;
            Some(format!("{} / {}", interval(n), interval(f)))
        });
        md.push('\n');
    }
    let _ = writeln!(
        md,
        "## Analytic: the paper's direct band `f_m ∈ [0.03, 0.15]·2/P` cycles/px\n"
    );
    let first = names.first().map(String::as_str).unwrap_or("");
    table3(&mut md, &screens, &cameras, &|s, c| {
        let n = find(s, c, "near", first)?;
        let f = find(s, c, "far", first)?;
        let b = |r: &RangeResult| {
            format!(
                "{}–{}",
                in_unit(s, r.direct_band_mm.0),
                in_unit(s, r.direct_band_mm.1)
            )
        };
        Some(format!("{} / {}", b(n), b(f)))
    });
    let _ = writeln!(md, "\n![Working ranges per pair](ranges.svg)\n");
    let _ = writeln!(
        md,
        "## Edges\n\n| screen | camera | side | estimator | near (mm) | ± (mm) | far (mm) | ± (mm) | probes | critical distance (mm) | direct band (mm) | thumbnail band (mm) |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let edge = |e: &Option<Edge>| match e {
        Some(e) if e.status == EdgeStatus::Censored => (num(e.distance_mm), "censored".into()),
        Some(e) => (num(e.distance_mm), num(e.uncertainty_mm)),
        None => ("none".into(), String::new()),
    };
    for r in results {
        let (n, nu) = edge(&r.near);
        let (f, fu) = edge(&r.far);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {n} | {nu} | {f} | {fu} | {} | {:.1} | {:.0}–{:.0} | {:.0}–{:.0} |",
            r.screen,
            r.camera,
            r.side,
            r.estimator,
            r.probes,
            r.critical_distance_mm,
            r.direct_band_mm.0,
            r.direct_band_mm.1,
            r.thumbnail_band_mm.0,
            r.thumbnail_band_mm.1
        );
    }
    let edges: Vec<usize> = results
        .iter()
        .filter(|r| r.near.is_some())
        .map(|r| r.probes)
        .collect();
    if !edges.is_empty() {
        let _ = writeln!(
            md,
            "\nProbes per searched side: {:.1} on average ({} photos each), {} to {}.",
            edges.iter().sum::<usize>() as f64 / edges.len() as f64,
            spec.poses,
            edges.iter().min().unwrap_or(&0),
            edges.iter().max().unwrap_or(&0)
        );
    }
    let _ = write!(
        md,
        "\nOver every probe photo of the searches (the bisection crowds them at the band's edges, so they are no uniform sample of the range).\n\n{}",
        quality::section(recs, CALIBRATION_SVG)
    );
    md
}

/// The file name of the range finder's calibration plot.
pub const CALIBRATION_SVG: &str = "ranges_calibration.svg";

const COLOURS: [&str; 4] = ["#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd"];

/// `ranges.svg`: one panel per screen (its own linear distance axis: the near-field screens
/// at tens of cm, the LED wall at metres), one row per camera; in a row the analytic direct
/// band (grey) and each estimator's measured ranges (colour), near and far side, and the
/// critical distance (red line).
pub fn ranges_svg(spec: &RangeSpec, results: &[RangeResult]) -> String {
    let mut by_screen: BTreeMap<&str, Vec<&RangeResult>> = BTreeMap::new();
    for r in results {
        by_screen.entry(&r.screen).or_default().push(r);
    }
    let names = spec.names();
    let n_est = names.len();
    let bar = 10.0;
    let row_h = bar * (n_est as f64 + 1.0) + 10.0;
    let (w, l, r) = (820.0, 60.0, 20.0);
    let mut panels = Vec::new();
    let mut h = 40.0 + 16.0;
    for (s, rs) in &by_screen {
        let cams: Vec<&str> = rs
            .iter()
            .map(|r| r.camera.as_str())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let ph = 30.0 + row_h * cams.len() as f64 + 40.0;
        panels.push((*s, rs, cams, h, ph));
        h += ph;
    }
    let mut svg = svg_frame(
        "Working ranges: measured beside the analytic direct band",
        (w, h),
        (0.0, 0.0, 0.0, 0.0),
    );
    // The frame's plot box spans the whole image here; draw panels inside it.
    let _ = writeln!(
        svg,
        "<rect x=\"{l}\" y=\"30\" width=\"{}\" height=\"{bar}\" fill=\"#bbb\"/><text x=\"{}\" y=\"39\">analytic [0.03, 0.15]·2/P</text>",
        bar * 2.0,
        l + bar * 2.0 + 4.0
    );
    for (i, e) in names.iter().enumerate() {
        let x = l + 220.0 + 130.0 * i as f64;
        let _ = writeln!(
            svg,
            "<rect x=\"{x}\" y=\"30\" width=\"{}\" height=\"{bar}\" fill=\"{}\"/><text x=\"{}\" y=\"39\">{}</text>",
            bar * 2.0,
            COLOURS[i % COLOURS.len()],
            x + bar * 2.0 + 4.0,
            esc(e)
        );
    }
    let x = l + 220.0 + 130.0 * n_est as f64;
    let _ = writeln!(
        svg,
        "<line x1=\"{x}\" x2=\"{x}\" y1=\"28\" y2=\"42\" stroke=\"red\" stroke-width=\"2\"/><text x=\"{}\" y=\"39\">critical distance</text>",
        x + 6.0
    );
    for (s, rs, cams, top, ph) in panels {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for r in rs.iter() {
            for v in [
                r.direct_band_mm.0,
                r.direct_band_mm.1,
                r.critical_distance_mm,
            ]
            .into_iter()
            .chain(r.near.map(|e| e.distance_mm))
            .chain(r.far.map(|e| e.distance_mm))
            {
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        if !(hi > lo) {
            (lo, hi) = (0.0, 1.0);
        }
        let pad = 0.05 * (hi - lo);
        let (lo, hi) = (lo - pad, hi + pad);
        let px = |d: f64| l + (d - lo) / (hi - lo) * (w - l - r);
        let y0 = top + 24.0;
        let y1 = top + ph - 36.0;
        let _ = writeln!(
            svg,
            "<text x=\"{l}\" y=\"{}\" font-size=\"13\">{}</text>",
            top + 16.0,
            esc(&format!("{s}: distance (mm)"))
        );
        let _ = writeln!(
            svg,
            "<rect x=\"{l}\" y=\"{y0}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"black\"/>",
            w - l - r,
            y1 - y0
        );
        for k in 0..=5 {
            let d = lo + (hi - lo) * k as f64 / 5.0;
            let x = px(d);
            let _ = writeln!(
                svg,
                "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{y0}\" y2=\"{y1}\" stroke=\"#eee\"/><text x=\"{x:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
                y1 + 14.0,
                fmt_tick(d)
            );
        }
        for (ci, c) in cams.iter().enumerate() {
            let ry = y0 + 5.0 + row_h * ci as f64;
            let _ = writeln!(
                svg,
                "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{c}</text>",
                l - 6.0,
                ry + row_h / 2.0
            );
            for rr in rs.iter().filter(|r| r.camera == *c) {
                let mut rect = |a: f64, b: f64, y: f64, fill: &str| {
                    let (a, b) = (px(a.min(b)), px(a.max(b)));
                    let _ = writeln!(
                        svg,
                        "<rect x=\"{a:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{}\" fill=\"{fill}\"/>",
                        (b - a).max(1.0),
                        bar - 2.0
                    );
                };
                if names.first() == Some(&rr.estimator) {
                    rect(rr.direct_band_mm.0, rr.direct_band_mm.1, ry, "#bbb");
                }
                if let (Some(i), Some(n), Some(f)) = (
                    names.iter().position(|e| *e == rr.estimator),
                    rr.near,
                    rr.far,
                ) {
                    rect(
                        n.distance_mm,
                        f.distance_mm,
                        ry + bar * (i as f64 + 1.0),
                        COLOURS[i % COLOURS.len()],
                    );
                }
            }
            if let Some(dc) = rs
                .iter()
                .find(|r| r.camera == *c)
                .map(|r| r.critical_distance_mm)
            {
                let x = px(dc);
                let _ = writeln!(
                    svg,
                    "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{:.1}\" y2=\"{:.1}\" stroke=\"red\" stroke-width=\"2\"/>",
                    ry - 2.0,
                    ry + row_h - 8.0
                );
            }
        }
    }
    svg.push_str("</svg>\n");
    svg
}

/// Writes `ranges.csv`, `ranges.md`, `ranges.svg` and `ranges_calibration.svg` into `out`
/// (each atomically); `recs`: the rows of `results.csv`.
///
/// # Errors
/// [`BenchError::Io`].
pub fn write(
    out: &Path,
    spec: &RangeSpec,
    criterion: &Criterion,
    results: &[RangeResult],
    photos: usize,
    recs: &[Rec],
) -> Result<(), BenchError> {
    write_atomic(
        &out.join("ranges.csv"),
        ranges_csv(results, criterion).as_bytes(),
    )?;
    write_atomic(
        &out.join("ranges.svg"),
        ranges_svg(spec, results).as_bytes(),
    )?;
    write_atomic(
        &out.join("ranges.md"),
        ranges_md(spec, criterion, results, photos, recs).as_bytes(),
    )?;
    write_atomic(
        &out.join(CALIBRATION_SVG),
        quality::calibration_svg(recs).as_bytes(),
    )
}
