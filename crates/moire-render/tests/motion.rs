//! Physics of the camera motion during the exposure (hand shake), on the f64 reference: a
//! moving photo is the exposure's average of still photos of the image displaced along the blur
//! (checked against still renders of displaced poses), the raster's harmonics lose contrast by
//! the motion OTF `sinc(π f·b)` of their own frequency `f`, the rolling shutter skews a vertical
//! edge by the row time × image velocity, the truth's mid-exposure pose and motion reproject
//! the rendered edge, a still camera keeps its bytes and a seed its draw.

use std::path::Path;

use moire_model::Scene;
use moire_render::{Backend, Setup};

fn scene(text: &str, sets: &[&str]) -> Scene {
    let ov: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Scene::from_toml(text, "inline", Path::new("."), &ov).expect("scene parses")
}

/// A fronto-parallel photo (no tilt, no roll; C1 has no distortion): a uniform image
/// translation is then exactly a translation of the camera parallel to the screen.
fn fronto(content: &str, distance_mm: f64) -> String {
    format!(
        "seed = 3\n[screen]\nid = \"S1\"\ncontent = \"{content}\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = {distance_mm}\n[sensor]\nnoise = false\n"
    )
}

fn electrons(sc: &Scene) -> (Setup, Vec<f32>) {
    let setup = Setup::new(sc).expect("setup");
    let e = setup.expected_electrons_cpu().expect("cpu");
    (setup, e)
}

/// The image displacement (px) per mm of camera target shift along the screen's X, from the
/// projection of a screen point in two still poses.
fn px_per_target_mm(text: &str, sets: &[&str]) -> [f64; 2] {
    let p = nalgebra::Vector3::new(10.0, -5.0, 0.0);
    let at = |x_mm: f64| {
        let mut s: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        s.push(format!("pose.target_mm=[{x_mm}, 0.0]"));
        let s: Vec<&str> = s.iter().map(String::as_str).collect();
        let setup = Setup::new(&scene(text, &s)).expect("setup");
        setup.proj.project(p).expect("in front")
    };
    let (a, b) = (at(0.0), at(1.0));
    [b[0] - a[0], b[1] - a[1]]
}

/// A moving photo of a vertical edge (global shutter: blur only) equals the exposure's average
/// of still photos whose image is displaced along the blur vector — a box of length |b| over
/// the still (PSF ⊛ aperture) profile — computed here from independent still renders of
/// displaced camera positions with a 128-point midpoint rule, to well below 1 DN; and the blur
/// visibly spreads the edge.
#[test]
fn edge_blur_is_a_box_of_the_blur_length_over_the_still_profile() {
    let text = fronto("checkerboard:128", 350.0);
    // An OLPF keeps the raster's fine moiré off the edge's plateaus (the identity holds for
    // it too, but the midpoint rule below would need far more nodes to follow it).
    let base = [
        "camera.shutter=\"global\"",
        "sensor.exposure_ms=10.0",
        "optics.olpf_sigma_px=1.0",
        "render.window_px=[1900, 1480, 96, 4]",
    ];
    let still_sc = scene(&text, &base);
    let still_setup = Setup::new(&still_sc).expect("setup");
    // Put the window across the vertical edge of the square boundary nearest the centre.
    let truth = moire_render::truth(&still_sc, &still_setup);
    let corners = truth.checkerboard.as_ref().expect("checkerboard truth");
    let c = corners
        .corners_mm
        .iter()
        .map(|p| truth.project_px(*p).expect("in view"))
        .min_by(|a, b| {
            let d = |p: &[f64; 2]| (p[0] - 2016.0).abs() + (p[1] - 1512.0).abs();
            d(a).total_cmp(&d(b))
        })
        .expect("a corner");
    let x0 = ((c[0] - 48.0) as u32) & !1;
    let y0 = ((c[1] + 40.0) as u32) & !1;
    let window = format!("render.window_px=[{x0}, {y0}, 96, 4]");
    let mut sets = base.to_vec();
    sets[3] = &window;
    let moving_sets: Vec<&str> = sets
        .iter()
        .copied()
        .chain(["motion.angular_velocity_deg_per_s=[0.0, -10.0]"])
        .collect();
    let (setup, moving) = electrons(&scene(&text, &moving_sets));
    let m = setup.motion.as_ref().expect("moving");
    let b = m.blur_px();
    eprintln!(
        "blur [{:.3}, {:.3}] px, {} time nodes",
        b[0],
        b[1],
        m.nodes.len()
    );
    assert!(b[0].abs() > 5.0 && b[1] == 0.0, "{b:?}");
    // Still photos with the image displaced by b·τ, τ on a midpoint rule.
    let per_mm = px_per_target_mm(&text, &sets);
    assert!(per_mm[1].abs() < 1e-9, "{per_mm:?}");
    let n = 128;
    let mut avg = vec![0.0f64; moving.len()];
    for j in 0..n {
        let tau = (j as f64 + 0.5) / n as f64 - 0.5;
        let shift_mm = b[0] * tau / per_mm[0];
        let target = format!("pose.target_mm=[{shift_mm}, 0.0]");
        let s: Vec<&str> = sets.iter().copied().chain([target.as_str()]).collect();
        let (_, still) = electrons(&scene(&text, &s));
        for (a, v) in avg.iter_mut().zip(&still) {
            *a += *v as f64 / n as f64;
        }
    }
    let (_, still) = electrons(&scene(&text, &sets));
    let fw = setup.full_well_e;
    let (mut worst, mut spread) = (0.0f64, 0.0f64);
    for i in 0..moving.len() {
        worst = worst.max((moving[i] as f64 - avg[i]).abs() / fw);
        spread = spread.max((moving[i] as f64 - still[i] as f64).abs() / fw);
    }
    eprintln!(
        "moving vs box average of still renders: max {worst:.2e} FW; moving vs still: {spread:.3} FW"
    );
    // The midpoint rule's error over a PSF-blurred edge of 6 px: ≈ (|b|/n)² / 24 × max|I''|.
    assert!(worst < 2e-4, "{worst:e} of full well");
    assert!(spread > 0.05, "the blur must change the edge ({spread})");
}

