//! `moire`: render synthetic phone photos of screens with exact ground truth, and (with the
//! estimator and bench crates) estimate and score poses.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

mod bench;
mod estimate;
mod ranges;

/// Moiré-based camera-to-screen pose: simulator and tools.
#[derive(Debug, Parser)]
#[command(name = "moire", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Render a scene file into DIR: photo.png (or photo.jpg), raw.png, raw.dng, truth.json,
    /// scene_camera.json, scene_gt.json (BOP).
    Render {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Override a scene key with TOML syntax, e.g. --set pose.distance_mm=350 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Integration backend.
        #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
        backend: BackendArg,
        /// Files to write, comma-separated: photo, raw, dng, truth (default: all).
        #[arg(long, default_value = "all", value_parser = parse_outputs)]
        outputs: moire_render::output::Outputs,
        /// Print the wall time of every stage (a Markdown table on stderr).
        #[arg(long)]
        timings: bool,
    },
    /// Estimate the camera pose from one photo of a screen.
    Estimate {
        /// The photo (PNG or JPEG).
        photo: PathBuf,
        /// Camera: catalog id (C1…C7) or a TOML device file.
        #[arg(long)]
        camera: String,
        /// Screen: catalog id (S1…S4) or a TOML device file.
        #[arg(long)]
        screen: String,
        /// `paper` (the paper's pipeline) or `full` (full-model fit).
        #[arg(long, default_value = "paper")]
        mode: String,
        /// Near/far side of the critical distance: `near` (the paper's assumption), `far`, or
        /// `colour` (decided from the photo's colour phase).
        #[arg(long, default_value = "colour")]
        branch: String,
        /// The paper as printed: pinhole focal length, depth as distance, no sub-bin peaks.
        #[arg(long)]
        literal: bool,
        /// Full mode: the side of the central square its ROI grid covers, as a fraction of the
        /// photo's short side (0 < F ≤ 1; default 0.6). Smaller for a photo whose screen fills
        /// only its centre (the bench's windows in a black frame use 0.45).
        #[arg(long, value_name = "F")]
        full_extent_frac: Option<f64>,
        /// Print the estimate and its diagnostics as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Score the estimators across the device matrix and write a report.
    Bench {
        /// Output folder (a killed run resumes from it).
        #[arg(long)]
        out: PathBuf,
        /// Every pair with fewer photos.
        #[arg(long)]
        quick: bool,
        /// Pairs `S1:C1,S2:C3` (default: all 28).
        #[arg(long)]
        pairs: Option<String>,
        /// Photos rendered concurrently.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Recompute a stored baseline's plan and fail when a metric is worse than its tolerance.
        #[arg(long)]
        check: Option<PathBuf>,
        /// Render on the f64 CPU reference (default: a hardware GPU when one exists, else simd).
        #[arg(long)]
        cpu: bool,
        /// Store this run's plan and metrics as a baseline file for `--check`.
        #[arg(long)]
        write_baseline: Option<PathBuf>,
        /// Distances per pair and side of the critical distance in the range sweep (overrides
        /// the plan).
        #[arg(long)]
        distances_per_side: Option<usize>,
        /// Photos (random poses) per swept distance (overrides the plan).
        #[arg(long)]
        photos_per_distance: Option<usize>,
        /// Photos per factor level (overrides the plan; 0 skips the factor sweeps).
        #[arg(long)]
        photos_per_factor: Option<usize>,
        /// Estimators to run, comma-separated (default: the plan's; see docs/bench.md).
        #[arg(long)]
        estimators: Option<String>,
        /// Master seed of the poses and noise (overrides the plan).
        #[arg(long)]
        seed: Option<u64>,
        /// Realism preset of every photo: `lab` (the clean photo) or `phone` (every realism
        /// effect on; docs/scene-format.md). Overrides the plan.
        #[arg(long, value_parser = ["lab", "phone"])]
        realism: Option<String>,
        #[command(flatten)]
        externals: ranges::ExternalArgs,
    },
    /// Working-range edges per pair, side and estimator by bisection on the distance;
    /// `merge` joins shards.
    Ranges(ranges::RangesArgs),
    /// Moiré contrast in the delivered photo against distance, both sides of the critical
    /// distance, per scene variant: contrast.csv and contrast.md in DIR.
    Contrast {
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// The pair measured, SCREEN:CAMERA.
        #[arg(long, default_value = "S1:C1")]
        pair: String,
        /// A scene variant `NAME[:KEY=VALUE;KEY=VALUE]` (repeatable; the first is the one the
        /// others are compared with). Default: `lab` and `phone:realism="phone"`.
        #[arg(long = "variant", value_name = "NAME[:KEYS]")]
        variants: Vec<String>,
        /// Moiré frequencies at the centre, cycles/px (Bayer; scaled for other colour periods),
        /// each measured on both sides.
        #[arg(long, default_value = "0.02,0.04,0.06,0.09,0.12,0.16,0.20,0.24")]
        moire: String,
        /// Side of the crop measured, px.
        #[arg(long, default_value_t = 512)]
        crop_px: u32,
        /// Centre of the crop, fractions of the photo's width and height, e.g. 0.9,0.9 for a
        /// corner.
        #[arg(long, default_value = "0.5,0.5")]
        at: String,
        /// Master seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Render on the f64 CPU reference instead of the simd backend.
        #[arg(long)]
        cpu: bool,
    },
    /// List the catalog's screens and cameras.
    Catalog,
    /// Render a dataset from a spec (BOP layout, manifest, resume, shards); merge; verify.
    Dataset(moire_dataset::cli::DatasetArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum BackendArg {
    /// The f64 CPU reference (exact, slow).
    Cpu,
    /// The f32 tile kernel on the CPU cores (within 1 DN of the reference).
    Simd,
    /// The wgpu compute twin (Vulkan; Mesa lavapipe on CPU-only machines).
    Gpu,
    /// GPU on a hardware Vulkan adapter, else simd.
    Auto,
}

fn parse_outputs(s: &str) -> Result<moire_render::output::Outputs, String> {
    moire_render::output::Outputs::parse(s)
}

/// Points Mesa's Vulkan driver at a private runtime folder when the environment has none, so
/// that stderr carries only this tool's messages.
#[allow(unsafe_code)]
fn set_runtime_dir() {
    if let Some(dir) = moire_render::gpu::private_runtime_dir() {
        // SAFETY: called first thing in `main`, before any other thread exists, so nothing can
        // read the environment concurrently.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", dir) };
    }
}

/// Restores the default action of SIGPIPE, which Rust's runtime ignores: a reader that closes
/// stdout early (`moire catalog | head -1`) then ends the process quietly, as it ends `cat`,
/// instead of making every `println!` panic. The CLI writes to no other pipe (external
/// estimators get a null stdin), so no other write can raise it.
#[cfg(unix)]
#[allow(unsafe_code)]
fn default_sigpipe() {
    // SAFETY: called first thing in `main`, before any other thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
}

#[cfg(not(unix))]
fn default_sigpipe() {}

fn main() -> ExitCode {
    default_sigpipe();
    set_runtime_dir();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Render {
            scene,
            out,
            set,
            backend,
            outputs,
            timings,
        } => {
            let t0 = std::time::Instant::now();
            let mut tm = moire_render::Timings::default();
            let scene = tm.time("scene: parse, catalog, content", || {
                moire_model::Scene::load(&scene, &set)
            })?;
            let backend = match backend {
                BackendArg::Cpu => moire_render::Backend::Cpu,
                BackendArg::Simd => moire_render::Backend::Simd,
                BackendArg::Gpu => moire_render::Backend::Gpu,
                BackendArg::Auto => moire_render::Backend::Auto,
            };
            let photo = moire_render::render_timed(&scene, backend, &mut tm)?;
            let written = moire_render::output::write_photo_with(&photo, &out, outputs, &mut tm)?;
            if timings {
                eprintln!("{}", tm.table());
            }
            let t = &photo.truth;
            println!(
                "rendered {} × {} ({} on {}) at {:.1} mm in {:.2} s; predicted moiré {:.4} cycles/px, critical distance {:.1} mm",
                t.image_size[0],
                t.image_size[1],
                t.camera_id,
                t.screen_id,
                t.distance_mm,
                t0.elapsed().as_secs_f64(),
                t.moire_frequency_cpp,
                t.critical_distance_mm
            );
            if outputs.photo {
                println!("photo: {}", written.photo.display());
            }
            if outputs.raw || outputs.dng {
                let mut raws = Vec::new();
                if outputs.raw {
                    raws.push(written.raw.display().to_string());
                }
                if outputs.dng {
                    raws.push(written.dng.display().to_string());
                }
                println!("raw:   {}", raws.join(", "));
            }
            if outputs.truth {
                println!(
                    "truth: {} (BOP: {}, {})",
                    written.truth.display(),
                    written.bop_camera.display(),
                    written.bop_gt.display()
                );
            }
            Ok(())
        }
        Command::Estimate {
            photo,
            camera,
            screen,
            mode,
            branch,
            literal,
            full_extent_frac,
            json,
        } => estimate::run(
            &photo,
            &camera,
            &screen,
            &mode,
            &branch,
            literal,
            full_extent_frac,
            json,
        ),
        Command::Bench {
            out,
            quick,
            pairs,
            jobs,
            check,
            cpu,
            write_baseline,
            distances_per_side,
            photos_per_distance,
            photos_per_factor,
            estimators,
            seed,
            realism,
            externals,
        } => bench::run(bench::Args {
            out: &out,
            quick,
            pairs: pairs.as_deref(),
            jobs,
            check: check.as_deref(),
            cpu,
            write_baseline: write_baseline.as_deref(),
            distances_per_side,
            photos_per_distance,
            photos_per_factor,
            estimators: estimators.as_deref(),
            seed,
            realism: realism.as_deref(),
            externals: externals.load()?,
        }),
        Command::Dataset(args) => Ok(moire_dataset::cli::run(args)?),
        Command::Ranges(args) => ranges::run(args),
        Command::Contrast {
            out,
            pair,
            variants,
            moire,
            crop_px,
            at,
            seed,
            cpu,
        } => bench::contrast(&out, &pair, &variants, &moire, (crop_px, &at), seed, cpu),
        Command::Catalog => {
            let cat = moire_model::Catalog::builtin();
            for id in cat.screen_ids() {
                let s = cat.screen(&id)?;
                println!(
                    "{id}  screen  {:<40} pitch {:>7.1} um  {}x{}",
                    s.name, s.pitch_um, s.resolution_px[0], s.resolution_px[1]
                );
            }
            for id in cat.camera_ids() {
                let c = cat.camera(&id)?;
                let [w, h] = c.output_size_px();
                println!(
                    "{id}  camera  {:<40} f {:>5.2} mm  pixel {:.2} um  {}x{}  CFA period {} px",
                    c.name,
                    c.focal_length_mm,
                    c.output_pitch_um(),
                    w,
                    h,
                    c.cfa_period_px()
                );
            }
            Ok(())
        }
    }
}
