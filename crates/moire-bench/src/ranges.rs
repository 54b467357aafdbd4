//! The working-range finder (`moire ranges`): per pair, side of the critical distance and
//! estimator, the near and far edges of the working range by bracketing and bisection on the
//! distance, starting from the analytic band, instead of the bench's fixed grid.
//!
//! A *probe* is one distance on one side of one pair: `poses` photos at the same distance, the
//! same `poses` random poses at every distance of that pair and side (tilt ≤ `max_tilt_deg` in a
//! random direction, roll ±`max_roll_deg`, drawn as the bench plan draws them), so that whether
//! a probe passes depends on the distance only. Every probe photo is rendered, estimated and
//! scored by the bench's own path ([`crate::runner::run_job`]) and its rows go to
//! `results.csv`, so each edge can be audited. Each estimator runs its own search; probes are
//! keyed by their distance and shared, so the searches of estimators that agree cost one set of
//! photos.
//!
//! Files in the output folder: `ranges.json` (the spec; a different spec in the same folder is
//! refused), `shard.json` (`[K, N]`, sharded runs only), `results.csv` (bench rows, sorted by
//! job at the end of a run), `ranges.csv`, `ranges.md`, `ranges.svg`, `ranges_calibration.svg`
//! ([`crate::report::ranges`]).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use moire_model::{Camera, Catalog, Screen};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::plan::{Job, critical_distance_mm, distance_for_moire_mm, draw_pose, job_seed};
use crate::report::{self, Rec};
use crate::runner::{self, Method, Render};
use crate::{BenchError, io, json, write_atomic};

/// When a probe passes for an estimator: every one of its photos meets this.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Criterion {
    /// The estimate succeeded, its position error is at most `position_pct` % of the distance
    /// and its orientation MAE at most `mae_deg` degrees (`pose:P:M`; default `pose:1:1`).
    Pose {
        /// Largest position error, % of the true distance.
        position_pct: f64,
        /// Largest mean axis error, degrees.
        mae_deg: f64,
    },
    /// The paper's reading, "resolved correctly": the estimate succeeded and its distance is
    /// within `distance_pct` % of the true distance (`resolved:P`; default `resolved:1`).
    Resolved {
        /// Largest distance error, % of the true distance.
        distance_pct: f64,
    },
}

impl Criterion {
    /// Parses `pose`, `pose:P:M`, `resolved` or `resolved:P`.
    ///
    /// # Errors
    /// A message naming the bad part.
    pub fn parse(s: &str) -> Result<Criterion, String> {
        let parts: Vec<&str> = s.trim().split(':').collect();
        let num = |t: &str, what: &str| -> Result<f64, String> {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| format!("criterion `{s}`: {what} `{t}` is not a positive number"))
        };
        match parts.as_slice() {
            ["pose"] => Ok(Criterion::Pose {
                position_pct: 1.0,
                mae_deg: 1.0,
            }),
            ["pose", p, m] => Ok(Criterion::Pose {
                position_pct: num(p, "position %")?,
                mae_deg: num(m, "MAE (°)")?,
            }),
            ["resolved"] => Ok(Criterion::Resolved { distance_pct: 1.0 }),
            ["resolved", p] => Ok(Criterion::Resolved {
                distance_pct: num(p, "distance %")?,
            }),
            _ => Err(format!(
                "criterion `{s}`: want pose, pose:POSITION_PCT:MAE_DEG, resolved or resolved:DISTANCE_PCT"
            )),
        }
    }

    /// The canonical text (`pose:1:1`, `resolved:2`), as [`Criterion::parse`] reads it.
    pub fn label(&self) -> String {
        match self {
            Criterion::Pose {
                position_pct,
                mae_deg,
            } => format!("pose:{position_pct}:{mae_deg}"),
            Criterion::Resolved { distance_pct } => format!("resolved:{distance_pct}"),
        }
    }

    /// In words, for reports.
    pub fn describe(&self) -> String {
        match self {
            Criterion::Pose {
                position_pct,
                mae_deg,
            } => format!("position error ≤ {position_pct} % of the distance and MAE ≤ {mae_deg}°"),
            Criterion::Resolved { distance_pct } => {
                format!("resolved: distance within {distance_pct} % of the truth")
            }
        }
    }

    /// Whether one scored photo meets the criterion.
    pub fn passes(&self, r: &Rec) -> bool {
        r.ok && match *self {
            Criterion::Pose {
                position_pct,
                mae_deg,
            } => {
                r.position_error_mm <= position_pct / 100.0 * r.distance_mm && r.mae_deg <= mae_deg
            }
            Criterion::Resolved { distance_pct } => {
                r.distance_error_mm.abs() <= distance_pct / 100.0 * r.distance_mm
            }
        }
    }
}

/// What a range run measures (stored as `ranges.json`; shard-independent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeSpec {
    /// Screen:camera pairs, in order (a pair's position fixes its job indices and its shard).
    pub pairs: Vec<(String, String)>,
    /// Moiré estimators (names of [`runner::estimators`]).
    pub estimators: Vec<String>,
    /// Photos (random poses) per probe distance.
    pub poses: usize,
    /// Sensor kept, % of each side of the camera's photosite array (a centred crop: same pitch,
    /// focal length and so the same moiré and critical distance, a smaller photo). 100: the
    /// camera as catalogued.
    pub resolution_pct: f64,
    /// Pass criterion, [`Criterion::label`] text.
    pub criterion: String,
    /// Bisection stops when the bracket of an edge is at most this fraction of its distance.
    pub edge_tolerance: f64,
    /// Largest tilt of the optical axis, degrees.
    pub max_tilt_deg: f64,
    /// Largest roll, degrees.
    pub max_roll_deg: f64,
    /// Master seed of the poses and the sensor noise.
    pub seed: u64,
    /// External estimators searched besides `estimators` ([`crate::external`]; they see the
    /// same photos of white screens).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub externals: Vec<crate::external::External>,
    /// Realism preset of every photo (the scene's top-level `realism` key; `lab` = the clean
    /// photo), added to every job's overrides when not `lab`.
    #[serde(default, skip_serializing_if = "is_lab")]
    pub realism: moire_model::Realism,
    /// Further scene keys set on every photo, `--set` syntax, applied after the sensor crop
    /// and the realism preset.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene_keys: Vec<String>,
}

