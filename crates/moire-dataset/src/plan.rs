//! Per-photo parameters: a pure function of (spec, photo index). Every draw is counter-based —
//! `moire_model::rng::uniform(master_seed, index, draw)` — so a photo's parameters do not
//! depend on the count, the shard, the number of jobs or the order photos are rendered in.

use std::collections::BTreeMap;
use std::path::Path;

use moire_model::rng::uniform;
use moire_model::{ModelError, Scene};
use serde::Serialize;

use crate::spec::{ContentChoice, Spec, Vary, map_scene_error, segs};

/// Draw numbers of the counter-based generator (fixed forever: changing one changes datasets).
mod draw {
    pub const PAIR: u64 = 1;
    pub const DISTANCE: u64 = 2;
    pub const YAW: u64 = 3;
    pub const PITCH: u64 = 4;
    pub const ROLL: u64 = 5;
    pub const CONTENT: u64 = 6;
    pub const CONTENT_ITEM: u64 = 7;
    pub const BRIGHTNESS: u64 = 8;
    pub const SCENE_SEED: u64 = 9;
    /// `[vary]` keys draw at `VARY + fnv1a(key)` (stable when keys are added or removed).
    pub const VARY: u64 = 1 << 32;
    /// The split's low-discrepancy offset (drawn at photo index `u64::MAX`).
    pub const SPLIT: u64 = 10;
}

/// The three splits, in file-system order.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// Everything that defines one photo; written to the manifest as its resolved parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhotoParams {
    /// Photo index in `0..count` (also the BOP image id).
    pub index: u64,
    /// `train`, `val` or `test`.
    pub split: &'static str,
    /// Screen id.
    pub screen: String,
    /// Camera id.
    pub camera: String,
    /// Critical distance of the pair, mm.
    pub critical_distance_mm: f64,
    /// Optical centre → target, mm.
    pub distance_mm: f64,
    /// Degrees.
    pub yaw_deg: f64,
    /// Degrees.
    pub pitch_deg: f64,
    /// Degrees.
    pub roll_deg: f64,
    /// Scene content string (image paths relative to the spec's folder).
    pub content: String,
    /// Fraction of peak luminance.
    pub brightness: f64,
    /// The scene's own seed (noise), drawn from the master seed.
    pub scene_seed: u64,
    /// Render window `[x0, y0, w, h]`, absent for the full frame.
    pub window_px: Option<[u32; 4]>,
    /// Values drawn for `[vary]` keys.
    pub vary: BTreeMap<String, toml::Value>,
    #[serde(skip)]
    pair: usize,
}

fn round(v: f64, step: f64) -> f64 {
    let r = (v / step).round() * step;
    // Print cleanly: go through the shortest decimal of the rounded value.
    format!("{r:.6}").parse().unwrap_or(r)
}

fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Split of photo `index`: a golden-ratio (Weyl) sequence with a seed-drawn offset, so the
/// realised fractions of any prefix `0..n` are within about `2/n` of the spec's, yet the split
/// of a photo depends on (seed, index) alone.
pub fn split_of(spec: &Spec, index: u64) -> &'static str {
    const PHI_INV: f64 = 0.618_033_988_749_894_9;
    let u0 = uniform(spec.seed, u64::MAX, draw::SPLIT);
    // Exact modular step in 64-bit fixed point (no drift for large indices).
    let step = (PHI_INV * (1u64 << 63) as f64 * 2.0) as u64;
    let off = (u0 * (1u64 << 63) as f64 * 2.0) as u64;
    let v = off.wrapping_add(step.wrapping_mul(index)) as f64 / 18_446_744_073_709_551_616.0;
    let s = spec.split;
    if v < s.train {
        "train"
    } else if v < s.train + s.val {
        "val"
    } else if s.test > 0.0 {
        "test"
    } else if s.val > 0.0 {
        "val"
    } else {
        "train"
    }
}

fn window_for(spec: &Spec, scene_camera: &moire_model::Camera) -> Option<[u32; 4]> {
    if let Some(w) = spec.render.window_px {
        return Some(w);
    }
    let [w, h] = spec.render.window_center_px?;
    let [iw, ih] = scene_camera.output_size_px();
    let p = scene_camera.cfa_period_px();
    let x0 = (iw.saturating_sub(w) / 2) / p * p;
    let y0 = (ih.saturating_sub(h) / 2) / p * p;
    Some([x0, y0, w, h])
}

