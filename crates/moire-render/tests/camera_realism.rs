//! Camera realism: the sensor noise chain (photon transfer curve, fixed-pattern noise), auto
//! exposure against screen brightness, PWM × rolling-shutter stripes, ambient light, JPEG, DNG and
//! BOP outputs, and the baseline targets' truth. Small windows keep every render cheap.

use moire_model::Scene;
use moire_render::{Backend, render, sensor::Adc};

fn scene(extra: &str, sets: &[&str]) -> Scene {
    let text = format!(
        "[screen]\nid = \"S1\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = 400.0\n{extra}"
    );
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Scene::from_toml(&text, "test.toml", std::path::Path::new("."), &sets).expect("scene")
}

fn mean_var(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = v.clone().count() as f64;
    let m = v.clone().sum::<f64>() / n;
    let var = v.map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, var)
}

/// Photon transfer curve from flat fields through the read-out chain, EMVA-1288 style: the
/// temporal variance from the difference of two frames with different scene seeds (same camera,
/// so PRNU and DSNU cancel), against the mean signal; slope = conversion gain K (DN/e⁻),
/// intercept = K²σ_read² + 1/12 (quantisation) + K²·dark.
#[test]
fn photon_transfer_curve_recovers_gain_and_read_noise() {
    let sets = [
        "sensor.noise=true",
        "sensor.iso=800",
        "sensor.read_noise_e=3.0",
    ];
    let s1 = scene("", &sets);
    let mut s2 = s1.clone();
    s2.seed = 99;
    let exposure_ms = 10.0;
    let a1 = Adc::with_exposure(&s1, exposure_ms, 800.0);
    let a2 = Adc::with_exposure(&s2, exposure_ms, 800.0);
    let (w, h) = (400u32, 250u32);
    let window = [0, 0, w, h];
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for level in (0..15).map(|k| 20.0 * k as f64) {
        let flat = vec![level as f32; (w * h) as usize];
        let f1 = a1.convert(&flat, window, 4032);
        let f2 = a2.convert(&flat, window, 4032);
        let (m, _) = mean_var(
            f1.iter()
                .zip(&f2)
                .map(|(&a, &b)| (a as f64 + b as f64) / 2.0 - a1.black_level_dn),
        );
        let (_, vd) = mean_var(f1.iter().zip(&f2).map(|(&a, &b)| a as f64 - b as f64));
        xs.push(m);
        ys.push(vd / 2.0);
    }
    let n = xs.len() as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    let k = sxy / sxx;
    let b = my - k * mx;
    let read = ((b - 1.0 / 12.0) / (k * k) - a1.dark_e).sqrt();
    let k_true = a1.gain_dn_per_e;
    eprintln!(
        "PTC: K = {k:.4} DN/e (configured {k_true:.4}, {:+.2} %), read noise = {read:.3} e (configured 3.000, {:+.2} %)",
        100.0 * (k / k_true - 1.0),
        100.0 * (read / 3.0 - 1.0)
    );
    assert!((k / k_true - 1.0).abs() < 0.05, "gain {k} vs {k_true}");
    assert!((read / 3.0 - 1.0).abs() < 0.05, "read noise {read}");
}

