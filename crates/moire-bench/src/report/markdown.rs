//! `report.md`, `working_ranges.csv` and the bench's SVG plots (`calibration.svg` among them)
//! from the parsed rows.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::{BenchError, PlanSpec, report, runner, score, write_atomic};

/// Writes `report.md`, `working_ranges.csv` and the SVG plots (`calibration.svg`: the σ
/// calibration of [`report::quality`]).
///
/// # Errors
/// [`BenchError::Io`].
pub fn write_report(
    out: &Path,
    recs: &[report::Rec],
    plan: &PlanSpec,
    backend: &str,
) -> Result<(), BenchError> {
    let wr = report::working_ranges(recs);
    write_atomic(
        &out.join("working_ranges.csv"),
        report::working_ranges_csv(&wr).as_bytes(),
    )?;
    let mut md = String::new();
    let photos: std::collections::BTreeSet<usize> = recs.iter().map(|r| r.job).collect();
    let _ = writeln!(md, "# Moiré pose bench\n");
    let _ = writeln!(
        md,
        "{} photos × {} estimators, backend {backend}, seed {}. Poses: tilt of the optical axis uniform in 0–{}° in a random direction, roll uniform in ±{}°. Sensor noise on; the photo is rendered over the centred window the estimators read (centre part with its POI ROIs, and the full mode's ROI grid of side {} × the short side) and placed in a black frame of the camera's full size.\n",
        photos.len(),
        runner::estimators_of(plan).len(),
        plan.seed,
        plan.max_tilt_deg,
        plan.max_roll_deg,
        runner::FULL_EXTENT_FRAC
    );
    let _ = writeln!(
        md,
        "Estimators: `paper` (§5–§7 with thin-lens and ray corrections, sub-bin peaks, near/far from the colour phase), `paper-no-thumbnail` (the same without §6.3), `paper-literal` (the paper as printed: pinhole `f`, depth as distance, grid-bin peaks, near side assumed), `full` (least-squares fit of distance, tilts and roll to a grid of local moiré vectors), `checkerboard-pnp` (saddle-point corners of a checkerboard shown on the screen + homography PnP; only on photos of checkerboard content), `aruco-pnp` (the four sub-pixel outer corners of a decoded DICT_4X4_50 marker shown on the screen + the same homography PnP; only on photos of ArUco content).\n"
    );
    let _ = writeln!(
        md,
        "## Overall\n\n| estimator | photos | success | median pos. error (mm) | p90 pos. error (mm) | median MAE (°) | median abs. roll error (°) | median abs. distance error (mm) | median own σ_d (mm) | median abs. error / σ_d | median time (ms) |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let f = |v: f64, p: usize| {
        if v.is_finite() {
            format!("{v:.p$}")
        } else {
            "–".into()
        }
    };
    for (e, s) in report::by_estimator(recs) {
        let _ = writeln!(
            md,
            "| {e} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            s.n,
            f(100.0 * s.success_rate, 0) + " %",
            f(s.median_position_error_mm, 3),
            f(s.p90_position_error_mm, 3),
            f(s.median_mae_deg, 3),
            f(s.median_abs_roll_error_deg, 3),
            f(s.median_abs_distance_error_mm, 3),
            f(s.median_sigma_distance_mm, 4),
            f(s.median_abs_z_distance, 2),
            f(s.median_time_ms, 0)
        );
    }
    let mut by_e: BTreeMap<&str, Vec<&report::Rec>> = BTreeMap::new();
    for r in recs {
        by_e.entry(&r.estimator).or_default().push(r);
    }
    // Success against the physics: is the photo's moiré (truth, tilt and roll included) inside
    // the band the moiré estimators resolve (their default `min_cycles` across the centre part
    // up to `max_thumbnail_frac·f_c`)? Roll speeds the moiré up, so a swept distance can hold
    // photos on both sides of the band edge.
    let est = moire_pose::EstimateOptions::default();
    let band_of = report::quality::band_of;
    let _ = writeln!(
        md,
        "\nBy the truth moiré (the faster raster's moiré vector at the image centre, tilt and roll included) against the resolvable band `[{} cycles per centre part, {}·f_c]`. A wrong pose is one returned as a success but off by more than {:.0} % of the distance or {}° of posture (MAE): nobody should trust it, and there should be none; beyond the band refusing is right.\n\n| estimator | in band: photos | success | wrong | median pos. error (mm) | beyond the band: photos | success (should fail) | wrong |\n|---|---|---|---|---|---|---|---|",
        est.min_cycles,
        est.max_thumbnail_frac,
        100.0 * report::WRONG_POSE_DISTANCE_FRAC,
        report::WRONG_POSE_MAE_DEG
    );
    for (e, rs) in &by_e {
        let mut inside = Vec::new();
        let mut outside = Vec::new();
        for r in rs.iter().copied().filter(|r| !r.skipped) {
            match band_of(r) {
                Some(true) => inside.push(r),
                Some(false) => outside.push(r),
                None => {}
            }
        }
        let si = report::summarize(&inside);
        let so = report::summarize(&outside);
        let wrong = |rs: &[&report::Rec]| rs.iter().filter(|r| report::is_wrong_pose(r)).count();
        let _ = writeln!(
            md,
            "| {e} | {} | {} | {} | {} | {} | {} | {} |",
            si.n,
            f(100.0 * si.success_rate, 0) + " %",
            wrong(&inside),
            f(si.median_position_error_mm, 3),
            so.n,
            f(100.0 * so.success_rate, 0) + " %",
            wrong(&outside)
        );
    }
    let _ = writeln!(
        md,
        "\nPer axis (median of |error| over successes):\n\n| estimator | X (mm) | Y (mm) | Z (mm) | u (°) | v (°) | w (°) |\n|---|---|---|---|---|---|---|"
    );
    for (e, rs) in &by_e {
        let ok: Vec<&&report::Rec> = rs.iter().filter(|r| r.ok).collect();
        let m = |g: &dyn Fn(&report::Rec) -> f64| {
            f(
                score::median(&ok.iter().map(|r| g(r).abs()).collect::<Vec<_>>()),
                3,
            )
        };
        let _ = writeln!(
            md,
            "| {e} | {} | {} | {} | {} | {} | {} |",
            m(&|r| r.error_xyz_mm[0]),
            m(&|r| r.error_xyz_mm[1]),
            m(&|r| r.error_xyz_mm[2]),
            m(&|r| r.error_uvw_deg[0]),
            m(&|r| r.error_uvw_deg[1]),
            m(&|r| r.error_uvw_deg[2])
        );
    }
    // Plots: CDFs (Fig. 11).
    let cdf_series = |g: &dyn Fn(&report::Rec) -> f64| -> Vec<(String, Vec<(f64, f64)>)> {
        by_e.iter()
            .map(|(e, rs)| {
                (
                    e.to_string(),
                    report::cdf(&rs.iter().filter(|r| r.ok).map(|r| g(r)).collect::<Vec<_>>()),
                )
            })
            .collect()
    };
    write_atomic(
        &out.join("cdf_position.svg"),
        report::svg_plot(
            "CDF of position error",
            "position error (mm, log)",
            "fraction of successes",
            &cdf_series(&|r| r.position_error_mm),
            true,
        )
        .as_bytes(),
    )?;
    write_atomic(
        &out.join("cdf_orientation.svg"),
        report::svg_plot(
            "CDF of orientation MAE",
            "MAE (°, log)",
            "fraction of successes",
            &cdf_series(&|r| r.mae_deg),
            true,
        )
        .as_bytes(),
    )?;
    let _ = writeln!(
        md,
        "\n![CDF of position error](cdf_position.svg) ![CDF of orientation error](cdf_orientation.svg)\n"
    );

    // Coverage, wrong poses and σ calibration per screen and camera, and its plot.
    write_atomic(
        &out.join("calibration.svg"),
        report::quality::calibration_svg(recs).as_bytes(),
    )?;
    let _ = writeln!(md, "{}", report::quality::section(recs, "calibration.svg"));
    let _ = writeln!(
        md,
        "## Working ranges\n\nA distance passes when every photo there succeeds with position error ≤ {:.0} % of the distance and MAE ≤ {}°; the range is the longest run of passing swept distances on each side of the critical distance `d_c = f + T_s·f/(c·P)`. Predicted: the distances where the centre moiré frequency lies in the paper's resolvable band `f_m ∈ [0.03, 0.15]` cycles/px (direct) and `[0.03, 0.4]` (thumbnail), scaled by `2/P` for a colour period `P` (the 0.4 limit exceeds the colour lattice's Nyquist frequency 1/(2P) = 0.25, so it cannot be reached).\n",
        100.0 * report::RANGE_MAX_REL_POSITION_ERROR,
        report::RANGE_MAX_MAE_DEG
    );
    let _ = writeln!(
        md,
        "| screen | camera | side | estimator | measured (mm) | median pos. error (mm) | median MAE (°) | predicted direct (mm) | predicted thumbnail (mm) |\n|---|---|---|---|---|---|---|---|---|"
    );
    for w in &wr {
        let iv = w
            .interval_mm
            .map(|(a, b)| format!("{a:.0}–{b:.0}"))
            .unwrap_or_else(|| "none".into());
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {iv} | {} | {} | {:.0}–{:.0} | {:.0}–{:.0} |",
            w.screen,
            w.camera,
            w.side,
            w.estimator,
            f(w.median_position_error_mm, 3),
            f(w.median_mae_deg, 3),
            w.predicted_direct_mm.0,
            w.predicted_direct_mm.1,
            w.predicted_thumbnail_mm.0,
            w.predicted_thumbnail_mm.1
        );
    }
    // Error vs distance per pair for the paper and full estimators (Figs. 12, 13).
    let mut pairs: Vec<(String, String)> = recs
        .iter()
        .filter(|r| r.sweep == "range")
        .map(|r| (r.screen.clone(), r.camera.clone()))
        .collect();
    pairs.dedup();
    pairs.sort();
    pairs.dedup();
    for (s, c) in pairs.iter().take(8) {
        let series: Vec<(String, Vec<(f64, f64)>)> = by_e
            .iter()
            .map(|(e, rs)| {
                let mut p: Vec<(f64, f64)> = rs
                    .iter()
                    .filter(|r| r.ok && r.sweep == "range" && &r.screen == s && &r.camera == c)
                    .map(|r| (r.distance_mm, r.position_error_mm))
                    .collect();
                p.sort_by(|a, b| a.0.total_cmp(&b.0));
                (e.to_string(), p)
            })
            .collect();
        let name = format!("error_vs_distance_{s}_{c}.svg");
        write_atomic(
            &out.join(&name),
            report::svg_plot(
                &format!("{s} × {c}: position error vs distance"),
                "distance (mm)",
                "position error (mm)",
                &series,
                false,
            )
            .as_bytes(),
        )?;
        let _ = writeln!(md, "\n![{s} × {c}]({name})");
    }
    // Factor sweeps (Figs. 14, 15).
    for (sweep, title, key) in [
        ("brightness", "Screen brightness", 0),
        ("content", "Screen content", 1),
        (
            "baseline",
            "Moiré vs checkerboard + PnP and ArUco + PnP (same poses)",
            2,
        ),
        ("light", "Ambient light (dark / dim / well-lit room)", 3),
        (
            "display",
            "Display technology: DC vs PWM dimming × shutter speed (rolling shutter)",
            3,
        ),
        (
            "jpeg",
            "Photo encoding: JPEG 4:2:0 (the other sweeps' photos are lossless PNG)",
            3,
        ),
    ] {
        let rs: Vec<&report::Rec> = recs.iter().filter(|r| r.sweep == sweep).collect();
        if rs.is_empty() {
            continue;
        }
        let _ = writeln!(
            md,
            "\n## {title}\n\n| level | estimator | success | median pos. error (mm) | median MAE (°) |\n|---|---|---|---|---|"
        );
        let mut g: BTreeMap<(String, String), Vec<&report::Rec>> = BTreeMap::new();
        for r in rs {
            let level = match key {
                0 => format!("{:.0} %", 100.0 * r.brightness),
                1 => r.content.clone(),
                2 => format!("{:.0} mm, {}", r.distance_mm, r.content),
                _ => r
                    .overrides
                    .replace("screen.pwm_frequency_hz=240.0", "240 Hz")
                    .replace(
                        "isp.jpeg=true;isp.chroma_subsampling=\"420\";isp.jpeg_quality=",
                        "quality ",
                    )
                    .replace(';', " "),
            };
            g.entry((level, r.estimator.clone())).or_default().push(r);
        }
        let mut levels: Vec<String> = Vec::new();
        let mut names: Vec<String> = Vec::new();
        let mut sums: BTreeMap<(String, String), report::Summary> = BTreeMap::new();
        for ((level, e), v) in g {
            let s = report::summarize(&v);
            let _ = writeln!(
                md,
                "| {level} | {e} | {} % | {} | {} |",
                f(100.0 * s.success_rate, 0),
                f(s.median_position_error_mm, 3),
                f(s.median_mae_deg, 3)
            );
            if !levels.contains(&level) {
                levels.push(level.clone());
            }
            if !names.contains(&e) {
                names.push(e.clone());
            }
            sums.insert((level, e), s);
        }
        // Bars per level (Figs. 14–19): median position error (log) and success rate.
        let bars = |pick: &dyn Fn(&report::Summary) -> f64| -> Vec<(String, Vec<f64>)> {
            names
                .iter()
                .map(|e| {
                    let v = levels
                        .iter()
                        .map(|l| sums.get(&(l.clone(), e.clone())).map_or(f64::NAN, pick))
                        .collect();
                    (e.clone(), v)
                })
                .collect()
        };
        let err_name = format!("factor_{sweep}_error.svg");
        let ok_name = format!("factor_{sweep}_success.svg");
        write_atomic(
            &out.join(&err_name),
            report::svg_bars(
                &format!("{title}: median position error"),
                "median position error (mm, log)",
                &levels,
                &bars(&|s| s.median_position_error_mm),
                true,
            )
            .as_bytes(),
        )?;
        write_atomic(
            &out.join(&ok_name),
            report::svg_bars(
                &format!("{title}: success rate"),
                "success (%)",
                &levels,
                &bars(&|s| 100.0 * s.success_rate),
                false,
            )
            .as_bytes(),
        )?;
        let _ = writeln!(
            md,
            "\n![{title}: error]({err_name}) ![{title}: success]({ok_name})"
        );
    }
    // Failure reasons: the moiré estimators' texts lead with the check that refused
    // (`moire_pose::Check`); counted in band and beyond it, since a refusal beyond the band is
    // right and one in band costs coverage.
    let mut reasons: BTreeMap<(String, String), [usize; 3]> = BTreeMap::new();
    for r in recs.iter().filter(|r| !r.ok) {
        let head: String = r
            .error
            .split(':')
            .next()
            .unwrap_or("")
            .chars()
            .take(60)
            .collect();
        let n = reasons.entry((r.estimator.clone(), head)).or_default();
        match report::quality::band_of(r) {
            Some(true) => n[0] += 1,
            Some(false) => n[1] += 1,
            None => n[2] += 1,
        }
    }
    if !reasons.is_empty() {
        let _ = writeln!(
            md,
            "\n## Failures\n\nBy the text's lead (a moiré estimator's check), counted by the photo's band (as in the coverage section; `?`: no truth moiré or camera not catalogued).\n\n| estimator | reason | in band | beyond | ? | all |\n|---|---|---|---|---|---|"
        );
        for ((e, why), [a, b, c]) in reasons {
            let _ = writeln!(
                md,
                "| {e} | {} | {a} | {b} | {c} | {} |",
                why.replace('|', "/"),
                a + b + c
            );
        }
    }
    write_atomic(&out.join("report.md"), md.as_bytes())
}