/// The complex amplitude of the raster's fundamental `(kx, ky) = (1, 0)` in the electrons of
/// one CFA colour: the Hann-windowed projection of the window's sub-lattice onto
/// `e^{−2πi f·x}`, `f` in cycles/px.
fn harmonic(setup: &Setup, e: &[f32], f: [f64; 2]) -> f64 {
    let [x0, y0, w, h] = setup.window_px;
    let (mut re, mut im, mut mean, mut count) = (0.0, 0.0, 0.0, 0.0);
    let pix: Vec<(f64, f64, f64)> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| setup.color_at(x0 + x, y0 + y) == 0)
        .map(|(x, y)| (x as f64, y as f64, e[(y * w + x) as usize] as f64))
        .collect();
    for p in &pix {
        mean += p.2;
        count += 1.0;
    }
    mean /= count;
    for &(x, y, v) in &pix {
        let hann =
            |t: f64, n: u32| 0.5 - 0.5 * (std::f64::consts::TAU * (t + 0.5) / n as f64).cos();
        let wgt = hann(x, w) * hann(y, h);
        let ph = std::f64::consts::TAU * (f[0] * x + f[1] * y);
        re += wgt * (v - mean) * ph.cos();
        im -= wgt * (v - mean) * ph.sin();
    }
    re.hypot(im)
}