fn is_lab(r: &moire_model::Realism) -> bool {
    *r == moire_model::Realism::Lab
}

impl RangeSpec {
    /// The defaults for these pairs: `paper` and `full`, 4 poses, full resolution, `pose:1:1`,
    /// edges to 1 %, tilt ≤ 15°, roll ±30°, seed 1.
    pub fn new(pairs: Vec<(String, String)>) -> RangeSpec {
        RangeSpec {
            pairs,
            estimators: vec!["paper".into(), "full".into()],
            poses: 4,
            resolution_pct: 100.0,
            criterion: "pose:1:1".into(),
            edge_tolerance: 0.01,
            max_tilt_deg: 15.0,
            max_roll_deg: 30.0,
            seed: 1,
            externals: Vec::new(),
            realism: moire_model::Realism::Lab,
            scene_keys: Vec::new(),
        }
    }

    /// Every estimator searched, built-in then external, in the order of `results.csv`.
    pub fn names(&self) -> Vec<String> {
        self.estimators
            .iter()
            .cloned()
            .chain(self.externals.iter().map(|x| x.name.clone()))
            .collect()
    }

    /// The parsed criterion.
    ///
    /// # Errors
    /// [`BenchError::Spec`].
    pub fn criterion(&self) -> Result<Criterion, BenchError> {
        Criterion::parse(&self.criterion).map_err(BenchError::Spec)
    }

