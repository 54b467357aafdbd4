//! Profiling driver: estimates one cached photo `N` times with one [`moire_pose::Estimator`]
//! (the bench's options), so that `perf stat`/`perf record` see the warm estimator only.
//!
//! `profile_estimate PHOTO.png TRUTH.json paper|full N` — the photo and truth as
//! `bench_estimate` keeps them under `MOIRE_BENCH_PHOTOS` (devices from the built-in catalog by
//! the truth's ids). Prints the distance error (mm) and
//! the angle between the estimated and true optical axes (degrees) of the last estimate, and
//! with `PROFILE_ESTIMATE_JSON` set the whole estimate as JSON; on stderr the smallest and the
//! median wall time of the estimates after the first.
use std::error::Error;

/// `full_extent_frac` of the bench's options (`moire_bench::runner::FULL_EXTENT_FRAC`; the
/// estimator does not depend on the bench).
const FULL_EXTENT_FRAC: f64 = 0.45;

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        return Err("usage: profile_estimate PHOTO.png TRUTH.json paper|full N".into());
    }
    let image = image::open(&args[1])?.to_rgb8();
    let truth: moire_model::Truth = serde_json::from_slice(&std::fs::read(&args[2])?)?;
    let catalog = moire_model::Catalog::builtin();
    let camera = catalog.camera(&truth.camera_id)?;
    let screen = catalog.screen(&truth.screen_id)?;
    let mode = match args[3].as_str() {
        "paper" => moire_pose::Mode::Paper,
        "full" => moire_pose::Mode::Full,
        m => return Err(format!("mode {m}: expected paper or full").into()),
    };
    let n: usize = args[4].parse()?;
    let options = moire_pose::EstimateOptions {
        mode,
        branch: moire_pose::BranchRule::ColourPhase,
        full_extent_frac: FULL_EXTENT_FRAC,
        ..Default::default()
    };
    let est = moire_pose::Estimator::new(&camera, &screen, &options)?;
    let view = moire_pose::ImageView::from_rgb8(&image);
    let mut last = None;
    let mut times_ms = Vec::with_capacity(n);
    for _ in 0..n {
        let t = std::time::Instant::now();
        last = Some(est.estimate(&view)?);
        times_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    // Wall time per estimate after the first (which fills the pool and plans the FFTs).
    let mut warm = times_ms.get(1..).unwrap_or_default().to_vec();
    warm.sort_by(f64::total_cmp);
    if let (Some(min), Some(median)) = (warm.first(), warm.get(warm.len() / 2)) {
        eprintln!(
            "warm estimate wall time: min {min:.1} ms, median {median:.1} ms over {}",
            warm.len()
        );
    }
    if let Some(p) = last {
        if std::env::var_os("PROFILE_ESTIMATE_JSON").is_some() {
            println!("{}", serde_json::to_string_pretty(&p)?);
        }
        let w = p.axes.w;
        let t = truth.axes.w;
        let dot = (w[0] * t[0] + w[1] * t[1] + w[2] * t[2]).clamp(-1.0, 1.0);
        let u = p.axes.u;
        let tu = truth.axes.u;
        let dot_u = (u[0] * tu[0] + u[1] * tu[1] + u[2] * tu[2]).clamp(-1.0, 1.0);
        println!(
            "distance error {:+.4} mm, axis error {:.4} deg, u-axis error {:.4} deg, roll {:.4} (truth {:.4})",
            p.distance_mm - truth.distance_mm,
            dot.acos().to_degrees(),
            dot_u.acos().to_degrees(),
            p.roll_deg,
            truth.roll_deg
        );
    }
    Ok(())
}
