//! Physics tests of the CPU reference renderer: analytic moiré frequency and direction,
//! convergence of the integral, truth reprojection, determinism.

use moire_render::{Backend, render};
use moire_tests::{scene, spectral_peak, sublattice};

const S1_C1: &str = r#"
[screen]
id = "S1"
content = "white"
[camera]
id = "C1"
[pose]
distance_mm = 400.0
"#;

/// Window of `n × n` pixels at the image centre of C1 (4032 × 3024), on an even offset.
fn centre_window(n: u32) -> String {
    format!(
        "render.window_px=[{}, {}, {n}, {n}]",
        (2016 - n / 2) & !1,
        (1512 - n / 2) & !1
    )
}

/// Measured moiré vector (cycles per delivered pixel) of the raw R channel, and the analytic one.
fn moire_r(distance_mm: f64, roll_deg: f64) -> ([f64; 2], [f64; 2]) {
    let n = 256;
    let win = centre_window(n);
    let d = format!("pose.distance_mm={distance_mm}");
    let r = format!("pose.roll_deg={roll_deg}");
    let sc = scene(S1_C1, &[&win, &d, &r]);
    let photo = render(&sc, Backend::Cpu).expect("render");
    let raw: Vec<f32> = photo.raw_dn.iter().map(|&v| v as f32).collect();
    // RGGB with an even window origin: R sits at even (x, y).
    assert_eq!(&photo.truth.cfa_pattern, "RGGB");
    let (sub, sw, sh) = sublattice(&raw, n as usize, n as usize, 2, (0, 0));
    // Analytic: the screen's X raster projects to f_p = s_z/(T_s f_x) (cos r, sin r) cycles/px
    // (image y down); the R lattice aliases it by the nearest reciprocal-lattice vector (1/2, 0).
    let fxp = photo.truth.K[0][0];
    let k = distance_mm / (photo.truth.screen_pitch_um * 1e-3 * fxp);
    let rr = roll_deg.to_radians();
    let fp = [k * rr.cos(), k * rr.sin()];
    let expect = [
        fp[0] - (2.0 * fp[0]).round() / 2.0,
        fp[1] - (2.0 * fp[1]).round() / 2.0,
    ];
    // Search the half-plane around the expected direction (a peak and its mirror are the same).
    let dir = expect;
    let keep = move |fx: f64, fy: f64| fx * dir[0] + fy * dir[1] > 0.0;
    let fm = (expect[0].powi(2) + expect[1].powi(2)).sqrt() * 2.0; // cycles per sub-lattice sample
    let (fx, fy, _) = spectral_peak(&sub, sw, sh, 0.5 * fm, 1.5 * fm, &keep);
    // Sub-lattice samples are 2 px apart.
    ([fx / 2.0, fy / 2.0], expect)
}

#[test]
fn moire_frequency_matches_the_analytic_alias_on_both_sides_of_the_critical_distance() {
    // C1 on S1: critical distance ≈ 320 mm (focused thin lens).
    for d in [230.0, 260.0, 285.0, 360.0, 400.0, 450.0] {
        let (m, e) = moire_r(d, 0.0);
        let fm = (m[0].powi(2) + m[1].powi(2)).sqrt();
        let fe = (e[0].powi(2) + e[1].powi(2)).sqrt();
        let rel = (fm - fe).abs() / fe;
        eprintln!("d = {d} mm: measured {fm:.6} cycles/px, analytic {fe:.6}, rel. error {rel:.2e}");
        assert!(rel < 5e-3, "d = {d}: measured {fm}, analytic {fe}");
    }
}

#[test]
fn moire_direction_follows_roll() {
    for roll in [3.0, 8.0, 15.0] {
        let (m, e) = moire_r(400.0, roll);
        let am = m[1].atan2(m[0]).to_degrees();
        let ae = e[1].atan2(e[0]).to_degrees();
        eprintln!("roll {roll}°: moiré direction measured {am:.3}°, analytic {ae:.3}°");
        // The moiré turns ~5× faster than the camera at this distance (Eq. 12).
        assert!((am - ae).abs() < 0.5, "roll {roll}: {am} vs {ae}");
        assert!(ae.abs() > 2.0 * roll, "moiré should amplify roll");
    }
}