/// The moiré comes from the raster's fundamental aliased by the CFA; a linear motion blur `b`
/// multiplies that harmonic, before sampling, by the motion OTF `sinc(π f·b)` of its own
/// frequency `f` (≈ 0.66 cycles/px here, not the low moiré frequency): a horizontal blur cuts
/// its contrast by the predicted factor, a vertical one (`f·b = 0`) leaves it.
#[test]
fn raster_contrast_falls_by_the_motion_otf() {
    let text = fronto("white", 420.0);
    let base = [
        "camera.shutter=\"global\"",
        "sensor.exposure_ms=8.0",
        "render.window_px=[1952, 1448, 128, 128]",
    ];
    let (still_setup, still) = electrons(&scene(&text, &base));
    let [x0, y0, w, h] = still_setup.window_px;
    let centre = moire_render::aperture::footprint_values(
        &still_setup,
        (x0 + w / 2) as f64,
        (y0 + h / 2) as f64,
    )
    .expect("centre sees the screen");
    // The fundamental along the cell X axis: d(q_x)/d(x, y), cycles/px.
    let f = [centre[2], centre[3]];
    eprintln!(
        "raster fundamental f = [{:.4}, {:.4}] cycles/px",
        f[0], f[1]
    );
    let a_still = harmonic(&still_setup, &still, f);
    let sinc = |x: f64| if x == 0.0 { 1.0 } else { x.sin() / x };
    let mut seen_cut = false;
    for w_deg in ["[0.0, -3.0]", "[0.0, 2.0]", "[3.5, 0.0]"] {
        let mv = format!("motion.angular_velocity_deg_per_s={w_deg}");
        let s: Vec<&str> = base.iter().copied().chain([mv.as_str()]).collect();
        let (setup, moving) = electrons(&scene(&text, &s));
        let b = setup.motion.as_ref().expect("moving").blur_px();
        let phi = f[0] * b[0] + f[1] * b[1];
        let predicted = sinc(std::f64::consts::PI * phi).abs();
        let ratio = harmonic(&setup, &moving, f) / a_still;
        eprintln!(
            "Ω {w_deg} °/s: b = [{:+.3}, {:+.3}] px, f·b = {phi:+.3}: contrast ratio {ratio:.4}, |sinc(π f·b)| {predicted:.4}",
            b[0], b[1]
        );
        assert!(
            (ratio - predicted).abs() < 0.01,
            "{w_deg}: ratio {ratio} vs {predicted}"
        );
        seen_cut |= predicted < 0.8;
    }
    assert!(seen_cut, "some blur must cut the contrast");
}

/// The edge position per row: the centroid of the line spread along the row, from the
/// normalised edge profile of one CFA colour (`∫ (1 − n(x)) dx` past the first sample; a
/// rising dark → bright edge).
fn edge_x(setup: &Setup, e: &[f32], row: u32) -> f64 {
    let [x0, y0, w, _] = setup.window_px;
    let pts: Vec<(f64, f64)> = (0..w)
        .filter(|&x| setup.color_at(x0 + x, y0 + row) == 1)
        .map(|x| ((x0 + x) as f64, e[(row * w + x) as usize] as f64))
        .collect();
    let k = 3;
    let lo = pts[..k].iter().map(|p| p.1).sum::<f64>() / k as f64;
    let hi = pts[pts.len() - k..].iter().map(|p| p.1).sum::<f64>() / k as f64;
    let (rising, span) = (hi > lo, hi - lo);
    let dx = pts[1].0 - pts[0].0;
    let mut acc = 0.0;
    for p in &pts {
        let n = (p.1 - lo) / span;
        acc += if rising { 1.0 - n } else { n };
    }
    pts[0].0 - dx / 2.0 + dx * acc
}