    /// Checks the spec: known pairs and moiré estimators, sizes in range.
    ///
    /// # Errors
    /// [`BenchError::Spec`] naming the field.
    pub fn check(&self) -> Result<(), BenchError> {
        let bad = |m: String| Err(BenchError::Spec(m));
        if self.pairs.is_empty() {
            return bad("pairs: none given".into());
        }
        let cat = Catalog::builtin();
        for (s, c) in &self.pairs {
            cat.screen(s)
                .map_err(|e| BenchError::Spec(format!("pairs: {s}:{c}: {e}")))?;
            cat.camera(c)
                .map_err(|e| BenchError::Spec(format!("pairs: {s}:{c}: {e}")))?;
        }
        let mut seen = BTreeSet::new();
        for p in &self.pairs {
            if !seen.insert(p) {
                return bad(format!("pairs: {}:{} given twice", p.0, p.1));
            }
        }
        if self.estimators.is_empty() && self.externals.is_empty() {
            return bad("estimators: none given".into());
        }
        for x in &self.externals {
            x.check()?;
        }
        let names = self.names();
        if names.iter().collect::<BTreeSet<_>>().len() != names.len() {
            return bad(format!("estimators: a name is given twice in {names:?}"));
        }
        let known = runner::estimators();
        for e in &self.estimators {
            match known.iter().find(|k| k.name == *e) {
                Some(k) if matches!(k.method, Method::Moire(_)) => {}
                Some(_) => {
                    return bad(format!(
                        "estimators: `{e}` needs a target on the screen; ranges photograph white screens (use a moiré estimator)"
                    ));
                }
                None => {
                    return bad(format!(
                        "estimators: unknown `{e}` (known: {})",
                        known
                            .iter()
                            .filter(|k| matches!(k.method, Method::Moire(_)))
                            .map(|k| k.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ));
                }
            }
        }
        if !(1..=MAX_POSES).contains(&self.poses) {
            return bad(format!("poses: {} is outside 1–{MAX_POSES}", self.poses));
        }
        if !(self.resolution_pct.is_finite() && (5.0..=100.0).contains(&self.resolution_pct)) {
            return bad(format!(
                "resolution_pct: {} is outside 5–100",
                self.resolution_pct
            ));
        }
        if !(self.edge_tolerance.is_finite() && (1e-4..=0.5).contains(&self.edge_tolerance)) {
            return bad(format!(
                "edge_tolerance: {} is outside 0.0001–0.5",
                self.edge_tolerance
            ));
        }
        if !(self.max_tilt_deg.is_finite() && (0.0..=60.0).contains(&self.max_tilt_deg)) {
            return bad(format!(
                "max_tilt_deg: {} is outside 0–60",
                self.max_tilt_deg
            ));
        }
        if !(self.max_roll_deg.is_finite() && (0.0..=180.0).contains(&self.max_roll_deg)) {
            return bad(format!(
                "max_roll_deg: {} is outside 0–180",
                self.max_roll_deg
            ));
        }
        for (s, c) in &self.pairs {
            let cam = cat
                .camera(c)
                .map_err(|e| BenchError::Spec(format!("pairs: {s}:{c}: {e}")))?;
            let mut cropped = cam.clone();
            if let Some(o) = self.crop(&cam) {
                cropped.resolution_px = crop_px(&o);
            }
            let [w, h] = cropped.output_size_px();
            if w.min(h) < moire_pose::MIN_IMAGE_SIDE_PX {
                return bad(format!(
                    "resolution_pct: {} % leaves {c} a {w}×{h} photo, below the estimator's {} px short side",
                    self.resolution_pct,
                    moire_pose::MIN_IMAGE_SIDE_PX
                ));
            }
        }
        if let (Some((s, c)), false) = (self.pairs.first(), self.scene_keys.is_empty()) {
            // The keys must make a scene before hours of bisection depend on them.
            let probe = Job::white_range(
                0,
                (s, c),
                1000.0,
                (0.0, 0.0, 0.0),
                self.seed,
                self.scene_keys.clone(),
            );
            crate::runner::scene(&probe)
                .map_err(|e| BenchError::Spec(format!("scene_keys: {e}")))?;
        }
        self.criterion().map(|_| ())
    }

    /// The scene keys of every photo of `camera`: the sensor crop, the realism preset when not
    /// `lab`, then `scene_keys`.
    fn overrides(&self, camera: &Camera) -> Vec<String> {
        let realism =
            (self.realism == moire_model::Realism::Phone).then(|| "realism=\"phone\"".to_string());
        self.crop(camera)
            .into_iter()
            .chain(realism)
            .chain(self.scene_keys.iter().cloned())
            .collect()
    }

    /// The scene override that crops the camera's sensor to `resolution_pct` (none at 100 %).
    fn crop(&self, camera: &Camera) -> Option<String> {
        if self.resolution_pct >= 100.0 {
            return None;
        }
        // Keep whole 2×2 blocks of colour cells of delivered pixels.
        let m = 4 * camera.cfa_cell * camera.binning;
        let side = |n: u32| {
            let kept = (n as f64 * self.resolution_pct / 100.0 / m as f64).round() as u32;
            kept.max(1) * m
        };
        Some(format!(
            "camera.resolution_px=[{}, {}]",
            side(camera.resolution_px[0]),
            side(camera.resolution_px[1])
        ))
    }
}

/// The `[w, h]` of a `camera.resolution_px=[w, h]` override.
fn crop_px(o: &str) -> [u32; 2] {
    let v: Vec<u32> = o
        .trim_start_matches("camera.resolution_px=[")
        .trim_end_matches(']')
        .split(", ")
        .filter_map(|t| t.parse().ok())
        .collect();
    [
        v.first().copied().unwrap_or(0),
        v.get(1).copied().unwrap_or(0),
    ]
}

/// Most photos per probe.
pub const MAX_POSES: usize = 64;
/// Most probes of one pair and side (all estimators together); fixes the job numbering.
pub const MAX_PROBES_PER_SIDE: usize = 1000;

/// Starting points of a search, centre moiré frequency in cycles/px for a Bayer camera (scaled
/// by `2/P`): the middle of the paper's direct band `[0.03, 0.15]` first, then outwards.
pub const SEED_CPP: [f64; 7] = [0.09, 0.06, 0.12, 0.045, 0.15, 0.2, 0.03];
/// Bracketing steps beyond a passing probe away from the critical distance: the direct band's
/// edge, then towards and past the colour lattice's Nyquist frequency `1/(2P)` (0.25) up to the
/// paper's thumbnail limit 0.4.
pub const OUTER_CPP: [f64; 5] = [0.15, 0.2, 0.245, 0.3, 0.4];
/// Bracketing steps towards the critical distance: the direct band's edge, then halving.
pub const INNER_CPP: [f64; 4] = [0.03, 0.015, 0.0075, 0.00375];

/// How an edge was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeStatus {
    /// Between a passing and a failing probe at most the edge tolerance apart.
    Bracketed,
    /// The last bracketing step still passed: the range reaches at least this far.
    Censored,
}

impl EdgeStatus {
    /// Name in files.
    pub fn name(self) -> &'static str {
        match self {
            EdgeStatus::Bracketed => "bracketed",
            EdgeStatus::Censored => "censored",
        }
    }
}

/// One edge of a working range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    /// The outermost passing probe distance, mm.
    pub distance_mm: f64,
    /// Distance to the nearest failing probe beyond it, mm (`NaN` when censored).
    pub uncertainty_mm: f64,
    /// How it was found.
    pub status: EdgeStatus,
}

/// The working range of one pair, side and estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeResult {
    /// Screen id.
    pub screen: String,
    /// Camera id.
    pub camera: String,
    /// `near` or `far` of the critical distance.
    pub side: &'static str,
    /// Estimator.
    pub estimator: String,
    /// Near (smaller-distance) edge; `None` when no probe passed.
    pub near: Option<Edge>,
    /// Far (larger-distance) edge; `None` when no probe passed.
    pub far: Option<Edge>,
    /// Probes this estimator's search consulted.
    pub probes: usize,
    /// Critical distance `d_c = f + T_s·f/(c·P)`, mm.
    pub critical_distance_mm: f64,
    /// Analytic interval of the paper's direct band `f_m ∈ [0.03, 0.15]·2/P`, mm.
    pub direct_band_mm: (f64, f64),
    /// Analytic interval of the thumbnail band `[0.03, 0.4]·2/P`, mm.
    pub thumbnail_band_mm: (f64, f64),
}

/// Settings of a range run.
#[derive(Debug, Clone)]
pub struct RangeConfig {
    /// What to measure.
    pub spec: RangeSpec,
    /// Only the pairs at positions `p` with `p mod N = K` (`Some((K, N))`).
    pub shard: Option<(usize, usize)>,
    /// Photos rendered concurrently.
    pub jobs: usize,
    /// Render on a hardware GPU when one exists, else on the simd backend; `false`: the f64
    /// reference.
    pub gpu: bool,
    /// Draw a progress line with ETA on stderr.
    pub progress: bool,
    /// Render missing probes; `false` (merge) requires every probe in `results.csv`.
    pub render: bool,
}

