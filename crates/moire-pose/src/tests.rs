//! End-to-end tests on synthetic photos from [`crate::testutil::render`].

use moire_model::{Camera, Catalog, Pose, Screen};

use crate::testutil::{XorShift, render};
use crate::*;

fn devices() -> (Camera, Screen) {
    let cat = Catalog::builtin();
    (cat.camera("C1").expect("C1"), cat.screen("S1").expect("S1"))
}

fn pose(d: f64, yaw: f64, pitch: f64, roll: f64) -> Pose {
    Pose {
        target_mm: [0.0, 0.0],
        distance_mm: d,
        yaw_deg: yaw,
        pitch_deg: pitch,
        roll_deg: roll,
    }
}

fn angle_between_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d: f64 = (0..3).map(|i| a[i] * b[i]).sum();
    d.clamp(-1.0, 1.0).acos().to_degrees()
}

const W: u32 = 720;
const H: u32 = 540;

#[test]
fn fronto_parallel_paper_mode_distance_and_roll() {
    let (cam, scr) = devices();
    for (d, roll) in [(257.0, 0.0), (275.0, 6.0), (245.0, -8.0)] {
        let img = render(&cam, &scr, pose(d, 0.0, 0.0, roll), W, H, 0.0);
        let est = estimate(&img, &cam, &scr, &EstimateOptions::default()).expect("estimate");
        let dg = &est.diagnostics;
        eprintln!(
            "d {d} roll {roll}: est d {:.3} (centre {:.3}) roll {:.4} pos {:?} channel {:?} side {:?} by {} phase {:.1}/{:.1}",
            est.distance_mm,
            dg.centre_distance_mm,
            est.roll_deg,
            est.position_mm,
            dg.channel,
            dg.branch.side,
            dg.branch.decided_by,
            dg.colour_phase.measured_x_deg,
            dg.colour_phase.measured_y_deg
        );
        assert!(
            (dg.centre_distance_mm - d).abs() / d < 2e-3,
            "centre distance {}",
            dg.centre_distance_mm
        );
        assert!(
            (est.distance_mm - d).abs() / d < 1e-2,
            "distance {}",
            est.distance_mm
        );
        assert!(
            (est.roll_deg - roll).abs() < 0.2,
            "roll {} vs {roll}",
            est.roll_deg
        );
        assert!((est.diagnostics.roll_vectors_deg[0] - roll).abs() < 0.1);
        assert_eq!(dg.branch.side, geometry::Side::Near);
        let truth = pose(d, 0.0, 0.0, roll).axes();
        assert!(angle_between_deg(est.axes.u, truth.u) < 5.0);
    }
}

#[test]
fn roll_sign_with_synthetic_grating() {
    // A positively rolled camera (u toward v) must report a positive roll, and its raster must
    // appear rotated by −roll on the displayed image: the X-raster moiré's projected raster
    // vector f_pX = g − k_X points along (cos θ, sin θ) in (col, row).
    let (cam, scr) = devices();
    let img = render(&cam, &scr, pose(260.0, 0.0, 0.0, 10.0), W, H, 0.0);
    let est = estimate(&img, &cam, &scr, &EstimateOptions::default()).expect("estimate");
    assert!((est.roll_deg - 10.0).abs() < 0.3, "{}", est.roll_deg);
    let k = est.diagnostics.centre_x.k;
    let fp = [0.5 - k[0], -k[1]];
    let ang = fp[1].atan2(fp[0]).to_degrees();
    assert!((ang - 10.0).abs() < 0.3, "raster angle in (col,row) {ang}");
}

#[test]
fn far_side_and_colour_phase() {
    let (cam, scr) = devices();
    let d = 375.0;
    let img = render(&cam, &scr, pose(d, 0.0, 0.0, 3.0), W, H, 0.0);
    let near = estimate(&img, &cam, &scr, &EstimateOptions::default()).expect("near");
    let dc = near.diagnostics.critical_distance_mm;
    assert!(near.distance_mm < dc, "near rule must give the near mirror");
    assert_eq!(
        near.diagnostics.colour_phase.indicated_side,
        Some(geometry::Side::Far),
        "{:?}",
        near.diagnostics.colour_phase
    );
    let opts = EstimateOptions {
        branch: BranchRule::ColourPhase,
        ..Default::default()
    };
    let col = estimate(&img, &cam, &scr, &opts).expect("colour");
    eprintln!(
        "far: colour-decided d {:.3} roll {:.3}; near mirror {:.3}; d_c {dc:.1}; phase {:?}",
        col.distance_mm, col.roll_deg, near.distance_mm, col.diagnostics.colour_phase
    );
    assert_eq!(col.diagnostics.branch.side, geometry::Side::Far);
    assert!(
        (col.distance_mm - d).abs() / d < 1e-2,
        "{}",
        col.distance_mm
    );
    assert!((col.roll_deg - 3.0).abs() < 0.3);
    let opts = EstimateOptions {
        branch: BranchRule::RangeMm {
            min_mm: 330.0,
            max_mm: 500.0,
        },
        ..Default::default()
    };
    let rng = estimate(&img, &cam, &scr, &opts).expect("range");
    assert!((rng.distance_mm - d).abs() / d < 1e-2);
    // Near side: the phase indicates near.
    let img = render(&cam, &scr, pose(265.0, 0.0, 0.0, -4.0), W, H, 0.0);
    let e = estimate(
        &img,
        &cam,
        &scr,
        &EstimateOptions {
            branch: BranchRule::ColourPhase,
            ..Default::default()
        },
    )
    .expect("near colour");
    assert_eq!(e.diagnostics.branch.side, geometry::Side::Near);
    assert!((e.distance_mm - 265.0).abs() / 265.0 < 1e-2);
}

