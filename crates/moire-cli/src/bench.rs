//! `moire bench`: score the estimators across the device matrix (see the moire-bench crate).

use std::path::Path;

use anyhow::Context;
use moire_bench::{Config, PlanSpec};

/// Options of `moire bench`.
pub struct Args<'a> {
    /// Output folder.
    pub out: &'a Path,
    /// Fewer photos (every pair, ≤ 10 min on 2 cores with the GPU backend).
    pub quick: bool,
    /// `S1:C1,S2:C3` or `all`.
    pub pairs: Option<&'a str>,
    /// Concurrent photos.
    pub jobs: usize,
    /// Baseline to check against.
    pub check: Option<&'a Path>,
    /// Use the CPU reference even when a GPU adapter exists.
    pub cpu: bool,
    /// Store this run's plan and metrics as a new baseline.
    pub write_baseline: Option<&'a Path>,
    /// Override of the plan's distances per side.
    pub distances_per_side: Option<usize>,
    /// Override of the plan's photos per swept distance.
    pub photos_per_distance: Option<usize>,
    /// Override of the plan's photos per factor level.
    pub photos_per_factor: Option<usize>,
    /// Override of the plan's estimators, comma-separated names.
    pub estimators: Option<&'a str>,
    /// Override of the plan's master seed.
    pub seed: Option<u64>,
    /// Override of the plan's realism preset (`lab` or `phone`).
    pub realism: Option<&'a str>,
    /// External estimators to add to the plan.
    pub externals: Vec<moire_bench::external::External>,
}

pub(crate) fn parse_pairs(s: &str) -> anyhow::Result<Vec<(String, String)>> {
    if s == "all" {
        return Ok(PlanSpec::all_pairs());
    }
    s.split(',')
        .map(|p| {
            let (a, b) = p
                .trim()
                .split_once(':')
                .with_context(|| format!("--pairs: `{p}` is not SCREEN:CAMERA"))?;
            let cat = moire_model::Catalog::builtin();
            cat.screen(a)
                .map_err(|e| anyhow::anyhow!("--pairs {p}: {e}"))?;
            cat.camera(b)
                .map_err(|e| anyhow::anyhow!("--pairs {p}: {e}"))?;
            Ok((a.to_string(), b.to_string()))
        })
        .collect()
}

