//! Wrong / right / refused per photo of a bench plan, with the chosen reading's colour-phase
//! fits and the refusal's check (a development probe for the estimator's consistency checks).
//!
//! `audit PAIRS DISTANCES_PER_SIDE PHOTOS_PER_DISTANCE PHOTOS_PER_FACTOR SEED [MAX_ROLL_DEG]`
//! prints one CSV line per photo and moiré estimator (`paper`, `full`, bench options). Photos
//! are cached under `AUDIT_CACHE` (default `/tmp/audit-cache`), so that two builds of the
//! estimator can be compared on the same photos. A wrong pose: `ok` but off by more than 5 %
//! of the distance or 3° of posture (mean axis error).
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 5 {
        return Err("usage: audit PAIRS DPS PPD PPF SEED [MAX_ROLL_DEG]".into());
    }
    let pairs = a[0]
        .split(',')
        .filter_map(|p| p.split_once(':'))
        .map(|(s, c)| (s.to_string(), c.to_string()))
        .collect();
    let plan = moire_bench::PlanSpec {
        pairs,
        distances_per_side: a[1].parse()?,
        photos_per_distance: a[2].parse()?,
        photos_per_factor: a[3].parse()?,
        seed: a[4].parse()?,
        max_roll_deg: a.get(5).map_or(Ok(30.0), |v| v.parse())?,
        ..moire_bench::PlanSpec::quick()
    };
    let cache = std::path::PathBuf::from(
        std::env::var("AUDIT_CACHE").unwrap_or_else(|_| "/tmp/audit-cache".into()),
    );
    std::fs::create_dir_all(&cache)?;
    println!(
        "job,sweep,pair,content,distance_mm,tilt_deg,roll_deg,truth_moire_cpp,mode,status,reason,est_distance_mm,position_error_mm,mae_deg,wrong,channel,decided_by,phase_error_deg,identity_error_deg,residual,measured_x_deg,measured_y_deg,ratio_x,expected_x_deg,expected_y_deg,rival"
    );
    for job in moire_bench::plan::jobs(&plan)? {
        let key = format!(
            "{}_{}_{}_{:.4}_{:.4}_{:.4}_{:.4}_{}_{}",
            job.screen,
            job.camera,
            job.seed,
            job.distance_mm,
            job.yaw_deg,
            job.pitch_deg,
            job.roll_deg,
            job.content.replace(':', "-"),
            job.overrides.join("+").replace(['"', '=', ':', '/'], "-")
        );
        let png = cache.join(format!("{key}.png"));
        let tj = cache.join(format!("{key}.json"));
        let (image, truth) = match (image::open(&png), std::fs::read_to_string(&tj)) {
            (Ok(i), Ok(t)) => (i.to_rgb8(), serde_json::from_str::<moire_model::Truth>(&t)?),
            _ => {
                let p = moire_bench::runner::photo(&job, None)?;
                p.image.save(&png)?;
                std::fs::write(&tj, serde_json::to_string(&p.truth)?)?;
                (p.image, p.truth)
            }
        };
        let sc = moire_bench::runner::scene(&job)?;
        let tilt = job.yaw_deg.hypot(job.pitch_deg);
        for e in moire_bench::runner::estimators_of(&plan) {
            let moire_bench::runner::Method::Moire(opt) = &e.method else {
                continue;
            };
            let res = moire_pose::estimate(&image, &sc.camera, &sc.screen, opt);
            let head = format!(
                "{},{},{}:{},{},{:.3},{:.2},{:.2},{:.4},{}",
                job.index,
                job.sweep.name(),
                job.screen,
                job.camera,
                job.content,
                job.distance_mm,
                tilt,
                job.roll_deg,
                truth.centre_moire_cpp(),
                e.name
            );
            match res {
                Ok(p) => {
                    let s =
                        moire_bench::score::score(p.position_mm, &p.axes, p.distance_mm, &truth);
                    let wrong = s.position_mm > 0.05 * truth.distance_mm || s.mae_deg > 3.0;
                    let d = &p.diagnostics;
                    let c = &d.branch.candidates[d.branch.chosen];
                    println!(
                        "{head},ok,,{:.3},{:.3},{:.3},{},{:?},{:?},{:.1},{:.1},{:.2e},{:.1},{:.1},{:.3},{:.1},{:.1},{}",
                        p.distance_mm,
                        s.position_mm,
                        s.mae_deg,
                        wrong as u8,
                        d.channel,
                        d.branch.decided_by,
                        c.phase_error_deg,
                        c.identity_phase_error_deg,
                        d.full
                            .as_ref()
                            .map_or(d.poi_residual_cyc_per_px, |f| f.residual_rms_cyc_per_px),
                        d.colour_phase.measured_x_deg,
                        d.colour_phase.measured_y_deg,
                        d.colour_phase.amplitude_ratio_x,
                        d.colour_phase.expected_near_x_deg,
                        d.colour_phase.expected_y_deg,
                        d.notes.iter().any(|n| n.contains("another explanation")) as u8
                    );
                }
                Err(err) => {
                    let msg = err.to_string();
                    let reason: String = msg.chars().take(48).filter(|c| *c != ',').collect();
                    println!("{head},refused,{reason},,,,0,,,,,,,,,,,");
                }
            }
        }
    }
    Ok(())
}