#[test]
fn full_mode_recovers_tilts() {
    let (cam, scr) = devices();
    let truth = pose(280.0, 7.0, -5.0, 4.0);
    let img = render(&cam, &scr, truth, W, H, 0.0);
    let opts = EstimateOptions {
        mode: Mode::Full,
        ..Default::default()
    };
    let est = estimate(&img, &cam, &scr, &opts).expect("full");
    let f = est.diagnostics.full.as_ref().expect("full report");
    eprintln!(
        "full: d {:.3} yaw {:.3} pitch {:.3} roll {:.3} rms {:.2e} rois {}",
        est.distance_mm,
        est.yaw_deg,
        est.pitch_deg,
        est.roll_deg,
        f.residual_rms_cyc_per_px,
        f.rois.len()
    );
    assert!((est.distance_mm - 280.0).abs() < 1.0, "{}", est.distance_mm);
    assert!(
        (est.yaw_deg - 7.0).abs() < 0.5 && (est.pitch_deg + 5.0).abs() < 0.5,
        "{} {}",
        est.yaw_deg,
        est.pitch_deg
    );
    assert!((est.roll_deg - 4.0).abs() < 0.2);
    let ta = truth.axes();
    for (a, b) in [(est.axes.u, ta.u), (est.axes.v, ta.v), (est.axes.w, ta.w)] {
        assert!(angle_between_deg(a, b) < 0.7);
    }
    let tp = truth.camera_position_rel_mm();
    let e = ((est.position_mm[0] - tp.x).powi(2)
        + (est.position_mm[1] - tp.y).powi(2)
        + (est.position_mm[2] - tp.z).powi(2))
    .sqrt();
    assert!(e < 4.0, "position error {e}");
    // The reported σ is the fit's least-squares σ times the calibration factor.
    assert_eq!(est.sigma_distance_mm, opts.full_sigma_scale * f.sigma[0]);
    assert!(est.sigma_distance_mm > f.sigma[0]);
    // Serialises.
    assert!(serde_json::to_string(&est).is_ok());
}

#[test]
fn thumbnail_path_for_high_moire_frequency() {
    let (cam, scr) = devices();
    // f_p ≈ 0.32 → moiré ≈ 0.18 cycles/px, above the paper's direct band (0.15).
    let d = 210.0;
    let img = render(&cam, &scr, pose(d, 0.0, 0.0, 2.0), W, H, 0.0);
    let est = estimate(&img, &cam, &scr, &EstimateOptions::default()).expect("thumbnail");
    assert!(est.diagnostics.thumbnail.is_some());
    assert!(
        (est.distance_mm - d).abs() / d < 1e-2,
        "{}",
        est.distance_mm
    );
    let off = EstimateOptions {
        thumbnail: false,
        ..Default::default()
    };
    assert!(matches!(
        estimate(&img, &cam, &scr, &off),
        Err(EstimateError::OutOfBand { .. })
    ));
}

#[test]
fn a_raster_slower_than_the_band_allows_gets_no_pose() {
    let (cam, scr) = devices();
    // At 140 mm (0.44·d_c) S1's raster projects to ≈ 0.43·f_c on C1: resolved directly, and its
    // nearest non-zero lattice point lies 0.57·f_c away, beyond the band's 0.49·f_c, so no alias
    // of it is an in-band moiré. Its peaks at ≈ 0.21 cycles/px also fit a raster near d_c read
    // against another lattice point, or this one read against G = 0; neither is to be returned.
    let img = render(&cam, &scr, pose(140.0, 0.0, 0.0, 3.0), W, H, 0.0);
    for mode in [Mode::Paper, Mode::Full] {
        let options = EstimateOptions {
            mode,
            ..Default::default()
        };
        match estimate(&img, &cam, &scr, &options) {
            Ok(e) => panic!(
                "{mode:?}: a pose at {:.1} mm from a photo without an in-band moiré",
                e.distance_mm
            ),
            Err(e) => eprintln!("{mode:?}: refused: {e}"),
        }
    }
}

