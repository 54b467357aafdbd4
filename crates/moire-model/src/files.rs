//! Durable writes shared by the renderer, the bench and the dataset: a file is written under a
//! temporary name in its own folder, fsynced, then renamed over the final name, so a reader (or
//! a run resumed after `kill -9` or a power cut) sees the old file or the whole new one, never a
//! part.

use std::io::Write as _;
use std::path::{Path, PathBuf};

/// A failed write: which file, and why.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct WriteError {
    /// The file that could not be written or renamed.
    pub path: PathBuf,
    /// The operating system's error.
    #[source]
    pub source: std::io::Error,
}

/// The default temporary name of `path`: `.NAME.partial` in the same folder.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    path.with_file_name(format!(".{name}.partial"))
}

/// Writes `bytes` to `path` and fsyncs it; a half-written file is removed.
///
/// # Errors
/// [`WriteError`] naming `path`.
pub fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let res = std::fs::File::create(path).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    res.map_err(|source| {
        let _ = std::fs::remove_file(path);
        WriteError {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// Writes `bytes` to `path` through the temporary file `tmp` (same folder): write, fsync,
/// rename. On failure neither `tmp` nor a partial `path` is left. The folder itself is not
/// fsynced.
///
/// # Errors
/// [`WriteError`] naming the file that failed.
pub fn write_atomic_via(tmp: &Path, path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_synced(tmp, bytes)?;
    std::fs::rename(tmp, path).map_err(|source| {
        let _ = std::fs::remove_file(tmp);
        WriteError {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// [`write_atomic_via`] with the temporary name [`temp_path`].
///
/// # Errors
/// [`WriteError`] naming the file that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_atomic_via(&temp_path(path), path, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_whole_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("moire-files-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two!").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two!");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        let e = write_atomic(&dir.join("missing/b.txt"), b"x").unwrap_err();
        assert!(e.path.ends_with(".b.txt.partial"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