/// Temporal noise follows the scene seed; the fixed pattern (PRNU) follows the camera, not the
/// scene seed.
#[test]
fn noise_is_reproducible_and_the_fixed_pattern_belongs_to_the_camera() {
    let base = scene(
        "",
        &[
            "sensor.noise=true",
            "sensor.read_noise_e=0",
            "camera.prnu_frac=0.02",
        ],
    );
    let adc = |s: &Scene| Adc::with_exposure(s, 10.0, 50.0);
    let flat = vec![4000.0f32; 200 * 200];
    let win = [0, 0, 200, 200];
    let a = adc(&base).convert(&flat, win, 4032);
    assert_eq!(
        a,
        adc(&base).convert(&flat, win, 4032),
        "same seed, same draws"
    );
    let mut other_seed = base.clone();
    other_seed.seed = 5;
    let b = adc(&other_seed).convert(&flat, win, 4032);
    assert_ne!(a, b, "another scene seed draws other shot noise");
    let mut other_camera = other_seed.clone();
    other_camera.sensor.fpn_seed = Some(12345);
    let c = adc(&other_camera).convert(&flat, win, 4032);
    let corr = |x: &[u16], y: &[u16]| {
        let (mx, _) = mean_var(x.iter().map(|&v| v as f64));
        let (my, _) = mean_var(y.iter().map(|&v| v as f64));
        let sxy: f64 = x
            .iter()
            .zip(y)
            .map(|(&p, &q)| (p as f64 - mx) * (q as f64 - my))
            .sum();
        let sx: f64 = x.iter().map(|&p| (p as f64 - mx).powi(2)).sum();
        let sy: f64 = y.iter().map(|&q| (q as f64 - my).powi(2)).sum();
        sxy / (sx * sy).sqrt()
    };
    // Two shots (different scene seeds) of one camera share the PRNU: 2 % of 4000 e = 80 e RMS
    // vs shot noise 63 e gives a correlation 80²/(80² + 63²) ≈ 0.6. Another camera (fpn_seed):
    // none.
    let same_camera = corr(&a, &b);
    let new_camera = corr(&a, &c);
    eprintln!("frame correlation: same camera {same_camera:.3}, other fpn_seed {new_camera:.3}");
    assert!(same_camera > 0.5, "{same_camera}");
    assert!(new_camera.abs() < 0.02, "{new_camera}");
}

fn raw_mean_minus_black(p: &moire_render::Photo) -> f64 {
    let b = p.truth.black_level_dn as f64;
    p.raw_dn.iter().map(|&v| v as f64 - b).sum::<f64>() / p.raw_dn.len() as f64
}

/// Screen brightness 100/70/40/10 %: auto exposure keeps the photo's level, lengthening the
/// exposure to its hand-held limit and then raising the ISO.
#[test]
fn auto_exposure_adapts_to_screen_brightness() {
    let mut last = (0.0, 0.0);
    let mut levels = Vec::new();
    for b in [1.0, 0.7, 0.4, 0.1] {
        let s = scene(
            "",
            &[
                &format!("screen.brightness={b}"),
                "render.window_px=[2000, 1500, 32, 32]",
            ],
        );
        let p = render(&s, Backend::Cpu).expect("render");
        let t = &p.truth;
        eprintln!(
            "brightness {b}: exposure {:.2} ms, ISO {:.0}, raw mean {:.1} DN",
            t.exposure_ms,
            t.iso,
            raw_mean_minus_black(&p)
        );
        assert!(t.exposure_ms >= last.0 && t.iso >= last.1);
        last = (t.exposure_ms, t.iso);
        levels.push(raw_mean_minus_black(&p));
    }
    assert!(last.1 > 50.0, "10 % brightness needs more than base ISO");
    assert!(
        (last.0 - 33.3).abs() < 1e-9,
        "exposure capped at the hand-held limit"
    );
    for l in &levels {
        assert!((l / levels[0] - 1.0).abs() < 0.01, "{levels:?}");
    }
}

/// Row profile of the raw G pixels (minus black) of a photo whose screen raster is blurred away.
fn row_profile(p: &moire_render::Photo) -> Vec<f64> {
    let [w, h] = p.truth.image_size;
    let b = p.truth.black_level_dn as f64;
    let pat = p.truth.cfa_pattern.as_bytes().to_vec();
    (0..h as usize)
        .map(|y| {
            let (mut s, mut n) = (0.0, 0);
            for x in 0..w as usize {
                if pat[(y % 2) * 2 + x % 2] == b'G' {
                    s += p.raw_dn[y * w as usize + x] as f64 - b;
                    n += 1;
                }
            }
            s / n as f64
        })
        .collect()
}

/// Fundamental period (rows) of a row profile: the period maximising the DFT magnitude within
/// ±20 % of a guess.
fn fundamental(v: &[f64], period_guess: f64) -> f64 {
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let dft = |period: f64| {
        let (mut re, mut im) = (0.0, 0.0);
        for (n, x) in v.iter().enumerate() {
            let a = std::f64::consts::TAU * n as f64 / period;
            re += (x - mean) * a.cos();
            im -= (x - mean) * a.sin();
        }
        re.hypot(im)
    };
    let mut best = (0.0, period_guess);
    let mut p = 0.8 * period_guess;
    while p < 1.2 * period_guess {
        let m = dft(p);
        if m > best.0 {
            best = (m, p);
        }
        p += 0.01;
    }
    best.1
}