/// What a range run did.
#[derive(Debug, Clone)]
pub struct RangeOutcome {
    /// One per pair (of the shard), side and estimator, in spec order.
    pub results: Vec<RangeResult>,
    /// Distinct probes over all pairs and sides.
    pub probes: usize,
    /// Photos of those probes.
    pub photos: usize,
    /// Photos found in `results.csv` from an earlier run (or the shards).
    pub resumed: usize,
    /// Photos rendered now.
    pub rendered: usize,
    /// Backend used.
    pub backend: String,
}

/// One pair and side.
struct Unit {
    /// Position of the pair in the spec.
    pos: usize,
    screen: Screen,
    camera: Camera,
    /// `-1` near, `+1` far.
    sign: f64,
}

impl Unit {
    fn id(&self) -> usize {
        2 * self.pos + usize::from(self.sign > 0.0)
    }
    fn side(&self) -> &'static str {
        if self.sign > 0.0 { "far" } else { "near" }
    }
    /// Distance of a centre moiré frequency (Bayer-scaled cycles/px) on this side.
    fn distance_mm(&self, cpp: f64) -> f64 {
        let scale = 2.0 / self.camera.cfa_period_px() as f64;
        distance_for_moire_mm(&self.screen, &self.camera, cpp * scale, self.sign)
    }
    fn band_mm(&self, lo: f64, hi: f64) -> (f64, f64) {
        let (a, b) = (self.distance_mm(lo), self.distance_mm(hi));
        (a.min(b), a.max(b))
    }
}

/// Shared state of a run.
struct Ctx<'a> {
    spec: &'a RangeSpec,
    est: Vec<runner::Estimator>,
    how: Render<'a>,
    render: bool,
    /// Rows of complete jobs found at the start, parsed.
    old: BTreeMap<usize, Vec<Rec>>,
    file: Mutex<runner::ResultsFile>,
    progress: Option<Mutex<Progress>>,
}

struct Progress {
    start: Instant,
    /// Photos rendered in this run.
    photos: usize,
    resumed: usize,
    units_done: usize,
    /// Photos of the finished units.
    unit_photos: usize,
    /// Photos per probe.
    poses: usize,
    /// Per pair-side (by `Unit::id`).
    units: BTreeMap<usize, UnitTally>,
    /// Per camera id: seconds of photo work (render and estimators) measured in this run, and
    /// photos. The cost per photo differs ~9× between cameras (C1 vs C6), so the ETA prices
    /// each pair-side's remaining photos at its own camera's rate.
    cost: BTreeMap<String, (f64, usize)>,
}

/// A pair-side's share of the progress line.
struct UnitTally {
    camera: String,
    /// Sensor megapixels: the cost of a camera not yet measured scales with it.
    mpx: f64,
    /// Photos so far (rendered or resumed).
    photos: usize,
    done: bool,
}

impl Progress {
    fn new(units: &[Unit], poses: usize) -> Self {
        Self {
            start: Instant::now(),
            photos: 0,
            resumed: 0,
            units_done: 0,
            unit_photos: 0,
            poses,
            units: units
                .iter()
                .map(|u| {
                    let [w, h] = u.camera.resolution_px;
                    let tally = UnitTally {
                        camera: u.camera.id.clone(),
                        mpx: f64::from(w) * f64::from(h) * 1e-6,
                        photos: 0,
                        done: false,
                    };
                    (u.id(), tally)
                })
                .collect(),
            cost: BTreeMap::new(),
        }
    }

    /// Seconds left: each unfinished pair-side's expected remaining photos at its camera's
    /// measured seconds per photo, scaled by the run's parallelism (wall time over summed photo
    /// time so far).
    fn eta_s(&self, per_unit: f64, elapsed_s: f64) -> f64 {
        let work_s: f64 = self.cost.values().map(|c| c.0).sum();
        if work_s <= 0.0 {
            return 0.0;
        }
        // A camera not measured yet: the measured ones' seconds per megapixel.
        let (mut secs, mut mpx) = (0.0, 0.0);
        for (cam, (s, n)) in &self.cost {
            if let Some(t) = self.units.values().find(|t| &t.camera == cam) {
                secs += s;
                mpx += t.mpx * *n as f64;
            }
        }
        let remaining_s: f64 = self
            .units
            .values()
            .filter(|t| !t.done)
            .map(|t| {
                let per_photo = self
                    .cost
                    .get(&t.camera)
                    .map_or(t.mpx * secs / mpx.max(1e-9), |c| c.0 / c.1 as f64);
                (per_unit - t.photos as f64).max(0.0) * per_photo
            })
            .sum();
        remaining_s * elapsed_s / work_s
    }

    fn draw(&self) {
        use std::io::Write as _;
        // Photos per pair-side: the finished ones' mean, else a typical search (two edges of
        // ~7 probes).
        let per_unit = if self.units_done > 0 {
            self.unit_photos as f64 / self.units_done as f64
        } else {
            14.0 * self.poses as f64
        };
        let rate = self.start.elapsed().as_secs_f64() / self.photos.max(1) as f64;
        let eta = self.eta_s(per_unit, self.start.elapsed().as_secs_f64());
        let mut err = std::io::stderr();
        let _ = write!(
            err,
            "\r{}/{} pair-sides, {} photos ({} resumed), {rate:.1} s/photo, ETA ~{}m{:02}s ",
            self.units_done,
            self.units.len(),
            self.photos + self.resumed,
            self.resumed,
            (eta / 60.0) as u64,
            (eta % 60.0) as u64
        );
        let _ = err.flush();
    }
}

