//! Replays one photo of a bench run with the estimators' diagnostics (a development probe).
//!
//! `replay DIR JOB`: re-renders job `JOB` of the run in `DIR` (its `plan.json`) exactly as the
//! bench does (the estimators' window in a black full frame, GPU when an adapter exists;
//! `REPLAY_CPU=1` for the CPU reference) and prints each moiré estimator's result, branch
//! decision and full-model screening.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(dir), Some(job)) = (args.next(), args.next()) else {
        return Err("usage: replay DIR JOB".into());
    };
    let index: usize = job.parse()?;
    let text = std::fs::read_to_string(std::path::Path::new(&dir).join("plan.json"))?;
    let plan: moire_bench::PlanSpec = serde_json::from_str(&text)?;
    let jobs = moire_bench::plan::jobs(&plan)?;
    let job = jobs.get(index).ok_or("no such job")?;
    println!("{job:?}");
    let ctx = match std::env::var("REPLAY_CPU") {
        Ok(_) => None,
        Err(_) => moire_render::GpuContext::new().ok(),
    };
    let photo = moire_bench::runner::photo(job, ctx.as_ref())?;
    let sc = &photo.scene;
    for e in moire_bench::runner::estimators_of(&plan) {
        let moire_bench::runner::Method::Moire(opt) = &e.method else {
            continue;
        };
        match moire_pose::estimate(&photo.image, &sc.camera, &sc.screen, opt) {
            Ok(p) => {
                let d = &p.diagnostics;
                println!(
                    "{}: d {:.3} (true {:.3}) roll {:.3} (true {:.3}) σ_d {:.4} branch {} ({})",
                    e.name,
                    p.distance_mm,
                    photo.truth.distance_mm,
                    p.roll_deg,
                    job.roll_deg,
                    p.sigma_distance_mm,
                    d.branch.decided_by,
                    d.branch.chosen
                );
                for c in &d.branch.candidates {
                    println!(
                        "    {:?} d {:.2} roll {:.2} phase err {:.1} identity {:.1}",
                        c.side,
                        c.distance_mm,
                        c.roll_deg,
                        c.phase_error_deg,
                        c.identity_phase_error_deg
                    );
                }
                if let Some(f) = &d.full {
                    println!(
                        "  full rms {:.2e} sigma {:?}",
                        f.residual_rms_cyc_per_px, f.sigma
                    );
                    for c in &f.screened {
                        println!("    screened {c:?}");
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