/// Rolling shutter: with the image moving along x at `v`, row `y` sees the still image shifted
/// by `v·t_row·(y − y_ref)`. A vertical edge therefore leans by `v·t_row` px per row, offset by
/// the distance to the middle row; the truth's mid-exposure pose and motion model
/// (`MotionTruth::moving_px` of the pose's projection) put the edge where the photo shows it,
/// to a small fraction of a pixel.
#[test]
fn rolling_shutter_skews_a_vertical_edge_as_the_truth_predicts() {
    let text = fronto("checkerboard:128", 350.0);
    // A short exposure (blur ≈ 0.5 px), a strong OLPF and no vignetting, so neither the
    // raster's moiré nor a tilt rides on the edge's plateaus.
    let base = [
        "sensor.exposure_ms=1.0",
        "optics.olpf_sigma_px=1.5",
        "optics.relative_illumination=\"none\"",
        "render.window_px=[0, 0, 64, 8]",
    ];
    let probe_sc = scene(&text, &base);
    let probe = Setup::new(&probe_sc).expect("setup");
    let truth = moire_render::truth(&probe_sc, &probe);
    // A vertical edge in the top part of the frame (far from the middle row): the corner
    // nearest (1000, 300), the window's rows well below it inside one square row.
    let corners = &truth
        .checkerboard
        .as_ref()
        .expect("checkerboard")
        .corners_mm;
    let (c_mm, c) = corners
        .iter()
        .map(|p| (*p, truth.project_px(*p).expect("in view")))
        .min_by(|a, b| {
            let d = |p: &[f64; 2]| (p[0] - 1000.0).abs() + (p[1] - 300.0).abs();
            d(&a.1).total_cmp(&d(&b.1))
        })
        .expect("a corner");
    let (x0, y0) = (((c[0] - 32.0) as u32) & !1, ((c[1] + 30.0) as u32) & !1);
    let rows = 96;
    let window = format!("render.window_px=[{x0}, {y0}, 64, {rows}]");
    let sets = [base[0], base[1], base[2], window.as_str()];
    let (still_setup, still) = electrons(&scene(&text, &sets));
    let mv: Vec<&str> = sets
        .iter()
        .copied()
        .chain(["motion.angular_velocity_deg_per_s=[0.0, -12.0]"])
        .collect();
    let moving_sc = scene(&text, &mv);
    let (setup, moving) = electrons(&moving_sc);
    let m = setup.motion.as_ref().expect("moving");
    let skew = m.skew_px_per_row();
    let truth = moire_render::truth(&moving_sc, &setup);
    let mt = truth.motion.clone().expect("motion in the truth");
    eprintln!(
        "image velocity [{:.4}, {:.4}] px/ms, row time {} µs: skew {:.5} px/row, blur {:.3} px",
        mt.image_velocity_px_per_ms[0],
        mt.image_velocity_px_per_ms[1],
        mt.row_time_us,
        skew[0],
        mt.blur_px[0]
    );
    assert!(mt.row_time_us > 0.0 && skew[1] == 0.0);
    // Per row: the measured shift against the still photo, the skew law, and the truth.
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    let mut worst_truth = 0.0f64;
    let mut worst_still = 0.0f64;
    let mut offsets = Vec::new();
    for r in 0..rows {
        let y = r as f64;
        let (xs, xm) = (edge_x(&still_setup, &still, r), edge_x(&setup, &moving, r));
        // The truth's image coordinates are the window's.
        let (xs, xm) = (xs - x0 as f64, xm - x0 as f64);
        let d = xm - xs;
        (sx, sy, sxx, sxy) = (sx + y, sy + d, sxx + y * y, sxy + y * d);
        // The truth: project the edge point of this row through the truth's pose, then move it.
        let y_mm = c_mm[1] + (c[1] - (y0 + r) as f64) * truth_pitch_mm_per_px(&truth);
        let p = truth.project_px([c_mm[0], y_mm, 0.0]).expect("in view");
        // The still edge lies off the projected cell boundary by where the filter's subpixels
        // emit (a fraction of a screen pixel); the motion moves both alike.
        worst_still = worst_still.max((xs - p[0]).abs());
        offsets.push(xs - p[0]);
        let q = mt.moving_px(p);
        worst_truth = worst_truth.max((d - (q[0] - p[0])).abs());
    }
    let nr = rows as f64;
    let slope = (nr * sxy - sx * sy) / (nr * sxx - sx * sx);
    let offset_at_mid = (sy - slope * sx) / nr + slope * mt.reference_row;
    eprintln!(
        "measured lean {slope:.5} px/row (predicted {:.5}), shift extrapolated to the middle row {offset_at_mid:+.3} px; still edge − projection {worst_still:.3} px, moving edge vs truth's motion {worst_truth:.4} px",
        skew[0]
    );
    assert!(
        (slope - skew[0]).abs() < 0.03 * skew[0].abs(),
        "{slope} vs {}",
        skew[0]
    );
    assert!(offset_at_mid.abs() < 0.1, "{offset_at_mid}");
    assert!(
        worst_still < 1.0,
        "still edge {worst_still} px off the truth's projection"
    );
    let (omin, omax) = offsets
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &o| (a.min(o), b.max(o)));
    assert!(
        omax - omin < 0.05,
        "the still edge is straight ({omin}..{omax})"
    );
    assert!(
        worst_truth < 0.05,
        "moving edge {worst_truth} px off the truth's motion"
    );
}

/// Screen millimetres per image pixel along y at the truth's pose (fronto-parallel: one value).
fn truth_pitch_mm_per_px(truth: &moire_model::Truth) -> f64 {
    truth.distance_mm / truth.K[1][1]
}