/// The probes of one pair and side, in the order first asked for.
struct Prober<'a, 'c> {
    ctx: &'a Ctx<'c>,
    unit: &'a Unit,
    poses: Vec<(f64, f64, f64)>,
    overrides: Vec<String>,
    probes: Vec<(f64, Vec<Rec>)>,
    rendered: usize,
    resumed: usize,
}

impl Prober<'_, '_> {
    /// The rows of the probe at `d` (rendered, or found in `results.csv`).
    fn probe(&mut self, d: f64) -> Result<usize, BenchError> {
        if let Some(i) = self
            .probes
            .iter()
            .position(|p| p.0.to_bits() == d.to_bits())
        {
            return Ok(i);
        }
        let p = self.probes.len();
        if p >= MAX_PROBES_PER_SIDE {
            return Err(BenchError::Spec(format!(
                "more than {MAX_PROBES_PER_SIDE} probes on one side of {}:{}",
                self.unit.screen.id, self.unit.camera.id
            )));
        }
        let n = self.ctx.spec.poses;
        let base = (self.unit.id() * MAX_PROBES_PER_SIDE + p) * n;
        let jobs: Vec<Job> = (0..n)
            .map(|k| {
                Job::white_range(
                    base + k,
                    (&self.unit.screen.id, &self.unit.camera.id),
                    d,
                    self.poses[k],
                    job_seed(self.ctx.spec.seed, base + k),
                    self.overrides.clone(),
                )
            })
            .collect();
        let mut rows: Vec<Option<Vec<Rec>>> = vec![None; n];
        for (k, j) in jobs.iter().enumerate() {
            if let Some(old) = self.ctx.old.get(&j.index) {
                // The same job must be at the same distance (6 decimals in the file).
                if old
                    .iter()
                    .any(|r| (r.distance_mm - d).abs() > 1e-6 * d.abs().max(1.0))
                {
                    return Err(BenchError::Spec(format!(
                        "results.csv: job {} is at {} mm, this run wants {d:.6} mm: the folder holds another run",
                        j.index, old[0].distance_mm
                    )));
                }
                rows[k] = Some(old.clone());
            }
        }
        let missing: Vec<usize> = (0..n).filter(|k| rows[*k].is_none()).collect();
        self.resumed += n - missing.len();
        if let Some(pr) = &self.ctx.progress
            && let Ok(mut pr) = pr.lock()
        {
            pr.resumed += n - missing.len();
            if let Some(t) = pr.units.get_mut(&self.unit.id()) {
                t.photos += n - missing.len();
            }
        }
        if !missing.is_empty() && !self.ctx.render {
            return Err(BenchError::Spec(format!(
                "results.csv lacks job {} ({}:{} {} side, probe {p} at {d:.1} mm): a shard is missing or incomplete",
                jobs[missing[0]].index,
                self.unit.screen.id,
                self.unit.camera.id,
                self.unit.side()
            )));
        }
        let fresh: Vec<(usize, Vec<Rec>)> = missing
            .par_iter()
            .map(|&k| -> Result<(usize, Vec<Rec>), BenchError> {
                let t = Instant::now();
                let out = runner::run_job(&jobs[k], self.ctx.how, &self.ctx.est)?;
                let work_s = t.elapsed().as_secs_f64();
                self.ctx
                    .file
                    .lock()
                    .map_err(|_| BenchError::Poisoned("results.csv"))?
                    .append(&out)?;
                if let Some(pr) = &self.ctx.progress
                    && let Ok(mut pr) = pr.lock()
                {
                    pr.photos += 1;
                    let c = pr.cost.entry(self.unit.camera.id.clone()).or_default();
                    c.0 += work_s;
                    c.1 += 1;
                    if let Some(t) = pr.units.get_mut(&self.unit.id()) {
                        t.photos += 1;
                    }
                    pr.draw();
                }
                // Decide from the file's text, as a resumed run would.
                let text = out
                    .iter()
                    .fold(format!("{}\n", runner::HEADER), |mut s, r| {
                        s.push_str(&r.csv());
                        s.push('\n');
                        s
                    });
                Ok((k, report::parse(&text)))
            })
            .collect::<Result<_, _>>()?;
        self.rendered += fresh.len();
        for (k, r) in fresh {
            rows[k] = Some(r);
        }
        self.probes
            .push((d, rows.into_iter().flatten().flatten().collect()));
        Ok(p)
    }

    /// Whether the probe at `d` passes for `estimator`; records it in `used`.
    fn passes(
        &mut self,
        d: f64,
        estimator: &str,
        crit: &Criterion,
        used: &mut BTreeSet<usize>,
    ) -> Result<bool, BenchError> {
        let i = self.probe(d)?;
        used.insert(i);
        let rs: Vec<&Rec> = self.probes[i]
            .1
            .iter()
            .filter(|r| r.estimator == estimator)
            .collect();
        Ok(rs.len() == self.ctx.spec.poses && rs.iter().all(|r| crit.passes(r)))
    }

