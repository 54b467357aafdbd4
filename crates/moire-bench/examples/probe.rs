//! Renders one scene and runs the estimator on it (a development probe).
//!
//! `probe [override ...]`: overrides of `scenes/default.toml` (e.g. `pose.roll_deg=25`).
//! Renders are cached under `/tmp/probe-cache/` keyed by the overrides (`PROBE_NOCACHE=1` to
//! re-render). `PROBE_DIAG=1` prints the main diagnostics of each estimate.
use moire_model::Scene;

/// The environment variable `name` parsed, if set and valid.
fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

fn main() {
    let defaults = moire_pose::EstimateOptions::default();
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let text = std::fs::read_to_string("scenes/default.toml").expect("repo root");
    let sc0 =
        Scene::from_toml(&text, "default", std::path::Path::new("scenes"), &args).expect("scene");
    // PROBE_WINDOW=side: render a centred square window and pad it into a black full frame
    // (as the bench does).
    let full = sc0.camera.output_size_px();
    let win: Option<u32> = env("PROBE_WINDOW");
    if let Some(side) = win {
        let p = sc0.camera.cfa_period_px();
        let side = side / (2 * p) * 2 * p;
        let x0 = (full[0] - side) / 2 / p * p;
        let y0 = (full[1] - side) / 2 / p * p;
        args.push(format!("render.window_px=[{x0},{y0},{side},{side}]"));
    }
    let sc =
        Scene::from_toml(&text, "default", std::path::Path::new("scenes"), &args).expect("scene");
    let key: String = args
        .join("_")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let cache = format!("/tmp/probe-cache/{key}.png");
    let truth_d = {
        let p = sc.pose.camera_position_rel_mm();
        (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
    };
    let img = match image::open(&cache) {
        Ok(i) if std::env::var("PROBE_NOCACHE").is_err() => i.to_rgb8(),
        _ => {
            let t = std::time::Instant::now();
            let photo = moire_render::render(&sc, moire_render::Backend::Auto).expect("render");
            let [w, h] = photo.truth.image_size;
            eprintln!("render {w}x{h}: {:.1} s", t.elapsed().as_secs_f64());
            let mut img =
                image::RgbImage::from_raw(w, h, photo.rgb().expect("photo pixels").to_vec())
                    .expect("img");
            if win.is_some() {
                let [x0, y0, ww, wh] = photo.truth.window_px;
                let mut big = image::RgbImage::new(full[0], full[1]);
                for y in 0..wh {
                    for x in 0..ww {
                        big.put_pixel(x0 + x, y0 + y, *img.get_pixel(x, y));
                    }
                }
                img = big;
            }
            std::fs::create_dir_all("/tmp/probe-cache").ok();
            img.save(&cache).ok();
            img
        }
    };
    img.save("/tmp/probe.png").ok();
    let diag = std::env::var("PROBE_DIAG").is_ok();
    if diag {
        // Truth moiré vectors at the centre and the strongest low-frequency aliases of the raster
        // harmonics n·f_pX + m·f_pY reduced by the R/B lattice (a/2, b/2).
        let optics = moire_pose::geometry::Optics::new(&sc.camera, &sc.screen);
        let [w, h] = [img.width(), img.height()];
        let model = moire_pose::geometry::PinholeModel {
            pose: moire_model::Pose {
                target_mm: [0.0, 0.0],
                ..sc.pose
            },
            focal_px: optics.focal_px(sc.camera.image_distance_mm(truth_d)),
            principal_px: [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0],
            distortion: sc.camera.distortion,
        };
        let c = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
        if let (Some((kx, ky)), Some((fx, fy))) = (
            model.moire_vectors(c, &optics),
            model.raster_frequencies(c, optics.screen_pitch_mm),
        ) {
            println!(
                "truth centre k_X {kx:?} |{:.4}|  k_Y {ky:?} |{:.4}|",
                kx[0].hypot(kx[1]),
                ky[0].hypot(ky[1])
            );
            let p = optics.cfa_period_px;
            let mut al = Vec::new();
            for n in -3i32..=3 {
                for m in -3i32..=3 {
                    if n.abs() + m.abs() == 0 || (n < 0) || (n == 0 && m < 0) {
                        continue;
                    }
                    let f = [
                        n as f64 * fx[0] + m as f64 * fy[0],
                        n as f64 * fx[1] + m as f64 * fy[1],
                    ];
                    let r = [f[0] - (f[0] * p).round() / p, f[1] - (f[1] * p).round() / p];
                    let mag = r[0].hypot(r[1]);
                    if mag < 0.25 {
                        al.push((n, m, r, mag));
                    }
                }
            }
            al.sort_by(|a, b| a.3.total_cmp(&b.3));
            for (n, m, r, mag) in al {
                println!("  alias n{n} m{m}: [{:.4}, {:.4}] |{:.4}|", r[0], r[1], mag);
            }
        }
    }
    for (name, opt) in [
        (
            "paper",
            moire_pose::EstimateOptions {
                branch: moire_pose::BranchRule::ColourPhase,
                ..Default::default()
            },
        ),
        (
            "paper-nothumb",
            moire_pose::EstimateOptions {
                branch: moire_pose::BranchRule::ColourPhase,
                thumbnail: false,
                ..Default::default()
            },
        ),
        (
            "full",
            moire_pose::EstimateOptions {
                mode: moire_pose::Mode::Full,
                branch: moire_pose::BranchRule::ColourPhase,
                // PROBE_EXTENT: the full grid's side as a fraction of the short side (the
                // bench uses moire_bench::runner::FULL_EXTENT_FRAC).
                full_extent_frac: env("PROBE_EXTENT").unwrap_or(defaults.full_extent_frac),
                // PROBE_MAXRES: the full model's residual gate (to see a rejected fit).
                full_max_residual_cyc_per_px: env("PROBE_MAXRES")
                    .unwrap_or(defaults.full_max_residual_cyc_per_px),
                ..Default::default()
            },
        ),
        ("literal", moire_pose::EstimateOptions::paper_literal()),
        (
            "paper-wide",
            moire_pose::EstimateOptions {
                branch: moire_pose::BranchRule::ColourPhase,
                max_thumbnail_frac: 0.49,
                ..Default::default()
            },
        ),
    ] {
        let t = std::time::Instant::now();
        match moire_pose::estimate(&img, &sc.camera, &sc.screen, &opt) {
            Ok(e) => {
                println!(
                    "{name}: d {:.3} (true {:.3}, err {:+.3}%) roll {:.3} (true {}) yaw {:.3} ({}) pitch {:.3} ({}) σ_c {:.3} side {:?}  {:.2} s",
                    e.distance_mm,
                    truth_d,
                    100.0 * (e.distance_mm / truth_d - 1.0),
                    e.roll_deg,
                    sc.pose.roll_deg,
                    e.yaw_deg,
                    sc.pose.yaw_deg,
                    e.pitch_deg,
                    sc.pose.pitch_deg,
                    e.diagnostics.centre_sigma_distance_mm,
                    e.diagnostics.branch.side,
                    t.elapsed().as_secs_f64()
                );
                if diag {
                    let d = &e.diagnostics;
                    println!(
                        "  channel {:?} centre d {:.3} tilt {:.2} x {:?} y {:?}",
                        d.channel,
                        d.centre_distance_mm,
                        d.centre_tilt_deg,
                        d.centre_x.k,
                        d.centre_y.k
                    );
                    println!("  colour {:?}", d.colour_phase);
                    println!(
                        "  branch {} chosen {}",
                        d.branch.decided_by, d.branch.chosen
                    );
                    for c in &d.branch.candidates {
                        println!(
                            "    {:?} d {:.2} roll {:.2} phase err {:.1} kx {:?}",
                            c.side, c.distance_mm, c.roll_deg, c.phase_error_deg, c.k_x
                        );
                    }
                    println!(
                        "  raster fpx {:?} fpy {:?} score {:.1}",
                        d.raster.fpx, d.raster.fpy, d.raster.score
                    );
                    for f in &d.raster.features {
                        println!(
                            "    feat ({},{}) G {:?} k [{:.4}, {:.4}] snr {:.1}",
                            f.n, f.m, f.g, f.k[0], f.k[1], f.snr
                        );
                    }
                    for c in d.centre_clusters.iter().take(12) {
                        println!(
                            "    cluster k {:?} |k| {:.4} snr {:.1}",
                            c.k,
                            c.k[0].hypot(c.k[1]),
                            c.snr
                        );
                    }
                    for p in &d.pois {
                        println!(
                            "    {} {} d {:.2} snr {:.1} k {:?}",
                            p.name, p.cluster, p.distance_mm, p.peak.snr, p.peak.k
                        );
                    }
                    if let Some(t) = &d.thumbnail {
                        println!("  thumb {:?}", t);
                    }
                    if let Some(f) = &d.full {
                        println!(
                            "  full rms {:.2e} rois {}",
                            f.residual_rms_cyc_per_px,
                            f.rois.len()
                        );
                        println!("  full sigma {:?}", f.sigma);
                        for c in &f.screened {
                            println!(
                                "    screened d {:.2} roll {:.2} tilt {:.2} rms {:.2e} features {}",
                                c.distance_mm,
                                c.roll_deg,
                                c.tilt_deg,
                                c.residual_rms_cyc_per_px,
                                c.features
                            );
                        }
                        for r in &f.rois {
                            println!(
                                "    roi {:?} kx {:?} rx {:?} ky {:?} ry {:?} snr {:.0}",
                                r.pixel, r.k_x, r.residual_x, r.k_y, r.residual_y, r.snr
                            );
                        }
                    }
                    for n in &d.notes {
                        println!("  note {n}");
                    }
                }
            }
            Err(err) => println!("{name}: error {err}"),
        }
    }
}