#[test]
fn paper_sigma_grows_with_the_tilt_as_the_perspective_term() {
    let (cam, scr) = devices();
    let optics = geometry::Optics::new(&cam, &scr);
    let side = 1008;
    assert_eq!(perspective_sigma_mm(350.0, 0.0, &optics, side), 0.0);
    // tan φ = ½·1008·1.4 µm / 4.3 mm = 0.1641; at 10°: 350·(0.1763·0.1641)² = 0.293 mm.
    let s10 = perspective_sigma_mm(350.0, 10.0, &optics, side);
    assert!((s10 - 0.2930).abs() < 2e-3, "{s10}");
    let s20 = perspective_sigma_mm(350.0, 20.0, &optics, side);
    let tan2 = |deg: f64| deg.to_radians().tan().powi(2);
    assert!((s20 / s10 - tan2(20.0) / tan2(10.0)).abs() < 1e-9);
}

#[test]
fn noisy_photo_and_sigma() {
    let (cam, scr) = devices();
    let d = 262.0;
    let img = render(&cam, &scr, pose(d, 0.0, 0.0, 1.0), W, H, 0.02);
    let est = estimate(&img, &cam, &scr, &EstimateOptions::default()).expect("noisy");
    let dg = &est.diagnostics;
    eprintln!(
        "noisy: d {:.3} centre {:.3} ± {:.3} conf {:.2}",
        est.distance_mm, dg.centre_distance_mm, dg.centre_sigma_distance_mm, dg.confidence
    );
    assert!((dg.centre_distance_mm - d).abs() / d < 3e-3);
    assert!(dg.centre_sigma_distance_mm > 0.0 && dg.centre_sigma_distance_mm < 5.0);
    assert!(dg.confidence > 0.0 && dg.confidence <= 1.0);
}

#[test]
fn paper_literal_options_run() {
    let (cam, scr) = devices();
    let img = render(&cam, &scr, pose(257.0, 0.0, 0.0, 0.0), W, H, 0.0);
    let est = estimate(&img, &cam, &scr, &EstimateOptions::paper_literal()).expect("literal");
    // Pinhole focal length f instead of v: distances biased low by ≈ f/d.
    assert!(
        est.distance_mm < 257.0 && est.distance_mm > 240.0,
        "{}",
        est.distance_mm
    );
}

#[test]
fn error_cases() {
    let (cam, scr) = devices();
    let opts = EstimateOptions::default();
    let small = image::RgbImage::new(100, 300);
    assert!(matches!(
        estimate(&small, &cam, &scr, &opts),
        Err(EstimateError::ImageTooSmall { .. })
    ));
    let flat = image::RgbImage::from_pixel(400, 300, image::Rgb([128, 128, 128]));
    let r = estimate(&flat, &cam, &scr, &opts);
    assert!(matches!(r, Err(EstimateError::NoMoire { .. })), "{r:?}");
    let mut rng = XorShift(12345);
    let noise = image::RgbImage::from_fn(400, 300, |_, _| {
        let v = rng.next_u64();
        image::Rgb([v as u8, (v >> 8) as u8, (v >> 16) as u8])
    });
    assert!(matches!(
        estimate(&noise, &cam, &scr, &opts),
        Err(EstimateError::NoMoire { .. })
    ));
    // Near the critical distance the moiré is too coarse to resolve.
    let img = render(&cam, &scr, pose(319.5, 0.0, 0.0, 0.0), W, H, 0.0);
    let r = estimate(&img, &cam, &scr, &opts);
    assert!(
        matches!(
            r,
            Err(EstimateError::OutOfBand { .. }) | Err(EstimateError::NoMoire { .. })
        ),
        "{r:?}"
    );
    let mut bad = cam.clone();
    bad.pixel_pitch_um = f64::NAN;
    assert!(matches!(
        estimate(&flat, &bad, &scr, &opts),
        Err(EstimateError::InvalidDevice { .. })
    ));
    let bad_opts = EstimateOptions {
        min_snr: f64::NAN,
        ..Default::default()
    };
    assert!(matches!(
        estimate(&flat, &cam, &scr, &bad_opts),
        Err(EstimateError::InvalidOption { .. })
    ));
    assert!(matches!(
        decode_photo(b"not an image"),
        Err(EstimateError::Decode(_))
    ));
}

#[test]
fn decode_round_trip_png() {
    let (cam, scr) = devices();
    let img = render(&cam, &scr, pose(257.0, 0.0, 0.0, 0.0), 240, 200, 0.0);
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .expect("png");
    let back = decode_photo(&bytes).expect("decode");
    assert_eq!(back, img);
}

