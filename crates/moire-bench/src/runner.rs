//! Running jobs: render in-process, estimate with every estimator, score, and append whole rows
//! to `results.csv` so a killed run resumes without redoing or losing finished photos.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use moire_model::Scene;
use moire_pose::{BranchRule, EstimateOptions, Mode};

use crate::BenchError;
use crate::plan::Job;
use crate::score::{Errors, score};

/// How an estimator works.
#[derive(Debug, Clone)]
pub enum Method {
    /// A moiré estimator (`moire-pose`) with these options.
    Moire(EstimateOptions),
    /// Checkerboard + PnP ([`crate::baselines`]); applies to photos of `checkerboard` content.
    CheckerboardPnp,
    /// ArUco + PnP ([`crate::aruco`]); applies to photos of `aruco` content.
    ArucoPnp,
    /// A program run per photo ([`crate::external`]).
    External(crate::external::External),
}

/// An estimator under test.
#[derive(Debug, Clone)]
pub struct Estimator {
    /// Name in the results.
    pub name: String,
    /// What it runs.
    pub method: Method,
}

/// Side of the full mode's ROI grid used by the bench, fraction of the short side (the estimator's
/// default is 0.6; the bench renders only the window the estimators read, see [`window_px`]).
pub const FULL_EXTENT_FRAC: f64 = 0.45;

/// The estimators every photo is given.
pub fn estimators() -> Vec<Estimator> {
    let ours = EstimateOptions {
        branch: BranchRule::ColourPhase,
        full_extent_frac: FULL_EXTENT_FRAC,
        ..Default::default()
    };
    vec![
        Estimator {
            name: "paper".into(),
            method: Method::Moire(ours),
        },
        Estimator {
            name: "paper-no-thumbnail".into(),
            method: Method::Moire(EstimateOptions {
                thumbnail: false,
                ..ours
            }),
        },
        Estimator {
            name: "paper-literal".into(),
            method: Method::Moire(EstimateOptions {
                full_extent_frac: FULL_EXTENT_FRAC,
                ..EstimateOptions::paper_literal()
            }),
        },
        Estimator {
            name: "full".into(),
            method: Method::Moire(EstimateOptions {
                mode: Mode::Full,
                ..ours
            }),
        },
        Estimator {
            name: "checkerboard-pnp".into(),
            method: Method::CheckerboardPnp,
        },
        Estimator {
            name: "aruco-pnp".into(),
            method: Method::ArucoPnp,
        },
    ]
}

/// The estimators a plan asks for (all built-in ones when it names none), then its external
/// estimators.
pub fn estimators_of(plan: &crate::PlanSpec) -> Vec<Estimator> {
    estimators()
        .into_iter()
        .filter(|e| plan.estimators.is_empty() || plan.estimators.contains(&e.name))
        .chain(plan.externals.iter().map(|x| Estimator {
            name: x.name.clone(),
            method: Method::External(x.clone()),
        }))
        .collect()
}

/// Side of the checkerboard squares shown, screen pixels, or `None` when the content is not a
/// checkerboard.
pub fn checkerboard_square_px(content: &str) -> Option<u32> {
    match content.split_once(':') {
        None if content == "checkerboard" => Some(64),
        Some(("checkerboard", n)) => n.parse().ok(),
        _ => None,
    }
}

/// The ArUco marker shown, `(id, screen pixels per module)`, or `None` when the content is not
/// `aruco[:ID[:M]]` (parsed as scenes parse it: id 0 and 48 px per module by default).
pub fn aruco_marker(content: &str) -> Option<(u32, u32)> {
    match moire_model::Content::parse(content, Path::new(".")) {
        Ok(moire_model::Content::Pattern(moire_model::Pattern::Aruco { id, module_px })) => {
            Some((id, module_px))
        }
        _ => None,
    }
}

/// The centred window `[x0, y0, w, h]` the estimators read, for a photo whose moiré at the
/// centre has about `f_m` cycles/px: the centre part (⅓ of the short side) with its POI ROIs,
/// and the full mode's ROI grid, each with half an ROI (16 moiré cycles) around it.
pub fn window_px(size: [u32; 2], period: u32, f_m: f64) -> [u32; 4] {
    let short = size[0].min(size[1]) as f64;
    // At least 128 px, unless the photo is too small for that (a cropped sensor).
    let roi = (16.0 / f_m.max(1e-3)).clamp(128f64.min(short / 3.0), short / 3.0);
    let need = (short / 3.0 + roi).max(FULL_EXTENT_FRAC * short + roi) * 1.05;
    let side = (need.min(short) as u32 / (2 * period)) * 2 * period;
    let x0 = ((size[0] - side) / 2 / period) * period;
    let y0 = ((size[1] - side) / 2 / period) * period;
    [x0, y0, side, side]
}

