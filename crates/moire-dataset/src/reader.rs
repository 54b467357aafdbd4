//! Reading a finished (or partly rendered) dataset folder photo by photo: the manifest's
//! entries in index order and, per photo, the decoded sRGB photo, the raw CFA mosaic and the
//! truth, optionally checked against the manifest's sizes and SHA-256 sums.

use std::path::{Path, PathBuf};

use crate::store::{self, Entry, FileEntry, io_err, join, sha256_hex};
use crate::{DatasetError, DatasetInfo};

/// One photo of a dataset, decoded.
#[derive(Debug, Clone)]
pub struct Sample {
    /// `[width, height]` of the photo, px.
    pub size_px: [u32; 2],
    /// The photo (`rgb/NNNNNN.png`, else `.jpg`), 8-bit sRGB, row-major interleaved RGB.
    pub rgb: Vec<u8>,
    /// The raw CFA mosaic in DN from `raw/NNNNNN.png`, row-major; `None` when the dataset
    /// stored no PNG mosaic (no raw output, or DNG only).
    pub raw_dn: Option<Vec<u16>>,
    /// The text of `truth/NNNNNN.json` (the renderer's full truth).
    pub truth_json: String,
}

/// A dataset folder opened for reading.
#[derive(Debug, Clone)]
pub struct Reader {
    dir: PathBuf,
    info: DatasetInfo,
    entries: Vec<Entry>,
    torn: bool,
}

impl Reader {
    /// Opens `dir`: reads `dataset.json` and the manifest (complete lines only; see
    /// [`Reader::torn`]), entries sorted by photo index.
    ///
    /// # Errors
    /// [`DatasetError::Invalid`] when `dir` has no `dataset.json`, I/O errors naming the file.
    pub fn open(dir: &Path) -> Result<Reader, DatasetError> {
        let info = DatasetInfo::read(dir)?.ok_or_else(|| {
            DatasetError::Invalid(format!(
                "{}: no dataset.json: not a moire dataset folder",
                dir.display()
            ))
        })?;
        let (mut entries, torn) = store::read_manifest(&dir.join("manifest.jsonl"))?;
        entries.sort_by_key(|e| e.index);
        entries.dedup_by_key(|e| e.index);
        Ok(Reader {
            dir: dir.to_path_buf(),
            info,
            entries,
            torn,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The folder's `dataset.json`.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// The finished photos' manifest entries, in index order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Whether the manifest had a torn or unparseable line (an interrupted run); such lines are
    /// not among [`Reader::entries`].
    pub fn torn(&self) -> bool {
        self.torn
    }

    /// Reads one listed file; with `verify`, checks its size and SHA-256 against the manifest.
    ///
    /// # Errors
    /// I/O errors naming the file; [`DatasetError::Invalid`] `corrupt: PATH (…)` on a mismatch.
    pub fn read_file(&self, file: &FileEntry, verify: bool) -> Result<Vec<u8>, DatasetError> {
        let path = join(&self.dir, &file.path);
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        if verify {
            if bytes.len() as u64 != file.bytes {
                return Err(DatasetError::Invalid(format!(
                    "corrupt: {} ({} bytes, the manifest says {})",
                    file.path,
                    bytes.len(),
                    file.bytes
                )));
            }
            if sha256_hex(&bytes) != file.sha256 {
                return Err(DatasetError::Invalid(format!(
                    "corrupt: {} (SHA-256 mismatch)",
                    file.path
                )));
            }
        }
        Ok(bytes)
    }

    /// Decodes photo number `pos` of [`Reader::entries`] (not the photo index).
    ///
    /// # Errors
    /// As [`Reader::read_file`]; [`DatasetError::Invalid`] naming the file when it is missing
    /// from the entry, cannot be decoded or has another size than the manifest's.
    pub fn sample(&self, pos: usize, verify: bool) -> Result<Sample, DatasetError> {
        let e = self.entries.get(pos).ok_or_else(|| {
            DatasetError::Invalid(format!(
                "photo {pos} of {}: out of range",
                self.entries.len()
            ))
        })?;
        let [w, h] = e.gt.image_size;
        let find = |folder: &str, ext: &str| {
            e.files.iter().find(|f| {
                f.path.starts_with(&format!("{}/{folder}/", e.split)) && f.path.ends_with(ext)
            })
        };
        let invalid = |f: &FileEntry, what: String| {
            DatasetError::Invalid(format!("{}: {what}", join(&self.dir, &f.path).display()))
        };
        let check_size = |f: &FileEntry, got: (u32, u32)| {
            if got == (w, h) {
                Ok(())
            } else {
                Err(invalid(
                    f,
                    format!("{}×{} px, the manifest says {w}×{h}", got.0, got.1),
                ))
            }
        };
        let photo = find("rgb", ".png")
            .or_else(|| find("rgb", ".jpg"))
            .ok_or_else(|| {
                DatasetError::Invalid(format!(
                    "photo {}: the manifest lists no rgb/ file",
                    e.index
                ))
            })?;
        let img = image::load_from_memory(&self.read_file(photo, verify)?)
            .map_err(|err| invalid(photo, format!("cannot decode: {err}")))?
            .into_rgb8();
        check_size(photo, img.dimensions())?;
        let raw_dn = match find("raw", ".png") {
            Some(f) => {
                let img = image::load_from_memory(&self.read_file(f, verify)?)
                    .map_err(|err| invalid(f, format!("cannot decode: {err}")))?;
                if !matches!(img, image::DynamicImage::ImageLuma16(_)) {
                    return Err(invalid(f, "not a 16-bit grey PNG".into()));
                }
                let img = img.into_luma16();
                check_size(f, img.dimensions())?;
                Some(img.into_raw())
            }
            None => None,
        };
        let truth = find("truth", ".json").ok_or_else(|| {
            DatasetError::Invalid(format!(
                "photo {}: the manifest lists no truth/ file",
                e.index
            ))
        })?;
        let truth_json = String::from_utf8(self.read_file(truth, verify)?)
            .map_err(|_| invalid(truth, "not UTF-8".into()))?;
        Ok(Sample {
            size_px: [w, h],
            rgb: img.into_raw(),
            raw_dn,
            truth_json,
        })
    }
}
