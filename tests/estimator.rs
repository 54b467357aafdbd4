//! Cross-crate tests of the estimator (`moire-pose`) on photos of the physically based renderer
//! (`moire-render`: subpixel raster, thin lens, diffraction, pixel-aperture integral, Bayer CFA
//! with crosstalk, noise, Malvar demosaic, CCM, sRGB). S1 × C1 on a reduced sensor (same pixel
//! pitch and focal length, a smaller field of view) so the file runs in about a minute.
//!
//! Targets (issue): distance error < 0.5 % and roll error < 0.5° in paper mode, full mode at
//! least as accurate, and the thumbnail method recovering photos the plain method cannot.
//! The estimator sees only the photo and the catalog devices; the truth is used for checks only.

use moire_model::Scene;
use moire_pose::{BranchRule, EstimateError, EstimateOptions, Mode, PoseEstimate, estimate};
use moire_render::{Backend, render};
use moire_tests::scene;

const BASE: &str = r#"
seed = 7
[screen]
id = "S1"
content = "white"
brightness = 1.0
[camera]
id = "C1"
resolution_px = [1536, 1152]
[pose]
distance_mm = 300.0
[sensor]
noise = true
"#;

struct Case {
    sc: Scene,
    img: image::RgbImage,
}

fn shoot(d: f64, yaw: f64, pitch: f64, roll: f64) -> Case {
    let ov = [
        format!("pose.distance_mm={d}"),
        format!("pose.yaw_deg={yaw}"),
        format!("pose.pitch_deg={pitch}"),
        format!("pose.roll_deg={roll}"),
    ];
    let ov: Vec<&str> = ov.iter().map(String::as_str).collect();
    let sc = scene(BASE, &ov);
    let mut photo = render(&sc, Backend::Auto).expect("render");
    let [w, h] = photo.truth.image_size;
    let img =
        image::RgbImage::from_raw(w, h, photo.take_rgb().expect("photo pixels")).expect("image");
    Case { sc, img }
}

fn run(c: &Case, opts: &EstimateOptions) -> Result<PoseEstimate, EstimateError> {
    estimate(&c.img, &c.sc.camera, &c.sc.screen, opts)
}

fn paper() -> EstimateOptions {
    EstimateOptions {
        branch: BranchRule::ColourPhase,
        ..Default::default()
    }
}

fn full() -> EstimateOptions {
    EstimateOptions {
        mode: Mode::Full,
        ..paper()
    }
}

/// Distance error (relative) and roll error (degrees).
fn errors(c: &Case, e: &PoseEstimate) -> (f64, f64) {
    let d = c.sc.pose.distance_mm;
    (
        (e.distance_mm - d).abs() / d,
        (e.roll_deg - c.sc.pose.roll_deg).abs(),
    )
}

fn check(c: &Case, e: &PoseEstimate, tag: &str) -> (f64, f64) {
    let (ed, er) = errors(c, e);
    eprintln!(
        "{tag}: d {:.3} (true {:.3}, {:+.3} %) roll {:.3} (true {:.3}) side {:?} by {} σ_c {:.4} mm",
        e.distance_mm,
        c.sc.pose.distance_mm,
        100.0 * (e.distance_mm / c.sc.pose.distance_mm - 1.0),
        e.roll_deg,
        c.sc.pose.roll_deg,
        e.diagnostics.branch.side,
        e.diagnostics.branch.decided_by,
        e.diagnostics.centre_sigma_distance_mm
    );
    assert!(ed < 5e-3, "{tag}: distance error {:.3} %", 100.0 * ed);
    assert!(er < 0.5, "{tag}: roll error {er:.3}°");
    (ed, er)
}

#[test]
fn fronto_parallel_rolled_near_side() {
    let c = shoot(262.0, 0.0, 0.0, -17.0);
    let p = run(&c, &paper()).expect("paper");
    let (pd, _) = check(&c, &p, "fronto 262 roll −17 paper");
    let f = run(&c, &full()).expect("full");
    let (fd, _) = check(&c, &f, "fronto 262 roll −17 full");
    assert!(fd <= pd.max(1e-3), "full {fd} vs paper {pd}");
}

#[test]
fn tilted_and_rolled_near_side() {
    let c = shoot(250.0, 11.0, -7.0, 21.0);
    let p = run(&c, &paper()).expect("paper");
    check(&c, &p, "tilted 250 paper");
    let f = run(&c, &full()).expect("full");
    let (fd, fr) = check(&c, &f, "tilted 250 full");
    assert!(fd < 2e-3 && fr < 0.2, "full {fd} {fr}");
}

#[test]
fn far_side_tilted_by_colour_phase() {
    let c = shoot(400.0, -9.0, 5.0, 12.0);
    let p = run(&c, &paper()).expect("paper");
    check(&c, &p, "far 400 paper");
    assert_eq!(p.diagnostics.branch.side, moire_pose::geometry::Side::Far);
    let f = run(&c, &full()).expect("full");
    check(&c, &f, "far 400 full");
}