/// One scored estimate, a row of `results.csv`.
#[derive(Debug, Clone)]
pub struct Row {
    /// The photo.
    pub job: Job,
    /// Estimator name.
    pub estimator: String,
    /// `None` on success, else the estimator's error.
    pub failure: Option<String>,
    /// The estimator does not apply to this photo (e.g. a board baseline without a board).
    pub skipped: bool,
    /// Errors when it succeeded.
    pub errors: Option<Errors>,
    /// Estimated distance, mm.
    pub est_distance_mm: f64,
    /// The estimator's standard error of the centre distance (Cramér–Rao-style floor), mm.
    pub sigma_distance_mm: f64,
    /// RMS misfit of the estimator's model of the moiré field, cycles/px: full mode's fit
    /// residual, paper mode's POI check; `NaN` where the estimator reports none.
    pub fit_residual_cyc_per_px: f64,
    /// Estimator wall time, ms.
    pub time_ms: f64,
    /// Render wall time of the photo, s.
    pub render_s: f64,
    /// The faster of the two raster moiré vectors at the image centre (truth), cycles/px:
    /// the frequency an estimator must resolve ([`moire_model::Truth::moire_vectors_cpp`]).
    pub truth_moire_cpp: f64,
    /// What chose the moiré estimators' reading of the centre
    /// ([`moire_pose::Decision`], snake_case), with `+poi` where the POI check then replaced
    /// it; empty for other estimators and for refusals. The full mode starts from this
    /// reading and may move it by its field fit.
    pub branch_decision: String,
    /// Distance of that centre reading, mm (`NaN` where there is none): against
    /// `est_distance_mm` it shows how far the full mode's field fit moved it.
    pub centre_reading_mm: f64,
    /// That centre reading's CFA-only colour phase error, degrees (`NaN` where it has no
    /// CFA-only feature): what `colour_identity` judges (limit `max_identity_error_deg`).
    pub identity_deg: f64,
}

/// The `branch_decision` column of a moiré estimate: the decision's snake_case name, `+poi`
/// where the POI check replaced the reading it chose.
fn branch_decision(b: &moire_pose::diagnostics::BranchReport) -> String {
    let name = serde_json::to_value(b.decided_by)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    if b.poi_override.is_some() {
        format!("{name}+poi")
    } else {
        name
    }
}

/// The centre reading a moiré estimate went on with.
fn chosen(
    b: &moire_pose::diagnostics::BranchReport,
) -> Option<&moire_pose::diagnostics::BranchCandidate> {
    b.candidates.get(b.chosen)
}

/// CSV header of `results.csv`.
pub const HEADER: &str = "job,sweep,screen,camera,distance_mm,yaw_deg,pitch_deg,roll_deg,content,brightness,seed,overrides,estimator,status,error,est_distance_mm,position_error_mm,error_x_mm,error_y_mm,error_z_mm,error_u_deg,error_v_deg,error_w_deg,mae_deg,distance_error_mm,error_roll_deg,sigma_distance_mm,fit_residual_cyc_per_px,time_ms,render_s,truth_moire_cpp,branch_decision,centre_reading_mm,identity_deg";