/// OLED PWM photographed by a rolling shutter: stripes with a period of `1/(f·t_row)` rows,
/// fully dark bands of `((1 − D)/f − t_exp)/t_row` rows, that move by `Δt_exp/(2·t_row)` rows
/// when the shutter speed changes; none with a global shutter or a whole number of PWM periods.
#[test]
fn pwm_stripes_have_the_predicted_width_and_move_with_shutter_speed() {
    let f_hz = 1000.0;
    let duty = 0.4;
    let render_with = |exposure_ms: f64, shutter: &str| {
        let s = scene(
            "",
            &[
                "screen.dimming=\"pwm\"",
                &format!("screen.pwm_frequency_hz={f_hz}"),
                &format!("screen.brightness={duty}"),
                &format!("sensor.exposure_ms={exposure_ms}"),
                &format!("camera.shutter=\"{shutter}\""),
                "optics.psf=\"none\"",
                "optics.olpf_sigma_px=5.0",
                "optics.relative_illumination=\"none\"",
                "render.window_px=[2000, 1000, 4, 605]",
            ],
        );
        let t_row = s.camera.row_time_us * 1e-6;
        (render(&s, Backend::Cpu).expect("render"), t_row)
    };
    let (p1, t_row) = render_with(0.25, "rolling");
    let period_rows = 1.0 / (f_hz * t_row);
    let prof1 = row_profile(&p1);
    let period1 = fundamental(&prof1, period_rows);
    // The falling edges (half-maximum crossings, interpolated) fix the period more precisely.
    let edges = |v: &[f64]| -> Vec<f64> {
        let half = v.iter().cloned().fold(0.0, f64::max) / 2.0;
        (0..v.len() - 1)
            .filter(|&n| v[n] >= half && v[n + 1] < half)
            .map(|n| n as f64 + (v[n] - half) / (v[n] - v[n + 1]))
            .collect()
    };
    let e1 = edges(&prof1);
    let period_edges = (e1[e1.len() - 1] - e1[0]) / (e1.len() - 1) as f64;
    let phase_at = |v: &[f64]| {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let (mut re, mut im) = (0.0, 0.0);
        for (n, x) in v.iter().enumerate() {
            let a = std::f64::consts::TAU * n as f64 / period_rows;
            re += (x - mean) * a.cos();
            im -= (x - mean) * a.sin();
        }
        im.atan2(re)
    };
    let phase1 = phase_at(&prof1);
    let top = prof1.iter().cloned().fold(0.0, f64::max);
    let dark_rows = prof1.iter().filter(|&&v| v < 0.01 * top).count() as f64;
    let periods = prof1.len() as f64 / period_rows;
    let dark_pred = ((1.0 - duty) / f_hz - 0.25e-3) / t_row;
    eprintln!(
        "PWM stripes: period {period_edges:.3} rows from edges, {period1:.2} from the DFT (predicted {period_rows:.3}), dark band {:.1} rows (predicted {dark_pred:.1})",
        dark_rows / periods
    );
    assert!(
        (period1 / period_rows - 1.0).abs() < 0.005,
        "{period1} vs {period_rows}"
    );
    assert!(
        (period_edges / period_rows - 1.0).abs() < 0.002,
        "{period_edges} vs {period_rows}"
    );
    assert!(
        (dark_rows / periods - dark_pred).abs() < 1.5,
        "{dark_rows} over {periods} periods"
    );

    // A slower shutter: the dark band narrows and the pattern moves by Δt/(2·t_row) rows.
    let (p2, _) = render_with(0.35, "rolling");
    let prof2 = row_profile(&p2);
    let phase2 = phase_at(&prof2);
    let dphase = ((phase1 - phase2) / std::f64::consts::TAU).rem_euclid(1.0);
    let shift_rows = {
        let s = dphase * period1;
        if s > period1 / 2.0 { s - period1 } else { s }
    };
    let shift_pred = 0.10e-3 / (2.0 * t_row);
    let top2 = prof2.iter().cloned().fold(0.0, f64::max);
    let dark2 = prof2.iter().filter(|&&v| v < 0.01 * top2).count() as f64 / periods;
    eprintln!(
        "shutter 0.25 → 0.35 ms: stripes move {:.2} rows (predicted {shift_pred:.2}), dark band {dark2:.1} rows (predicted {:.1})",
        shift_rows.abs(),
        ((1.0 - duty) / f_hz - 0.35e-3) / t_row
    );
    assert!(
        (shift_rows.abs() - shift_pred).abs() < 0.3,
        "{shift_rows} vs {shift_pred}"
    );
    assert!(dark2 < dark_rows / periods - 5.0);

    // No stripes: global shutter, or an exposure of whole PWM periods.
    for (t, sh) in [(0.25, "global"), (2.0, "rolling")] {
        let (p, _) = render_with(t, sh);
        let prof = row_profile(&p);
        let (m, v) = mean_var(prof.iter().cloned());
        eprintln!(
            "{sh} shutter, {t} ms: row profile relative std {:.2e}",
            v.sqrt() / m
        );
        assert!(v.sqrt() / m < 0.01, "{sh} {t}: {}", v.sqrt() / m);
    }
}

