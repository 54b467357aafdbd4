//! # moire-bench
//!
//! Renders photos of the Table 1 × Table 2 device matrix in-process, runs every estimator on
//! them, scores them against the truth (paper §8.1) and writes a report: `report.md` with SVG
//! plots, `results.csv` (one row per photo × estimator), `working_ranges.csv`.
//!
//! Stages: [`plan`] (which photos) → [`runner`] (render, estimate, score, append rows) →
//! [`report`] (working ranges, tables, plots). [`check`] compares a run with a stored baseline.
//! [`ranges`] finds working-range edges by bisection on the same render → estimate → score
//! path ([`runner::run_job`]), reported by [`report::ranges`]. [`contrast`] measures the moiré
//! contrast left in the photo against distance, per scene variant.
#![deny(missing_docs)]

pub mod aruco;
pub mod baselines;
pub mod contrast;
pub mod errors;
pub mod external;
pub mod plan;
pub mod ranges;
pub mod report;
pub mod runner;
pub mod score;

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use errors::BenchError;
pub use plan::{Job, PlanSpec, Sweep};
pub use report::Summary;
pub use report::markdown::write_report;

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct Config {
    /// Which photos.
    pub plan: PlanSpec,
    /// Photos rendered concurrently.
    pub jobs: usize,
    /// Render on a hardware GPU when one exists, else on the simd backend; `false`: on the f64
    /// reference (slow, for checks that must not depend on the machine's adapter).
    pub gpu: bool,
    /// Draw a progress bar on stderr.
    pub progress: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Photos in the plan.
    pub planned: usize,
    /// Photos found complete from an earlier run and not redone.
    pub resumed: usize,
    /// Photos rendered now.
    pub rendered: usize,
    /// Backend used.
    pub backend: String,
    /// Per-estimator summaries over all rows.
    pub summaries: BTreeMap<String, Summary>,
}

/// Maps an I/O error on `path`.
pub(crate) fn io(path: &Path) -> impl Fn(std::io::Error) -> BenchError + '_ {
    move |source| BenchError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Maps a JSON error on `path`.
pub(crate) fn json(path: &Path) -> impl Fn(serde_json::Error) -> BenchError + '_ {
    move |source| BenchError::Json {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` under a temporary name, fsynced, and renames it
/// ([`moire_model::files::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), BenchError> {
    moire_model::files::write_atomic(path, bytes).map_err(|e| io(&e.path)(e.source))
}

/// Runs (or resumes) a bench into `out` and writes the report.
///
/// # Errors
/// [`BenchError`] for I/O or a photo that cannot be rendered.
pub fn run(config: &Config, out: &Path) -> Result<Outcome, BenchError> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    let jobs = plan::jobs(&config.plan)?;
    let est = runner::estimators_of(&config.plan);
    if est.is_empty() {
        return Err(BenchError::Plan(format!(
            "the plan names no known estimator: {:?}",
            config.plan.estimators
        )));
    }
    let spec_path = out.join("plan.json");
    let spec_json = serde_json::to_vec_pretty(&config.plan).map_err(json(&spec_path))?;
    if let Ok(old) = std::fs::read(&spec_path)
        && old != spec_json
    {
        return Err(BenchError::Plan(format!(
            "{} holds a different plan: use another --out or delete it",
            spec_path.display()
        )));
    }
    write_atomic(&spec_path, &spec_json)?;
    let results = out.join("results.csv");
    let (file, done) = runner::ResultsFile::open(&results, est.len())?;
    let todo: Vec<&Job> = jobs.iter().filter(|j| !done.contains(&j.index)).collect();
    let gpu = if config.gpu && moire_render::Backend::Auto.resolve() == moire_render::Backend::Gpu {
        moire_render::GpuContext::new().ok()
    } else {
        None
    };
    let how = match (&gpu, config.gpu) {
        (Some(ctx), _) => runner::Render::Gpu(ctx),
        (None, true) => runner::Render::Simd,
        (None, false) => runner::Render::Reference,
    };
    let backend = match how {
        runner::Render::Gpu(_) => "gpu (wgpu/Vulkan)",
        runner::Render::Simd => "simd (f32 tile kernel on the CPU)",
        runner::Render::Reference => "cpu reference",
    }
    .to_string();
    let file = std::sync::Mutex::new(file);
    let progress = std::sync::Mutex::new((0usize, Instant::now()));
    let total = todo.len();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.jobs.max(1))
        .build()
        .map_err(BenchError::Threads)?;
    pool.install(|| {
        todo.par_iter()
            .try_for_each(|job| -> Result<(), BenchError> {
                let rows = runner::run_job(job, how, &est)?;
                file.lock()
                    .map_err(|_| BenchError::Poisoned("results.csv"))?
                    .append(&rows)?;
                if config.progress {
                    let mut p = progress
                        .lock()
                        .map_err(|_| BenchError::Poisoned("progress"))?;
                    p.0 += 1;
                    draw_progress(p.0, total, p.1.elapsed().as_secs_f64());
                }
                Ok(())
            })
    })?;
    if config.progress && total > 0 {
        eprintln!();
    }
    let text = std::fs::read_to_string(&results).map_err(io(&results))?;
    let recs = report::applicable(&report::parse(&text));
    write_report(out, &recs, &config.plan, &backend)?;
    Ok(Outcome {
        planned: jobs.len(),
        resumed: done.len(),
        rendered: total,
        backend,
        summaries: report::by_estimator(&recs),
    })
}

