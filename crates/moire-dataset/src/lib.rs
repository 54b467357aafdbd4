//! # moire-dataset
//!
//! Synthetic moiré datasets at scale: a dataset spec (TOML) samples device pairs, distances,
//! tilts, contents and any scene key per photo from (master seed, photo index) alone; `run`
//! renders a BOP-style layout with a checksummed manifest, resumes after being killed, and
//! renders one shard of a job array; `merge` joins shards; `verify` re-checks every file;
//! [`Reader`] reads the photos back.
//! The layout and the resume protocol are documented in `docs/datasets.md`.
//!
//! # Example
//! ```no_run
//! let spec = moire_dataset::Spec::load(std::path::Path::new("spec.toml")).unwrap();
//! let opts = moire_dataset::Options::default();
//! moire_dataset::run(&spec, std::path::Path::new("out"), &opts).unwrap();
//! ```
#![deny(missing_docs)]

pub mod cli;
pub mod plan;
pub mod reader;
pub mod spec;
pub mod store;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use moire_model::ModelError;
use moire_render::{GpuContext, Photo, RenderError};
use serde::{Deserialize, Serialize};

pub use plan::{PhotoParams, SPLITS, build_scene};
pub use reader::{Reader, Sample};
pub use spec::Spec;
pub use store::{Entry, FileEntry, Gt, sha256_hex};

use store::{TMP_PREFIX, io_err, join, sync_dir, write_atomic};

/// Why a dataset command failed.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The spec is wrong (names file, key, line and column).
    #[error(transparent)]
    Spec(#[from] ModelError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// A photo failed to render.
    #[error("photo {index}: {source}")]
    Render {
        /// Photo index.
        index: u64,
        /// Why.
        #[source]
        source: RenderError,
    },
    /// The output folder belongs to another dataset, shard or backend.
    #[error("{0}")]
    Mismatch(String),
    /// Shards cannot be merged.
    #[error("merge: {0}")]
    Merge(String),
    /// A file of a dataset is not what its manifest says.
    #[error("{0}")]
    Invalid(String),
}

/// Which renderer backend a dataset uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BackendChoice {
    /// The f64 CPU reference.
    Cpu,
    /// The f32 tile kernel on the CPU cores (`moire_render::Backend::Simd`).
    Simd,
    /// The wgpu twin (fails without a Vulkan adapter).
    Gpu,
    /// GPU on a hardware Vulkan adapter, else simd.
    #[default]
    Auto,
}

/// How to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// `(K, N)`: render only photos whose index ≡ K (mod N).
    pub shard: Option<(u64, u64)>,
    /// Photos rendered concurrently.
    pub jobs: usize,
    /// Backend.
    pub backend: BackendChoice,
    /// Print progress on stderr.
    pub progress: bool,
    /// Stop (as if killed, without finishing the dataset) after this many photos of this run
    /// (tests of the resume path).
    pub stop_after: Option<usize>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            shard: None,
            jobs: 1,
            backend: BackendChoice::Auto,
            progress: false,
            stop_after: None,
        }
    }
}

/// `dataset.json`: what a dataset folder holds. Written at the start of a run; a restart with
/// another spec, shard or backend is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Layout version.
    pub format: String,
    /// SHA-256 of the spec file's bytes (a copy is `spec.toml`).
    pub spec_sha256: String,
    /// Photos in the whole dataset.
    pub count: u64,
    /// Master seed.
    pub seed: u64,
    /// `cpu` or `gpu` (the two differ in the last bits, so datasets record which).
    pub backend: String,
    /// `[K, N]` for one shard, `null` for a whole dataset.
    pub shard: Option<[u64; 2]>,
}

/// Layout version written to `dataset.json`.
pub const FORMAT: &str = "moire-dataset/1 (BOP scene per split)";

impl DatasetInfo {
    fn bytes(&self) -> Vec<u8> {
        let mut b = serde_json::to_vec_pretty(self).unwrap_or_default();
        b.push(b'\n');
        b
    }

    /// Whether photo `index` belongs to this folder.
    pub fn owns(&self, index: u64) -> bool {
        match self.shard {
            None => index < self.count,
            Some([k, n]) => index < self.count && index % n == k,
        }
    }