    /// The search of one estimator.
    fn search(&mut self, estimator: &str, crit: &Criterion) -> Result<RangeResult, BenchError> {
        let u = self.unit;
        let tol = self.ctx.spec.edge_tolerance;
        let mut used = BTreeSet::new();
        let mut start = None;
        for x in SEED_CPP {
            if self.passes(u.distance_mm(x), estimator, crit, &mut used)? {
                start = Some(x);
                break;
            }
        }
        let mut edges = [None, None];
        if let Some(x0) = start {
            // [0]: away from the critical distance (higher moiré), [1]: towards it.
            let steps: [Vec<f64>; 2] = [
                OUTER_CPP.iter().copied().filter(|x| *x > x0).collect(),
                INNER_CPP.iter().copied().filter(|x| *x < x0).collect(),
            ];
            for (slot, steps) in steps.iter().enumerate() {
                let mut pass_d = u.distance_mm(x0);
                let mut fail_d = None;
                for &x in steps {
                    let d = u.distance_mm(x);
                    if self.passes(d, estimator, crit, &mut used)? {
                        pass_d = d;
                    } else {
                        fail_d = Some(d);
                        break;
                    }
                }
                edges[slot] = Some(match fail_d {
                    None => Edge {
                        distance_mm: pass_d,
                        uncertainty_mm: f64::NAN,
                        status: EdgeStatus::Censored,
                    },
                    Some(mut fail) => {
                        while (fail - pass_d).abs() > tol * pass_d {
                            let mid = 0.5 * (pass_d + fail);
                            if self.passes(mid, estimator, crit, &mut used)? {
                                pass_d = mid;
                            } else {
                                fail = mid;
                            }
                        }
                        Edge {
                            distance_mm: pass_d,
                            uncertainty_mm: (fail - pass_d).abs(),
                            status: EdgeStatus::Bracketed,
                        }
                    }
                });
            }
        }
        // Near side: the higher moiré is nearer the screen.
        let (near, far) = if u.sign < 0.0 {
            (edges[0], edges[1])
        } else {
            (edges[1], edges[0])
        };
        Ok(RangeResult {
            screen: u.screen.id.clone(),
            camera: u.camera.id.clone(),
            side: u.side(),
            estimator: estimator.into(),
            near,
            far,
            probes: used.len(),
            critical_distance_mm: critical_distance_mm(&u.screen, &u.camera),
            direct_band_mm: u.band_mm(0.03, 0.15),
            thumbnail_band_mm: u.band_mm(0.03, 0.4),
        })
    }
}

/// Rewrites `results.csv` with its rows sorted by job (stable: a job's rows keep the
/// estimators' order), so the bytes do not depend on `--jobs` or on sharding.
fn sort_results(path: &Path) -> Result<(), BenchError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let mut lines: Vec<&str> = text.lines().skip(1).collect();
    lines.sort_by_key(|l| {
        l.split(',')
            .next()
            .and_then(|s| s.parse::<usize>().ok())
            .unwrap_or(usize::MAX)
    });
    let mut out = String::from(runner::HEADER);
    out.push('\n');
    for l in lines {
        out.push_str(l);
        out.push('\n');
    }
    write_atomic(path, out.as_bytes())
}