/// Ambient light lowers the moiré contrast: reflection off the screen and veiling glare add a
/// uniform pedestal.
#[test]
fn ambient_light_lowers_moire_contrast() {
    let contrast = |lux: f64| {
        let s = scene(
            "",
            &[
                &format!("light.ambient_lux={lux}"),
                "sensor.exposure_ms=5.0",
                "render.window_px=[1984, 1480, 64, 64]",
            ],
        );
        let p = render(&s, Backend::Cpu).expect("render");
        let r: Vec<f64> = p.signal_e.iter().map(|&v| v as f64).collect();
        let (m, v) = mean_var(r.iter().cloned());
        let pedestal = p
            .signal_e
            .iter()
            .zip(&p.electrons)
            .map(|(&s, &e)| (s - e) as f64)
            .sum::<f64>()
            / r.len() as f64;
        (v.sqrt() / m, pedestal, m)
    };
    let (c0, ped0, m0) = contrast(0.0);
    let (c_dim, _, _) = contrast(20.0);
    let (c_lit, ped_lit, _) = contrast(500.0);
    eprintln!(
        "moiré contrast (std/mean of the signal): dark room {c0:.4}, dim 20 lx {c_dim:.4}, well-lit 500 lx {c_lit:.4}; pedestal dark {:.2} %, lit {:.2} % of the mean",
        100.0 * ped0 / m0,
        100.0 * ped_lit / m0
    );
    assert!(c_lit < c_dim && c_dim < c0, "{c0} {c_dim} {c_lit}");
    // In the dark the pedestal is the screen's own glare (1 % veiling glare × coverage).
    assert!(ped0 > 0.0 && ped0 / m0 < 0.011);
    // S1's 1.5 % reflectance at 500 lux adds 2.4 cd/m² (≈ 1 % of 250 cd/m² white) plus glare.
    assert!(
        ped_lit / m0 > 0.012 && ped_lit / m0 < 0.03,
        "{}",
        ped_lit / m0
    );
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64.powi(2) / mse.max(1e-12)).log10()
}