#[test]
fn fuzz_decode_and_estimate_never_panic() {
    let (cam, scr) = devices();
    let mut rng = XorShift(0xDEAD_BEEF_1234_5678);
    let opts = EstimateOptions::default();
    // Random bytes, and random bytes behind PNG / JPEG magic numbers.
    let png = b"\x89PNG\r\n\x1a\n";
    let jpg = b"\xFF\xD8\xFF\xE0";
    for i in 0..300 {
        let n = (rng.next_u64() % 2048) as usize;
        let mut bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
        match i % 3 {
            1 => bytes.splice(0..0, png.iter().copied()).for_each(drop),
            2 => bytes.splice(0..0, jpg.iter().copied()).for_each(drop),
            _ => {}
        }
        if let Ok(img) = decode_photo(&bytes) {
            let _ = estimate(&img, &cam, &scr, &opts);
        }
    }
    // Corrupted valid PNGs.
    let img = render(&cam, &scr, pose(257.0, 0.0, 0.0, 0.0), 200, 200, 0.0);
    let mut good = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut good),
        image::ImageFormat::Png,
    )
    .expect("png");
    for _ in 0..100 {
        let mut b = good.clone();
        for _ in 0..4 {
            let at = (rng.next_u64() as usize) % b.len();
            b[at] = rng.next_u64() as u8;
        }
        b.truncate((rng.next_u64() as usize) % b.len() + 1);
        if let Ok(img) = decode_photo(&b) {
            let _ = estimate(&img, &cam, &scr, &opts);
        }
    }
    // Random small images, including degenerate ones.
    for _ in 0..40 {
        let w = 1 + (rng.next_u64() % 260) as u32;
        let h = 1 + (rng.next_u64() % 260) as u32;
        let mode = rng.next_u64() % 3;
        let img = image::RgbImage::from_fn(w, h, |x, y| match mode {
            0 => image::Rgb([(rng.next_u64() & 255) as u8; 3]),
            1 => image::Rgb([
                ((x * 37) % 256) as u8,
                ((y * 91) % 256) as u8,
                ((x ^ y) % 256) as u8,
            ]),
            _ => image::Rgb([0, 0, 0]),
        });
        for mode in [Mode::Paper, Mode::Full] {
            let _ = estimate(&img, &cam, &scr, &EstimateOptions { mode, ..opts });
        }
    }
}

#[test]
fn jpeg_420_photo() {
    // Real phone output: JPEG with 4:2:0 chroma subsampling halves the chroma resolution.
    let (cam, scr) = devices();
    let d = 268.0;
    let img = render(&cam, &scr, pose(d, 0.0, 0.0, -3.0), W, H, 0.01);
    let mut bytes = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 92);
    img.write_with_encoder(enc).expect("jpeg");
    let back = decode_photo(&bytes).expect("decode");
    let est = estimate(&back, &cam, &scr, &EstimateOptions::default()).expect("jpeg estimate");
    eprintln!(
        "jpeg: d {:.3} roll {:.3} channel {:?}",
        est.distance_mm, est.roll_deg, est.diagnostics.channel
    );
    assert!((est.distance_mm - d).abs() / d < 1e-2);
    assert!((est.roll_deg + 3.0).abs() < 0.3);
}

#[test]
fn enhancement_chain_keeps_the_frequency() {
    let (cam, scr) = devices();
    let d = 257.0;
    let img = render(&cam, &scr, pose(d, 0.0, 0.0, 2.0), W, H, 0.0);
    let opts = EstimateOptions {
        enhance: true,
        channel: Channel::RedMinusBlue,
        ..Default::default()
    };
    let est = estimate(&img, &cam, &scr, &opts).expect("enhanced");
    assert!(est.diagnostics.enhanced);
    assert!(
        (est.diagnostics.centre_distance_mm - d).abs() / d < 3e-3,
        "{}",
        est.diagnostics.centre_distance_mm
    );
}

#[test]
#[ignore = "timing on a 12 MP synthetic photo (render ≈ seconds); run with --ignored"]
fn large_photo_timing() {
    let (cam, scr) = devices();
    let img = render(&cam, &scr, pose(262.0, 6.0, -4.0, 3.0), 4032, 3024, 0.01);
    for mode in [Mode::Paper, Mode::Full] {
        let t = std::time::Instant::now();
        let est = estimate(
            &img,
            &cam,
            &scr,
            &EstimateOptions {
                mode,
                ..Default::default()
            },
        )
        .expect("large");
        eprintln!(
            "{mode:?}: {:.2} s, d {:.3} yaw {:.3} pitch {:.3} roll {:.3}",
            t.elapsed().as_secs_f64(),
            est.distance_mm,
            est.yaw_deg,
            est.pitch_deg,
            est.roll_deg
        );
    }
}