    /// `DIR/dataset.json`, or `None` when the folder has none.
    ///
    /// # Errors
    /// I/O errors and an unparseable file, naming it.
    pub fn read(dir: &Path) -> Result<Option<DatasetInfo>, DatasetError> {
        let p = dir.join("dataset.json");
        match std::fs::read(&p) {
            Ok(b) => serde_json::from_slice(&b)
                .map(Some)
                .map_err(|e| DatasetError::Invalid(format!("{}: {e}", p.display()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&p)(e)),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Summary {
    /// Photos this folder holds now.
    pub photos: usize,
    /// Photos rendered by this run.
    pub rendered: usize,
    /// Photos kept from an earlier, interrupted run.
    pub kept: usize,
    /// Photos per split.
    pub splits: BTreeMap<String, usize>,
    /// Whether the dataset (or shard) is complete and finalised.
    pub complete: bool,
}

enum Renderer {
    Cpu,
    Simd,
    Gpu(GpuContext),
}

impl Renderer {
    fn new(b: BackendChoice) -> Result<Renderer, DatasetError> {
        let gpu = || GpuContext::new().map_err(|source| DatasetError::Render { index: 0, source });
        match b {
            BackendChoice::Cpu => Ok(Renderer::Cpu),
            BackendChoice::Simd => Ok(Renderer::Simd),
            BackendChoice::Gpu => Ok(Renderer::Gpu(gpu()?)),
            BackendChoice::Auto => match moire_render::Backend::Auto.resolve() {
                moire_render::Backend::Gpu => Ok(Renderer::Gpu(gpu()?)),
                _ => Ok(Renderer::Simd),
            },
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Renderer::Cpu => "cpu",
            Renderer::Simd => "simd",
            Renderer::Gpu(_) => "gpu",
        }
    }

    fn render(&self, scene: &moire_model::Scene) -> Result<Photo, RenderError> {
        match self {
            Renderer::Cpu => moire_render::render(scene, moire_render::Backend::Cpu),
            Renderer::Simd => moire_render::render(scene, moire_render::Backend::Simd),
            Renderer::Gpu(ctx) => moire_render::render_with(scene, ctx),
        }
    }
}

/// The files of one photo, as `(path relative to the dataset folder, bytes)`: the photo in
/// each photo format, the raw in each raw format, and `truth.json`. New formats (JPEG, DNG, BOP
/// extras) are one more push here.
pub fn photo_files(
    spec: &Spec,
    params: &PhotoParams,
    photo: &Photo,
) -> Result<Vec<(String, Vec<u8>)>, DatasetError> {
    let [w, h] = photo.truth.image_size;
    let stem = params.stem();
    let split = params.split;
    let enc = |what: &str, r: Result<Vec<u8>, String>| {
        r.map_err(|reason| DatasetError::Render {
            index: params.index,
            source: RenderError::Encode {
                path: what.into(),
                reason,
            },
        })
    };
    let mut out = Vec::new();
    for f in &spec.output.photo {
        if f == "png" {
            let rgb = photo.rgb().map_err(|source| DatasetError::Render {
                index: params.index,
                source,
            })?;
            let b = enc("photo", moire_render::output::encode_png_rgb8(rgb, w, h))?;
            out.push((format!("{split}/rgb/{stem}.png"), b));
        } else if f == "jpeg" {
            let b = photo
                .jpeg
                .clone()
                .ok_or_else(|| "the scene rendered no JPEG".to_string());
            out.push((format!("{split}/rgb/{stem}.jpg"), enc("photo.jpg", b)?));
        }
    }
    for f in &spec.output.raw {
        if f == "png" {
            let b = enc(
                "raw",
                moire_render::output::encode_png_l16(&photo.raw_dn, w, h),
            )?;
            out.push((format!("{split}/raw/{stem}.png"), b));
        } else if f == "dng" {
            let b =
                moire_render::dng::encode(&photo.raw_dn, &moire_render::output::dng_info(photo));
            out.push((format!("{split}/raw/{stem}.dng"), b));
        }
    }
    let mut truth = serde_json::to_vec_pretty(&photo.truth).map_err(|e| DatasetError::Render {
        index: params.index,
        source: RenderError::Encode {
            path: "truth.json".into(),
            reason: e.to_string(),
        },
    })?;
    truth.push(b'\n');
    out.push((format!("{split}/truth/{stem}.json"), truth));
    Ok(out)
}

fn gt_of(photo: &Photo) -> Gt {
    let t = &photo.truth;
    let flat = |m: [[f64; 3]; 3]| {
        let mut o = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                o[3 * r + c] = m[r][c];
            }
        }
        o
    };
    Gt {
        cam_K: flat(t.K),
        cam_R_m2c: flat(t.R_w2c),
        cam_t_m2c: t.t_w2c_mm,
        image_size: t.image_size,
    }
}

/// Indices of the photos a folder with `info` must hold.
pub fn planned(info: &DatasetInfo) -> Vec<u64> {
    match info.shard {
        None => (0..info.count).collect(),
        Some([k, n]) => (k..info.count).step_by(n as usize).collect(),
    }
}

fn remove_temps(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            remove_temps(&p);
        } else if name.starts_with(TMP_PREFIX) {
            let _ = std::fs::remove_file(&p);
        }
    }
}

