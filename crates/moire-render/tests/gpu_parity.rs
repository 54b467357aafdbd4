//! Parity of the two fast backends with the f64 CPU reference across the device matrix, noise
//! off: the simd tile kernel's expected electrons within 10⁻⁴ of full well (max) and 10⁻⁵
//! (RMS); the wgpu kernel's within 10⁻³ (max) and 10⁻⁴ (RMS) — 1 DN of a 10-bit ADC is ≈ 10⁻³;
//! both with the same moiré peak
//! frequency to 0.1 %; and on two full 12 MP frames, every raw-mosaic pixel of both within
//! 1 DN of the reference. The GPU halves skip, with a printed reason, when no Vulkan adapter
//! exists.

use std::path::Path;
use std::sync::OnceLock;

use moire_model::Scene;
use moire_render::gpu::GpuContext;
use moire_render::{RenderError, Setup};
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

fn context() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new() {
        Ok(c) => {
            eprintln!(
                "GPU adapter: {} (init {:.2} s, compile {:.2} s)",
                c.adapter, c.init_s, c.compile_s
            );
            Some(c)
        }
        Err(RenderError::NoGpu(msg)) => {
            eprintln!("SKIPPED GPU test: {msg}");
            None
        }
        Err(e) => panic!("GPU context failed: {e}"),
    })
    .as_ref()
}

fn scene(text: &str, overrides: &[&str]) -> Scene {
    let ov: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::from_toml(text, "inline", Path::new("."), &ov).expect("scene parses")
}

fn default_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/default.toml"
    ))
    .expect("scenes/default.toml")
}

/// The moiré peak of the R sub-lattice (cycles per delivered pixel, `[fx, fy]`), from a 2-D FFT
/// with parabolic sub-bin refinement.
fn moire_peak(setup: &Setup, e: &[f32]) -> [f64; 2] {
    let [x0, y0, w, h] = setup.window_px;
    let period = 2 * setup.cfa_cell;
    let (ox, oy) = (0..period * period)
        .map(|k| (k % period, k / period))
        .find(|&(dx, dy)| setup.color_at(x0 + dx, y0 + dy) == 0)
        .expect("an R pixel");
    let (n, m) = (((w - ox) / period) as usize, ((h - oy) / period) as usize);
    let mut img: Vec<f64> = Vec::with_capacity(n * m);
    for j in 0..m {
        for i in 0..n {
            img.push(
                e[(oy as usize + j * period as usize) * w as usize
                    + ox as usize
                    + i * period as usize] as f64,
            );
        }
    }
    let mean = img.iter().sum::<f64>() / img.len() as f64;
    // Hann window against leakage.
    let hann = |k: usize, len: usize| {
        0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / len as f64).cos()
    };
    let mut data: Vec<Complex<f64>> = (0..n * m)
        .map(|k| Complex::new((img[k] - mean) * hann(k % n, n) * hann(k / n, m), 0.0))
        .collect();
    let mut planner = FftPlanner::new();
    let (fr, fc) = (planner.plan_fft_forward(n), planner.plan_fft_forward(m));
    for row in data.chunks_mut(n) {
        fr.process(row);
    }
    let mut col = vec![Complex::new(0.0, 0.0); m];
    for i in 0..n {
        for j in 0..m {
            col[j] = data[j * n + i];
        }
        fc.process(&mut col);
        for j in 0..m {
            data[j * n + i] = col[j];
        }
    }
    let mag = |i: isize, j: isize| {
        data[(j.rem_euclid(m as isize) as usize) * n + i.rem_euclid(n as isize) as usize].norm()
    };
    let (mut best, mut bi, mut bj) = (-1.0, 0isize, 0isize);
    for j in 0..m as isize {
        for i in 0..n as isize {
            // Skip DC and its immediate neighbours (window leakage of the mean/vignetting).
            let (si, sj) = (
                if i > n as isize / 2 {
                    i - n as isize
                } else {
                    i
                },
                if j > m as isize / 2 {
                    j - m as isize
                } else {
                    j
                },
            );
            if si.abs() <= 1 && sj.abs() <= 1 {
                continue;
            }
            let v = mag(i, j);
            if v > best {
                (best, bi, bj) = (v, si, sj);
            }
        }
    }
    let refine = |a: f64, b: f64, c: f64| {
        let d = a - 2.0 * b + c;
        if d.abs() > 0.0 {
            0.5 * (a - c) / d
        } else {
            0.0
        }
    };
    let di = refine(mag(bi - 1, bj), mag(bi, bj), mag(bi + 1, bj));
    let dj = refine(mag(bi, bj - 1), mag(bi, bj), mag(bi, bj + 1));
    [
        (bi as f64 + di) / (n as f64 * period as f64),
        (bj as f64 + dj) / (m as f64 * period as f64),
    ]
}