fn draw_progress(done: usize, total: usize, elapsed_s: f64) {
    let width = 30;
    let filled = width * done / total.max(1);
    let rate = elapsed_s / done.max(1) as f64;
    let eta = rate * (total - done) as f64;
    let mut err = std::io::stderr();
    let _ = write!(
        err,
        "\r[{}{}] {done}/{total} photos  {rate:.1} s/photo  ETA {}m{:02}s ",
        "#".repeat(filled),
        " ".repeat(width - filled),
        (eta / 60.0) as u64,
        (eta % 60.0) as u64
    );
    let _ = err.flush();
}

/// A stored regression baseline: a fixed plan and the metrics it gave, with tolerances.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Baseline {
    /// The plan to recompute.
    pub plan: PlanSpec,
    /// Metrics per estimator.
    pub metrics: BTreeMap<String, Summary>,
    /// Allowed worsening: success rate may drop by this much (absolute).
    pub tolerance_success_rate: f64,
    /// Allowed relative worsening of the median errors.
    pub tolerance_relative: f64,
    /// Allowed absolute worsening of the median position error, mm.
    pub tolerance_position_mm: f64,
    /// Allowed absolute worsening of the median MAE, degrees.
    pub tolerance_mae_deg: f64,
}

/// Compares fresh summaries with a baseline; returns one line per metric that got worse beyond
/// its tolerance (empty: pass). Wrong poses have no tolerance: one more than the baseline's
/// fails.
pub fn check(base: &Baseline, now: &BTreeMap<String, Summary>) -> Vec<String> {
    let mut bad = Vec::new();
    for (e, b) in &base.metrics {
        let Some(n) = now.get(e) else {
            bad.push(format!("{e}: missing from this run"));
            continue;
        };
        if n.success_rate < b.success_rate - base.tolerance_success_rate {
            bad.push(format!(
                "{e}: success rate {:.3} < baseline {:.3} − {}",
                n.success_rate, b.success_rate, base.tolerance_success_rate
            ));
        }
        if n.wrong_poses > b.wrong_poses {
            bad.push(format!(
                "{e}: {} wrong pose(s) > baseline {}",
                n.wrong_poses, b.wrong_poses
            ));
        }
        let worse = |now: f64, was: f64, abs: f64| {
            was.is_finite() && (now.is_nan() || now > was * (1.0 + base.tolerance_relative) + abs)
        };
        if worse(
            n.median_position_error_mm,
            b.median_position_error_mm,
            base.tolerance_position_mm,
        ) {
            bad.push(format!(
                "{e}: median position error {:.4} mm > baseline {:.4} mm (+{} % + {} mm)",
                n.median_position_error_mm,
                b.median_position_error_mm,
                100.0 * base.tolerance_relative,
                base.tolerance_position_mm
            ));
        }
        if worse(n.median_mae_deg, b.median_mae_deg, base.tolerance_mae_deg) {
            bad.push(format!(
                "{e}: median MAE {:.4}° > baseline {:.4}° (+{} % + {}°)",
                n.median_mae_deg,
                b.median_mae_deg,
                100.0 * base.tolerance_relative,
                base.tolerance_mae_deg
            ));
        }
    }
    bad
}

impl Baseline {
    /// A baseline of a run's plan and metrics with the default tolerances (success rate −0.05;
    /// median errors +25 % plus 0.05 mm / 0.01°).
    pub fn from_run(plan: PlanSpec, metrics: BTreeMap<String, Summary>) -> Baseline {
        Baseline {
            plan,
            metrics,
            tolerance_success_rate: 0.05,
            tolerance_relative: 0.25,
            tolerance_position_mm: 0.05,
            tolerance_mae_deg: 0.01,
        }
    }
}

/// Writes a baseline file (atomically).
///
/// # Errors
/// [`BenchError::Io`].
pub fn save_baseline(path: &Path, base: &Baseline) -> Result<(), BenchError> {
    let mut text = serde_json::to_string_pretty(base).map_err(json(path))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Loads a baseline file.
///
/// # Errors
/// [`BenchError::Io`], [`BenchError::Json`] (its message gives the line and column).
pub fn load_baseline(path: &Path) -> Result<Baseline, BenchError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(json(path))
}