/// Checks that the folder's recorded dataset is this one, or records it.
fn claim(dir: &Path, spec: &Spec, info: &DatasetInfo) -> Result<(), DatasetError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    match DatasetInfo::read(dir)? {
        Some(old) if old == *info => {}
        Some(old) => {
            let what = if old.spec_sha256 != info.spec_sha256 {
                "another spec".to_string()
            } else if old.shard != info.shard {
                format!("shard {:?} (this run: {:?})", old.shard, info.shard)
            } else if old.backend != info.backend {
                format!(
                    "the {} backend (this run: {}; their bytes differ)",
                    old.backend, info.backend
                )
            } else {
                "other settings".into()
            };
            return Err(DatasetError::Mismatch(format!(
                "{} holds a dataset made with {what}; use a new --out folder",
                dir.display()
            )));
        }
        None => {
            write_atomic(&dir.join("spec.toml"), spec.text.as_bytes())?;
            write_atomic(&dir.join("dataset.json"), &info.bytes())?;
            sync_dir(dir)?;
        }
    }
    Ok(())
}

/// Renders (the shard of) a dataset into `dir`, resuming whatever an interrupted run with the
/// same arguments left there.
///
/// Protocol: every file is written under a temporary name, fsynced and renamed; the folder is
/// fsynced; only then is the photo's manifest line appended (one `write`, fsynced). A restart
/// drops a torn or unparseable manifest line and any photo whose listed files are missing or
/// of the wrong size, removes temporary files, and renders what is missing. When every photo
/// is done, `manifest.jsonl` is rewritten in index order and the per-split `scene_camera.json`
/// and `scene_gt.json` are regenerated from it, so the result is byte-identical to an
/// uninterrupted run.
///
/// # Errors
/// [`DatasetError`]; photos finished before the error are kept for the next run.
pub fn run(spec: &Spec, dir: &Path, opts: &Options) -> Result<Summary, DatasetError> {
    if let Some((k, n)) = opts.shard
        && (n == 0 || k >= n)
    {
        return Err(DatasetError::Mismatch(format!(
            "--shard {k}/{n}: want K/N with 0 ≤ K < N"
        )));
    }
    let renderer = Renderer::new(opts.backend)?;
    let info = DatasetInfo {
        format: FORMAT.into(),
        spec_sha256: sha256_hex(spec.text.as_bytes()),
        count: spec.count,
        seed: spec.seed,
        backend: renderer.name().into(),
        shard: opts.shard.map(|(k, n)| [k, n]),
    };
    claim(dir, spec, &info)?;
    remove_temps(dir);

    // Recover the manifest.
    let mpath = dir.join("manifest.jsonl");
    let (entries, dropped) = store::read_manifest(&mpath)?;
    let mut done: BTreeMap<u64, Entry> = BTreeMap::new();
    let mut changed = dropped;
    for e in entries {
        let ok = info.owns(e.index)
            && !done.contains_key(&e.index)
            && e.files
                .iter()
                .all(|f| std::fs::metadata(join(dir, &f.path)).is_ok_and(|m| m.len() == f.bytes));
        if ok {
            done.insert(e.index, e);
        } else {
            changed = true;
        }
    }
    if changed {
        let kept: Vec<Entry> = done.values().cloned().collect();
        write_atomic(&mpath, &store::manifest_bytes(&kept))?;
        sync_dir(dir)?;
    }
    let kept = done.len();
    let todo: Vec<u64> = planned(&info)
        .into_iter()
        .filter(|i| !done.contains_key(i))
        .collect();

    let manifest = Mutex::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&mpath)
            .map_err(io_err(&mpath))?,
    );
    let finished: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let first_err: Mutex<Option<DatasetError>> = Mutex::new(None);
    let progress = Mutex::new(Progress::new(todo.len(), kept, opts.shard, opts.progress));
    let limit = opts.stop_after.unwrap_or(usize::MAX);
    let jobs = opts.jobs.max(1).min(todo.len().max(1));

    let work = |index: u64| -> Result<Entry, DatasetError> {
        let params = PhotoParams::draw(spec, index);
        let (scene, params) = build_scene(spec, &params)?;
        let photo = renderer
            .render(&scene)
            .map_err(|source| DatasetError::Render { index, source })?;
        let files = photo_files(spec, &params, &photo)?;
        let mut listed = Vec::new();
        let mut dirs = BTreeSet::new();
        for (rel, bytes) in &files {
            let p = join(dir, rel);
            write_atomic(&p, bytes)?;
            if let Some(parent) = p.parent() {
                dirs.insert(parent.to_path_buf());
            }
            listed.push(FileEntry {
                path: rel.clone(),
                bytes: bytes.len() as u64,
                sha256: sha256_hex(bytes),
            });
        }
        for d in &dirs {
            sync_dir(d)?;
        }
        let entry = Entry {
            index,
            split: params.split.into(),
            files: listed,
            gt: gt_of(&photo),
            params: serde_json::to_value(&params).unwrap_or_default(),
        };
        let mut m = manifest.lock().unwrap_or_else(|p| p.into_inner());
        m.write_all(&entry.line())
            .and_then(|()| m.sync_data())
            .map_err(io_err(&mpath))?;
        Ok(entry)
    };

    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    if k >= todo.len() || k >= limit {
                        break;
                    }
                    match work(todo[k]) {
                        Ok(e) => {
                            finished.lock().unwrap_or_else(|p| p.into_inner()).push(e);
                            progress.lock().unwrap_or_else(|p| p.into_inner()).tick();
                        }
                        Err(e) => {
                            stop.store(true, Ordering::SeqCst);
                            let mut fe = first_err.lock().unwrap_or_else(|p| p.into_inner());
                            if fe.is_none() {
                                *fe = Some(e);
                            }
                            break;
                        }
                    }
                }
            });
        }
    });
    progress.lock().unwrap_or_else(|p| p.into_inner()).end();
    if let Some(e) = first_err.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    for e in finished.into_inner().unwrap_or_else(|p| p.into_inner()) {
        done.insert(e.index, e);
    }
    let rendered = done.len() - kept;
    let complete = done.len() == planned(&info).len();
    let all: Vec<Entry> = done.values().cloned().collect();
    if complete {
        finalize(dir, &all)?;
    }
    Ok(Summary {
        photos: all.len(),
        rendered,
        kept,
        splits: split_counts(&all),
        complete,
    })
}

