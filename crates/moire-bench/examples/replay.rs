//! Replays one photo of a bench run with the estimators' diagnostics (a development probe).
//!
//! `replay DIR JOB`: re-renders job `JOB` of the run in `DIR` (its `plan.json`) exactly as the
//! bench does (the estimators' window in a black full frame, GPU when an adapter exists;
//! `REPLAY_CPU=1` for the CPU reference) and prints each moiré estimator's result, branch
//! decision and full-model screening. `replay --job S C D_MM YAW PITCH ROLL CONTENT SEED`
//! renders that one pose instead (a range-sweep photo of the bench's paper and full estimators).
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (plan, job) = match &args[..] {
        [flag, s, c, d, yaw, pitch, roll, content, seed] if flag == "--job" => {
            let plan = moire_bench::PlanSpec {
                estimators: vec!["paper".into(), "full".into()],
                ..moire_bench::PlanSpec::quick()
            };
            let job = moire_bench::plan::Job {
                index: 0,
                sweep: moire_bench::plan::Sweep::Range,
                screen: s.clone(),
                camera: c.clone(),
                distance_mm: d.parse()?,
                yaw_deg: yaw.parse()?,
                pitch_deg: pitch.parse()?,
                roll_deg: roll.parse()?,
                content: content.clone(),
                brightness: 1.0,
                seed: seed.parse()?,
                overrides: Vec::new(),
            };
            (plan, job)
        }
        [dir, job] => {
            let index: usize = job.parse()?;
            let text = std::fs::read_to_string(std::path::Path::new(dir).join("plan.json"))?;
            let plan: moire_bench::PlanSpec = serde_json::from_str(&text)?;
            let jobs = moire_bench::plan::jobs(&plan)?;
            let job = jobs.get(index).ok_or("no such job")?.clone();
            (plan, job)
        }
        _ => {
            return Err(
                "usage: replay DIR JOB | replay --job S C D_MM YAW PITCH ROLL CONTENT SEED".into(),
            );
        }
    };
    // REPLAY_OVERRIDE=key=value[;key=value…]: scene overrides added to the job's (e.g.
    // `isp.demosaic="bilinear"`).
    let mut job = job;
    if let Ok(o) = std::env::var("REPLAY_OVERRIDE") {
        job.overrides.extend(o.split(';').map(str::to_owned));
    }
    let job = &job;
    println!("{job:?}");
    let ctx = match std::env::var("REPLAY_CPU") {
        Ok(_) => None,
        Err(_) => moire_render::GpuContext::new().ok(),
    };
    let photo = moire_bench::runner::photo(job, ctx.as_ref())?;
    let sc = &photo.scene;
    // REPLAY_SAVE=DIR: the photo (`photo.png`) and each estimate as JSON (`<estimator>.json`).
    let save = std::env::var("REPLAY_SAVE")
        .ok()
        .map(std::path::PathBuf::from);
    if let Some(dir) = &save {
        std::fs::create_dir_all(dir)?;
        photo.image.save(dir.join("photo.png"))?;
    }
    for e in moire_bench::runner::estimators_of(&plan) {
        let moire_bench::runner::Method::Moire(opt) = &e.method else {
            continue;
        };
        // REPLAY_ONLY=NAME: that estimator alone.
        if std::env::var("REPLAY_ONLY").is_ok_and(|only| only != e.name) {
            continue;
        }
        // REPLAY_MAXRES: both modes' residual gates (to see a rejected fit).
        let mut opt = *opt;
        if let Some(r) = std::env::var("REPLAY_MAXRES")
            .ok()
            .and_then(|v| v.parse().ok())
        {
            opt.max_residual_cyc_per_px = r;
            opt.full_max_residual_cyc_per_px = r;
        }
        // REPLAY_NOCHECKS: the colour-identity, colour-side, σ and POI-posture checks off (to
        // see the readings they refuse).
        if std::env::var("REPLAY_NOCHECKS").is_ok() {
            opt.max_identity_error_deg = 180.0;
            opt.side_mirror_margin_deg = 180.0;
            opt.max_poi_posture_deg = 180.0;
            opt.full_max_sigma_frac = f64::INFINITY;
        }
        // REPLAY_NOID: no reading ruled out by the identity test (to see the branch choose
        // among all of them).
        if std::env::var("REPLAY_NOID").is_ok() {
            opt.identity_trust_deg = 0.0;
        }
        // REPLAY_BRANCH=near|far: that side forced (to see a reading the side checks refuse).
        match std::env::var("REPLAY_BRANCH").as_deref() {
            Ok("near") => opt.branch = moire_pose::BranchRule::Near,
            Ok("far") => opt.branch = moire_pose::BranchRule::Far,
            _ => {}
        }
        // REPLAY_CHANNEL=NAME: that analysis channel instead of the automatic choice.
        if let Ok(name) = std::env::var("REPLAY_CHANNEL") {
            opt.channel = *moire_pose::Channel::CANDIDATES
                .iter()
                .find(|c| format!("{c:?}") == name)
                .expect("REPLAY_CHANNEL names a Channel candidate (e.g. ChromaPair)");
        }
        let t = std::time::Instant::now();
        let res = moire_pose::estimate(&photo.image, &sc.camera, &sc.screen, &opt);
        println!("{}: {:.0} ms", e.name, t.elapsed().as_secs_f64() * 1e3);
        match res {
            Ok(p) => {
                if let Some(dir) = &save {
                    std::fs::write(
                        dir.join(format!("{}.json", e.name)),
                        serde_json::to_string_pretty(&p)?,
                    )?;
                }
                let d = &p.diagnostics;
                println!(
                    "{}: d {:.3} (true {:.3}) yaw {:.2} pitch {:.2} (true {:.2} {:.2}) roll {:.3} (true {:.3}) σ_d {:.4} branch {} ({})",
                    e.name,
                    p.distance_mm,
                    photo.truth.distance_mm,
                    p.yaw_deg,
                    p.pitch_deg,
                    job.yaw_deg,
                    job.pitch_deg,
                    p.roll_deg,
                    job.roll_deg,
                    p.sigma_distance_mm,
                    d.branch.decided_by,
                    d.branch.chosen
                );
                println!(
                    "  mae {:.2}° poi posture {:.2}° poi residual {:.1e}",
                    p.axes.mean_angle_deg(&photo.truth.axes),
                    d.poi_posture_deg,
                    d.poi_residual_cyc_per_px
                );
                for f in &d.raster.features {
                    println!(
                        "    feature ({}, {}) g {:?} k {:?} snr {:.0}",
                        f.n, f.m, f.g, f.k, f.snr
                    );
                }
                // REPLAY_PEAKS: the peaks the lattice search was given, the centre part's
                // clusters and the thumbnail's recovered peaks.
                if std::env::var("REPLAY_PEAKS").is_ok() {
                    println!("  band {:?}", d.band_cyc_per_px);
                    for q in &d.centre_peaks {
                        let f = q.k[0].hypot(q.k[1]);
                        println!("    peak k {:.4?} |k| {f:.4} snr {:.0}", q.k, q.snr);
                    }
                    for c in &d.centre_clusters {
                        let f = c.k[0].hypot(c.k[1]);
                        println!("    cluster k {:.4?} |k| {f:.4} snr {:.0}", c.k, c.snr);
                    }
                    if let Some((_, peaks)) = &d.thumbnail {
                        for t in peaks {
                            let f = t.k[0].hypot(t.k[1]);
                            println!("    thumb k {:.4?} |k| {f:.4} power {:.3e}", t.k, t.power);
                        }
                    }
                }
                for c in &d.branch.candidates {
                    println!(
                        "    {:?} d {:.2} roll {:.2} phase err {:.1} mirror {:.1} identity {:.1} poi {:.1e}",
                        c.side,
                        c.distance_mm,
                        c.roll_deg,
                        c.phase_error_deg,
                        c.mirror_phase_error_deg,
                        c.identity_phase_error_deg,
                        c.poi_residual_cyc_per_px
                    );
                }
                if let Some(f) = &d.full {
                    println!(
                        "  full rms {:.2e} sigma {:?}",
                        f.residual_rms_cyc_per_px, f.sigma
                    );
                    if std::env::var("REPLAY_ROIS").is_ok() {
                        for r in &f.rois {
                            println!(
                                "    roi {:?} kx {:?} ky {:?} res_x {:?} res_y {:?} snr {:.0}",
                                r.pixel, r.k_x, r.k_y, r.residual_x, r.residual_y, r.snr
                            );
                        }
                    }
                    for c in &f.screened {
                        println!("    screened {c:?}");
                    }
                }
                // REPLAY_AT_TRUTH: the full model fitted from the true pose with the estimate's
                // tracked pure rasters (is a misfit a bad start or a bad model?).
                if std::env::var("REPLAY_AT_TRUTH").is_ok() {
                    let track: Vec<_> = [d.raster.best_pure(true), d.raster.best_pure(false)]
                        .into_iter()
                        .flatten()
                        .collect();
                    let optics = moire_pose::geometry::Optics::new(&sc.camera, &sc.screen);
                    // REPLAY_INIT=d,yaw,pitch,roll overrides the start.
                    let v: Vec<f64> = std::env::var("REPLAY_INIT")
                        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
                        .unwrap_or_default();
                    let (d0, y0, p0, r0) = match v[..] {
                        [a, b, c, e] => (a, b, c, e),
                        _ => (job.distance_mm, job.yaw_deg, job.pitch_deg, job.roll_deg),
                    };
                    let init = moire_model::Pose {
                        target_mm: [0.0, 0.0],
                        distance_mm: d0,
                        yaw_deg: y0,
                        pitch_deg: p0,
                        roll_deg: r0,
                    };
                    match moire_pose::full::fit(
                        moire_pose::ImageView::from_rgb8(&photo.image),
                        &moire_pose::spectrum::Fft::default(),
                        &sc.camera,
                        &optics,
                        &opt,
                        d.channel,
                        &track,
                        init,
                    ) {
                        Ok((p, r)) => {
                            println!(
                                "  from truth: d {:.3} yaw {:.3} pitch {:.3} roll {:.3} rms {:.2e} ({} features)",
                                p.distance_mm,
                                p.yaw_deg,
                                p.pitch_deg,
                                p.roll_deg,
                                r.residual_rms_cyc_per_px,
                                r.features
                            );
                            if std::env::var("REPLAY_ROIS").is_ok() {
                                for roi in &r.rois {
                                    println!(
                                        "    roi {:?} kx {:?} ky {:?} res_x {:?} res_y {:?} snr {:.0}",
                                        roi.pixel,
                                        roi.k_x,
                                        roi.k_y,
                                        roi.residual_x,
                                        roi.residual_y,
                                        roi.snr
                                    );
                                }
                            }
                        }
                        Err(e) => println!("  from truth: error {e}"),
                    }
                }
                for n in &d.notes {
                    println!("  note {n}");
                }
            }
            Err(err) => println!("{}: error {err}", e.name),
        }
    }
    Ok(())
}