struct Case {
    name: &'static str,
    text: String,
    overrides: Vec<&'static str>,
}

/// Checks the simd backend, and the GPU one when `ctx` is given, against the reference; the
/// GPU's max and RMS difference (fractions of full well), or the simd's without a GPU.
fn check(ctx: Option<&GpuContext>, case: &Case) -> (f64, f64) {
    let sc = scene(&case.text, &case.overrides);
    let setup = Setup::new(&sc).expect("setup");
    let cpu = setup.expected_electrons_cpu().expect("cpu");
    let simd = moire_render::spectral::expected_electrons(&setup).expect("simd");
    let simd_err = compare(&setup, case, "simd", &cpu, &simd, 0.0, [1e-4, 1e-5]);
    match ctx {
        Some(ctx) => {
            let (gpu, tm) = ctx.expected_electrons_timed(&setup).expect("gpu");
            compare(&setup, case, "gpu", &cpu, &gpu, tm.kernel_s, [1e-3, 1e-4])
        }
        None => simd_err,
    }
}

/// Max and RMS |fast − reference| as fractions of full well, asserted within `limits`, and the
/// moiré peak frequency within 0.1 %.
fn compare(
    setup: &Setup,
    case: &Case,
    backend: &str,
    cpu: &[f32],
    gpu: &[f32],
    kernel_s: f64,
    limits: [f64; 2],
) -> (f64, f64) {
    assert_eq!(cpu.len(), gpu.len());
    let fw = setup.full_well_e;
    let (mut max, mut ss, mut mean) = (0.0f64, 0.0f64, 0.0f64);
    for (a, b) in cpu.iter().zip(gpu) {
        let d = (*a as f64 - *b as f64).abs();
        max = max.max(d);
        ss += d * d;
        mean += *a as f64;
    }
    let rms = (ss / cpu.len() as f64).sqrt();
    mean /= cpu.len() as f64;
    let (pc, pg) = (moire_peak(setup, cpu), moire_peak(setup, gpu));
    let (fc, fg) = (pc[0].hypot(pc[1]), pg[0].hypot(pg[1]));
    let rel = (fg - fc).abs() / fc;
    eprintln!(
        "{:<28} {backend:<4} {}x{} mean {:8.1} e  max|Δ| {:.2e} FW  RMS {:.2e} FW  peak cpu [{:+.5}, {:+.5}] {backend} [{:+.5}, {:+.5}] cyc/px (Δ {:.1e})  kernel {:.3} s",
        case.name,
        setup.window_px[2],
        setup.window_px[3],
        mean,
        max / fw,
        rms / fw,
        pc[0],
        pc[1],
        pg[0],
        pg[1],
        rel,
        kernel_s
    );
    assert!(
        mean > 0.01 * fw,
        "{}: scene too dark to test ({mean} e)",
        case.name
    );
    assert!(
        max <= limits[0] * fw,
        "{} ({backend}): max |Δ| = {max} e > {:e} of full well {fw}",
        case.name,
        limits[0]
    );
    assert!(
        rms <= limits[1] * fw,
        "{} ({backend}): RMS |Δ| = {rms} e > {:e} of full well {fw}",
        case.name,
        limits[1]
    );
    assert!(
        rel <= 1e-3,
        "{} ({backend}): moiré peak {fg} vs CPU {fc} cycles/px",
        case.name
    );
    (max / fw, rms / fw)
}

fn inline(screen: &str, camera: &str, distance: f64, extra: &str) -> String {
    format!(
        "seed = 1\n[screen]\nid = \"{screen}\"\n{extra}\n[camera]\nid = \"{camera}\"\n[pose]\ndistance_mm = {distance}\nyaw_deg = 3.0\npitch_deg = -2.0\nroll_deg = 4.0\n[sensor]\nnoise = false\n"
    )
}