#[test]
fn thumbnail_recovers_what_the_plain_method_cannot() {
    // 210 mm: the moiré (≈ 0.19 cycles/px) is above the direct band (0.15).
    let c = shoot(210.0, 6.0, 4.0, -9.0);
    let plain = run(
        &c,
        &EstimateOptions {
            thumbnail: false,
            ..paper()
        },
    );
    assert!(
        matches!(plain, Err(EstimateError::OutOfBand { .. })),
        "{plain:?}"
    );
    let p = run(&c, &paper()).expect("thumbnail");
    assert!(p.diagnostics.thumbnail.is_some());
    check(&c, &p, "thumbnail 210 paper");
}

#[test]
fn rolled_25_degrees_read_by_the_field() {
    // Near-fronto at roll 25°: the centre's peaks are explained as well by a reading at roll
    // −19.5° and 217 mm, and the colour phases do not tell them apart; the moiré field does
    // (paper: the POIs; full: sub-bin fits of the finalists).
    let c = shoot(275.3, -1.27, -0.14, 25.28);
    let p = run(&c, &paper()).expect("paper");
    check(&c, &p, "roll 25 paper");
    let f = run(&c, &full()).expect("full");
    check(&c, &f, "roll 25 full");
}

#[test]
fn beyond_the_band_is_refused_not_guessed() {
    // 365 mm at roll −25.8°: the X moiré (0.2495 cycles/px) is past the resolvable band
    // (0.245) but inside the R plane's alias cell, and its peak there is stronger than any in
    // the band, which holds only what is left (that explains the centre but not the field,
    // nor its CFA-only colour phases): both modes refuse it as beyond the band.
    let c = shoot(365.4, 0.88, -2.91, -25.77);
    for (tag, opts) in [("paper", paper()), ("full", full())] {
        match run(&c, &opts) {
            Err(EstimateError::OutOfBand {
                frequency_cyc_per_px,
                max_cyc_per_px,
                ..
            }) => assert!(
                frequency_cyc_per_px > max_cyc_per_px,
                "{tag}: {frequency_cyc_per_px} within the band"
            ),
            Ok(e) => {
                let (ed, er) = errors(&c, &e);
                panic!("{tag}: answered, {ed:.2e} of the distance and {er:.2}° off");
            }
            Err(e) => panic!("{tag}: {e}"),
        }
    }
}

/// Sweep (run with `--ignored --nocapture`): how often the colour phase puts the photo on the
/// right side of d_c, and the paper-mode distance error against the estimator's own σ.
#[test]
#[ignore = "sweep of 24 rendered photos; run with --ignored --nocapture"]
fn sweep_branch_accuracy_and_sigma() {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut n, mut right, mut conclusive, mut failed) = (0, 0, 0, 0);
    let mut ok_paper = 0;
    let mut ok_full = 0;
    let mut ratios = Vec::new();
    for i in 0..24 {
        // Distances on both sides of d_c ≈ 320 mm, away from it (the moiré there is too coarse).
        let d = if i % 2 == 0 {
            200.0 + 100.0 * rnd()
        } else {
            345.0 + 105.0 * rnd()
        };
        let tilt = 15.0 * rnd();
        let az = std::f64::consts::TAU * rnd();
        let (yaw, pitch) = (tilt * az.cos(), tilt * az.sin());
        let roll = 60.0 * rnd() - 30.0;
        let c = shoot(d, yaw, pitch, roll);
        let truth_far = d > c.sc.camera.focal_length_mm
            * (1.0 + c.sc.screen.pitch_um / (2.0 * c.sc.camera.output_pitch_um()));
        n += 1;
        match run(&c, &paper()) {
            Ok(e) => {
                let far = e.diagnostics.branch.side == moire_pose::geometry::Side::Far;
                if far == truth_far {
                    right += 1;
                }
                if e.diagnostics.colour_phase.conclusive {
                    conclusive += 1;
                }
                let (ed, er) = errors(&c, &e);
                if ed < 5e-3 && er < 0.5 {
                    ok_paper += 1;
                }
                let s = e.diagnostics.centre_sigma_distance_mm;
                let err = (e.diagnostics.centre_distance_mm - d).abs();
                ratios.push(err / s);
                eprintln!(
                    "{i:2} d {d:6.1} tilt {tilt:4.1} roll {roll:6.1}: est {:8.3} ({:+.3} %) roll err {:+.3}° side {:?} ({}) |err|/σ {:.1}",
                    e.distance_mm,
                    100.0 * (e.distance_mm / d - 1.0),
                    e.roll_deg - roll,
                    e.diagnostics.branch.side,
                    e.diagnostics.branch.decided_by,
                    err / s
                );
            }
            Err(err) => {
                failed += 1;
                eprintln!("{i:2} d {d:6.1} tilt {tilt:4.1} roll {roll:6.1}: {err}");
            }
        }
        if let Ok(f) = run(&c, &full()) {
            let (ed, er) = errors(&c, &f);
            if ed < 5e-3 && er < 0.5 {
                ok_full += 1;
            }
        }
    }
    ratios.sort_by(f64::total_cmp);
    let med = ratios.get(ratios.len() / 2).copied().unwrap_or(f64::NAN);
    eprintln!(
        "sweep: {n} photos, {failed} failed; side right {right}/{} ({conclusive} conclusive); paper within target {ok_paper}, full {ok_full}; centre |err|/σ median {med:.1}, max {:.1}",
        n - failed,
        ratios.last().copied().unwrap_or(f64::NAN)
    );
}