/// JPEG as phones save it: 4:2:0, smaller than the PNG, faithful at high quality.
#[test]
fn jpeg_is_420_and_trades_size_for_quality() {
    let base = [
        "screen.content=\"game\"",
        "render.window_px=[1920, 1440, 128, 96]",
        "pose.distance_mm=300.0",
    ];
    let png = render(&scene("", &base), Backend::Cpu).expect("render");
    let png_len = moire_render::output::encode_png_rgb8(&png.rgb().expect("photo pixels"), 128, 96)
        .expect("png")
        .len();
    let mut last_psnr = f64::INFINITY;
    for q in [95u32, 75, 40] {
        let mut sets = base.to_vec();
        let qs = format!("isp.jpeg_quality={q}");
        sets.extend(["isp.jpeg=true", &qs]);
        let p = render(&scene("", &sets), Backend::Cpu).expect("render");
        let j = p.jpeg.as_ref().expect("jpeg bytes");
        assert_eq!(
            moire_render::jpeg::sampling_factors(j),
            Some(vec![(2, 2), (1, 1), (1, 1)]),
            "4:2:0"
        );
        let quality = psnr(
            &p.rgb().expect("photo pixels"),
            &png.rgb().expect("photo pixels"),
        );
        eprintln!(
            "JPEG q{q}: {} bytes (PNG {png_len}), PSNR {quality:.1} dB vs the ISP output",
            j.len()
        );
        assert!(j.len() < png_len);
        assert!(quality < last_psnr);
        last_psnr = quality;
        if q == 95 {
            assert!(quality > 25.0, "{quality}");
        }
    }
    // At the same quality 4:4:4 keeps the chroma moiré that 4:2:0 halves.
    let p444 = render(
        &scene(
            "",
            &[
                base[0],
                base[1],
                base[2],
                "isp.jpeg=true",
                "isp.jpeg_quality=95",
                "isp.chroma_subsampling=\"444\"",
            ],
        ),
        Backend::Cpu,
    )
    .expect("render");
    let q444 = psnr(
        &p444.rgb().expect("photo pixels"),
        &png.rgb().expect("photo pixels"),
    );
    eprintln!(
        "JPEG q95 4:4:4: {} bytes, PSNR {q444:.1} dB",
        p444.jpeg.as_ref().map_or(0, |j| j.len())
    );
    assert!(q444 > 35.0, "{q444}");
}