/// A still camera keeps today's bytes: a hand-held draw of zero spread renders what the tripod
/// renders, on the reference and the SIMD kernel, and writes no motion into the truth; the same
/// seed draws the same shake and bytes, another seed another shake.
#[test]
fn zero_motion_keeps_bytes_and_a_seed_keeps_its_shake() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/default.toml"
    ))
    .expect("default scene");
    let win = "render.window_px=[1888, 1384, 48, 32]";
    let still = scene(&text, &[win]);
    let zero = scene(
        &text,
        &[
            win,
            "motion.hand_shake=true",
            "motion.shake_sigma_deg_per_s=0.0",
        ],
    );
    for backend in [Backend::Cpu, Backend::Simd] {
        let a = moire_render::render(&still, backend).expect("still");
        let b = moire_render::render(&zero, backend).expect("zero shake");
        assert_eq!(a.raw_dn, b.raw_dn, "{backend:?}");
        assert_eq!(
            a.rgb().expect("photo pixels"),
            b.rgb().expect("photo pixels"),
            "{backend:?}"
        );
        assert!(a.truth.motion.is_none() && b.truth.motion.is_none());
        assert!(a.truth.scene.get("motion").is_none());
    }
    let shaky = |seed: u64| {
        let sc = scene(
            &text,
            &[win, "motion.hand_shake=true", &format!("seed={seed}")],
        );
        moire_render::render(&sc, Backend::Simd).expect("shaky")
    };
    let (a, b, c) = (shaky(5), shaky(5), shaky(6));
    assert_eq!(a.raw_dn, b.raw_dn);
    assert_eq!(
        a.rgb().expect("photo pixels"),
        b.rgb().expect("photo pixels")
    );
    let (ma, mc) = (a.truth.motion.expect("a"), c.truth.motion.expect("c"));
    assert_eq!(Some(&ma), b.truth.motion.as_ref());
    assert_ne!(ma.angular_velocity_deg_per_s, mc.angular_velocity_deg_per_s);
    let still_photo = moire_render::render(&still, Backend::Simd).expect("still");
    assert_ne!(
        a.raw_dn, still_photo.raw_dn,
        "a shake must change the photo"
    );
}

/// The f64 reference converges with the exposure's node count: on a moving photo (2.4 px of
/// blur over a fine raster and a screen-border-free window), the change from `n` to `2n` time
/// nodes falls fast, and the automatic count is within 1e-6 of full well of 64 nodes.
#[test]
fn reference_converges_with_the_time_nodes() {
    let text = fronto("white", 300.0);
    let base = [
        "motion.angular_velocity_deg_per_s=[3.0, -3.5]",
        "sensor.exposure_ms=10.0",
        "render.window_px=[2000, 1500, 24, 24]",
    ];
    let with = |n: Option<u32>| {
        let set = n.map(|n| format!("motion.time_nodes={n}"));
        let s: Vec<&str> = base.iter().copied().chain(set.as_deref()).collect();
        electrons(&scene(&text, &s))
    };
    let (setup, auto) = with(None);
    let b = setup.motion.as_ref().expect("moving").blur_px();
    let fw = setup.full_well_e;
    let diff = |a: &[f32], c: &[f32]| {
        a.iter()
            .zip(c)
            .map(|(x, y)| (*x as f64 - *y as f64).abs() / fw)
            .fold(0.0, f64::max)
    };
    let runs: Vec<Vec<f32>> = [2, 4, 8, 16, 32, 64]
        .iter()
        .map(|&n| with(Some(n)).1)
        .collect();
    let steps: Vec<f64> = runs.windows(2).map(|w| diff(&w[0], &w[1])).collect();
    let auto_err = diff(&auto, &runs[5]);
    eprintln!(
        "blur [{:.2}, {:.2}] px: max change n → 2n (n = 2…32): {steps:?}; automatic ({} nodes) vs 64: {auto_err:.1e} FW",
        b[0],
        b[1],
        setup.motion.as_ref().map_or(0, |m| m.nodes.len())
    );
    assert!(
        steps[0] > 1e-3,
        "the blur must matter at 2 nodes ({})",
        steps[0]
    );
    assert!(steps[3] < 1e-6 && steps[4] < 1e-6, "{steps:?}");
    assert!(auto_err < 1e-6, "{auto_err:e}");
}