impl Row {
    /// The CSV line (no newline). Error texts are quoted with inner quotes doubled.
    pub fn csv(&self) -> String {
        let j = &self.job;
        let f = |v: f64| {
            if v.is_finite() {
                format!("{v:.6}")
            } else {
                String::new()
            }
        };
        let (status, err) = match &self.failure {
            None if self.skipped => ("skipped", String::new()),
            None => ("ok", String::new()),
            Some(e) => (
                "failed",
                format!("\"{}\"", e.replace('"', "\"\"").replace(['\n', '\r'], " ")),
            ),
        };
        let e = self.errors;
        let g = |pick: &dyn Fn(&Errors) -> f64| e.as_ref().map(|x| f(pick(x))).unwrap_or_default();
        let overrides = format!("\"{}\"", j.overrides.join(";").replace('"', "\"\""));
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            j.index,
            j.sweep.name(),
            j.screen,
            j.camera,
            f(j.distance_mm),
            f(j.yaw_deg),
            f(j.pitch_deg),
            f(j.roll_deg),
            j.content,
            f(j.brightness),
            j.seed,
            overrides,
            self.estimator,
            status,
            err,
            f(self.est_distance_mm),
            g(&|x| x.position_mm),
            g(&|x| x.position_xyz_mm[0]),
            g(&|x| x.position_xyz_mm[1]),
            g(&|x| x.position_xyz_mm[2]),
            g(&|x| x.axis_deg[0]),
            g(&|x| x.axis_deg[1]),
            g(&|x| x.axis_deg[2]),
            g(&|x| x.mae_deg),
            g(&|x| x.distance_mm),
            g(&|x| x.roll_deg),
            f(self.sigma_distance_mm),
            f(self.fit_residual_cyc_per_px),
            f(self.time_ms),
            f(self.render_s),
            f(self.truth_moire_cpp),
            self.branch_decision,
            f(self.centre_reading_mm),
            f(self.identity_deg)
        )
    }
}

/// The scene of a job.
///
/// # Errors
/// [`BenchError::Scene`] when the job does not make a valid scene.
pub fn scene(job: &Job) -> Result<Scene, BenchError> {
    // The devices as the job's overrides leave them (a `camera.resolution_px` crop changes
    // the photo's size, hence its window).
    let whole = scene_text(job, None)?;
    let (screen, camera) = (&whole.screen, &whole.camera);
    let f_p = camera.output_pitch_um() * 1e-3 * (job.distance_mm - camera.focal_length_mm)
        / (screen.lattice_pitch_um() * 1e-3 * camera.focal_length_mm);
    let period = camera.cfa_period_px();
    let f_m = screen.lattice_fundamental_norm() * (f_p - 1.0 / period as f64).abs();
    let window = window_px(camera.output_size_px(), period, f_m);
    scene_text(job, Some(window))
}

/// The job's scene, rendered over `window` (`None`: the whole photo).
fn scene_text(job: &Job, window: Option<[u32; 4]>) -> Result<Scene, BenchError> {
    let render = window
        .map(|[x0, y0, w, h]| format!("[render]\nwindow_px = [{x0}, {y0}, {w}, {h}]\n"))
        .unwrap_or_default();
    let text = format!(
        "seed = {seed}\n[screen]\nid = \"{s}\"\ncontent = \"{content}\"\nbrightness = {b}\n[camera]\nid = \"{c}\"\n[pose]\ndistance_mm = {d}\nyaw_deg = {yaw}\npitch_deg = {pitch}\nroll_deg = {roll}\n[sensor]\nnoise = true\n{render}",
        seed = job.seed,
        s = job.screen,
        content = job.content,
        b = job.brightness,
        c = job.camera,
        d = job.distance_mm,
        yaw = job.yaw_deg,
        pitch = job.pitch_deg,
        roll = job.roll_deg,
    );
    Scene::from_toml(
        &text,
        &format!("bench job {}", job.index),
        Path::new("."),
        &job.overrides,
    )
    .map_err(|source| BenchError::Scene {
        job: job.index,
        source,
    })
}

/// A bench photo: the job's scene, the delivered image (the rendered window in a black frame
/// of the camera's full size) and its truth.
pub struct BenchPhoto {
    /// The scene rendered.
    pub scene: Scene,
    /// The photo the estimators see, full camera size.
    pub image: image::RgbImage,
    /// Ground truth, with `image_size` that of `image`.
    pub truth: moire_model::Truth,
    /// Render wall time, s.
    pub render_s: f64,
}

/// How the bench renders its photos.
#[derive(Debug, Clone, Copy)]
pub enum Render<'a> {
    /// The f64 CPU reference (slow; `moire bench --cpu`).
    Reference,
    /// The f32 tile kernel on the CPU cores.
    Simd,
    /// The wgpu twin on this context.
    Gpu(&'a moire_render::GpuContext),
}

/// Renders a job as the bench does (on the GPU context when given, else the simd backend).
///
/// # Errors
/// [`BenchError::Scene`], [`BenchError::Render`].
pub fn photo(job: &Job, gpu: Option<&moire_render::GpuContext>) -> Result<BenchPhoto, BenchError> {
    photo_with(job, gpu.map_or(Render::Simd, Render::Gpu))
}