impl PhotoParams {
    /// The parameters of photo `index`.
    pub fn draw(spec: &Spec, index: u64) -> PhotoParams {
        let u = |d: u64| uniform(spec.seed, index, d);
        let pick = |d: u64, n: usize| ((u(d) * n as f64) as usize).min(n - 1);
        let pi = pick(draw::PAIR, spec.pairs.len());
        let pair = &spec.pairs[pi];
        let p = &spec.pose;
        let content = match &spec.contents[pick(draw::CONTENT, spec.contents.len())] {
            ContentChoice::Fixed(s) => s.clone(),
            ContentChoice::Folder(l) => l[pick(draw::CONTENT_ITEM, l.len())].clone(),
        };
        let vary = spec
            .vary
            .iter()
            .map(|(k, v)| {
                let d = draw::VARY.wrapping_add(fnv1a(k));
                let val = match v {
                    Vary::Range(r) => toml::Value::Float(round(r.at(u(d)), 1e-6)),
                    Vary::OneOf(l) => l[pick(d, l.len())].clone(),
                };
                (k.clone(), val)
            })
            .collect();
        let scene_seed = (u(draw::SCENE_SEED) * 9_007_199_254_740_992.0) as u64;
        PhotoParams {
            index,
            split: split_of(spec, index),
            screen: pair.screen.clone(),
            camera: pair.camera.clone(),
            critical_distance_mm: round(pair.critical_mm, 1e-3),
            distance_mm: round(pair.distance_mm.at(u(draw::DISTANCE)), 1e-3),
            yaw_deg: round(p.yaw_deg.at(u(draw::YAW)), 1e-4),
            pitch_deg: round(p.pitch_deg.at(u(draw::PITCH)), 1e-4),
            roll_deg: round(p.roll_deg.at(u(draw::ROLL)), 1e-4),
            content,
            brightness: round(spec.brightness.at(u(draw::BRIGHTNESS)), 1e-4),
            scene_seed,
            window_px: None,
            vary,
            pair: pi,
        }
    }

    /// A corner of pair `pair`'s parameter box (spec checks).
    pub(crate) fn corner(
        spec: &Spec,
        pair: usize,
        distance_mm: f64,
        yaw_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
    ) -> PhotoParams {
        let content = match &spec.contents[0] {
            ContentChoice::Fixed(s) => s.clone(),
            ContentChoice::Folder(l) => l[0].clone(),
        };
        PhotoParams {
            index: u64::MAX,
            split: "train",
            screen: spec.pairs[pair].screen.clone(),
            camera: spec.pairs[pair].camera.clone(),
            critical_distance_mm: spec.pairs[pair].critical_mm,
            distance_mm,
            yaw_deg,
            pitch_deg,
            roll_deg,
            content,
            brightness: spec.brightness.lo,
            scene_seed: 0,
            window_px: None,
            vary: BTreeMap::new(),
            pair,
        }
    }

    /// File stem of this photo (`000042`).
    pub fn stem(&self) -> String {
        format!("{:06}", self.index)
    }

    /// The `--set` overrides this photo applies on top of the spec's `[scene]` keys, and the
    /// spec key each one comes from (for error messages).
    pub fn overrides(&self, spec: &Spec) -> Vec<(String, Vec<String>)> {
        let s = |v: &str| toml::Value::String(v.into()).to_string();
        let fl = |v: f64| toml::Value::Float(v).to_string();
        let dkey = spec
            .pairs
            .get(self.pair)
            .map(|p| p.distance_key.clone())
            .unwrap_or_else(|| segs("pose.distance_mm"));
        let mut o = vec![
            (format!("seed={}", self.scene_seed), segs("seed")),
            (format!("screen.id={}", s(&self.screen)), segs("devices")),
            (format!("camera.id={}", s(&self.camera)), segs("devices")),
            (
                format!("screen.content={}", s(&self.content)),
                segs("screen.contents"),
            ),
            (
                format!("screen.brightness={}", fl(self.brightness)),
                segs("screen.brightness"),
            ),
            (format!("pose.distance_mm={}", fl(self.distance_mm)), dkey),
            (
                format!("pose.yaw_deg={}", fl(self.yaw_deg)),
                segs("pose.yaw_deg"),
            ),
            (
                format!("pose.pitch_deg={}", fl(self.pitch_deg)),
                segs("pose.pitch_deg"),
            ),
            (
                format!("pose.roll_deg={}", fl(self.roll_deg)),
                segs("pose.roll_deg"),
            ),
        ];
        if let Some([x0, y0, w, h]) = self.window_px {
            let key = if spec.render.window_px.is_some() {
                segs("render.window_px")
            } else {
                segs("render.window_center_px")
            };
            o.push((format!("render.window_px=[{x0}, {y0}, {w}, {h}]"), key));
        }
        for (k, v) in &self.vary {
            o.push((format!("{k}={v}"), vec!["vary".into(), k.clone()]));
        }
        if spec.output.photo.iter().any(|f| f == "jpeg") {
            o.push(("isp.jpeg=true".into(), segs("output.photo")));
        }
        o
    }
}