/// Runs the bench; with `--check`, exits non-zero (as an error) when a metric regressed.
pub fn run(a: Args<'_>) -> anyhow::Result<()> {
    let baseline = match a.check {
        Some(p) => Some(moire_bench::load_baseline(p)?),
        None => None,
    };
    let mut plan = match (&baseline, a.quick) {
        (Some(b), _) => b.plan.clone(),
        (None, true) => PlanSpec::quick(),
        (None, false) => PlanSpec::full(),
    };
    if let Some(p) = a.pairs {
        anyhow::ensure!(
            baseline.is_none(),
            "--pairs cannot change a baseline's plan"
        );
        plan.pairs = parse_pairs(p)?;
    }
    let changes_plan = a.distances_per_side.is_some()
        || a.photos_per_distance.is_some()
        || a.photos_per_factor.is_some()
        || a.estimators.is_some()
        || a.seed.is_some()
        || a.realism.is_some()
        || !a.externals.is_empty();
    anyhow::ensure!(
        baseline.is_none() || !changes_plan,
        "--check recomputes the baseline's own plan; drop the plan options"
    );
    if let Some(n) = a.distances_per_side {
        plan.distances_per_side = n;
    }
    if let Some(n) = a.photos_per_distance {
        plan.photos_per_distance = n;
    }
    if let Some(n) = a.photos_per_factor {
        plan.photos_per_factor = n;
    }
    if let Some(s) = a.seed {
        plan.seed = s;
    }
    match a.realism {
        None => {}
        Some("phone") => plan.realism = moire_model::Realism::Phone,
        Some("lab") => plan.realism = moire_model::Realism::Lab,
        Some(other) => anyhow::bail!("--realism: `{other}` is not lab or phone"),
    }
    plan.externals = a.externals;
    if let Some(list) = a.estimators {
        let known: Vec<String> = moire_bench::runner::estimators()
            .into_iter()
            .map(|e| e.name)
            .collect();
        plan.estimators = Vec::new();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            anyhow::ensure!(
                known.iter().any(|k| k == name),
                "--estimators: unknown estimator `{name}` (known: {})",
                known.join(", ")
            );
            plan.estimators.push(name.to_string());
        }
    }
    let config = Config {
        plan,
        jobs: a.jobs,
        gpu: !a.cpu,
        progress: true,
    };
    let t = std::time::Instant::now();
    let outcome = moire_bench::run(&config, a.out)?;
    println!(
        "{} photos planned, {} resumed, {} rendered on the {} in {:.0} s",
        outcome.planned,
        outcome.resumed,
        outcome.rendered,
        outcome.backend,
        t.elapsed().as_secs_f64()
    );
    for (e, s) in &outcome.summaries {
        println!(
            "  {e:<20} success {:>5.1} % ({} wrong)  median position error {:.3} mm  median MAE {:.3}°",
            100.0 * s.success_rate,
            s.wrong_poses,
            s.median_position_error_mm,
            s.median_mae_deg
        );
    }
    println!("report: {}", a.out.join("report.md").display());
    if let Some(path) = a.write_baseline {
        let b = moire_bench::Baseline::from_run(config.plan.clone(), outcome.summaries.clone());
        moire_bench::save_baseline(path, &b)?;
        println!("baseline written: {}", path.display());
    }
    if let Some(b) = baseline {
        let bad = moire_bench::check(&b, &outcome.summaries);
        if !bad.is_empty() {
            for l in &bad {
                eprintln!("regression: {l}");
            }
            anyhow::bail!("{} metric(s) worse than the baseline", bad.len());
        }
        println!("check: every metric within the baseline's tolerance");
    }
    Ok(())
}

/// `moire contrast`: the moiré contrast against distance per scene variant.
pub fn contrast(
    out: &Path,
    pair: &str,
    variants: &[String],
    moire: &str,
    (crop_px, at): (u32, &str),
    seed: u64,
    cpu: bool,
) -> anyhow::Result<()> {
    use moire_bench::contrast::{ContrastSpec, Variant};
    let [(screen, camera)]: [(String, String); 1] = parse_pairs(pair)?
        .try_into()
        .map_err(|_| anyhow::anyhow!("--pair takes one SCREEN:CAMERA, not `{pair}`"))?;
    let defaults = ["lab".to_string(), "phone:realism=\"phone\"".to_string()];
    let variants = if variants.is_empty() {
        &defaults[..]
    } else {
        variants
    };
    let variants = variants
        .iter()
        .map(|v| Variant::parse(v).map_err(|e| anyhow::anyhow!("--variant: {e}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let moire_cpp = moire
        .split(',')
        .map(|f| {
            f.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| *v > 0.0 && *v < 0.5)
                .with_context(|| format!("--moire: `{f}` is not a frequency in (0, 0.5) cycles/px"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let at_frac: [f64; 2] = at
        .split(',')
        .map(|f| f.trim().parse::<f64>().ok())
        .collect::<Option<Vec<_>>>()
        .and_then(|v| v.try_into().ok())
        .with_context(|| format!("--at: `{at}` is not FX,FY"))?;
    let spec = ContrastSpec {
        screen,
        camera,
        moire_cpp,
        variants,
        seed,
        crop_px,
        at_frac,
    };
    let how = if cpu {
        moire_bench::runner::Render::Reference
    } else {
        moire_bench::runner::Render::Simd
    };
    let rows = moire_bench::contrast::run(&spec, how)?;
    moire_bench::contrast::write(&spec, &rows, out)?;
    print!("{}", moire_bench::contrast::markdown(&spec, &rows));
    Ok(())
}
