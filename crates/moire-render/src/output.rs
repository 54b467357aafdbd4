//! Stage 6 — output: `photo.png`, `raw.png` and `truth.json`, each written to a temporary
//! name in the output folder and renamed, so a failed render leaves no partial file.

use std::io::Write;
use std::path::{Path, PathBuf};

use image::{ImageBuffer, ImageEncoder, Luma, Rgb};

use crate::Photo;
use crate::errors::RenderError;

/// Paths of the files written by [`write_photo`].
#[derive(Debug, Clone)]
pub struct Written {
    /// Demosaiced 8-bit sRGB photo.
    pub photo: PathBuf,
    /// 16-bit CFA mosaic in DN.
    pub raw: PathBuf,
    /// Ground truth.
    pub truth: PathBuf,
}

/// Writes a rendered photo into `dir` (created if missing).
///
/// # Errors
/// [`RenderError::Write`] / [`RenderError::Encode`]; files already renamed into place by this
/// call are removed again, so either all three files are new or none is.
pub fn write_photo(photo: &Photo, dir: &Path) -> Result<Written, RenderError> {
    let werr = |p: &Path| {
        let p = p.display().to_string();
        move |source| RenderError::Write {
            path: p.clone(),
            source,
        }
    };
    std::fs::create_dir_all(dir).map_err(werr(dir))?;
    let [w, h] = photo.truth.image_size;
    let png = encode_png_rgb8(&photo.rgb, w, h).map_err(|reason| RenderError::Encode {
        path: "photo.png".into(),
        reason,
    })?;
    let raw = encode_png_l16(&photo.raw_dn, w, h).map_err(|reason| RenderError::Encode {
        path: "raw.png".into(),
        reason,
    })?;
    let mut truth = serde_json::to_vec_pretty(&photo.truth).map_err(|e| RenderError::Encode {
        path: "truth.json".into(),
        reason: e.to_string(),
    })?;
    truth.push(b'\n');
    let files: [(&str, &[u8]); 3] = [
        ("photo.png", &png),
        ("raw.png", &raw),
        ("truth.json", &truth),
    ];
    let mut temps = Vec::new();
    for (name, bytes) in files {
        let tmp = dir.join(format!(".{name}.partial"));
        let res = std::fs::File::create(&tmp).and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        });
        if let Err(e) = res {
            let _ = std::fs::remove_file(&tmp);
            for t in &temps {
                let _ = std::fs::remove_file(t);
            }
            return Err(werr(&tmp)(e));
        }
        temps.push(tmp);
    }
    let finals: Vec<PathBuf> = files.iter().map(|(n, _)| dir.join(n)).collect();
    for (k, (tmp, fin)) in temps.iter().zip(&finals).enumerate() {
        if let Err(e) = std::fs::rename(tmp, fin) {
            for f in &finals[..k] {
                let _ = std::fs::remove_file(f);
            }
            for t in &temps[k..] {
                let _ = std::fs::remove_file(t);
            }
            return Err(werr(fin)(e));
        }
    }
    Ok(Written {
        photo: finals[0].clone(),
        raw: finals[1].clone(),
        truth: finals[2].clone(),
    })
}

/// PNG bytes of an 8-bit RGB image (deterministic: fixed compression settings, no metadata).
pub fn encode_png_rgb8(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let img: ImageBuffer<Rgb<u8>, &[u8]> =
        ImageBuffer::from_raw(w, h, rgb).ok_or("size mismatch")?;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(img.as_raw(), w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// PNG bytes of a 16-bit grey image.
pub fn encode_png_l16(v: &[u16], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let img: ImageBuffer<Luma<u16>, &[u16]> =
        ImageBuffer::from_raw(w, h, v).ok_or("size mismatch")?;
    let mut out = Vec::new();
    // The encoder takes native-endian samples and writes PNG's big-endian order itself.
    let bytes: Vec<u8> = img.as_raw().iter().flat_map(|s| s.to_ne_bytes()).collect();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, w, h, image::ExtendedColorType::L16)
        .map_err(|e| e.to_string())?;
    Ok(out)
}
