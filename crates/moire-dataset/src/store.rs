//! Durable files: write-and-rename with fsync, the manifest, and the per-split BOP files that
//! are regenerated from it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::DatasetError;

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

pub(crate) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Prefix of temporary files; they are removed on resume and never listed in the manifest.
pub const TMP_PREFIX: &str = ".partial-";

/// Writes `bytes` to `path` durably: a temporary name in the same folder, fsync, rename. The
/// folder itself is not synced here (see [`sync_dir`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!("{TMP_PREFIX}{name}"));
    moire_model::files::write_atomic_via(&tmp, path, bytes).map_err(|e| io_err(&e.path)(e.source))
}

/// fsyncs a folder so the renames inside it survive a power cut.
pub fn sync_dir(dir: &Path) -> Result<(), DatasetError> {
    std::fs::File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io_err(dir))
}

/// One file of a photo, as listed in the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Path relative to the dataset folder, `/`-separated.
    pub path: String,
    /// Size in bytes.
    pub bytes: u64,
    /// Hex SHA-256.
    pub sha256: String,
}

/// The BOP ground truth of one photo (model = the screen, obj_id 1, model frame = screen frame).
#[allow(non_snake_case)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gt {
    /// Intrinsics of the photo, row-major 3×3, pixels.
    pub cam_K: [f64; 9],
    /// Rotation screen → camera (OpenCV), row-major 3×3.
    pub cam_R_m2c: [f64; 9],
    /// Translation screen → camera, mm.
    pub cam_t_m2c: [f64; 3],
    /// `[width, height]` of the photo.
    pub image_size: [u32; 2],
}

/// One manifest line: a finished photo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Photo index (= BOP image id).
    pub index: u64,
    /// Split folder.
    pub split: String,
    /// Its files with checksums.
    pub files: Vec<FileEntry>,
    /// BOP pose and intrinsics.
    pub gt: Gt,
    /// The photo's resolved parameters (see `PhotoParams`).
    pub params: serde_json::Value,
}

impl Entry {
    /// The manifest line, with its newline.
    pub fn line(&self) -> Vec<u8> {
        let mut v = serde_json::to_vec(self).unwrap_or_default();
        v.push(b'\n');
        v
    }
}

/// Reads a manifest: complete, parseable lines in file order, and whether anything (a torn last
/// line, an unparseable line) was dropped.
pub fn read_manifest(path: &Path) -> Result<(Vec<Entry>, bool), DatasetError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), false)),
        Err(e) => return Err(io_err(path)(e)),
    };
    let mut out = Vec::new();
    let mut dropped = false;
    let mut rest: &[u8] = &bytes;
    while !rest.is_empty() {
        match rest.iter().position(|&b| b == b'\n') {
            Some(n) => {
                match serde_json::from_slice::<Entry>(&rest[..n]) {
                    Ok(e) => out.push(e),
                    Err(_) => dropped = true,
                }
                rest = &rest[n + 1..];
            }
            None => {
                dropped = true; // torn last line
                break;
            }
        }
    }
    Ok((out, dropped))
}

/// Bytes of a manifest holding `entries` sorted by index.
pub fn manifest_bytes(entries: &[Entry]) -> Vec<u8> {
    let mut sorted: Vec<&Entry> = entries.iter().collect();
    sorted.sort_by_key(|e| e.index);
    sorted.iter().flat_map(|e| e.line()).collect()
}

#[allow(non_snake_case)]
#[derive(Serialize)]
struct BopCamera {
    cam_K: [f64; 9],
    depth_scale: f64,
    cam_R_w2c: [f64; 9],
    cam_t_w2c: [f64; 3],
}

#[allow(non_snake_case)]
#[derive(Serialize)]
struct BopGt {
    cam_R_m2c: [f64; 9],
    cam_t_m2c: [f64; 3],
    obj_id: u32,
}

/// `scene_camera.json` and `scene_gt.json` of every split that has photos, as
/// `(relative path, bytes)`, generated from the manifest alone (keys in image-id order).
pub fn split_files(entries: &[Entry]) -> Vec<(String, Vec<u8>)> {
    let mut cams: BTreeMap<&str, BTreeMap<u64, BopCamera>> = BTreeMap::new();
    let mut gts: BTreeMap<&str, BTreeMap<u64, Vec<BopGt>>> = BTreeMap::new();
    for e in entries {
        let g = &e.gt;
        cams.entry(&e.split).or_default().insert(
            e.index,
            BopCamera {
                cam_K: g.cam_K,
                depth_scale: 1.0,
                cam_R_w2c: g.cam_R_m2c,
                cam_t_w2c: g.cam_t_m2c,
            },
        );
        gts.entry(&e.split).or_default().insert(
            e.index,
            vec![BopGt {
                cam_R_m2c: g.cam_R_m2c,
                cam_t_m2c: g.cam_t_m2c,
                obj_id: 1,
            }],
        );
    }
    let mut out = Vec::new();
    for (split, m) in &cams {
        let mut b = serde_json::to_vec_pretty(m).unwrap_or_default();
        b.push(b'\n');
        out.push((format!("{split}/scene_camera.json"), b));
        let mut b = serde_json::to_vec_pretty(&gts[split]).unwrap_or_default();
        b.push(b'\n');
        out.push((format!("{split}/scene_gt.json"), b));
    }
    out
}

/// Joins a `/`-separated relative path onto a folder.
pub fn join(dir: &Path, rel: &str) -> PathBuf {
    rel.split('/').fold(dir.to_path_buf(), |p, s| p.join(s))
}