/// Renders a job as the bench does, on the given backend.
///
/// # Errors
/// [`BenchError::Scene`], [`BenchError::Render`].
pub fn photo_with(job: &Job, how: Render<'_>) -> Result<BenchPhoto, BenchError> {
    let sc = scene(job)?;
    let t0 = Instant::now();
    let photo = match how {
        Render::Gpu(ctx) => moire_render::render_with(&sc, ctx),
        Render::Simd => moire_render::render(&sc, moire_render::Backend::Simd),
        Render::Reference => moire_render::render(&sc, moire_render::Backend::Cpu),
    }
    .map_err(|source| BenchError::Render {
        job: job.index,
        source,
    })?;
    let render_s = t0.elapsed().as_secs_f64();
    // Place the window in a black frame of the camera's full size: the estimator works on the
    // delivered photo, and reads only the window's pixels.
    let [w, h] = sc.camera.output_size_px();
    let [x0, y0, ww, wh] = photo.truth.window_px;
    let mut img = image::RgbImage::new(w, h);
    let rgb = photo.rgb().map_err(|source| BenchError::Render {
        job: job.index,
        source,
    })?;
    for y in 0..wh {
        let src = &rgb[(y * ww * 3) as usize..((y + 1) * ww * 3) as usize];
        let row = (y0 + y) as usize * w as usize * 3 + x0 as usize * 3;
        img.as_mut()[row..row + src.len()].copy_from_slice(src);
    }
    let mut truth = photo.truth;
    truth.image_size = [w, h];
    Ok(BenchPhoto {
        scene: sc,
        image: img,
        truth,
        render_s,
    })
}

