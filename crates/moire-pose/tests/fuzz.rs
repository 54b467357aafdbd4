//! Property-based fuzzing of the photo decoder and the estimator (proptest): arbitrary bytes,
//! arbitrary images (noise and moiré-like gratings of random frequency, direction and size,
//! including sizes below the minimum) and perturbed device parameters must give a pose with
//! finite numbers or a typed error, never a panic.

use moire_model::Catalog;
use moire_pose::{EstimateOptions, Mode, decode_photo, estimate};
use proptest::prelude::*;

fn devices() -> (moire_model::Camera, moire_model::Screen) {
    let cat = Catalog::builtin();
    (
        cat.camera("C1").expect("catalog camera"),
        cat.screen("S1").expect("catalog screen"),
    )
}

/// A grating image: per channel `128 + a·cos(2π k·x + φ_c)` plus uniform noise.
fn grating(w: u32, h: u32, k: [f64; 2], amp: f64, noise: u8, seed: u64) -> image::RgbImage {
    let mut state = seed | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    image::RgbImage::from_fn(w, h, |x, y| {
        let t = 2.0 * std::f64::consts::PI * (k[0] * x as f64 + k[1] * y as f64);
        let mut px = |c: f64| {
            let n = if noise > 0 {
                (next() % (noise as u64 + 1)) as f64 - noise as f64 / 2.0
            } else {
                0.0
            };
            (128.0 + amp * (t + c).cos() + n).clamp(0.0, 255.0) as u8
        };
        image::Rgb([px(0.0), px(2.1), px(4.2)])
    })
}

fn check(result: Result<moire_pose::PoseEstimate, moire_pose::EstimateError>) {
    if let Ok(p) = result {
        let nums = [
            p.distance_mm,
            p.roll_deg,
            p.yaw_deg,
            p.pitch_deg,
            p.position_mm[0],
            p.position_mm[1],
            p.position_mm[2],
        ];
        assert!(
            nums.iter().all(|v| v.is_finite()),
            "non-finite pose {nums:?}"
        );
        assert!(p.distance_mm > 0.0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096),
                                   magic in 0usize..3) {
        let mut b = match magic {
            1 => b"\x89PNG\r\n\x1a\n".to_vec(),
            2 => b"\xFF\xD8\xFF\xE0".to_vec(),
            _ => Vec::new(),
        };
        b.extend_from_slice(&bytes);
        if let Ok(img) = decode_photo(&b) {
            let (cam, scr) = devices();
            check(estimate(&img, &cam, &scr, &EstimateOptions::default()));
        }
    }

    #[test]
    fn arbitrary_gratings_never_panic(w in 0u32..330, h in 0u32..330,
                                      kx in -0.5f64..0.5, ky in -0.5f64..0.5,
                                      amp in 0.0f64..127.0, noise in 0u8..64,
                                      seed in any::<u64>(), full in any::<bool>()) {
        let (cam, scr) = devices();
        let img = grating(w, h, [kx, ky], amp, noise, seed);
        let opts = EstimateOptions {
            mode: if full { Mode::Full } else { Mode::Paper },
            ..EstimateOptions::default()
        };
        check(estimate(&img, &cam, &scr, &opts));
    }

    #[test]
    fn perturbed_devices_never_panic(f_mm in -10.0f64..20.0, pitch_um in -2.0f64..5.0,
                                     screen_um in -100.0f64..600.0, kx in 0.0f64..0.3) {
        let (mut cam, mut scr) = devices();
        cam.focal_length_mm = f_mm;
        cam.pixel_pitch_um = pitch_um;
        scr.pitch_um = screen_um;
        let img = grating(256, 256, [kx, 0.07], 60.0, 8, 7);
        check(estimate(&img, &cam, &scr, &EstimateOptions::default()));
    }
}
