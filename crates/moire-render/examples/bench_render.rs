//! Times the integral of the default 12 MP scene on every backend in one run: the simd tile
//! kernel, the wgpu kernel (when a Vulkan adapter exists) and the f64 CPU reference, and
//! compares the fast backends' expected electrons with the reference's.
//!
//! `cargo run --release -p moire-render --example bench_render -- [REPS] [CPU_REPS] [scene overrides…]`
//! (defaults 5 and 1; `CPU_REPS = 0` skips the reference and the comparison). simd and GPU: the
//! median of `REPS` after one warm-up (which builds the GPU's specialised pipelines); the GPU is
//! split into tile records and classification (CPU, f64), uploads, kernel and readback. Part of
//! `cargo xtask bench`; the whole-process stage breakdown is `moire render --timings`.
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

/// Max and RMS |a − b| as fractions of the full well.
fn parity(a: &[f32], b: &[f32], fw: f64) -> (f64, f64) {
    let (mut max, mut ss) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        let d = (*x as f64 - *y as f64).abs();
        max = max.max(d);
        ss += d * d;
    }
    (max / fw, (ss / a.len().max(1) as f64).sqrt() / fw)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = args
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
    println!("\n| stage | time |\n|---|---|");
    println!("| Setup::new (shared) | {setup_s:.3} s |");

    let (simd, st) = moire_render::spectral::expected_electrons_timed(&setup)?;
    let mut simd_s = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        moire_render::spectral::expected_electrons(&setup)?;
        simd_s.push(t.elapsed().as_secs_f64());
    }
    println!(
        "| simd, median of {reps} after 1 warm-up | **{:.3} s** (min {:.3}) |",
        median(simd_s.clone()),
        simd_s.iter().cloned().fold(f64::MAX, f64::min)
    );
    let [z, f, g] = st.tiles;
    let n = (z + f + g).max(1) as f64;
    println!(
        "| · 8×8 tiles zero / Fourier / general | {z} / {f} / {g} ({:.1} / {:.1} / {:.1} %) |",
        100.0 * z as f64 / n,
        100.0 * f as f64 / n,
        100.0 * g as f64 / n
    );
    println!(
        "| · harmonics / gradients kept per Fourier tile and colour | {:.1} / {:.1} |",
        st.harmonics[0] as f64 / (3.0 * f.max(1) as f64),
        st.harmonics[1] as f64 / (3.0 * f.max(1) as f64)
    );
    println!(
        "| · general-tile pixels by harmonics / reference / zero | {:?} |",
        st.general_pixels
    );

    let gpu = match GpuContext::new() {
        Ok(ctx) => {
            println!("| GPU adapter | {} |", ctx.adapter);
            let (e, warm) = ctx.expected_electrons_timed(&setup)?;
            let mut total = Vec::new();
            let mut parts: Vec<GpuTimings> = Vec::new();
            for _ in 0..reps {
                let t = Instant::now();
                let (_, tm) = ctx.expected_electrons_timed(&setup)?;
                total.push(t.elapsed().as_secs_f64());
                parts.push(tm);
            }
            let med = |f: fn(&GpuTimings) -> f64| median(parts.iter().map(f).collect());
            println!(
                "| GPU device init, shader module (once) | {:.3} + {:.3} s |",
                ctx.init_s, ctx.compile_s
            );
            println!(
                "| GPU pipelines (built in the warm-up) | {:.3} s |",
                warm.compile_s
            );
            println!(
                "| GPU, median of {reps} after 1 warm-up | **{:.3} s** |",
                median(total)
            );
            println!(
                "| · tile records (CPU, f64) / uploads / kernel / readback | {:.3} / {:.3} / {:.3} / {:.3} s |",
                med(|t| t.tiles_s),
                med(|t| t.upload_s),
                med(|t| t.kernel_s),
                med(|t| t.readback_s)
            );
            Some(e)
        }
        Err(e) => {
            println!("| GPU | skipped: {e} |");
            None
        }
    };

    if cpu_reps > 0 {
        let mut cpu_s = Vec::new();
        let mut cpu = Vec::new();
        for _ in 0..cpu_reps {
            let t = Instant::now();
            cpu = setup.expected_electrons_cpu()?;
            cpu_s.push(t.elapsed().as_secs_f64());
        }
        let ref_s = median(cpu_s);
        println!("| CPU reference, median of {cpu_reps} | **{ref_s:.3} s** |");
        let fw = setup.full_well_e;
        let (m, r) = parity(&simd, &cpu, fw);
        println!("| simd vs reference, max / RMS | {m:.2e} / {r:.2e} of full well |");
        if let Some(g) = &gpu {
            let (m, r) = parity(g, &cpu, fw);
            println!("| GPU vs reference, max / RMS | {m:.2e} / {r:.2e} of full well |");
        }
    }
    Ok(())
}