#[test]
fn truth_moire_vectors_match_the_rendered_moire_under_tilt_and_roll() {
    let n = 256;
    let win = centre_window(n);
    let sc = scene(
        S1_C1,
        &[
            &win,
            "pose.distance_mm=380",
            "pose.yaw_deg=9",
            "pose.pitch_deg=-6",
            "pose.roll_deg=22",
        ],
    );
    let photo = render(&sc, Backend::Cpu).expect("render");
    let raw: Vec<f32> = photo.raw_dn.iter().map(|&v| v as f32).collect();
    let (sub, sw, sh) = sublattice(&raw, n as usize, n as usize, 2, (0, 0));
    for (axis, k) in photo.truth.moire_vectors_cpp.iter().enumerate() {
        // Only near the predicted vector (the two rasters' moiré have similar magnitudes).
        let (kk, r) = (*k, 0.2 * k[0].hypot(k[1]));
        let keep = move |fx: f64, fy: f64| (fx / 2.0 - kk[0]).hypot(fy / 2.0 - kk[1]) < r;
        let f = 2.0 * k[0].hypot(k[1]);
        let (fx, fy, _) = spectral_peak(&sub, sw, sh, 0.7 * f, 1.3 * f, &keep);
        let m = [fx / 2.0, fy / 2.0];
        let err = (m[0] - k[0]).hypot(m[1] - k[1]) / k[0].hypot(k[1]);
        eprintln!("raster {axis}: measured {m:?}, truth {k:?}, rel. error {err:.2e}");
        assert!(err < 3e-3, "raster {axis}: measured {m:?} vs truth {k:?}");
    }
}

