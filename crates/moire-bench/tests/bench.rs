//! Bench mechanics: resume after a crash, working-range logic, baseline checks, and a small
//! seeded regression check against the repository's baseline.

use std::collections::BTreeMap;
use std::path::Path;

use moire_bench::report::{parse, working_ranges};
use moire_bench::runner::{HEADER, ResultsFile, Row};
use moire_bench::{Job, Summary, Sweep, check};

fn job(index: usize, distance_mm: f64) -> Job {
    Job {
        index,
        sweep: Sweep::Range,
        screen: "S1".into(),
        camera: "C1".into(),
        distance_mm,
        yaw_deg: 1.0,
        pitch_deg: -2.0,
        roll_deg: 3.0,
        content: "white".into(),
        brightness: 1.0,
        seed: 7,
        overrides: vec!["light.ambient_lux=20".into()],
    }
}

fn row(j: &Job, est: &str, err_mm: Option<f64>) -> Row {
    Row {
        job: j.clone(),
        estimator: est.into(),
        failure: if err_mm.is_none() {
            Some("no moiré: \"quoted\", with comma".into())
        } else {
            None
        },
        skipped: false,
        errors: err_mm.map(|e| moire_bench::score::Errors {
            position_mm: e,
            position_xyz_mm: [e, 0.0, 0.0],
            axis_deg: [0.1; 3],
            mae_deg: 0.1,
            distance_mm: e,
            roll_deg: 0.05,
        }),
        est_distance_mm: j.distance_mm,
        sigma_distance_mm: 0.01,
        fit_residual_cyc_per_px: f64::NAN,
        time_ms: 5.0,
        render_s: 1.0,
        truth_moire_cpp: 0.1,
        branch_decision: "colour_phase".into(),
        centre_reading_mm: j.distance_mm,
        identity_deg: 12.0,
    }
}

