//! The `moire dataset` subcommand (arguments and entry point), so the binary needs one enum
//! variant and one call.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};

use crate::{BackendChoice, DatasetError, Options};

/// `moire dataset SPEC.toml --out DIR [--shard K/N] [--jobs J]`, or `merge` / `verify`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct DatasetArgs {
    #[command(subcommand)]
    command: Option<DatasetCommand>,
    /// Dataset spec (TOML; see docs/datasets.md).
    #[arg(required = true)]
    spec: Option<PathBuf>,
    /// Output folder (created; an interrupted run in it is resumed).
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Render only photos whose index ≡ K (mod N), e.g. --shard 3/8 (job arrays).
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    shard: Option<(u64, u64)>,
    /// Photos rendered concurrently (each render is itself parallel).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Integration backend (the dataset records which; a resume must use the same).
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    backend: Backend,
    /// No progress line on stderr.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Subcommand)]
enum DatasetCommand {
    /// Join shard folders into one dataset (byte-identical to an unsharded run) and verify it.
    Merge {
        /// Output folder.
        out: PathBuf,
        /// Shard folders (every K of one N exactly once).
        #[arg(required = true)]
        shards: Vec<PathBuf>,
    },
    /// Re-check every checksum of a dataset; lists missing and corrupt files, exits non-zero.
    Verify {
        /// Dataset (or shard) folder.
        dir: PathBuf,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Backend {
    /// The f64 CPU reference (exact, slow).
    Cpu,
    /// The f32 tile kernel on the CPU cores (within 1 DN of the reference).
    Simd,
    /// The wgpu compute twin (Vulkan; Mesa lavapipe on CPU-only machines).
    Gpu,
    /// GPU on a hardware Vulkan adapter, else simd.
    Auto,
}

fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}`: want K/N, e.g. 0/4"))?;
    let k: u64 = k
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: K is not a whole number"))?;
    let n: u64 = n
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: N is not a whole number"))?;
    if n == 0 || k >= n {
        return Err(format!("`{s}`: want 0 ≤ K < N"));
    }
    Ok((k, n))
}

/// Runs `moire dataset …`; prints a summary on stdout.
///
/// # Errors
/// [`DatasetError`]; `verify` with problems is an error listing them.
pub fn run(args: DatasetArgs) -> Result<(), DatasetError> {
    match args.command {
        Some(DatasetCommand::Verify { dir }) => {
            let r = crate::verify(&dir)?;
            if r.problems.is_empty() {
                println!(
                    "{}: OK, {} photos, {} files checked",
                    dir.display(),
                    r.photos,
                    r.files
                );
                Ok(())
            } else {
                for p in &r.problems {
                    println!("{p}");
                }
                Err(DatasetError::Invalid(format!(
                    "{}: {} problem(s) in {} photos / {} files",
                    dir.display(),
                    r.problems.len(),
                    r.photos,
                    r.files
                )))
            }
        }
        Some(DatasetCommand::Merge { out, shards }) => {
            let s = crate::merge(&out, &shards)?;
            println!(
                "merged {} shard(s) into {}: {} photos {:?}, verified",
                shards.len(),
                out.display(),
                s.photos,
                s.splits
            );
            Ok(())
        }
        None => {
            let (Some(spec), Some(out)) = (args.spec, args.out) else {
                return Err(DatasetError::Invalid(
                    "usage: moire dataset SPEC.toml --out DIR".into(),
                ));
            };
            let spec = crate::Spec::load(&spec)?;
            let opts = Options {
                shard: args.shard,
                jobs: args.jobs,
                backend: match args.backend {
                    Backend::Cpu => BackendChoice::Cpu,
                    Backend::Simd => BackendChoice::Simd,
                    Backend::Gpu => BackendChoice::Gpu,
                    Backend::Auto => BackendChoice::Auto,
                },
                progress: !args.quiet,
                stop_after: None,
            };
            let s = crate::run(&spec, &out, &opts)?;
            println!(
                "{}: {} photos ({} rendered now, {} kept) {:?}{}",
                out.display(),
                s.photos,
                s.rendered,
                s.kept,
                s.splits,
                if s.complete { ", complete" } else { "" }
            );
            Ok(())
        }
    }
}