#[test]
fn default_scene_window_matches_cpu() {
    let ctx = context();
    let case = Case {
        name: "default S1/C1 350 mm",
        text: default_text(),
        overrides: vec!["render.window_px=[1888, 1384, 256, 256]"],
    };
    check(ctx, &case);
}

#[test]
fn device_matrix_matches_cpu() {
    let ctx = context();
    let cases = [
        Case {
            name: "S4 LED wall 3 m / C1",
            text: inline("S4", "C1", 3000.0, ""),
            overrides: vec!["render.window_px=[1888, 1384, 256, 256]"],
        },
        Case {
            name: "S2 checkerboard:8 / C2",
            text: inline("S2", "C2", 300.0, "content = \"checkerboard:8\""),
            overrides: vec!["render.window_px=[1600, 1000, 256, 256]"],
        },
        Case {
            name: "S3 / C5 4-cell binned",
            text: inline("S3", "C5", 420.0, ""),
            overrides: vec!["render.window_px=[2880, 2128, 256, 256]"],
        },
        Case {
            name: "S1 / C6 4-cell full res",
            text: inline("S1", "C6", 600.0, ""),
            overrides: vec!["render.window_px=[3872, 2872, 256, 256]"],
        },
        Case {
            name: "S1 / C3 tilted + rolled",
            text: default_text(),
            overrides: vec![
                "camera.id=\"C3\"",
                "pose.yaw_deg=28.0",
                "pose.pitch_deg=-17.0",
                "pose.roll_deg=33.0",
                "render.window_px=[1888, 1384, 256, 256]",
            ],
        },
        Case {
            name: "S1 / C4 distortion corner",
            text: default_text(),
            overrides: vec![
                "camera.id=\"C4\"",
                "camera.distortion=[0.05,-0.02,0.001,0.0005,0.0]",
                "pose.distance_mm=300.0",
                "render.window_px=[2800, 2000, 256, 256]",
            ],
        },
        Case {
            name: "S2 / C7 19 MP 5 nodes",
            text: inline("S2", "C7", 280.0, "content = \"stripes_v:3\""),
            overrides: vec![
                "render.aperture_nodes=5",
                "render.window_px=[2400, 1800, 256, 256]",
            ],
        },
        Case {
            // Every screen pixel's drive differs: the drive tables hold no uniform block.
            name: "S1 / C1 natural picture",
            text: inline("S1", "C1", 370.0, "content = \"natural\""),
            overrides: vec![
                "pose.roll_deg=9.0",
                "render.window_px=[1900, 1400, 256, 256]",
            ],
        },
        Case {
            name: "S2 / C1 psf none (exact box)",
            text: inline("S2", "C1", 330.0, "content = \"checkerboard:8\""),
            overrides: vec![
                "optics.psf=\"none\"",
                "pose.roll_deg=17.0",
                "render.window_px=[1000, 800, 256, 256]",
            ],
        },
    ];
    let mut failures = Vec::new();
    for case in &cases {
        if let Err(e) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(ctx, case)))
        {
            failures.push(format!("{}: {:?}", case.name, e.downcast_ref::<String>()));
        }
    }
    assert!(
        failures.is_empty(),
        "parity failures:\n{}",
        failures.join("\n")
    );
}

/// The phone lens (`optics.lens = "phone"`: σ grows from the image centre to its corner) with a
/// drawn autofocus error: σ differs between the nine nodes of every tile, and the fast backends
/// still match the reference in a window at the centre and one at the corner (the target moved
/// so that the screen fills the corner).
#[test]
fn phone_lens_field_dependent_sigma_matches_cpu() {
    let ctx = context();
    let phone = ["optics.lens=\"phone\"", "optics.autofocus=\"phone\""];
    let cases = [
        Case {
            name: "S1 / C1 phone lens centre",
            text: default_text(),
            overrides: [&phone[..], &["render.window_px=[1888, 1384, 256, 256]"]].concat(),
        },
        Case {
            name: "S1 / C1 phone lens corner",
            text: default_text(),
            overrides: [
                &phone[..],
                &[
                    "pose.target_mm=[-110.0, 70.0]",
                    "render.window_px=[3776, 2768, 256, 256]",
                ],
            ]
            .concat(),
        },
    ];
    for case in &cases {
        let sc = scene(&case.text, &case.overrides);
        let setup = Setup::new(&sc).expect("setup");
        let [x0, y0, w, h] = setup.window_px;
        let s = |x: u32, y: u32| {
            setup
                .optics
                .sigma_px(1, sc.pose.distance_mm, [x as f64, y as f64])
        };
        eprintln!(
            "{}: green σ {:.4}–{:.4} px across the window, focus error {:+.2} µm",
            case.name,
            s(x0, y0),
            s(x0 + w - 1, y0 + h - 1),
            sc.focus_error_um()
        );
        check(ctx, case);
    }
}