fn split_counts(entries: &[Entry]) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for e in entries {
        *m.entry(e.split.clone()).or_insert(0) += 1;
    }
    m
}

/// Rewrites the manifest in index order and regenerates the per-split BOP files.
fn finalize(dir: &Path, entries: &[Entry]) -> Result<(), DatasetError> {
    for (rel, bytes) in store::split_files(entries) {
        write_atomic(&join(dir, &rel), &bytes)?;
    }
    for s in SPLITS {
        if dir.join(s).is_dir() {
            sync_dir(&dir.join(s))?;
        }
    }
    write_atomic(&dir.join("manifest.jsonl"), &store::manifest_bytes(entries))?;
    sync_dir(dir)
}

struct Progress {
    total: usize,
    kept: usize,
    done: usize,
    start: Instant,
    last: Option<Instant>,
    tty: bool,
    on: bool,
    tag: String,
}

impl Progress {
    fn new(total: usize, kept: usize, shard: Option<(u64, u64)>, on: bool) -> Progress {
        Progress {
            total,
            kept,
            done: 0,
            start: Instant::now(),
            last: None,
            tty: std::io::stderr().is_terminal(),
            on,
            tag: shard.map_or(String::new(), |(k, n)| format!("shard {k}/{n}: ")),
        }
    }

    fn line(&self) -> String {
        let t = self.start.elapsed().as_secs_f64();
        let rate = if t > 0.0 { self.done as f64 / t } else { 0.0 };
        let left = self.total - self.done;
        let eta = if rate > 0.0 {
            fmt_secs(left as f64 / rate)
        } else {
            "?".into()
        };
        format!(
            "{}{}/{} photos ({} kept from an earlier run), {:.2} photos/s = {:.0} photos/h, elapsed {}, ETA {}",
            self.tag,
            self.done,
            self.total,
            self.kept,
            rate,
            rate * 3600.0,
            fmt_secs(t),
            eta
        )
    }