/// All files land together; the DNG holds the same mosaic and the photo's CFA phase; the BOP
/// files carry the truth's pose in BOP's layout.
#[test]
fn outputs_include_dng_and_bop_and_jpeg_replaces_png() {
    let dir = std::env::temp_dir().join(format!("moire-realism-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let s = scene(
        "",
        &[
            "camera.id=\"C2\"",
            "render.window_px=[2002, 1500, 32, 24]",
            "sensor.noise=true",
        ],
    );
    let p = render(&s, Backend::Cpu).expect("render");
    moire_render::write_photo(&p, &dir).expect("write");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "photo.png",
            "raw.dng",
            "raw.png",
            "scene_camera.json",
            "scene_gt.json",
            "truth.json"
        ]
    );
    let dng = std::fs::read(dir.join("raw.dng")).expect("dng");
    let tags = moire_render::dng::read_tags(&dng).expect("tiff");
    let u32v = |t: u16| u32::from_le_bytes(tags[&t].2[..4].try_into().expect("4"));
    assert_eq!((u32v(256), u32v(257)), (32, 24));
    // C2's CFA is GRBG: the tag spells the truth's phase (0 R, 1 G, 2 B).
    assert_eq!(p.truth.cfa_pattern, "GRBG");
    assert_eq!(tags[&33422].2, [1, 0, 2, 1]);
    let off = u32v(273) as usize;
    let pix: Vec<u16> = dng[off..off + 2 * p.raw_dn.len()]
        .chunks(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    assert_eq!(pix, p.raw_dn);
    assert_eq!(u32v(50717), 1023);
    let gt: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("scene_gt.json")).expect("gt"))
            .expect("json");
    let cam: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("scene_camera.json")).expect("cam"))
            .expect("json");
    assert_eq!(gt["0"][0]["obj_id"], 1);
    assert_eq!(
        gt["0"][0]["cam_t_m2c"][2].as_f64(),
        Some(p.truth.t_w2c_mm[2])
    );
    assert_eq!(gt["0"][0]["cam_R_m2c"].as_array().map(|a| a.len()), Some(9));
    assert_eq!(cam["0"]["cam_K"][2].as_f64(), Some(p.truth.K[0][2]));
    assert_eq!(cam["0"]["depth_scale"].as_f64(), Some(1.0));

    // JPEG on: photo.jpg replaces photo.png in the same folder.
    let s = scene(
        "",
        &["render.window_px=[2002, 1500, 32, 24]", "isp.jpeg=true"],
    );
    let p = render(&s, Backend::Cpu).expect("render");
    moire_render::write_photo(&p, &dir).expect("write");
    assert!(dir.join("photo.jpg").exists() && !dir.join("photo.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The ArUco marker's truth corners, projected through the truth's camera, land on the rendered
/// marker: every module centre is bright where the dictionary says white, dark where black.
#[test]
fn aruco_truth_matches_the_rendered_marker() {
    let [x0, y0] = [1984u32, 1480u32];
    let s = scene(
        "",
        &[
            "screen.content=\"aruco:3:4\"",
            "pose.distance_mm=350.0",
            "render.window_px=[1984, 1480, 64, 64]",
        ],
    );
    let p = render(&s, Backend::Cpu).expect("render");
    let t = &p.truth;
    let a = t.aruco.as_ref().expect("aruco truth");
    assert_eq!(a.id, 3);
    let project = |q: [f64; 3]| t.project_px(q).expect("marker in front of the camera");
    let c = a.corners_mm;
    let (mut white, mut black) = (Vec::new(), Vec::new());
    for row in 0..6u32 {
        for col in 0..6u32 {
            // Bilinear point in the marker square (modules of 1/6 side).
            let (u, v) = ((col as f64 + 0.5) / 6.0, (row as f64 + 0.5) / 6.0);
            let q = [0, 1, 2].map(|k| c[0][k] + u * (c[1][k] - c[0][k]) + v * (c[3][k] - c[0][k]));
            let [x, y] = project(q);
            let (xi, yi) = (x.round() as usize, y.round() as usize);
            let i = (yi * t.image_size[0] as usize + xi) * 3;
            let lum = p.rgb().expect("photo pixels")[i..i + 3]
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>()
                / 3.0;
            if moire_model::targets::aruco_module_white(3, col, row) {
                white.push(lum);
            } else {
                black.push(lum);
            }
        }
    }
    let min_white = white.iter().cloned().fold(f64::INFINITY, f64::min);
    let max_black = black.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "ArUco module centres: darkest white {min_white:.0}, brightest black {max_black:.0} (window at {x0}, {y0})"
    );
    assert!(min_white > max_black + 50.0, "{white:?} {black:?}");
}

/// The game picture renders, with colour; the checkerboard's inner corners are in the truth.
#[test]
fn game_content_and_checkerboard_truth() {
    let s = scene(
        "",
        &[
            "screen.content=\"game\"",
            "render.window_px=[1600, 1200, 32, 32]",
        ],
    );
    let p = render(&s, Backend::Cpu).expect("render");
    let (_, v) = mean_var(p.rgb().expect("photo pixels").iter().map(|&x| x as f64));
    assert!(v > 10.0, "game content is not flat");
    let s = scene(
        "",
        &[
            "screen.content=\"checkerboard:64\"",
            "render.window_px=[1600, 1200, 8, 8]",
        ],
    );
    let p = render(&s, Backend::Cpu).expect("render");
    let cb = p.truth.checkerboard.expect("checkerboard truth");
    assert_eq!(cb.pattern_size, [29, 16]);
    assert_eq!(cb.corners_mm.len(), 29 * 16);
    assert!((cb.square_mm - 64.0 * 0.2058).abs() < 1e-9);
}

/// Every ISP stage is switchable and does what it says on a small window.
#[test]
fn isp_stages_switch() {
    let win = "render.window_px=[2000, 1500, 32, 32]";
    let photo = |sets: &[&str]| {
        let mut v = vec![win];
        v.extend_from_slice(sets);
        render(&scene("", &v), Backend::Cpu).expect("render")
    };
    let mean_rgb = |p: &moire_render::Photo| {
        let n = (p.rgb().expect("photo pixels").len() / 3) as f64;
        [0, 1, 2].map(|k| {
            p.rgb()
                .expect("photo pixels")
                .iter()
                .skip(k)
                .step_by(3)
                .map(|&v| v as f64)
                .sum::<f64>()
                / n
        })
    };
    // Black level kept: a black screen is lifted above 0.
    let fixed = [
        "screen.content=\"black\"",
        "sensor.exposure_ms=5.0",
        "sensor.iso=50",
    ];
    let black = photo(&fixed);
    let lifted = photo(&[fixed[0], fixed[1], fixed[2], "isp.black_level=false"]);
    assert!(mean_rgb(&black)[1] < 1.0 && mean_rgb(&lifted)[1] > 10.0);
    // Grey world neutralises a green screen; the screen-white balance keeps it green.
    let green = mean_rgb(&photo(&["screen.content=\"#40c040\""]));
    let gw = mean_rgb(&photo(&[
        "screen.content=\"#40c040\"",
        "isp.white_balance=\"grey_world\"",
    ]));
    eprintln!("green screen: screen WB {green:?}, grey world {gw:?}");
    assert!(green[1] > green[0] + 40.0 && (gw[1] - gw[0]).abs() < 0.3 * (green[1] - green[0]));
    // Sharpening raises the pixel-to-pixel contrast of the moiré; every demosaic runs.
    let hf = |p: &moire_render::Photo| {
        p.rgb()
            .expect("photo pixels")
            .chunks(3)
            .zip(p.rgb().expect("photo pixels").chunks(3).skip(1))
            .map(|(a, b)| (a[1] as f64 - b[1] as f64).abs())
            .sum::<f64>()
    };
    let plain = photo(&[]);
    let sharp = photo(&["isp.sharpen=1.0"]);
    assert!(
        hf(&sharp) > 1.1 * hf(&plain),
        "{} {}",
        hf(&sharp),
        hf(&plain)
    );
    for d in ["bilinear", "malvar", "hamilton_adams"] {
        let p = photo(&[&format!("isp.demosaic=\"{d}\"")]);
        assert_eq!(p.rgb().expect("photo pixels").len(), 32 * 32 * 3);
    }
}

/// `realism`: `lab` (the default) and an explicit `raw-like` ISP give the default photo's
/// bytes; `phone` turns on the noise and the phone ISP, is recorded in the truth, and its
/// denoiser cuts the temporal noise of a high-ISO photo (the difference of two seeds) below
/// the raw-like ISP's on the same noisy mosaics.
#[test]
fn phone_realism_denoises_and_lab_keeps_the_default_bytes() {
    let win = "render.window_px=[1000, 800, 96, 96]";
    let photo = |sets: &[&str]| {
        let mut v = vec![win];
        v.extend_from_slice(sets);
        render(&scene("", &v), Backend::Cpu).expect("render")
    };
    let default = photo(&[]);
    for sets in [
        &["realism=lab"][..],
        &["isp.preset=raw-like"],
        &["realism=lab", "isp.preset=raw-like"],
    ] {
        assert_eq!(
            photo(sets).rgb().expect("photo pixels"),
            default.rgb().expect("photo pixels"),
            "{sets:?}"
        );
    }
    let phone = photo(&["realism=phone"]);
    assert_ne!(
        phone.rgb().expect("photo pixels"),
        default.rgb().expect("photo pixels")
    );
    assert_eq!(phone.truth.scene["realism"], "phone");
    assert_eq!(phone.truth.scene["isp"]["preset"], "phone");
    assert_eq!(phone.truth.scene["sensor"]["noise"], true);
    // Temporal noise at ISO 3200: σ of the green difference of two seeds, phone vs raw-like.
    let sd_diff = |sets: &[&str]| {
        let mut a = vec!["sensor.iso=3200", "seed=1"];
        a.extend_from_slice(sets);
        let mut b = vec!["sensor.iso=3200", "seed=2"];
        b.extend_from_slice(sets);
        let (pa, pb) = (photo(&a), photo(&b));
        let d = pa
            .rgb()
            .expect("photo pixels")
            .chunks(3)
            .zip(pb.rgb().expect("photo pixels").chunks(3))
            .map(|(x, y)| x[1] as f64 - y[1] as f64);
        mean_var(d).1.sqrt()
    };
    let raw_like = sd_diff(&["realism=phone", "isp.preset=raw-like"]);
    let phone_sd = sd_diff(&["realism=phone"]);
    eprintln!("ISO 3200 temporal noise (green DN): raw-like {raw_like:.2}, phone {phone_sd:.2}");
    assert!(raw_like > 2.0, "{raw_like}");
    assert!(phone_sd < 0.8 * raw_like, "{phone_sd} vs {raw_like}");
}
