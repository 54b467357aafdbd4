//! `moire`: render synthetic phone photos of screens with exact ground truth, and (with the
//! estimator and bench crates) estimate and score poses.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

/// Moiré-based camera-to-screen pose: simulator and tools.
#[derive(Debug, Parser)]
#[command(name = "moire", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Render a scene file into DIR: photo.png, raw.png, truth.json.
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
    },
    /// List the catalog's screens and cameras.
    Catalog,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum BackendArg {
    /// The f64 CPU reference.
    Cpu,
    /// The wgpu compute twin (Vulkan; Mesa lavapipe on CPU-only machines).
    Gpu,
    /// GPU when a Vulkan adapter exists, else CPU (with a note on stderr).
    Auto,
}

fn main() -> ExitCode {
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
        } => {
            let scene = moire_model::Scene::load(&scene, &set)?;
            let backend = match backend {
                BackendArg::Cpu => moire_render::Backend::Cpu,
                BackendArg::Gpu => moire_render::Backend::Gpu,
                BackendArg::Auto => moire_render::Backend::Auto,
            };
            let t0 = std::time::Instant::now();
            let photo = moire_render::render(&scene, backend)?;
            let written = moire_render::write_photo(&photo, &out)?;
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
            println!("photo: {}", written.photo.display());
            println!("raw:   {}", written.raw.display());
            println!("truth: {}", written.truth.display());
            Ok(())
        }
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
