//! Times `moire_dataset::run` (the `## Datasets` figures of docs/performance.md).
//!
//!     cargo run --release -p moire-dataset --example dataset_bench -- SPEC.toml OUT [jobs] [cpu|gpu] [K/N]
//!
//! Prints one line: photos, seconds, seconds per photo, photos per hour.

use std::path::Path;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 3 {
        eprintln!("usage: dataset_bench SPEC.toml OUT [jobs] [cpu|gpu] [K/N]");
        std::process::exit(2);
    }
    let spec = moire_dataset::Spec::load(Path::new(&a[1])).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let jobs = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let backend = match a.get(4).map(String::as_str) {
        Some("cpu") => moire_dataset::BackendChoice::Cpu,
        Some("simd") => moire_dataset::BackendChoice::Simd,
        Some("gpu") => moire_dataset::BackendChoice::Gpu,
        _ => moire_dataset::BackendChoice::Auto,
    };
    let shard = a.get(5).and_then(|s| {
        let (k, n) = s.split_once('/')?;
        Some((k.parse().ok()?, n.parse().ok()?))
    });
    let _ = std::fs::remove_dir_all(&a[2]);
    let t0 = std::time::Instant::now();
    let s = moire_dataset::run(
        &spec,
        Path::new(&a[2]),
        &moire_dataset::Options {
            shard,
            jobs,
            backend,
            progress: false,
            stop_after: None,
        },
    )
    .unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let t = t0.elapsed().as_secs_f64();
    println!(
        "photos {} jobs {jobs} shard {:?} backend {:?}: {t:.2} s, {:.3} s/photo, {:.0} photos/h",
        s.rendered,
        shard,
        backend,
        t / s.rendered.max(1) as f64,
        s.rendered as f64 * 3600.0 / t
    );
}