    fn tick(&mut self) {
        self.done += 1;
        if !self.on {
            return;
        }
        let every = if self.tty { 0.2 } else { 5.0 };
        if self.last.is_none_or(|l| l.elapsed().as_secs_f64() >= every) {
            self.last = Some(Instant::now());
            if self.tty {
                eprint!("\r{}\x1b[K", self.line());
            } else {
                eprintln!("{}", self.line());
            }
        }
    }

    fn end(&mut self) {
        if self.on {
            if self.tty {
                eprintln!("\r{}\x1b[K", self.line());
            } else {
                eprintln!("{}", self.line());
            }
        }
    }
}

fn fmt_secs(s: f64) -> String {
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s / 60 % 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Result of [`verify`].
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Photos listed in the manifest.
    pub photos: usize,
    /// Files whose checksum was checked.
    pub files: usize,
    /// Everything wrong, one line each (empty: the dataset is intact).
    pub problems: Vec<String>,
}

/// Re-checks a dataset (or shard) folder: `dataset.json` and `spec.toml` agree, the manifest is
/// complete, in index order and untorn, every listed file exists with its size and SHA-256, the
/// per-split BOP files equal what the manifest regenerates, and no unlisted file lies in the
/// split folders.
///
/// # Errors
/// Only when `dataset.json` cannot be read; everything else is a problem in the report.
pub fn verify(dir: &Path) -> Result<Report, DatasetError> {
    let mut r = Report::default();
    let info = DatasetInfo::read(dir)?.ok_or_else(|| {
        DatasetError::Invalid(format!(
            "{}: no dataset.json: not a moire dataset folder",
            dir.display()
        ))
    })?;
    match std::fs::read(dir.join("spec.toml")) {
        Ok(b) if sha256_hex(&b) == info.spec_sha256 => {}
        Ok(_) => r
            .problems
            .push("corrupt: spec.toml (SHA-256 differs from dataset.json)".into()),
        Err(_) => r.problems.push("missing: spec.toml".into()),
    }
    let mpath = dir.join("manifest.jsonl");
    let raw = std::fs::read(&mpath).unwrap_or_default();
    let (entries, dropped) = store::read_manifest(&mpath)?;
    if dropped {
        r.problems
            .push("corrupt: manifest.jsonl has a torn or unparseable line".into());
    }
    if !dropped && raw != store::manifest_bytes(&entries) {
        r.problems.push(
            "manifest.jsonl is not in index order or has duplicates (unfinished run?)".into(),
        );
    }
    let mut listed = BTreeSet::new();
    let mut seen = BTreeSet::new();
    for e in &entries {
        if !info.owns(e.index) {
            r.problems
                .push(format!("photo {} does not belong to this folder", e.index));
        }
        seen.insert(e.index);
        for f in &e.files {
            listed.insert(f.path.clone());
            r.files += 1;
            match std::fs::read(join(dir, &f.path)) {
                Err(_) => r.problems.push(format!("missing: {}", f.path)),
                Ok(b) if b.len() as u64 != f.bytes || sha256_hex(&b) != f.sha256 => r
                    .problems
                    .push(format!("corrupt: {} (SHA-256 mismatch)", f.path)),
                Ok(_) => {}
            }
        }
    }
    r.photos = entries.len();
    let missing: Vec<u64> = planned(&info)
        .into_iter()
        .filter(|i| !seen.contains(i))
        .collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(10).map(u64::to_string).collect();
        r.problems.push(format!(
            "missing: {} photo(s) not in the manifest: {}{}",
            missing.len(),
            shown.join(", "),
            if missing.len() > 10 { ", …" } else { "" }
        ));
    }
    for (rel, bytes) in store::split_files(&entries) {
        listed.insert(rel.clone());
        match std::fs::read(join(dir, &rel)) {
            Err(_) => r.problems.push(format!("missing: {rel}")),
            Ok(b) if b != bytes => r
                .problems
                .push(format!("corrupt: {rel} (differs from the manifest)")),
            Ok(_) => {}
        }
    }
    for s in SPLITS {
        let mut stack = vec![dir.join(s)];
        while let Some(d) = stack.pop() {
            let Ok(rd) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else if let Ok(rel) = p.strip_prefix(dir) {
                    let rel = rel
                        .components()
                        .map(|c| c.as_os_str().to_string_lossy().to_string())
                        .collect::<Vec<_>>()
                        .join("/");
                    if !listed.contains(&rel) {
                        r.problems
                            .push(format!("unexpected: {rel} (not in the manifest)"));
                    }
                }
            }
        }
    }
    Ok(r)
}