/// Runs (or resumes) a range search into `out` and writes `ranges.csv`, `ranges.md` and
/// `ranges.svg`.
///
/// # Errors
/// [`BenchError`]: a bad spec, another run's folder, I/O, a photo that cannot be rendered, and
/// (with `render` off) a missing probe.
pub fn run(config: &RangeConfig, out: &Path) -> Result<RangeOutcome, BenchError> {
    let spec = &config.spec;
    spec.check()?;
    let crit = spec.criterion()?;
    if let Some((k, n)) = config.shard
        && (n == 0 || k >= n)
    {
        return Err(BenchError::Spec(format!("shard {k}/{n}: want 0 ≤ K < N")));
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    let spec_path = out.join("ranges.json");
    let mut spec_json = serde_json::to_vec_pretty(spec).map_err(json(&spec_path))?;
    spec_json.push(b'\n');
    if let Ok(old) = std::fs::read(&spec_path)
        && old != spec_json
    {
        return Err(BenchError::Spec(format!(
            "{} holds a different spec: use another --out or delete it",
            spec_path.display()
        )));
    }
    let shard_path = out.join("shard.json");
    let shard_json = config.shard.map(|(k, n)| format!("[{k}, {n}]\n"));
    let old_shard = std::fs::read_to_string(&shard_path).ok();
    if old_shard != shard_json && (old_shard.is_some() || out.join("results.csv").exists()) {
        return Err(BenchError::Spec(format!(
            "{} was run with shard {}, now {}: use another --out",
            out.display(),
            old_shard.as_deref().map_or("none", str::trim),
            shard_json.as_deref().map_or("none", str::trim)
        )));
    }
    write_atomic(&spec_path, &spec_json)?;
    if let Some(s) = &shard_json {
        write_atomic(&shard_path, s.as_bytes())?;
    }
    let est: Vec<runner::Estimator> = runner::estimators()
        .into_iter()
        .filter(|e| spec.estimators.contains(&e.name))
        .chain(spec.externals.iter().map(|x| runner::Estimator {
            name: x.name.clone(),
            method: Method::External(x.clone()),
        }))
        .collect();
    let results = out.join("results.csv");
    let (file, done) = runner::ResultsFile::open(&results, est.len())?;
    let mut old: BTreeMap<usize, Vec<Rec>> = BTreeMap::new();
    for r in report::parse(&std::fs::read_to_string(&results).map_err(io(&results))?) {
        if done.contains(&r.job) {
            old.entry(r.job).or_default().push(r);
        }
    }
    let cat = Catalog::builtin();
    let mut units = Vec::new();
    for (pos, (s, c)) in spec.pairs.iter().enumerate() {
        if config.shard.is_some_and(|(k, n)| pos % n != k) {
            continue;
        }
        let screen = cat.screen(s).map_err(|e| BenchError::Spec(e.to_string()))?;
        let camera = cat.camera(c).map_err(|e| BenchError::Spec(e.to_string()))?;
        for sign in [-1.0, 1.0] {
            units.push(Unit {
                pos,
                screen: screen.clone(),
                camera: camera.clone(),
                sign,
            });
        }
    }
    let gpu = if config.render
        && config.gpu
        && moire_render::Backend::Auto.resolve() == moire_render::Backend::Gpu
    {
        moire_render::GpuContext::new().ok()
    } else {
        None
    };
    let how = match (&gpu, config.gpu) {
        (Some(ctx), _) => Render::Gpu(ctx),
        (None, true) => Render::Simd,
        (None, false) => Render::Reference,
    };
    let backend = match how {
        Render::Gpu(_) => "gpu (wgpu/Vulkan)",
        Render::Simd => "simd (f32 tile kernel on the CPU)",
        Render::Reference => "cpu reference",
    }
    .to_string();
    let ctx = Ctx {
        spec,
        est,
        how,
        render: config.render,
        old,
        file: Mutex::new(file),
        progress: config
            .progress
            .then(|| Mutex::new(Progress::new(&units, spec.poses))),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.jobs.max(1))
        .build()
        .map_err(BenchError::Threads)?;
    let per_unit: Vec<(Vec<RangeResult>, usize, usize, usize)> = pool.install(|| {
        units
            .par_iter()
            .map(|u| {
                let poses = (0..spec.poses)
                    .map(|k| {
                        draw_pose(
                            spec.seed,
                            ((u.id() as u64) << 16) | k as u64,
                            spec.max_tilt_deg,
                            spec.max_roll_deg,
                        )
                    })
                    .collect();
                let mut pr = Prober {
                    ctx: &ctx,
                    unit: u,
                    poses,
                    overrides: spec.overrides(&u.camera),
                    probes: Vec::new(),
                    rendered: 0,
                    resumed: 0,
                };
                let rs = spec
                    .names()
                    .iter()
                    .map(|e| pr.search(e, &crit))
                    .collect::<Result<Vec<_>, _>>()?;
                if let Some(p) = &ctx.progress
                    && let Ok(mut p) = p.lock()
                {
                    p.units_done += 1;
                    if let Some(t) = p.units.get_mut(&u.id()) {
                        t.done = true;
                    }
                    p.unit_photos += pr.probes.len() * spec.poses;
                    p.draw();
                }
                Ok((rs, pr.probes.len(), pr.rendered, pr.resumed))
            })
            .collect::<Result<Vec<_>, BenchError>>()
    })?;
    if config.progress && !units.is_empty() {
        eprintln!();
    }
    drop(ctx);
    sort_results(&results)?;
    let mut outcome = RangeOutcome {
        results: Vec::new(),
        probes: 0,
        photos: 0,
        resumed: 0,
        rendered: 0,
        backend,
    };
    for (rs, probes, rendered, resumed) in per_unit {
        outcome.results.extend(rs);
        outcome.probes += probes;
        outcome.photos += probes * spec.poses;
        outcome.rendered += rendered;
        outcome.resumed += resumed;
    }
    let recs = report::parse(&std::fs::read_to_string(&results).map_err(io(&results))?);
    crate::report::ranges::write(out, spec, &crit, &outcome.results, outcome.photos, &recs)?;
    Ok(outcome)
}

/// Joins the folders of a sharded run (shards `0 … N−1` of one `N`, each once, one spec) into
/// `out`: `results.csv` of all their rows, then the reports recomputed from those rows alone (no
/// photo is rendered). The files are those of an unsharded run with the same spec, byte for
/// byte except the timing columns of `results.csv` (`time_ms`, `render_s`).
///
/// # Errors
/// [`BenchError::Spec`] for folders that are not one complete sharded run, [`BenchError::Io`].
pub fn merge(out: &Path, shards: &[PathBuf]) -> Result<RangeOutcome, BenchError> {
    let mut spec: Option<(Vec<u8>, RangeSpec)> = None;
    let mut seen = BTreeSet::new();
    let mut count = None;
    let mut rows: Vec<String> = Vec::new();
    for dir in shards {
        let p = dir.join("ranges.json");
        let bytes = std::fs::read(&p).map_err(io(&p))?;
        let s: RangeSpec = serde_json::from_slice(&bytes).map_err(json(&p))?;
        match &spec {
            Some((b, _)) if *b != bytes => {
                return Err(BenchError::Spec(format!(
                    "{} holds another spec than {}",
                    p.display(),
                    shards[0].join("ranges.json").display()
                )));
            }
            Some(_) => {}
            None => spec = Some((bytes, s)),
        }
        let sp = dir.join("shard.json");
        let text = std::fs::read_to_string(&sp).map_err(io(&sp))?;
        let kn: Vec<usize> = serde_json::from_str(&text).map_err(json(&sp))?;
        let [k, n] = kn[..] else {
            return Err(BenchError::Spec(format!("{}: want [K, N]", sp.display())));
        };
        if *count.get_or_insert(n) != n {
            return Err(BenchError::Spec(format!(
                "{}: shard {k}/{n}, but another folder is of {} shards",
                dir.display(),
                count.unwrap_or(n)
            )));
        }
        if !seen.insert(k) {
            return Err(BenchError::Spec(format!("shard {k}/{n} given twice")));
        }
        let rp = dir.join("results.csv");
        let text = std::fs::read_to_string(&rp).map_err(io(&rp))?;
        let mut lines = text.lines();
        if lines.next() != Some(runner::HEADER) {
            return Err(BenchError::Spec(format!(
                "{}: line 1 is not the results header",
                rp.display()
            )));
        }
        rows.extend(lines.map(str::to_string));
    }
    let (Some((_, spec)), Some(n)) = (spec, count) else {
        return Err(BenchError::Spec("merge: no shard folders given".into()));
    };
    if seen.len() != n {
        let missing: Vec<String> = (0..n)
            .filter(|k| !seen.contains(k))
            .map(|k| format!("{k}/{n}"))
            .collect();
        return Err(BenchError::Spec(format!(
            "merge: shard(s) {} missing",
            missing.join(", ")
        )));
    }
    if out.join("results.csv").exists() || out.join("ranges.json").exists() {
        return Err(BenchError::Spec(format!(
            "{} already holds a run: merge into a new folder",
            out.display()
        )));
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    let mut text = String::from(runner::HEADER);
    text.push('\n');
    for l in rows {
        text.push_str(&l);
        text.push('\n');
    }
    write_atomic(&out.join("results.csv"), text.as_bytes())?;
    run(
        &RangeConfig {
            spec,
            shard: None,
            jobs: 1,
            gpu: true,
            progress: false,
            render: false,
        },
        out,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ETA prices each pair-side's remaining photos at its camera's measured rate, an
    /// unmeasured camera at the measured seconds per megapixel, and scales by the parallelism.
    #[test]
    fn the_eta_prices_each_camera_at_its_own_rate() {
        let cat = Catalog::builtin();
        let unit = |pos, c: &str| Unit {
            pos,
            screen: cat.screen("S1").unwrap(),
            camera: cat.camera(c).unwrap(),
            sign: 1.0,
        };
        let units = [unit(0, "C1"), unit(1, "C6")];
        let mpx = |u: &Unit| {
            let [w, h] = u.camera.resolution_px;
            f64::from(w) * f64::from(h) * 1e-6
        };
        let mut p = Progress::new(&units, 4);
        assert_eq!(p.eta_s(60.0, 10.0), 0.0, "nothing measured yet");
        // 10 C1 photos took 20 s of photo time in 10 s of wall time (two at a time).
        p.cost.insert("C1".into(), (20.0, 10));
        p.units.get_mut(&units[0].id()).unwrap().photos = 10;
        let c6_per_photo = 2.0 * mpx(&units[1]) / mpx(&units[0]);
        let want = (50.0 * 2.0 + 60.0 * c6_per_photo) * 10.0 / 20.0;
        assert!((p.eta_s(60.0, 10.0) - want).abs() < 1e-9 * want);
        // C6 measured at 10 s per photo; the C1 pair-side finished.
        p.cost.insert("C6".into(), (30.0, 3));
        p.units.get_mut(&units[1].id()).unwrap().photos = 3;
        p.units.get_mut(&units[0].id()).unwrap().done = true;
        let want = 57.0 * 10.0 * 10.0 / 50.0;
        assert!((p.eta_s(60.0, 10.0) - want).abs() < 1e-9 * want);
    }

    #[test]
    fn criteria_parse_and_round_trip() {
        for s in ["pose", "pose:1:1", "pose:0.5:2", "resolved", "resolved:2.5"] {
            let c = Criterion::parse(s).unwrap();
            assert_eq!(Criterion::parse(&c.label()).unwrap(), c);
        }
        assert_eq!(
            Criterion::parse("resolved").unwrap(),
            Criterion::Resolved { distance_pct: 1.0 }
        );
        for bad in ["", "pose:1", "pose:x:1", "resolved:-1", "distance:1"] {
            assert!(Criterion::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn scene_keys_follow_the_crop_and_bad_keys_fail_the_check() {
        let cat = Catalog::builtin();
        let cam = cat.camera("C1").unwrap();
        let spec = RangeSpec {
            resolution_pct: 50.0,
            scene_keys: vec!["sensor.noise=false".into()],
            ..RangeSpec::new(vec![("S1".into(), "C1".into())])
        };
        let o = spec.overrides(&cam);
        assert_eq!(o.len(), 2);
        assert!(o[0].starts_with("camera.resolution_px="), "{o:?}");
        assert_eq!(o[1], "sensor.noise=false");
        spec.check().unwrap();
        let bad = RangeSpec {
            scene_keys: vec!["pose.yawdeg=3".into()],
            ..spec
        };
        let e = bad.check().unwrap_err().to_string();
        assert!(e.contains("pose.yawdeg"), "{e}");
    }

    #[test]
    fn the_crop_keeps_whole_colour_cells_and_the_search_points_fall_on_their_side() {
        let cat = Catalog::builtin();
        for c in cat.camera_ids() {
            let cam = cat.camera(&c).unwrap();
            let spec = RangeSpec {
                resolution_pct: 25.0,
                ..RangeSpec::new(vec![("S1".into(), c.clone())])
            };
            let v = crop_px(&spec.crop(&cam).unwrap());
            let m = 4 * cam.cfa_cell * cam.binning;
            assert!(v[0] % m == 0 && v[1] % m == 0, "{c}: {v:?}");
            let r = v[0] as f64 / cam.resolution_px[0] as f64;
            assert!((r - 0.25).abs() < 0.01, "{c}: {r}");
            for s in cat.screen_ids() {
                let screen = cat.screen(&s).unwrap();
                let dc = critical_distance_mm(&screen, &cam);
                for sign in [-1.0, 1.0] {
                    let u = Unit {
                        pos: 0,
                        screen: screen.clone(),
                        camera: cam.clone(),
                        sign,
                    };
                    for x in SEED_CPP.iter().chain(&OUTER_CPP).chain(&INNER_CPP) {
                        let d = u.distance_mm(*x);
                        assert!((d - dc) * sign > 0.0 && d > 3.0 * cam.focal_length_mm);
                    }
                }
            }
        }
    }
}