/// A band boundary and ragged tiles: a window whose width and height are not multiples of the
/// tile, rendered whole (several bands on a 12 MP-wide sensor is covered by the bench).
#[test]
fn ragged_window_matches_cpu() {
    let ctx = context();
    let case = Case {
        name: "default ragged 250x90",
        text: default_text(),
        overrides: vec!["render.window_px=[1900, 1400, 250, 90]"],
    };
    check(ctx, &case);
}

/// A window over the screen's corner: every tile class of the kernel (zero tiles off the screen,
/// general tiles along the border, Fourier tiles inside) in one render, and the classified
/// dispatch still matches the CPU.
#[test]
fn screen_corner_window_matches_cpu() {
    let ctx = context();
    let text = default_text();
    let full = Setup::new(&scene(&text, &[])).expect("setup");
    let t = full.screen.pitch_mm;
    let [sw, sh] = full.screen.resolution_px;
    let corner = nalgebra::Vector3::new(sw as f64 * t / 2.0, sh as f64 * t / 2.0, 0.0);
    let [cx, cy] = full.proj.project(corner).expect("corner in view");
    let [_, _, iw, ih] = full.window_px;
    let side = 256u32;
    // Window origins keep the mosaic's phase: multiples of the CFA period.
    let period = 2 * full.cfa_cell as i64;
    let x0 = (cx.round() as i64 - side as i64 / 2).clamp(0, (iw - side) as i64) / period * period;
    let y0 = (cy.round() as i64 - side as i64 / 2).clamp(0, (ih - side) as i64) / period * period;
    let window = format!("render.window_px=[{x0}, {y0}, {side}, {side}]");
    let sc = scene(&text, &[window.as_str()]);
    let setup = Setup::new(&sc).expect("setup");
    let (_, st) = moire_render::spectral::expected_electrons_timed(&setup).expect("simd");
    eprintln!(
        "corner window [{x0}, {y0}]: tiles zero / Fourier / general {:?}, general-tile pixels harmonics / reference / zero {:?}",
        st.tiles, st.general_pixels
    );
    assert!(
        st.tiles.iter().all(|&n| n > 0) && st.general_pixels.iter().all(|&n| n > 0),
        "expected every tile class and pixel path in the corner window, got {:?} {:?}",
        st.tiles,
        st.general_pixels
    );
    let overrides: &'static str = Box::leak(window.into_boxed_str());
    let case = Case {
        name: "default screen corner",
        text,
        overrides: vec![overrides],
    };
    check(ctx, &case);
}