/// Joins complete, verified shard folders (same spec, backend and N, every K once) into one
/// dataset in `out`, byte-identical to an unsharded run, and verifies the result.
///
/// # Errors
/// [`DatasetError::Merge`] naming what does not fit, or the shard's verify problems.
pub fn merge(out: &Path, shards: &[PathBuf]) -> Result<Summary, DatasetError> {
    let merr = |m: String| DatasetError::Merge(m);
    if shards.is_empty() {
        return Err(merr("name at least one shard folder".into()));
    }
    let mut infos = Vec::new();
    for d in shards {
        let info = DatasetInfo::read(d)?
            .ok_or_else(|| merr(format!("{}: no dataset.json", d.display())))?;
        infos.push(info);
    }
    let first = &infos[0];
    for (d, i) in shards.iter().zip(&infos) {
        if i.spec_sha256 != first.spec_sha256 || i.count != first.count || i.seed != first.seed {
            return Err(merr(format!(
                "{} was made from another spec than {}",
                d.display(),
                shards[0].display()
            )));
        }
        if i.backend != first.backend {
            return Err(merr(format!(
                "{} was rendered on {}, {} on {}",
                d.display(),
                i.backend,
                shards[0].display(),
                first.backend
            )));
        }
    }
    // Coverage: shards of one N, each K once (a single unsharded folder is also accepted).
    let n = match first.shard {
        None => 1,
        Some([_, n]) => n,
    };
    let mut ks = BTreeMap::new();
    for (d, i) in shards.iter().zip(&infos) {
        let [k, nn] = i.shard.unwrap_or([0, 1]);
        if nn != n {
            return Err(merr(format!(
                "{} is shard {k}/{nn}, others are of {n}",
                d.display()
            )));
        }
        if let Some(other) = ks.insert(k, d) {
            return Err(merr(format!(
                "shard {k}/{n} given twice: {} and {}",
                other.display(),
                d.display()
            )));
        }
    }
    let absent: Vec<String> = (0..n)
        .filter(|k| !ks.contains_key(k))
        .map(|k| format!("{k}/{n}"))
        .collect();
    if !absent.is_empty() {
        return Err(merr(format!("shard(s) missing: {}", absent.join(", "))));
    }
    let mut all = Vec::new();
    for d in shards {
        let rep = verify(d)?;
        if !rep.problems.is_empty() {
            return Err(merr(format!(
                "{} does not verify ({} problem(s)), first: {}",
                d.display(),
                rep.problems.len(),
                rep.problems[0]
            )));
        }
        let (entries, _) = store::read_manifest(&d.join("manifest.jsonl"))?;
        all.push((d.clone(), entries));
    }
    let info = DatasetInfo {
        shard: None,
        ..first.clone()
    };
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    match DatasetInfo::read(out)? {
        Some(old) if old != info => {
            return Err(merr(format!(
                "{} already holds another dataset",
                out.display()
            )));
        }
        _ => {}
    }
    let spec_text =
        std::fs::read(shards[0].join("spec.toml")).map_err(io_err(&shards[0].join("spec.toml")))?;
    write_atomic(&out.join("spec.toml"), &spec_text)?;
    write_atomic(&out.join("dataset.json"), &info.bytes())?;
    let mut entries = Vec::new();
    for (d, es) in all {
        for e in es {
            for f in &e.files {
                let src = join(&d, &f.path);
                let b = std::fs::read(&src).map_err(io_err(&src))?;
                write_atomic(&join(out, &f.path), &b)?;
            }
            entries.push(e);
        }
    }
    let mut dirs = BTreeSet::new();
    for e in &entries {
        for f in &e.files {
            if let Some(p) = join(out, &f.path).parent() {
                dirs.insert(p.to_path_buf());
            }
        }
    }
    for d in &dirs {
        sync_dir(d)?;
    }
    finalize(out, &entries)?;
    let rep = verify(out)?;
    if !rep.problems.is_empty() {
        return Err(merr(format!(
            "the merged dataset does not verify: {}",
            rep.problems.join("; ")
        )));
    }
    Ok(Summary {
        photos: entries.len(),
        rendered: 0,
        kept: entries.len(),
        splits: split_counts(&entries),
        complete: true,
    })
}