/// Builds the scene of a photo (filling in its window, which depends on the resolved camera).
///
/// # Errors
/// A [`ModelError`] located in the spec: at the `[scene]` key, or at the spec key whose drawn
/// value the scene rejected.
pub fn build_scene(spec: &Spec, params: &PhotoParams) -> Result<(Scene, PhotoParams), ModelError> {
    let mut params = params.clone();
    let attempt = |params: &PhotoParams| {
        let ov = params.overrides(spec);
        let sets: Vec<String> = ov.iter().map(|(s, _)| s.clone()).collect();
        let map: BTreeMap<String, Vec<String>> = ov
            .into_iter()
            .map(|(s, k)| {
                (
                    s.split_once('=').map(|(a, _)| a).unwrap_or("").to_string(),
                    k,
                )
            })
            .collect();
        Scene::from_toml(&spec.scene_text, "[scene]", &spec.base_dir, &sets).map_err(|e| {
            let e = map_scene_error(e, &spec.path, &spec.text, &map);
            with_context(e, params)
        })
    };
    let mut scene = attempt(&params)?;
    let win = window_for(spec, &scene.camera);
    if win.is_some() {
        params.window_px = win;
        scene = attempt(&params)?;
    }
    Ok((scene, params))
}

fn with_context(e: ModelError, p: &PhotoParams) -> ModelError {
    match e {
        ModelError::Field {
            origin,
            key,
            message,
        } => ModelError::Field {
            origin,
            key,
            message: format!(
                "{message} ({}: {} × {} at {} mm, yaw {}°, pitch {}°, roll {}°)",
                if p.index == u64::MAX {
                    "at a corner of the spec's ranges".to_string()
                } else {
                    format!("photo {}", p.index)
                },
                p.screen,
                p.camera,
                p.distance_mm,
                p.yaw_deg,
                p.pitch_deg,
                p.roll_deg
            ),
        },
        other => other,
    }
}

impl Spec {
    /// Loads and checks a spec file ([`Spec::from_toml`]).
    ///
    /// # Errors
    /// [`ModelError`] naming the file, key, line and column.
    pub fn load(path: &Path) -> Result<Spec, ModelError> {
        let text = moire_model::catalog::read_text(path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Spec::from_toml(&text, &path.display().to_string(), &base)
    }

    /// Parses and checks spec text; relative content paths are taken from `base_dir`. Three
    /// stages: parse (TOML into typed tables), check (values, keys, devices, pairs; both in
    /// `spec.rs`), plan (every pair built as scenes at the corners of its ranges, here).
    ///
    /// # Errors
    /// [`ModelError`] naming the file, key, line and column.
    pub fn from_toml(text: &str, path: &str, base_dir: &Path) -> Result<Spec, ModelError> {
        let spec = Spec::parse_and_check(text, path, base_dir)?;
        check_corners(&spec)?;
        Ok(spec)
    }
}

/// Resolves every pair at the corners of its distance and tilt ranges (and every `[vary]`
/// extreme), so a spec whose photos could not all be built fails before any render.
fn check_corners(spec: &Spec) -> Result<(), ModelError> {
    let p = &spec.pose;
    for (pi, pair) in spec.pairs.iter().enumerate() {
        for d in [pair.distance_mm.lo, pair.distance_mm.hi] {
            for yaw in [p.yaw_deg.lo, p.yaw_deg.hi] {
                for pitch in [p.pitch_deg.lo, p.pitch_deg.hi] {
                    let params = PhotoParams::corner(spec, pi, d, yaw, pitch, p.roll_deg.lo);
                    build_scene(spec, &params)?;
                }
            }
        }
    }
    // Each [vary] extreme once, on the first pair's nearest corner.
    for (k, v) in &spec.vary {
        let values: Vec<toml::Value> = match v {
            Vary::Range(r) => vec![toml::Value::Float(r.lo), toml::Value::Float(r.hi)],
            Vary::OneOf(l) => l.clone(),
        };
        for val in values {
            let mut params = PhotoParams::corner(
                spec,
                0,
                spec.pairs[0].distance_mm.lo,
                p.yaw_deg.lo,
                p.pitch_deg.lo,
                p.roll_deg.lo,
            );
            params.vary.insert(k.clone(), val);
            build_scene(spec, &params)?;
        }
    }
    Ok(())
}
