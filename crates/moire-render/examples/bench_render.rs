//! Times the default 12 MP render, GPU (wgpu) vs the f64 CPU reference, in the same run.
//!
//! `cargo run --release -p moire-render --example bench_render -- [GPU_REPS] [CPU_REPS] [scene overrides…]`
//! (defaults 5 and 1). GPU: one warm-up render (which builds the specialised pipelines the scene
//! needs), then the median of `GPU_REPS`; device init and the shader module are timed once, and
//! every render is split into tile records and classification (CPU, f64), uploads, kernel and
//! readback, with the tile counts per class. Finally the two mosaics are compared.
#![allow(missing_docs)]

use std::path::Path;
use std::time::Instant;

use moire_render::Setup;
use moire_render::gpu::{GpuContext, GpuTimings};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let gpu_reps: usize = args
        .first()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
        .max(1);
    let cpu_reps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let overrides: Vec<String> = args.iter().skip(2).cloned().collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/default.toml");
    let scene = moire_model::Scene::load(&path, &overrides)?;
    let t = Instant::now();
    let setup = Setup::new(&scene)?;
    let setup_s = t.elapsed().as_secs_f64();
    let [_, _, w, h] = setup.window_px;
    println!(
        "scene: scenes/default.toml {overrides:?}: {w}×{h} = {:.1} MP, {} threads",
        (w * h) as f64 / 1e6,
        rayon::current_num_threads()
    );

    let mut simd_times = Vec::new();
    let mut simd = Vec::new();
    for _ in 0..gpu_reps {
        let t = Instant::now();
        let (e, tm) = moire_render::spectral::expected_electrons_timed(&setup)?;
        simd_times.push(t.elapsed().as_secs_f64());
        simd = e;
        println!(
            "simd: {:.3} s, tiles {:?} harmonics {:?} general px {:?}",
            tm.total_s, tm.tiles, tm.harmonics, tm.general_pixels
        );
    }
    println!("simd median {:.3} s", median(simd_times.clone()));
    if std::env::var_os("NOCMP").is_some() {
        return Ok(());
    }
    if std::env::var_os("SIMD_ONLY").is_some() {
        let cpu = setup.expected_electrons_cpu()?;
        let fw = setup.full_well_e;
        let max = cpu
            .iter()
            .zip(&simd)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .fold(0.0, f64::max);
        println!("simd vs reference max {:.2e} FW", max / fw);
        return Ok(());
    }
    let ctx = GpuContext::new()?;
    println!("adapter: {}", ctx.adapter);
    let (warm, warm_tm) = ctx.expected_electrons_timed(&setup)?;
    let mut total = Vec::new();
    let mut parts: Vec<GpuTimings> = Vec::new();
    for _ in 0..gpu_reps {
        let t = Instant::now();
        let (_, tm) = ctx.expected_electrons_timed(&setup)?;
        total.push(t.elapsed().as_secs_f64());
        parts.push(tm);
    }
    let med = |f: fn(&GpuTimings) -> f64| median(parts.iter().map(f).collect());

    let mut cpu_times = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..cpu_reps {
        let t = Instant::now();
        cpu = setup.expected_electrons_cpu()?;
        cpu_times.push(t.elapsed().as_secs_f64());
    }

    println!();
    println!("| stage | time |");
    println!("|---|---|");
    println!("| Setup::new (shared) | {:.3} s |", setup_s);
    println!("| GPU device init (once) | {:.3} s |", ctx.init_s);
    println!(
        "| GPU shader module (once) + pipelines (built in the warm-up, then cached) | {:.3} + {:.3} s |",
        ctx.compile_s, warm_tm.compile_s
    );
    println!(
        "| GPU render, median of {gpu_reps} after 1 warm-up | **{:.3} s** (min {:.3}, max {:.3}) |",
        median(total.clone()),
        total.iter().cloned().fold(f64::MAX, f64::min),
        total.iter().cloned().fold(0.0, f64::max)
    );
    println!(
        "| · tile records (CPU, f64) | {:.3} s |",
        med(|t| t.tiles_s)
    );
    println!("| · uploads | {:.3} s |", med(|t| t.upload_s));
    println!("| · kernel | {:.3} s |", med(|t| t.kernel_s));
    println!("| · readback | {:.3} s |", med(|t| t.readback_s));
    println!("| · bands | {} |", parts[0].bands);
    let [z, f, g] = parts[0].tiles;
    let n = (z + f + g).max(1) as f64;
    println!(
        "| · 8×8 tiles zero / Fourier / general | {z} / {f} / {g} ({:.1} / {:.1} / {:.1} %) |",
        100.0 * z as f64 / n,
        100.0 * f as f64 / n,
        100.0 * g as f64 / n
    );
    if cpu_reps > 0 {
        println!(
            "| CPU reference, median of {cpu_reps} | **{:.3} s** |",
            median(cpu_times.clone())
        );
        println!(
            "| speed-up GPU/CPU | {:.2}× |",
            median(cpu_times) / median(total)
        );
        let fw = setup.full_well_e;
        let (mut max, mut ss) = (0.0f64, 0.0f64);
        for (a, b) in cpu.iter().zip(&warm) {
            let d = (*a as f64 - *b as f64).abs();
            max = max.max(d);
            ss += d * d;
        }
        println!(
            "| full-frame parity max / RMS | {:.2e} / {:.2e} of full well |",
            max / fw,
            (ss / cpu.len() as f64).sqrt() / fw
        );
    }
    Ok(())
}
