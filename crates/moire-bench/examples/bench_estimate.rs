//! Estimator speed per photo and mode (the figures of `docs/performance.md`; run by
//! `cargo xtask bench`).
//!
//! For S1 on C1 (12 MP), C5 (Quad Bayer binned, 12 MP) and C6 (Quad Bayer, 48 MP), one photo of
//! the bench's quick plan per pair (far side, the bench's window in a black full frame, GPU
//! render when an adapter exists), each moiré mode timed `REPEATS` times on one thread; the
//! median is printed with the estimate's distance error.
const REPEATS: usize = 3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let ctx = moire_render::GpuContext::new().ok();
    let mut plan = moire_bench::PlanSpec::quick();
    // Both sides per pair, so that every pair's second photo is its far-side one.
    plan.alternate_sides = false;
    plan.pairs = ["C1", "C5", "C6"]
        .iter()
        .map(|c| ("S1".to_string(), c.to_string()))
        .collect();
    let jobs = moire_bench::plan::jobs(&plan)?;
    println!(
        "| pair | photo (px) | mode | median ms | distance error (mm) |\n|---|---|---|---|---|"
    );
    for job in jobs.iter().skip(1).step_by(2) {
        let photo = moire_bench::runner::photo(job, ctx.as_ref())?;
        let (w, h) = photo.image.dimensions();
        for (name, mode) in [
            ("paper", moire_pose::Mode::Paper),
            ("full", moire_pose::Mode::Full),
        ] {
            let opt = moire_pose::EstimateOptions {
                mode,
                branch: moire_pose::BranchRule::ColourPhase,
                full_extent_frac: moire_bench::runner::FULL_EXTENT_FRAC,
                ..Default::default()
            };
            let mut ms = Vec::new();
            let mut err = f64::NAN;
            for _ in 0..REPEATS {
                let t = std::time::Instant::now();
                let r = moire_pose::estimate(
                    &photo.image,
                    &photo.scene.camera,
                    &photo.scene.screen,
                    &opt,
                );
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                if let Ok(p) = r {
                    err = p.distance_mm - photo.truth.distance_mm;
                }
            }
            ms.sort_by(f64::total_cmp);
            println!(
                "| {}:{} | {w}×{h} | {name} | {:.0} | {err:+.3} |",
                job.screen,
                job.camera,
                ms[ms.len() / 2]
            );
        }
    }
    Ok(())
}