/// Renders a job and runs every estimator on it. Estimator failures are rows, not errors.
///
/// # Errors
/// [`BenchError::Render`] when the photo cannot be rendered.
pub fn run_job(job: &Job, how: Render<'_>, est: &[Estimator]) -> Result<Vec<Row>, BenchError> {
    let BenchPhoto {
        scene: sc,
        image: img,
        truth,
        render_s,
    } = photo_with(job, how)?;
    let truth_moire_cpp = truth.centre_moire_cpp();
    // The estimators are independent: run them side by side, each on a thread of its own
    // whatever `--jobs` is (their times are then measured under that load, as on a phone
    // running other work).
    let one = |e: &Estimator| -> Row {
        let t = Instant::now();
        let blank = |skipped: bool, failure: Option<String>, time_ms: f64| Row {
            job: job.clone(),
            estimator: e.name.clone(),
            failure,
            skipped,
            errors: None,
            est_distance_mm: f64::NAN,
            sigma_distance_mm: f64::NAN,
            fit_residual_cyc_per_px: f64::NAN,
            time_ms,
            render_s,
            truth_moire_cpp,
            branch_decision: String::new(),
            centre_reading_mm: f64::NAN,
            identity_deg: f64::NAN,
        };
        // A board or marker baseline: skipped when the photo does not show its target.
        let baseline = |r: Option<Result<crate::baselines::BaselinePose, String>>| match r {
            None => blank(true, None, 0.0),
            Some(Ok(p)) => Row {
                errors: Some(score(p.position_mm, &p.axes, p.distance_mm, &truth)),
                est_distance_mm: p.distance_mm,
                ..blank(false, None, t.elapsed().as_secs_f64() * 1e3)
            },
            Some(Err(err)) => blank(false, Some(err), t.elapsed().as_secs_f64() * 1e3),
        };
        match &e.method {
            Method::Moire(options) => {
                match moire_pose::estimate(&img, &sc.camera, &sc.screen, options) {
                    Ok(p) => {
                        let centre = chosen(&p.diagnostics.branch);
                        Row {
                            errors: Some(score(p.position_mm, &p.axes, p.distance_mm, &truth)),
                            est_distance_mm: p.distance_mm,
                            sigma_distance_mm: p.sigma_distance_mm,
                            fit_residual_cyc_per_px: p
                                .diagnostics
                                .full
                                .as_ref()
                                .map_or(p.diagnostics.poi_residual_cyc_per_px, |f| {
                                    f.residual_rms_cyc_per_px
                                }),
                            branch_decision: branch_decision(&p.diagnostics.branch),
                            centre_reading_mm: centre.map_or(f64::NAN, |c| c.distance_mm),
                            identity_deg: centre.map_or(f64::NAN, |c| c.identity_phase_error_deg),
                            ..blank(false, None, t.elapsed().as_secs_f64() * 1e3)
                        }
                    }
                    // The check that refused leads the text (`check: message`), for the
                    // report's refusal counts.
                    Err(err) => blank(
                        false,
                        Some(format!("{}: {err}", err.check())),
                        t.elapsed().as_secs_f64() * 1e3,
                    ),
                }
            }
            Method::CheckerboardPnp => baseline(
                checkerboard_square_px(&job.content)
                    .map(|n| crate::baselines::checkerboard_pnp(&img, &sc.camera, &sc.screen, n)),
            ),
            Method::ArucoPnp => baseline(
                aruco_marker(&job.content)
                    .map(|(id, m)| crate::aruco::aruco_pnp(&img, &sc.camera, &sc.screen, id, m)),
            ),
            Method::External(x) => {
                let work = std::env::temp_dir().join(format!(
                    "moire-external-{}-{}-{}",
                    std::process::id(),
                    job.index,
                    x.name
                ));
                let r = crate::external::run(x, &work, &img, &sc.camera, &sc.screen, &job.content);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                match r {
                    Ok(crate::external::Answer::Pose {
                        position_mm,
                        axes,
                        distance_mm,
                        sigma_distance_mm,
                    }) => Row {
                        errors: Some(score(position_mm, &axes, distance_mm, &truth)),
                        est_distance_mm: distance_mm,
                        sigma_distance_mm,
                        ..blank(false, None, ms)
                    },
                    Ok(crate::external::Answer::Skipped(_)) => blank(true, None, ms),
                    Err(reason) => blank(false, Some(reason), ms),
                }
            }
        }
    };
    let rows = std::thread::scope(|scope| {
        let handles: Vec<_> = est.iter().map(|e| scope.spawn(move || one(e))).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    Ok(rows)
}

/// `results.csv` opened for appending whole rows, after dropping any torn tail of a killed run.
pub struct ResultsFile {
    file: std::fs::File,
    path: std::path::PathBuf,
}

impl ResultsFile {
    /// Opens (or creates) `path`, returning the file and the job indices already complete
    /// (all `n_estimators` rows present). Incomplete jobs' rows and a torn last line are removed
    /// by rewriting the file under a temporary name and renaming it.
    ///
    /// # Errors
    /// [`BenchError::Io`].
    pub fn open(
        path: &Path,
        n_estimators: usize,
    ) -> Result<(ResultsFile, std::collections::BTreeSet<usize>), BenchError> {
        let io = crate::io(path);
        let text = std::fs::read_to_string(path).unwrap_or_default();
        let mut lines: Vec<&str> = text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n'))
            .map(|l| l.trim_end_matches('\n'))
            .collect();
        if lines.first() != Some(&HEADER) {
            lines.clear();
        } else {
            lines.remove(0);
        }
        let mut count = std::collections::BTreeMap::<usize, usize>::new();
        for l in &lines {
            if let Some(j) = l.split(',').next().and_then(|s| s.parse::<usize>().ok()) {
                *count.entry(j).or_default() += 1;
            }
        }
        let done: std::collections::BTreeSet<usize> = count
            .iter()
            .filter(|(_, n)| **n == n_estimators)
            .map(|(j, _)| *j)
            .collect();
        let mut keep = String::from(HEADER);
        keep.push('\n');
        for l in &lines {
            if l.split(',')
                .next()
                .and_then(|s| s.parse::<usize>().ok())
                .is_some_and(|j| done.contains(&j))
            {
                keep.push_str(l);
                keep.push('\n');
            }
        }
        crate::write_atomic(path, keep.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io)?;
        Ok((
            ResultsFile {
                file,
                path: path.to_path_buf(),
            },
            done,
        ))
    }

    /// Appends all rows of one job in a single write and syncs it to disk.
    ///
    /// # Errors
    /// [`BenchError::Io`].
    pub fn append(&mut self, rows: &[Row]) -> Result<(), BenchError> {
        let mut buf = String::new();
        for r in rows {
            buf.push_str(&r.csv());
            buf.push('\n');
        }
        self.file
            .write_all(buf.as_bytes())
            .and_then(|_| self.file.sync_data())
            .map_err(crate::io(&self.path))
    }
}
