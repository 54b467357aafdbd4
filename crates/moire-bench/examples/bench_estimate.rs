//! Estimator speed per photo and mode (the figures of `docs/performance.md`; run by
//! `cargo xtask bench`).
//!
//! For S1 on C1 (12 MP), C5 (Quad Bayer binned, 27 MP) and C6 (Quad Bayer, 48 MP), one photo of
//! the bench's quick plan per pair (far side, the bench's window in a black full frame, GPU
//! render when an adapter exists), each moiré mode timed `REPEATS` times on one thread with the
//! image in memory; the median is printed with the estimate's distance error. Then the same
//! photo's PNG and JPEG decode times, and the throughput of two threads estimating side by side.
//!
//! Environment:
//! * `MOIRE_BENCH_PHOTOS=DIR`: keep the rendered photos (PNG + truth JSON) in `DIR` and reuse
//!   them on the next run, so that a profile or a before/after comparison times the estimator
//!   only, on identical pixels.
//! * `MOIRE_BENCH_PAIRS=C1,C6`: the cameras to run (default C1, C5, C6).
//! * `MOIRE_BENCH_REPEATS=N`: repeats per mode (default 3).
use std::path::PathBuf;
use std::time::Instant;

const REPEATS: usize = 3;

/// One photo with what the estimator needs to score it.
struct Photo {
    label: String,
    image: image::RgbImage,
    camera: moire_model::Camera,
    screen: moire_model::Screen,
    truth_distance_mm: f64,
}

fn load_or_render(
    job: &moire_bench::plan::Job,
    ctx: Option<&moire_render::GpuContext>,
    cache: Option<&PathBuf>,
) -> Result<Photo, Box<dyn std::error::Error>> {
    let sc = moire_bench::runner::scene(job)?;
    let label = format!("{}:{}", job.screen, job.camera);
    if let Some(dir) = cache {
        let png = dir.join(format!("job{}.png", job.index));
        let json = dir.join(format!("job{}.json", job.index));
        if png.exists() && json.exists() {
            let image = image::open(&png)?.to_rgb8();
            let truth: moire_model::Truth = serde_json::from_slice(&std::fs::read(&json)?)?;
            return Ok(Photo {
                label,
                image,
                camera: sc.camera,
                screen: sc.screen,
                truth_distance_mm: truth.distance_mm,
            });
        }
    }
    let photo = moire_bench::runner::photo(job, ctx)?;
    if let Some(dir) = cache {
        std::fs::create_dir_all(dir)?;
        photo
            .image
            .save(dir.join(format!("job{}.png", job.index)))?;
        std::fs::write(
            dir.join(format!("job{}.json", job.index)),
            serde_json::to_vec(&photo.truth)?,
        )?;
    }
    Ok(Photo {
        label,
        image: photo.image,
        camera: photo.scene.camera,
        screen: photo.scene.screen,
        truth_distance_mm: photo.truth.distance_mm,
    })
}

/// The options the bench runs each mode with.
fn options(mode: moire_pose::Mode) -> moire_pose::EstimateOptions {
    moire_pose::EstimateOptions {
        mode,
        branch: moire_pose::BranchRule::ColourPhase,
        full_extent_frac: moire_bench::runner::FULL_EXTENT_FRAC,
        ..Default::default()
    }
}

/// A reusable estimator for one photo's devices and one mode: `run` estimates the distance, mm.
struct Runner<'a> {
    photo: &'a Photo,
    est: moire_pose::Estimator,
}

impl<'a> Runner<'a> {
    fn new(photo: &'a Photo, mode: moire_pose::Mode) -> Self {
        let est = moire_pose::Estimator::new(&photo.camera, &photo.screen, &options(mode))
            .expect("valid devices and options");
        Runner { photo, est }
    }

    fn run(&mut self) -> Option<f64> {
        let view = moire_pose::ImageView::from_rgb8(&self.photo.image);
        self.est.estimate(&view).ok().map(|p| p.distance_mm)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cache = std::env::var_os("MOIRE_BENCH_PHOTOS").map(PathBuf::from);
    let cameras: Vec<String> = std::env::var("MOIRE_BENCH_PAIRS")
        .unwrap_or_else(|_| "C1,C5,C6".into())
        .split(',')
        .map(str::to_string)
        .collect();
    let repeats: usize = std::env::var("MOIRE_BENCH_REPEATS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(REPEATS);
    let ctx = moire_render::GpuContext::new().ok();
    let mut plan = moire_bench::PlanSpec::quick();
    // Both sides per pair, so that every pair's second photo is its far-side one.
    plan.alternate_sides = false;
    plan.pairs = ["C1", "C5", "C6"]
        .iter()
        .map(|c| ("S1".to_string(), c.to_string()))
        .collect();
    let jobs = moire_bench::plan::jobs(&plan)?;
    let mut photos = Vec::new();
    for job in jobs.iter().skip(1).step_by(2) {
        if cameras.contains(&job.camera) {
            photos.push(load_or_render(job, ctx.as_ref(), cache.as_ref())?);
        }
    }
    println!(
        "| pair | photo (px) | mode | median ms, 1 thread | ms per photo, 2 threads | distance error (mm) |\n|---|---|---|---|---|---|"
    );
    for photo in &photos {
        let (w, h) = photo.image.dimensions();
        for (name, mode) in [
            ("paper", moire_pose::Mode::Paper),
            ("full", moire_pose::Mode::Full),
        ] {
            let mut runner = Runner::new(photo, mode);
            let mut ms = Vec::new();
            let mut err = f64::NAN;
            for _ in 0..repeats {
                let t = Instant::now();
                let d = runner.run();
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                if let Some(d) = d {
                    err = d - photo.truth_distance_mm;
                }
            }
            // Two threads, each with its own estimator, `repeats` photos each: wall time per photo.
            let t = Instant::now();
            std::thread::scope(|s| {
                for _ in 0..2 {
                    s.spawn(|| {
                        let mut r = Runner::new(photo, mode);
                        for _ in 0..repeats {
                            r.run();
                        }
                    });
                }
            });
            let two_ms = t.elapsed().as_secs_f64() * 1e3 / (2 * repeats) as f64;
            println!(
                "| {} | {w}×{h} | {name} | {:.0} | {two_ms:.0} | {err:+.3} |",
                photo.label,
                median(ms),
            );
        }
    }
    println!(
        "\n| pair | photo (px) | PNG bytes | PNG decode ms | JPEG q92 bytes | JPEG decode ms |\n|---|---|---|---|---|---|"
    );
    for photo in &photos {
        let (w, h) = photo.image.dimensions();
        let mut png = Vec::new();
        photo
            .image
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 92)
            .encode_image(&photo.image)?;
        let time = |bytes: &[u8]| -> Result<f64, Box<dyn std::error::Error>> {
            let mut ms = Vec::new();
            for _ in 0..repeats {
                let t = Instant::now();
                let img = moire_pose::decode_photo(bytes)?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(img);
            }
            Ok(median(ms))
        };
        println!(
            "| {} | {w}×{h} | {} | {:.0} | {} | {:.0} |",
            photo.label,
            png.len(),
            time(&png)?,
            jpeg.len(),
            time(&jpeg)?
        );
    }
    Ok(())
}