#[test]
fn a_killed_run_resumes_without_losing_or_redoing_photos() {
    let dir = std::env::temp_dir().join(format!("moire-bench-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("results.csv");
    let (mut f, done) = ResultsFile::open(&path, 2).expect("open");
    assert!(done.is_empty());
    let (a, b) = (job(0, 300.0), job(1, 320.0));
    f.append(&[row(&a, "paper", Some(1.0)), row(&a, "full", None)])
        .expect("append");
    drop(f);
    // A kill mid-job: one of job 1's two rows, then a torn line.
    let mut text = std::fs::read_to_string(&path).expect("read");
    text.push_str(&row(&b, "paper", Some(2.0)).csv());
    text.push('\n');
    text.push_str("1,range,S1,C1,320.0");
    std::fs::write(&path, text).expect("write");
    let (_f, done) = ResultsFile::open(&path, 2).expect("reopen");
    assert_eq!(
        done.into_iter().collect::<Vec<_>>(),
        [0],
        "job 0 complete, job 1 to redo"
    );
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(text.starts_with(HEADER));
    assert_eq!(text.lines().count(), 3, "header + job 0's two rows: {text}");
    let recs = parse(&text);
    assert_eq!(recs.len(), 2);
    assert!(
        recs[1].error.contains("\"quoted\", with comma"),
        "quotes round-trip: {}",
        recs[1].error
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn working_range_is_the_longest_run_of_passing_distances() {
    // d_c(S1, C1) ≈ 320 mm: far-side distances 340..440; 380 fails (error 1 % + ).
    let mut text = format!("{HEADER}\n");
    for (k, (d, e)) in [
        (340.0, 0.5),
        (360.0, 0.6),
        (380.0, 9.0),
        (400.0, 0.5),
        (420.0, 0.5),
        (440.0, 0.7),
    ]
    .iter()
    .enumerate()
    {
        text.push_str(&row(&job(k, *d), "paper", Some(*e)).csv());
        text.push('\n');
    }
    let wr = working_ranges(&parse(&text));
    let far = wr.iter().find(|w| w.side == "far").expect("far");
    assert_eq!(far.interval_mm, Some((400.0, 440.0)));
    assert!((far.median_position_error_mm - 0.5).abs() < 1e-9);
    let near = wr.iter().find(|w| w.side == "near").expect("near");
    assert_eq!(near.interval_mm, None);
    // The analytic band is on the right side of d_c.
    assert!(far.predicted_direct_mm.0 > 320.0 && near.predicted_direct_mm.1 < 320.0);
}

#[test]
fn check_flags_each_worse_metric() {
    let s = |rate: f64, pe: f64, mae: f64| Summary {
        n: 10,
        success_rate: rate,
        wrong_poses: 0,
        median_position_error_mm: pe,
        p90_position_error_mm: pe,
        median_mae_deg: mae,
        median_abs_distance_error_mm: pe,
        median_abs_roll_error_deg: mae,
        median_sigma_distance_mm: 0.01,
        median_abs_z_distance: 1.0,
        median_time_ms: 1.0,
    };
    let base = moire_bench::Baseline {
        plan: moire_bench::PlanSpec::quick(),
        metrics: BTreeMap::from([("paper".to_string(), s(1.0, 1.0, 0.1))]),
        tolerance_success_rate: 0.05,
        tolerance_relative: 0.25,
        tolerance_position_mm: 0.05,
        tolerance_mae_deg: 0.01,
    };
    assert!(
        check(
            &base,
            &BTreeMap::from([("paper".to_string(), s(1.0, 1.2, 0.11))])
        )
        .is_empty()
    );
    let bad = check(
        &base,
        &BTreeMap::from([("paper".to_string(), s(0.8, 1.4, 0.2))]),
    );
    assert_eq!(bad.len(), 3, "{bad:?}");
    assert_eq!(check(&base, &BTreeMap::new()).len(), 1);
    // One wrong pose more than the baseline fails on its own, whatever the medians.
    let wrong = Summary {
        wrong_poses: 1,
        ..s(1.0, 1.0, 0.1)
    };
    let bad = check(&base, &BTreeMap::from([("paper".to_string(), wrong)]));
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(bad[0].contains("wrong pose"), "{bad:?}");
}

#[test]
fn the_repository_baseline_still_holds() {
    // The small seeded regression set of scenes/bench_baseline.json (minutes on lavapipe).
    let base_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/bench_baseline.json");
    let base = moire_bench::load_baseline(&base_path).expect("baseline");
    let out = std::env::temp_dir().join(format!("moire-bench-check-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = moire_bench::Config {
        plan: base.plan.clone(),
        jobs: 1,
        gpu: false,
        progress: false,
    };
    let outcome = moire_bench::run(&cfg, &out).expect("bench");
    eprintln!("backend {}; {:?}", outcome.backend, outcome.summaries);
    let bad = check(&base, &outcome.summaries);
    assert!(bad.is_empty(), "regressions: {bad:?}");
    for f in [
        "report.md",
        "results.csv",
        "working_ranges.csv",
        "cdf_position.svg",
        "calibration.svg",
    ] {
        assert!(out.join(f).exists(), "{f} written");
    }
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        md.contains("## Coverage, wrong poses and σ calibration")
            && md.contains("](calibration.svg)"),
        "{md}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bar_charts_draw_one_bar_per_value_and_order_them_by_height() {
    let levels = vec!["100 %".to_string(), "10 %".to_string()];
    let series = vec![
        ("full".to_string(), vec![0.05, 0.5]),
        ("paper".to_string(), vec![5.0, f64::NAN]),
    ];
    let svg = moire_bench::report::svg_bars("t", "mm", &levels, &series, true);
    // Bars carry their value as a tooltip; the missing one is a gap mark.
    let heights: Vec<(f64, String)> = svg
        .lines()
        .filter(|l| l.starts_with("<rect x=") && l.contains("<title>"))
        .map(|l| {
            let h = l
                .split("height=\"")
                .nth(1)
                .expect("height")
                .split('"')
                .next()
                .expect("bar attribute");
            let v = l
                .split("<title>")
                .nth(1)
                .expect("bar attribute")
                .split('<')
                .next()
                .expect("bar attribute");
            (h.parse().expect("bar attribute"), v.to_string())
        })
        .collect();
    assert_eq!(heights.len(), 3, "{svg}");
    assert!(svg.contains(">–</text>"), "gap mark for the missing value");
    let h = |v: &str| heights.iter().find(|x| x.1 == v).expect("bar attribute").0;
    // Log scale: equal ratios give equal steps.
    assert!(h("0.050") < h("0.500") && h("0.500") < h("5.00"));
    assert!(((h("0.500") - h("0.050")) - (h("5.00") - h("0.500"))).abs() < 0.2);
}

#[test]
fn the_quick_plan_sees_every_pair_once_and_every_device_on_both_sides() {
    let plan = moire_bench::PlanSpec::quick();
    let jobs = moire_bench::plan::jobs(&plan).expect("jobs");
    let cat = moire_model::Catalog::builtin();
    assert_eq!(jobs.len(), plan.pairs.len());
    let mut sides: BTreeMap<String, [bool; 2]> = BTreeMap::new();
    for (job, (s, c)) in jobs.iter().zip(&plan.pairs) {
        assert_eq!((&job.screen, &job.camera), (s, c));
        let d_c = moire_bench::plan::critical_distance_mm(
            &cat.screen(s).expect("screen"),
            &cat.camera(c).expect("camera"),
        );
        let far = usize::from(job.distance_mm > d_c);
        for device in [s, c] {
            sides.entry(device.clone()).or_default()[far] = true;
        }
    }
    assert_eq!(sides.len(), 4 + 7);
    for (device, seen) in sides {
        assert_eq!(seen, [true, true], "{device}: near, far");
    }
}

/// A `phone` plan renders the same jobs with the realism preset added to every job's scene
/// overrides (so its photos' truth and the results record it), and its scenes resolve to the
/// phone ISP with noise; a `lab` plan's jobs and serialised plan are those of a plan that
/// never heard of realism (stored baselines keep their bytes).
#[test]
fn a_phone_plan_adds_the_realism_preset_to_every_job() {
    let lab = moire_bench::PlanSpec::quick();
    let phone = moire_bench::PlanSpec {
        realism: moire_model::Realism::Phone,
        ..lab.clone()
    };
    let (jl, jp) = (
        moire_bench::plan::jobs(&lab).expect("lab jobs"),
        moire_bench::plan::jobs(&phone).expect("phone jobs"),
    );
    assert_eq!(jl.len(), jp.len());
    for (a, b) in jl.iter().zip(&jp) {
        assert!(!a.overrides.iter().any(|o| o.contains("realism")));
        let mut want = a.overrides.clone();
        want.push("realism=\"phone\"".into());
        assert_eq!(b.overrides, want);
        assert_eq!((a.distance_mm, a.seed), (b.distance_mm, b.seed));
    }
    let scene = moire_bench::runner::scene(&jp[0]).expect("scene");
    assert_eq!(scene.realism, moire_model::Realism::Phone);
    assert!(scene.sensor.noise && scene.isp.denoise > 0.0);
    let lab_json = serde_json::to_value(&lab).expect("json");
    assert!(lab_json.get("realism").is_none(), "{lab_json}");
    let back: moire_bench::PlanSpec =
        serde_json::from_value(serde_json::to_value(&phone).expect("json")).expect("plan");
    assert_eq!(back.realism, moire_model::Realism::Phone);
}

/// The `game` content, the JPEG sweep and then the later contents follow every other factor
/// job (earlier jobs keep their indices, so their poses and seeds), at the factor sweeps'
/// distance, and the JPEG jobs ask for a 4:2:0 JPEG at qualities 92 and 75.
#[test]
fn the_jpeg_and_game_levels_come_last_at_the_factor_distance() {
    let plan = moire_bench::PlanSpec {
        pairs: vec![("S1".into(), "C1".into())],
        distances_per_side: 0,
        photos_per_factor: 2,
        ..moire_bench::PlanSpec::full()
    };
    let jobs = moire_bench::plan::jobs(&plan).expect("jobs");
    let last_old = jobs
        .iter()
        .rposition(|j| j.sweep == moire_bench::plan::Sweep::Baseline)
        .expect("baseline jobs");
    let late: Vec<&moire_bench::plan::Job> = jobs[last_old + 1..].iter().collect();
    let later = moire_bench::plan::LATER_CONTENTS;
    assert_eq!(
        late.len(),
        2 + 2 * 2 + 2 * later.len(),
        "game × 2, then JPEG q92 × 2 and q75 × 2, then the later contents × 2"
    );
    assert!(late[..2].iter().all(|j| j.content == "game"));
    let d = jobs[0].distance_mm;
    for (j, content) in late[6..].iter().zip(later.iter().flat_map(|c| [c, c])) {
        assert_eq!(j.sweep, moire_bench::plan::Sweep::Content);
        assert_eq!(&j.content, content);
        assert_eq!(j.distance_mm.to_bits(), d.to_bits());
        assert!(j.overrides.is_empty());
    }
    for (j, q) in late[2..6].iter().zip(["92", "92", "75", "75"]) {
        assert_eq!(j.sweep, moire_bench::plan::Sweep::Jpeg);
        assert_eq!(j.content, "white");
        assert_eq!(j.distance_mm.to_bits(), d.to_bits());
        assert_eq!(
            j.overrides,
            [
                "isp.jpeg=true".to_string(),
                "isp.chroma_subsampling=\"420\"".into(),
                format!("isp.jpeg_quality={q}"),
            ]
        );
    }
    assert!(
        jobs.iter()
            .enumerate()
            .all(|(i, j)| j.index == i && !(j.content == "game" && i <= last_old))
    );
}

/// A factor-sweep photo measures its factor inside the pair's band: on the committed factor
/// runs (S1 × C1 and S4 × C7, seed 2028) every factor photo's truth moiré at the image centre
/// (the renderer's geometry, tilt and roll included) is at most the sweep band's top, 0.24
/// cycles/px. The poses drawn for their indices put some beyond it (at roll 25° the S1 × C1
/// moiré is 0.25 cycles/px): those, and only those, are drawn again. Range photos keep the pose
/// drawn for their index.
#[test]
fn factor_photos_lie_inside_the_band() {
    use moire_bench::plan::{ARUCO_CONTENT, draw_pose};
    let top_cpp = moire_bench::plan::SWEEP_BAND_CPP.1;
    for (s, c) in [("S1", "C1"), ("S4", "C7")] {
        let plan = moire_bench::PlanSpec {
            pairs: vec![(s.into(), c.into())],
            distances_per_side: 1,
            photos_per_distance: 2,
            photos_per_factor: 4,
            seed: 2028,
            ..moire_bench::PlanSpec::full()
        };
        let moire_cpp = |j: &Job| {
            moire_render::centre_moire_cpp(&moire_bench::runner::scene(j).expect("scene"))
        };
        let mut redrawn = 0;
        for j in moire_bench::plan::jobs(&plan).expect("jobs") {
            let (yaw_deg, pitch_deg, roll_deg) = draw_pose(
                plan.seed,
                j.index as u64,
                plan.max_tilt_deg,
                plan.max_roll_deg,
            );
            let first = Job {
                yaw_deg,
                pitch_deg,
                roll_deg,
                ..j.clone()
            };
            let kept = first.yaw_deg == j.yaw_deg
                && first.pitch_deg == j.pitch_deg
                && first.roll_deg == j.roll_deg;
            if j.sweep == Sweep::Range {
                assert!(kept, "range job {} was redrawn", j.index);
                continue;
            }
            let f = moire_cpp(&j);
            assert!(
                f <= top_cpp,
                "{s} × {c} factor job {}: truth moiré {f:.4} cycles/px",
                j.index
            );
            // A marker photo takes its checkerboard twin's pose, not one of its own.
            if !kept && j.content != ARUCO_CONTENT {
                redrawn += 1;
                let f0 = moire_cpp(&first);
                assert!(
                    f0 > top_cpp,
                    "job {} redrawn from {f0:.4} cycles/px",
                    j.index
                );
            }
        }
        assert!(redrawn > 0, "{s} × {c}: no factor pose left the band");
    }
}

/// Patterned and photograph-like content, from the factor sweeps' later contents (seed 2028):
/// neither mode may return a wrong pose where the content hides the moiré (S1 × C1 at 370.9 mm:
/// `checkerboard:16` at roll −6.6°, which `paper` refuses by `side_undecided` and `full` by
/// `field_misfit`; two `stripes_h:2` photos, whose strongest peaks are the content's, and
/// whose readings of them fit their CFA-only phases on the sensor's mosaic by 55° and 85°, so
/// that reading those phases there returned them 58 and 97 mm off), and where the moiré shows
/// through the picture the full mode reads it as on a white screen (S4 × C7 at 5233.9 mm,
/// `natural`: 2.2 mm and 0.02° off on the simd photo, against 0.23 mm on white at other poses).
#[test]
fn patterned_and_natural_content_give_no_wrong_pose() {
    let plan = |s: &str, c: &str| moire_bench::PlanSpec {
        pairs: vec![(s.into(), c.into())],
        distances_per_side: 0,
        photos_per_factor: 4,
        seed: 2028,
        ..moire_bench::PlanSpec::full()
    };
    let job = |s: &str, c: &str, index: usize, content: &str| {
        let j = moire_bench::plan::jobs(&plan(s, c)).expect("jobs")[index].clone();
        assert_eq!(j.content, content, "the plan's job {index}");
        j
    };
    assert_no_wrong_pose(&job("S1", "C1", 131, "checkerboard:16"));
    for index in [138, 139] {
        assert_no_wrong_pose(&job("S1", "C1", index, "stripes_h:2"));
    }
    let natural = job("S4", "C7", 145, "natural");
    let rows = mode_rows(&natural);
    for r in &rows {
        assert_not_wrong(&natural, r);
    }
    let full = rows
        .iter()
        .find(|r| r.estimator == "full")
        .expect("full row");
    assert_answered_within(&natural, full, 0.001, 0.1);
}

/// A photo where the POIs overruled the colour phase into a wrong pose (seed 4545's S2 × C5 at
/// 155 mm, roll 18°, truth moiré 0.223 cycles/px): the colour phase chose the true reading
/// (its side phases fit by 25°), the POIs misfitted it (3.7e-3 cycles/px) and replaced it with
/// a reading at 385 mm whose side phases fit by 85°, which both modes returned 231 mm off.
/// Now the POIs may trade a colour-chosen reading only for a rival within the colour phase's
/// wide margin of it: neither mode may return a wrong pose here (a refusal is right).
#[test]
fn the_pois_do_not_overrule_the_colour_phase_into_a_wrong_pose() {
    let j = Job {
        index: 90,
        sweep: Sweep::Range,
        screen: "S2".into(),
        camera: "C5".into(),
        distance_mm: 155.484,
        yaw_deg: 4.015612935716841,
        pitch_deg: -1.0989459862258322,
        roll_deg: 18.38734239603187,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013725,
        overrides: vec![],
    };
    assert_no_wrong_pose(&j);
}

/// Renders `j` (simd) and runs both moiré modes on it: their rows.
fn mode_rows(j: &Job) -> Vec<Row> {
    let rows = moire_bench::runner::run_job(
        j,
        moire_bench::runner::Render::Simd,
        &moire_bench::runner::estimators()
            .into_iter()
            .filter(|e| e.name == "full" || e.name == "paper")
            .collect::<Vec<_>>(),
    )
    .expect("render");
    assert_eq!(rows.len(), 2);
    rows
}

/// Renders `j` (simd) and asserts that neither moiré mode returns a wrong pose (a refusal
/// passes).
fn assert_no_wrong_pose(j: &Job) {
    for r in &mode_rows(j) {
        assert_not_wrong(j, r);
    }
}

/// Asserts that row `r` of job `j` is not a wrong pose (a refusal passes).
fn assert_not_wrong(j: &Job, r: &Row) {
    if let Some(e) = &r.errors {
        assert!(
            e.position_mm <= 0.05 * j.distance_mm && e.mae_deg <= 3.0,
            "{} at {:.1} mm: a wrong pose, {:.1} mm / {:.1}° off ({})",
            r.estimator,
            j.distance_mm,
            e.position_mm,
            e.mae_deg,
            r.branch_decision
        );
    }
}

/// Renders `j` (simd) and asserts that both moiré modes refuse it by `check`.
fn assert_both_modes_refuse(j: &Job, check: &str) {
    for r in &mode_rows(j) {
        let failure = r.failure.as_deref().unwrap_or("answered");
        assert!(failure.starts_with(check), "{}: {failure}", r.estimator);
    }
}

/// Renders `j` (simd) and runs the full mode on it.
fn full_row(j: &Job) -> Row {
    let mut rows = moire_bench::runner::run_job(
        j,
        moire_bench::runner::Render::Simd,
        &moire_bench::runner::estimators()
            .into_iter()
            .filter(|e| e.name == "full")
            .collect::<Vec<_>>(),
    )
    .expect("render");
    assert_eq!(rows.len(), 1);
    rows.remove(0)
}

/// Renders `j` (simd) and asserts that the full mode answers it within `frac` of the distance
/// in position and `mae_deg` of posture.
fn assert_full_answers_within(j: &Job, frac: f64, mae_deg: f64) {
    assert_answered_within(j, &full_row(j), frac, mae_deg);
}

/// Asserts that row `r` of job `j` is an answer within `frac` of the distance in position and
/// `mae_deg` of posture.
fn assert_answered_within(j: &Job, r: &Row, frac: f64, mae_deg: f64) {
    let e = r
        .errors
        .as_ref()
        .unwrap_or_else(|| panic!("{} refused: {:?}", r.estimator, r.failure));
    assert!(
        e.position_mm <= frac * j.distance_mm && e.mae_deg <= mae_deg,
        "{} at {:.1} mm: {:.3} mm / {:.3}° off",
        r.estimator,
        j.distance_mm,
        e.position_mm,
        e.mae_deg
    );
}

/// Seed 4545's S1 × C5 photo at 598 mm (white, roll 0.9°, tilt 6°): the phone screen fills
/// only the middle of the frame, so the full mode's ROI grid's top and bottom rows straddle its
/// edges and latch onto wrong peaks (1–6·10⁻² cycles/px off). A single pass of outlier
/// rejection, made after a first fit those ROIs have pulled, keeps the milder of them and the
/// field fit misfits by 6.6·10⁻³ cycles/px (refused by `field_misfit`); passes repeated until
/// none drops anything leave the ROIs on the screen, which fit the true pose. Full mode must answer
/// this in-band photo (truth moiré 0.187 cycles/px) within 0.05 % of the distance and 0.05°.
#[test]
fn the_field_fit_drops_the_rois_on_the_screens_edge() {
    let j = Job {
        index: 39,
        sweep: Sweep::Range,
        screen: "S1".into(),
        camera: "C5".into(),
        distance_mm: 597.72615,
        yaw_deg: -4.999779965260724,
        pitch_deg: -3.2952038455034907,
        roll_deg: 0.9192979175919547,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013674,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 5e-4, 0.05);
}

/// Seed 4545's S2 × C6 (Quad Bayer) photo at 194 mm (white, roll −23.6°, tilt 8.9°, truth moiré
/// 0.117 against the colour Nyquist 0.125 cycles/px): across a third of the full mode's ROI
/// grid the tilt takes the X raster's moiré to the Nyquist, where its peak, measured at
/// 0.134–0.138 cycles/px, cannot be told from its mirror alias; those features misfitted the
/// true pose by 1–3·10⁻² cycles/px and the field fit was refused (8.5·10⁻³ RMS). Peaks measured
/// beyond the band are left out of the fit: full mode must answer within 0.05 % and 0.05°.
#[test]
fn the_field_fit_leaves_out_peaks_measured_beyond_the_band() {
    let j = Job {
        index: 101,
        sweep: Sweep::Range,
        screen: "S2".into(),
        camera: "C6".into(),
        distance_mm: 194.28075000000004,
        yaw_deg: 8.325540874460149,
        pitch_deg: -3.135621523863704,
        roll_deg: -23.63831162988623,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013736,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 5e-4, 0.05);
}

/// Seed 8383's S4 × C5 photo at 7186 mm (white, roll −20.7°, truth moiré 0.285 cycles/px, beyond
/// the band): the paper mode's reading (4091 mm) could not be checked against its POIs (no POI
/// fit), and a reading with no POI residual passed the check unexamined, 43 % off. Neither
/// mode may return a wrong pose here.
#[test]
fn a_paper_reading_its_pois_cannot_check_is_refused() {
    let j = Job {
        index: 206,
        sweep: Sweep::Range,
        screen: "S4".into(),
        camera: "C5".into(),
        distance_mm: 7186.095,
        yaw_deg: -8.512749514262913,
        pitch_deg: -3.9735160680024877,
        roll_deg: -20.68156314438666,
        content: "white".into(),
        brightness: 1.0,
        seed: 8383025355,
        overrides: vec![],
    };
    assert_no_wrong_pose(&j);
}

/// Seed 4545's S4 × C5 photo at 7186 mm (white, roll −16.3°, truth moiré 0.248 cycles/px, just
/// beyond the band): the centre reads an exact alias at 8853 mm, and once the outlier passes
/// leave only the ROIs on the screen its field fits by 1.9·10⁻³ cycles/px, inside the paper
/// mode's POI gate (3·10⁻³) but above every right full-mode fit of four 28-pair runs but one.
/// The full mode's own gate (`full_max_residual_cyc_per_px`, 1.2·10⁻³) refuses it.
#[test]
fn an_exact_alias_beyond_the_band_misfits_the_full_gate() {
    let j = Job {
        index: 207,
        sweep: Sweep::Range,
        screen: "S4".into(),
        camera: "C5".into(),
        distance_mm: 7186.095,
        yaw_deg: 1.1635261541149218,
        pitch_deg: -2.505031593582784,
        roll_deg: -16.29862551287176,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013842,
        overrides: vec![],
    };
    assert_no_wrong_pose(&j);
}

/// Seed 5151's S2 × C7 photo at 132 mm (white, roll 21.4°, truth moiré 0.236 cycles/px): a
/// rival explanation relabels the centre's reading and gives its pose, fitting the field by
/// 8.7·10⁻⁶ against 3.9·10⁻⁵, but misfits its own CFA-only colour phases by 106° where the
/// centre reading's fit by 10°. The same pose is vouched for by the centre reading's colours:
/// full mode must answer within 0.05 % and 0.05° (judged by the rival's colours alone it was
/// refused by `colour_identity`).
#[test]
fn the_centres_colours_vouch_for_a_relabelling() {
    let j = Job {
        index: 107,
        sweep: Sweep::Range,
        screen: "S2".into(),
        camera: "C7".into(),
        distance_mm: 132.144262295082,
        yaw_deg: 11.280907449920605,
        pitch_deg: 0.6198018697790832,
        roll_deg: 21.38027865121424,
        content: "white".into(),
        brightness: 1.0,
        seed: 5151015560,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 5e-4, 0.05);
}

/// Seed 9494's S1 × C1 photo at 436 mm (white, roll 1.2°, tilt 9.8°, truth moiré 0.194
/// cycles/px): the X raster's fundamental aliases to 0.183 cycles/px, above the direct band
/// (0.15), as the strongest peak of the centre's spectrum (SNR 4.5·10⁴), and the thumbnail did
/// not recover it. Without it the lattice search's reading misfitted its CFA-only colour phases
/// by 144° and both modes refused the photo (`colour_identity`). The spectrum's strongest
/// cluster now joins the thumbnail's peaks: full mode must answer within 0.05 % and 0.05°, and
/// neither mode may return a wrong pose.
#[test]
fn the_centre_keeps_the_strongest_peak_the_thumbnail_missed() {
    let j = Job {
        index: 6,
        sweep: Sweep::Range,
        screen: "S1".into(),
        camera: "C1".into(),
        distance_mm: 436.498375,
        yaw_deg: 1.1310984141059761,
        pitch_deg: -9.751892958280175,
        roll_deg: 1.179749164292252,
        content: "white".into(),
        brightness: 1.0,
        seed: 9494028488,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 5e-4, 0.05);
    assert_no_wrong_pose(&j);
}

/// Seed 4545's S1 × C2 photo at 428 mm (white, roll −2.6°, tilt 15°, truth moiré 0.203
/// cycles/px): the spectrum's strongest cluster (the X fundamental's alias, 0.189 cycles/px) and
/// the thumbnail's estimate of the same moiré (0.193, within a bin of the truth's alias at the
/// image centre) lie 5 bins apart where the tilt spreads the moiré's frequency across the
/// centre part. Taken as a second peak, the cluster took the same label and the field fit
/// misfitted by 2.8·10⁻² cycles/px; it is left out when a peak lies within two match
/// tolerances of it. Full mode must answer within 0.1 % and 0.05° (it lands 0.24 mm off,
/// 0.06 %).
#[test]
fn the_centre_does_not_take_one_moire_twice() {
    let j = Job {
        index: 14,
        sweep: Sweep::Range,
        screen: "S1".into(),
        camera: "C2".into(),
        distance_mm: 427.54724999999996,
        yaw_deg: 10.170878923339739,
        pitch_deg: -10.994980754899334,
        roll_deg: -2.620739165534415,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013649,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 1e-3, 0.05);
}

/// Seed 4545's S4 × C3 photo at 2596 mm (white, roll 13.1°, tilt 0.5°, in band): the lattice
/// search kept its 40 best seeds by score, and equal-scoring equivalents of one explanation
/// (lattice shifts and mirrors of the same labels on the same peaks) filled them, pushing the
/// true reading's seed out. Both modes returned 4138 mm, roll −10.6° (a wrong pose, 59 % off).
/// One seed per explanation is kept now: full mode must answer within 0.05 % and 0.05°.
#[test]
fn the_search_keeps_one_seed_per_explanation() {
    let j = Job {
        index: 187,
        sweep: Sweep::Range,
        screen: "S4".into(),
        camera: "C3".into(),
        distance_mm: 2596.2131147540986,
        yaw_deg: -0.002716738310980699,
        pitch_deg: 0.5142605364761242,
        roll_deg: 13.106247258192276,
        content: "white".into(),
        brightness: 1.0,
        seed: 4545013822,
        overrides: vec![],
    };
    assert_full_answers_within(&j, 5e-4, 0.05);
    assert_no_wrong_pose(&j);
}

/// A PenTile (S5 × C1) photo of seed 4545's plan: `distance_mm`, yaw, pitch, roll, scene seed.
fn pentile_job(index: usize, pose: [f64; 4], seed: u64) -> Job {
    range_job("S5", "C1", index, pose, seed)
}

/// A white range-sweep photo of `screen` × `camera`: `distance_mm`, yaw, pitch, roll, scene seed.
fn range_job(screen: &str, camera: &str, index: usize, pose: [f64; 4], seed: u64) -> Job {
    Job {
        index,
        sweep: Sweep::Range,
        screen: screen.into(),
        camera: camera.into(),
        distance_mm: pose[0],
        yaw_deg: pose[1],
        pitch_deg: pose[2],
        roll_deg: pose[3],
        content: "white".into(),
        brightness: 1.0,
        seed,
        overrides: vec![],
    }
}

/// PenTile's R and B checkerboards are read as the centred lattice of cell 2·pitch (S5 × C1:
/// critical distance 174.6 mm, where the projected pixel is one camera pixel). Near side:
/// 143.9 mm, roll 1.2°, tilt 7.8° (truth moiré 0.126 cycles/px); far side: 194.5 mm, roll
/// −2.6°, tilt 4.7° (0.091). The colour phase cannot tell the side here (B's moiré is R's
/// turned by 180° on both), so the field fit does: both readings are fitted and the other
/// side's misfits. Full mode must answer both within 0.1 % and 0.05° (0.096 and 0.022 mm off,
/// 0.07 % and 0.01 %).
#[test]
fn pentile_photos_are_read_on_both_sides_of_the_critical_distance() {
    let near = pentile_job(
        6,
        [
            143.92678586016402,
            7.641334674237459,
            1.3110073910697464,
            1.151974070143451,
        ],
        4545013641,
    );
    let far = pentile_job(
        20,
        [
            194.51560914930565,
            1.6122874732647388,
            4.385431104892233,
            -2.6407742937121057,
        ],
        4545013655,
    );
    for j in [&near, &far] {
        assert_full_answers_within(j, 1e-3, 0.05);
        assert_no_wrong_pose(j);
    }
}

/// S5 × C1 at 216.2 mm, nearly fronto-parallel (tilt 1.0°, roll −2.1°): with no perspective
/// change across the photo both sides' readings fit the field (near 133.4 mm at 2.6·10⁻⁴
/// cycles/px RMS, far 216.2 mm at 3.4·10⁻⁵, both within the 1.2·10⁻³ gate), and the colour
/// phase cannot choose. Full mode refuses (`side_undecided`) rather than assume the near side
/// (which returned 133 mm, 83 mm off, before); neither mode returns a wrong pose.
#[test]
fn a_fronto_parallel_pentile_photo_leaves_the_side_undecided() {
    let j = pentile_job(
        24,
        [
            216.19653341608065,
            0.851610565724121,
            0.5586872692317517,
            -2.1075188937045084,
        ],
        4545013659,
    );
    let row = full_row(&j);
    let failure = row.failure.as_deref().unwrap_or("answered");
    assert!(failure.starts_with("side_undecided"), "{failure}");
    assert_no_wrong_pose(&j);
}

/// Seed 7373's S5 × C1 photo at 165.6 mm (roll 24.2°, tilt 0.5°), beyond the band (truth
/// moiré 0.269 cycles/px): the paper mode's far reading (175.7 mm) fits the POIs by 1.7·10⁻⁵
/// cycles/px, 23× better than the near one (132.5 mm), and is 26° off in posture. A POI lead
/// does not decide the side on a layout whose colour phase never tells it (PenTile): both
/// modes must refuse it as `side_undecided`.
#[test]
fn a_pentile_side_is_not_taken_from_a_poi_lead() {
    let j = pentile_job(
        2,
        [
            165.607710126939,
            0.3402448830930092,
            0.358990401155363,
            24.212897999695244,
        ],
        7373022121,
    );
    assert_both_modes_refuse(&j, "side_undecided");
}

/// Seed 2929's S4 × C6 photo at 5069 mm (roll 13.2°, tilt 0.8°, far side): the colour phase did
/// not decide (the true far reading fitted it by 71°, another far one by 67°), the near side
/// was assumed and the least roll among its readings taken, 2735 mm at roll −25°, which both
/// modes returned (46 % short). That side is as assumed as `near_assumed`'s
/// (`side_assumed`), and both sides fit the POIs: 2.1·10⁻⁶ (near) and 1.7·10⁻⁶ (a far
/// reading at 6729 mm); the field fits the near reading by 4.1·10⁻⁴ and a far one (6290 mm)
/// by 2.7·10⁻⁴, neither leading by 2×. Both modes must refuse it
/// as `side_undecided`.
/// Seed 3131's S2 × C2 photo at 149.5 mm (roll 20.7°, tilt 0.8°, near
/// side), read by the least roll as well: a far reading (262 mm, roll −32°) fits the POIs by
/// 1.6·10⁻⁶, 6× better than the true near one (1.0·10⁻⁵), so a POI lead must not take the
/// side where the least roll chose; the paper mode must refuse it (`side_undecided`) and the
/// full mode answer it within 0.01 % and 0.05° (the field fits the near reading).
#[test]
fn a_side_taken_by_the_least_roll_is_checked_against_the_other() {
    let far = range_job(
        "S4",
        "C6",
        215,
        [
            5068.7634375,
            0.24972131910192646,
            0.7303922079420588,
            13.163164178565726,
        ],
        2929009002,
    );
    assert_both_modes_refuse(&far, "side_undecided");
    let near = range_job(
        "S2",
        "C2",
        65,
        [
            149.45999999999998,
            0.04891679833062593,
            0.7507997193002272,
            20.661486044567418,
        ],
        3131009458,
    );
    for r in &mode_rows(&near) {
        if r.estimator == "paper" {
            let failure = r.failure.as_deref().unwrap_or("answered");
            assert!(failure.starts_with("side_undecided"), "paper: {failure}");
        } else {
            assert_answered_within(&near, r, 1e-4, 0.05);
        }
    }
}

/// Two photos whose true reading the identity test ruled out: its CFA-only colour phase read
/// tens of degrees off, another reading's a few degrees (seed 8642's S2 × C2 at 149.5 mm, roll
/// 26.6°, truth moiré 0.225 cycles/px: the true reading 37.7° off, a far one at 279.6 mm 8.7°;
/// seed 7070's S2 × C6 at 109.7 mm, roll −10.8°: 57.9° against a far reading's 8.2°). Among
/// the readings left, the least roll took a far one that misfits the POIs (1.6·10⁻³
/// cycles/px on both): the paper mode returned 279.5 mm and 274.6 mm. The POIs fit the true
/// reading 100× and 7× better, and a reading the identity test ruled out stays a POI rival:
/// the paper mode must answer both within 1 % and 0.5° (0.26 mm / 0.08° and 0.37 mm / 0.15°
/// off on these simd photos), the full mode within 0.1 % and 0.1° (0.002 mm and 0.074 mm;
/// it refused the first photo before, `field_misfit`).
#[test]
fn a_reading_the_identity_test_rules_out_stays_a_poi_rival() {
    let photos = [
        range_job(
            "S2",
            "C2",
            64,
            [
                149.45999999999998,
                1.5940394345666695,
                1.479822508202859,
                26.626313167346176,
            ],
            8642025990,
        ),
        range_job(
            "S2",
            "C6",
            99,
            [
                109.67175,
                -8.953506036286084,
                -8.728956698032814,
                -10.753692024670412,
            ],
            7070021309,
        ),
    ];
    for j in &photos {
        for r in &mode_rows(j) {
            if r.estimator == "paper" {
                assert_answered_within(j, r, 0.01, 0.5);
            } else {
                assert_answered_within(j, r, 1e-3, 0.1);
            }
        }
    }
}

/// Seed 7070's S1 × C1 photo at 204.2 mm (white, roll 18.4°, tilt 2.7°): the moiré of the X
/// fundamental lies at (0.200, −0.100) cycles/px, `|k| = f_c/√5` (0.91 of the band's edge),
/// where the strong X raster's second harmonic aliases onto the weak Y fundamental (1/70 of
/// its power), 1.5 bins apart in the centre part and half a bin in the ROIs. Read as one peak,
/// the Y fundamental's CFA-only phase was 145° off (both modes refused it as
/// `colour_identity`) and the true pose misfitted the field by 3.0·10⁻³ cycles/px. Left out
/// where blended, the X raster alone carries the fit: full mode must answer within 0.1 % and
/// 0.1° (0.118 mm, 0.026°). The paper mode's distance and tilt are the centre raster's, which
/// the blended peak sets off: it must refuse the photo as `blended`.
#[test]
fn a_fundamental_blended_with_the_other_rasters_harmonic_is_left_out() {
    let j = range_job(
        "S1",
        "C1",
        3,
        [
            204.20162500000004,
            1.329361577200861,
            2.343045493733328,
            18.35464724272081,
        ],
        7070021213,
    );
    for r in &mode_rows(&j) {
        if r.estimator == "full" {
            assert_answered_within(&j, r, 1e-3, 0.1);
        } else {
            let failure = r.failure.as_deref().unwrap_or("answered");
            assert!(failure.starts_with("blended"), "paper: {failure}");
        }
    }
}

/// Seed 5151's S1 × C1 photo at 204.2 mm (white, roll 27.0°, fronto-parallel): the X and Y
/// fundamentals' moiré lies at 0.261 cycles/px, beyond the band's 0.245 but inside the R
/// channel's alias cell, and the band holds their second harmonics and cross terms. A raster
/// turned by about 45° whose fundamentals are the true (1, ±1) explains those as well, and
/// both modes returned it: 237.6 mm, roll 11.7° (16 % and 10° off). The beyond-band peak is
/// 10× the band's strongest (`max_beyond_band_power_ratio`, 1): both modes must refuse it as
/// `out_of_band`.
#[test]
fn a_moire_beyond_the_bands_edge_is_refused_not_read_from_its_harmonics() {
    let j = Job {
        index: 2,
        sweep: Sweep::Range,
        screen: "S1".into(),
        camera: "C1".into(),
        distance_mm: 204.20162500000004,
        yaw_deg: 0.0050572703928070326,
        pitch_deg: -0.23303602324351463,
        roll_deg: 26.95138504578047,
        content: "white".into(),
        brightness: 1.0,
        seed: 5151015455,
        overrides: vec![],
    };
    assert_both_modes_refuse(&j, "out_of_band");
}

/// The S4 × C7 factor sweep's white photo at 5234 mm (seed 2028, roll 8.1°, tilt 0.7°): the
/// colour phase was inconclusive (far 65°, near 96°) and the near side was assumed, which both
/// modes once returned, 3912 mm (25 % off). The full mode fits the far candidate the branch
/// weighed as a rival: it fits the field by 1.1·10⁻⁵ cycles/px, the near reading by
/// 3.3·10⁻⁴, and a side that fits the rival margin (2×) better decides it. The paper mode reads
/// the far candidate's POIs, which fit by 5.0·10⁻⁶ against the near's 2.3·10⁻⁴: a side whose
/// POI fit leads by `poi_rival_margin` (2×) decides it there too. Seed 9494's S4 × C3 photo at
/// 3518 mm (roll −12.3°, tilt 0.1°) is the other way round: the assumed near side is the true
/// one and fits the POIs by 4.2·10⁻⁶ against the far reading's (4826 mm) 2.7·10⁻⁵, and the
/// paper mode must keep it. Full mode must answer the
/// first within 0.01 % and 0.05°, paper mode both within 1 % and 1°; neither mode may return
/// a wrong pose.
#[test]
fn an_assumed_side_is_checked_against_the_other() {
    let j = Job {
        index: 18,
        sweep: Sweep::Content,
        screen: "S4".into(),
        camera: "C7".into(),
        distance_mm: 5233.9081967213115,
        yaw_deg: 0.25706177580409006,
        pitch_deg: 0.6349596304009543,
        roll_deg: 8.059935337340018,
        content: "white".into(),
        brightness: 1.0,
        seed: 2028006102,
        overrides: vec![],
    };
    let near = range_job(
        "S4",
        "C3",
        185,
        [
            3518.3442622950824,
            -0.07345175710195681,
            0.04887338936135594,
            -12.337076378911839,
        ],
        9494028667,
    );
    // (job, whether the full mode's accuracy is asserted)
    for (job, full_asserted) in [(&j, true), (&near, false)] {
        for r in &mode_rows(job) {
            assert_not_wrong(job, r);
            match r.estimator.as_str() {
                "full" if full_asserted => assert_answered_within(job, r, 1e-4, 0.05),
                "full" => {}
                _ => assert_answered_within(job, r, 1e-2, 1.0),
            }
        }
    }
}