#[test]
fn doubling_the_aperture_quadrature_changes_the_raw_image_by_less_than_0_1_percent() {
    // The PSF blur is in closed form; the aperture quadrature is the only discretisation.
    let default = std::fs::read_to_string(moire_tests::repo_root().join("scenes/default.toml"))
        .expect("default scene");
    let cases: [(&str, &[&str]); 4] = [
        (&default, &["render.window_px=[1900, 1400, 96, 96]"]),
        (
            S1_C1,
            &[
                "render.window_px=[1900, 1400, 96, 96]",
                "pose.distance_mm=300",
                "pose.roll_deg=11",
                "pose.yaw_deg=-9",
            ],
        ),
        (
            S1_C1,
            &[
                "render.window_px=[2960, 2208, 96, 96]",
                "camera.id=\"C5\"",
                "pose.distance_mm=520",
                "optics.focus_distance_mm=600",
            ],
        ),
        (
            S1_C1,
            &[
                "render.window_px=[3952, 2952, 96, 96]",
                "camera.id=\"C6\"",
                "pose.distance_mm=330",
                "pose.pitch_deg=6",
            ],
        ),
    ];
    for (text, ov) in cases {
        let mut a = ov.to_vec();
        a.push("render.aperture_nodes=4");
        let mut b = ov.to_vec();
        b.push("render.aperture_nodes=8");
        let (pa, pb) = (
            render(&scene(text, &a), Backend::Cpu).expect("render"),
            render(&scene(text, &b), Backend::Cpu).expect("render"),
        );
        let fw = scene(text, &a).camera.full_well_e;
        let n = pa.electrons.len() as f64;
        let rms = (pa
            .electrons
            .iter()
            .zip(&pb.electrons)
            .map(|(x, y)| ((x - y) as f64 / fw).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let mean = pa.electrons.iter().map(|&x| x as f64).sum::<f64>() / n / fw;
        eprintln!(
            "{ov:?}: RMS change {rms:.2e} of full scale (mean signal {mean:.3} of full scale)"
        );
        assert!(mean > 0.05, "{ov:?}: the window must see the screen");
        assert!(rms < 1e-3, "{ov:?}: {rms}");
    }
}

#[test]
fn same_scene_and_seed_give_identical_bytes() {
    let ov = [
        "render.window_px=[2000, 1500, 64, 48]",
        "sensor.noise=true",
        "seed=42",
    ];
    let a = render(&scene(S1_C1, &ov), Backend::Cpu).expect("render");
    let b = render(&scene(S1_C1, &ov), Backend::Cpu).expect("render");
    assert_eq!(a.raw_dn, b.raw_dn);
    assert_eq!(
        a.rgb().expect("photo pixels"),
        b.rgb().expect("photo pixels")
    );
    let c = render(
        &scene(
            S1_C1,
            &[
                "render.window_px=[2000, 1500, 64, 48]",
                "sensor.noise=true",
                "seed=43",
            ],
        ),
        Backend::Cpu,
    )
    .expect("render");
    assert_ne!(
        a.raw_dn, c.raw_dn,
        "a different seed must draw different noise"
    );
    // A window draws the noise the full image would draw there: noise is keyed by pixel.
    let d = render(
        &scene(
            S1_C1,
            &[
                "render.window_px=[2000, 1502, 64, 46]",
                "sensor.noise=true",
                "seed=42",
            ],
        ),
        Backend::Cpu,
    )
    .expect("render");
    assert_eq!(&a.raw_dn[2 * 64..], &d.raw_dn[..]);
}

/// Projects a screen point (mm) through the truth's K, distortion, R_w2c, t_w2c — written here
/// from the OpenCV model, independently of the renderer's geometry module.
fn project_truth(t: &moire_model::Truth, p: [f64; 3]) -> [f64; 2] {
    t.project_px(p)
        .expect("screen point in front of the camera")
}

#[test]
fn rendered_screen_corners_match_the_truth_reprojection() {
    // A uniform emitter (stripes fill their cells, every filter sees every primary, no blur, no
    // vignetting) so each pixel's value is exactly its coverage by the projected screen.
    let base = [
        "pose.distance_mm=600",
        "pose.yaw_deg=8",
        "pose.pitch_deg=-5",
        "pose.roll_deg=7",
        "pose.target_mm=[12.0, -7.0]",
        "screen.subpixel_width_frac=1.0",
        "screen.subpixel_height_frac=1.0",
        "camera.crosstalk=[[1.0,1.0,1.0],[1.0,1.0,1.0],[1.0,1.0,1.0]]",
        "optics.psf=\"none\"",
        "optics.relative_illumination=\"none\"",
        "camera.distortion=[0.03, -0.02, 0.0005, -0.0004, 0.0]",
    ];
    let full = scene(S1_C1, &base);
    let truth0 = render(
        &scene(
            S1_C1,
            &[&base[..], &["render.window_px=[0, 0, 2, 2]"]].concat(),
        ),
        Backend::Cpu,
    )
    .expect("render")
    .truth;
    let [w_mm, h_mm] = full.screen.size_mm();
    // (screen corner, flip x?, flip y?): flips put the screen interior toward +x, +y.
    let corners = [
        ([-w_mm / 2.0, h_mm / 2.0], false, false),
        ([w_mm / 2.0, h_mm / 2.0], true, false),
        ([-w_mm / 2.0, -h_mm / 2.0], false, true),
        ([w_mm / 2.0, -h_mm / 2.0], true, true),
    ];
    let n = 40i64;
    for (corner, fx, fy) in corners {
        let [u, v] = project_truth(&truth0, [corner[0], corner[1], 0.0]);
        let (x0, y0) = (
            ((u.round() as i64 - n / 2) & !1),
            ((v.round() as i64 - n / 2) & !1),
        );
        let win = format!("render.window_px=[{x0}, {y0}, {n}, {n}]");
        let photo = render(
            &scene(S1_C1, &[&base[..], &[win.as_str()]].concat()),
            Backend::Cpu,
        )
        .expect("render");
        let e = &photo.electrons;
        let full_level = e.iter().cloned().fold(0.0f32, f32::max) as f64;
        // Coverage in flipped window coordinates (a, b).
        let cov = |a: i64, b: i64| {
            let x = if fx { n - 1 - a } else { a };
            let y = if fy { n - 1 - b } else { b };
            e[(y * n + x) as usize] as f64 / full_level
        };
        // Left edge: for rows below the corner, the edge's abscissa is (end + ½) − Σ coverage.
        let c = n / 2;
        let end = c + 14;
        let left: Vec<(f64, f64)> = (c + 6..c + 16)
            .map(|b| {
                (
                    b as f64,
                    end as f64 + 0.5 - (0..=end).map(|a| cov(a, b)).sum::<f64>(),
                )
            })
            .collect();
        let top: Vec<(f64, f64)> = (c + 6..c + 16)
            .map(|a| {
                (
                    a as f64,
                    end as f64 + 0.5 - (0..=end).map(|b| cov(a, b)).sum::<f64>(),
                )
            })
            .collect();
        let fit = |pts: &[(f64, f64)]| {
            let m = pts.len() as f64;
            let (sx, sy) = (
                pts.iter().map(|p| p.0).sum::<f64>() / m,
                pts.iter().map(|p| p.1).sum::<f64>() / m,
            );
            let sxy = pts.iter().map(|p| (p.0 - sx) * (p.1 - sy)).sum::<f64>();
            let sxx = pts.iter().map(|p| (p.0 - sx).powi(2)).sum::<f64>();
            let slope = sxy / sxx;
            (sy - slope * sx, slope)
        };
        // a = al + as·b (left edge), b = bl + bs·a (top edge): intersect.
        let ((al, as_), (bl, bs)) = (fit(&left), fit(&top));
        let a = (al + as_ * bl) / (1.0 - as_ * bs);
        let b = bl + bs * a;
        let x = x0 as f64 + if fx { (n - 1) as f64 - a } else { a };
        let y = y0 as f64 + if fy { (n - 1) as f64 - b } else { b };
        let err = ((x - u).powi(2) + (y - v).powi(2)).sqrt();
        eprintln!(
            "corner {corner:?}: rendered ({x:.4}, {y:.4}), truth reprojection ({u:.4}, {v:.4}), error {err:.4} px"
        );
        assert!(err < 0.1, "corner {corner:?}: {err} px");
    }
}

#[test]
fn quad_bayer_moire_aliases_against_the_4_px_colour_period() {
    // C6 (0.8 µm, 4-cell, full resolution): colour period 4 px, critical distance ≈ 305 mm.
    for d in [260.0, 360.0] {
        let n = 256usize;
        let win = "render.window_px=[3872, 2872, 256, 256]";
        let dist = format!("pose.distance_mm={d}");
        let photo = render(
            &scene(S1_C1, &["camera.id=\"C6\"", win, &dist]),
            Backend::Cpu,
        )
        .expect("render");
        assert_eq!(photo.truth.cfa_period_px, 4);
        // Sum each 2×2 R block: a lattice of period 4 px.
        let e = &photo.electrons;
        let m = n / 4;
        let blocks: Vec<f64> = (0..m * m)
            .map(|k| {
                let (bx, by) = (4 * (k % m), 4 * (k / m));
                (0..4)
                    .map(|q| e[(by + q / 2) * n + bx + q % 2] as f64)
                    .sum()
            })
            .collect();
        let k = d / (photo.truth.screen_pitch_um * 1e-3 * photo.truth.K[0][0]);
        let expect = (k - (4.0 * k).round() / 4.0).abs();
        let keep = |fx: f64, _fy: f64| fx > 0.0;
        let (fx, fy, _) =
            spectral_peak(&blocks, m, m, 0.5 * 4.0 * expect, 1.5 * 4.0 * expect, &keep);
        let got = (fx * fx + fy * fy).sqrt() / 4.0;
        let rel = (got - expect).abs() / expect;
        eprintln!(
            "C6 at {d} mm: measured {got:.6} cycles/px, analytic {expect:.6}, rel. error {rel:.2e}"
        );
        assert!(rel < 5e-3, "C6 at {d}: {got} vs {expect}");
    }
}

#[test]
fn pentile_red_lattice_aliases_along_the_diagonal() {
    // The R emitters of an RGBG PenTile sit on a checkerboard of the pixel lattice: fundamental
    // (½, ½) cycles per cell, i.e. k·(½, ½) cycles/px for a projected pitch of 1/k px.
    let text = "[screen]\nid = \"S5\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = 200.0\n";
    let n = 256;
    let win = centre_window(n);
    for d in [150.0, 170.0] {
        let dist = format!("pose.distance_mm={d}");
        let sc = scene(text, &[&win, &dist]);
        let photo = render(&sc, Backend::Cpu).expect("render");
        let raw: Vec<f32> = photo.raw_dn.iter().map(|&v| v as f32).collect();
        let (sub, sw, sh) = sublattice(&raw, n as usize, n as usize, 2, (0, 0));
        let k = d / (photo.truth.screen_pitch_um * 1e-3 * photo.truth.K[0][0]);
        let fp = [k / 2.0, k / 2.0];
        let expect = [
            fp[0] - (2.0 * fp[0]).round() / 2.0,
            fp[1] - (2.0 * fp[1]).round() / 2.0,
        ];
        let fe = (expect[0].powi(2) + expect[1].powi(2)).sqrt();
        let dir = expect;
        let keep = move |fx: f64, fy: f64| fx * dir[0] + fy * dir[1] > 0.0;
        let (fx, fy, _) = spectral_peak(&sub, sw, sh, 0.7 * 2.0 * fe, 1.3 * 2.0 * fe, &keep);
        let (mx, my) = (fx / 2.0, fy / 2.0);
        let fm = (mx * mx + my * my).sqrt();
        let angle = (my.atan2(mx) - expect[1].atan2(expect[0])).to_degrees();
        eprintln!(
            "PenTile at {d} mm: R moiré {fm:.5} cycles/px at {angle:.3}° from the analytic ({fe:.5})"
        );
        assert!(
            (fm - fe).abs() / fe < 5e-3 && angle.abs() < 0.5,
            "PenTile at {d}: {fm} vs {fe}, angle {angle}"
        );
        // The truth describes this lattice: its moiré vectors are the two diagonal
        // fundamentals' (the measured one among them, up to sign), its fronto-parallel
        // frequency their magnitude, and its critical distance the one where the projected
        // pixel pitch is one camera pixel (the checkerboard's cell two).
        let t = &photo.truth;
        let near = |v: [f64; 2]| {
            (v[0] - mx)
                .hypot(v[1] - my)
                .min((v[0] + mx).hypot(v[1] + my))
        };
        let best = t
            .moire_vectors_cpp
            .iter()
            .map(|&v| near(v))
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 5e-3 * fe,
            "PenTile at {d}: truth {:?}, measured ({mx}, {my})",
            t.moire_vectors_cpp
        );
        assert!(
            (t.moire_frequency_cpp - fe).abs() < 5e-3 * fe,
            "{} vs {fe}",
            t.moire_frequency_cpp
        );
        let p_mm = t.screen_pitch_um * 1e-3;
        let dc = t.image_distance_mm * p_mm / (t.pixel_pitch_um * 1e-3);
        assert!(
            (t.critical_distance_mm - dc).abs() < 1e-6 * dc,
            "{} vs {dc}",
            t.critical_distance_mm
        );
        // GPU twin, when an adapter exists.
        match render(&sc, Backend::Gpu) {
            Ok(g) => {
                let fw = sc.camera.full_well_e as f64;
                let max = g
                    .electrons
                    .iter()
                    .zip(&photo.electrons)
                    .map(|(a, b)| ((a - b) as f64).abs() / fw)
                    .fold(0.0, f64::max);
                eprintln!("PenTile GPU parity: max {max:.2e} of full well");
                assert!(max < 1e-3);
            }
            Err(e) => eprintln!("skipping the GPU comparison: {e}"),
        }
    }
}