/// Whole 12 MP frames, noise off, through the full pipeline: every pixel of the raw mosaic of the
/// simd and (when an adapter exists) the GPU backend within 1 DN of the f64 reference's, for a
/// strongly tilted and rolled S1 and for the S4 LED wall at 3.3 m.
#[test]
fn full_frame_raw_mosaics_within_one_dn() {
    let ctx = context();
    let cases = [
        (
            "S1 x C1 360 mm, yaw 7, pitch -5, roll 21",
            default_text(),
            vec![
                "pose.distance_mm=360.0",
                "pose.yaw_deg=7.0",
                "pose.pitch_deg=-5.0",
                "pose.roll_deg=21.0",
            ],
        ),
        (
            "S4 x C1 3300 mm, yaw -4, roll 3",
            inline("S4", "C1", 3300.0, ""),
            vec![
                "pose.yaw_deg=-4.0",
                "pose.pitch_deg=0.0",
                "pose.roll_deg=3.0",
            ],
        ),
    ];
    for (name, text, overrides) in &cases {
        let sc = scene(text, overrides);
        let reference = moire_render::render(&sc, moire_render::Backend::Cpu).expect("cpu");
        let mut fast = vec![(
            "simd",
            moire_render::render(&sc, moire_render::Backend::Simd).expect("simd"),
        )];
        if let Some(ctx) = ctx {
            fast.push(("gpu", moire_render::render_with(&sc, ctx).expect("gpu")));
        }
        let lit = reference
            .raw_dn
            .iter()
            .filter(|&&v| v > 2 * sc.camera.black_level_dn as u16)
            .count();
        assert!(
            lit > reference.raw_dn.len() / 4,
            "{name}: the screen fills too little of the frame"
        );
        for (backend, photo) in &fast {
            let (mut worst, mut off) = (0i32, 0usize);
            for (a, b) in reference.raw_dn.iter().zip(&photo.raw_dn) {
                let d = (*a as i32 - *b as i32).abs();
                worst = worst.max(d);
                off += usize::from(d > 0);
            }
            let fw = Setup::new(&sc).expect("setup").full_well_e;
            let e_max = reference
                .electrons
                .iter()
                .zip(&photo.electrons)
                .map(|(a, b)| (*a as f64 - *b as f64).abs())
                .fold(0.0, f64::max)
                / fw;
            eprintln!(
                "{name} ({backend}): max |Δ raw| {worst} DN, {off} of {} pixels differ, max |Δ electrons| {e_max:.2e} FW",
                reference.raw_dn.len()
            );
            assert!(
                worst <= 1,
                "{name} ({backend}): a raw pixel is {worst} DN off the reference"
            );
        }
    }
}

/// Hand shake (camera motion during the exposure, rolling shutter): the fast backends keep the
/// reference's parity — the SIMD kernel's harmonic tiles by the time rule's transfer per
/// harmonic, its reference pixels and the GPU kernel by the rule itself — on solid content
/// (Fourier tiles), a checkerboard (general tiles, content edges) and a tilted near pose.
#[test]
fn hand_shake_matches_cpu() {
    let ctx = context();
    let shake = |w: &'static str| {
        vec![
            w,
            "sensor.exposure_ms=8.0",
            "render.window_px=[1888, 1384, 128, 128]",
        ]
    };
    let cases = [
        Case {
            name: "default, shake [2, -3] deg/s",
            text: default_text(),
            overrides: shake("motion.angular_velocity_deg_per_s=[2.0, -3.0]"),
        },
        Case {
            name: "S2 checkerboard:8 / C2, shake",
            text: inline("S2", "C2", 300.0, "content = \"checkerboard:8\""),
            overrides: shake("motion.angular_velocity_deg_per_s=[-1.5, 1.0]"),
        },
        Case {
            name: "near, tilted, drawn shake",
            text: inline("S1", "C1", 260.0, ""),
            overrides: vec![
                "motion.hand_shake=true",
                "motion.shake_sigma_deg_per_s=4.0",
                "render.window_px=[1600, 1000, 128, 128]",
            ],
        },
        Case {
            name: "S4 LED wall 3 m / C1, shake",
            text: inline("S4", "C1", 3000.0, ""),
            overrides: shake("motion.angular_velocity_deg_per_s=[3.0, 3.0]"),
        },
        Case {
            name: "S1 at 2× critical (fine raster), shake",
            text: inline("S1", "C1", 640.0, ""),
            overrides: shake("motion.angular_velocity_deg_per_s=[-2.5, 3.0]"),
        },
        Case {
            name: "strong tilt, 4 px blur",
            text: "seed = 1\n[screen]\nid = \"S1\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = 260.0\nyaw_deg = 20.0\npitch_deg = -12.0\nroll_deg = 4.0\n[sensor]\nnoise = false\n".into(),
            overrides: vec![
                "motion.angular_velocity_deg_per_s=[4.0, 6.0]",
                "sensor.exposure_ms=8.0",
                "render.window_px=[1600, 1000, 128, 128]",
            ],
        },
    ];
    for case in &cases {
        let sc = scene(&case.text, &case.overrides);
        let setup = Setup::new(&sc).expect("setup");
        let m = setup.motion.as_ref().expect("the camera moves");
        let b = m.blur_px();
        eprintln!(
            "{}: blur [{:.2}, {:.2}] px, {} time nodes",
            case.name,
            b[0],
            b[1],
            m.nodes.len()
        );
        assert!(
            b[0].hypot(b[1]) > 0.3,
            "{}: blur too small to test",
            case.name
        );
        check(ctx, case);
    }
}
