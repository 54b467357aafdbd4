//! Stage 6 — output: `photo.png` (or `photo.jpg` with `isp.jpeg`), `raw.png`, `raw.dng`,
//! `truth.json`, and the truth in BOP format (`scene_camera.json`, `scene_gt.json`), each
//! written to a temporary name in the output folder and renamed, so a failed render leaves no
//! partial file and no mix of old and new files.

use std::io::Write;
use std::path::{Path, PathBuf};

use image::{ImageBuffer, ImageEncoder, Luma, Rgb};

use crate::Photo;
use crate::errors::RenderError;

/// Paths of the files written by [`write_photo`].
#[derive(Debug, Clone)]
pub struct Written {
    /// Demosaiced 8-bit sRGB photo (`photo.png`, or `photo.jpg` with `isp.jpeg`).
    pub photo: PathBuf,
    /// 16-bit CFA mosaic in DN (`raw.png`).
    pub raw: PathBuf,
    /// The same mosaic as a DNG (`raw.dng`).
    pub dng: PathBuf,
    /// Ground truth.
    pub truth: PathBuf,
    /// BOP camera file (`scene_camera.json`: `cam_K`, `depth_scale`).
    pub bop_camera: PathBuf,
    /// BOP ground truth (`scene_gt.json`: `cam_R_m2c`, `cam_t_m2c`, `obj_id` 1 = the screen).
    pub bop_gt: PathBuf,
}

/// The BOP-format truth (`scene_camera.json`, `scene_gt.json`) of a photo, image id 0. The
/// model frame is the screen frame (mm), so `cam_R_m2c` = `R_w2c` and `cam_t_m2c` = `t_w2c_mm`.
pub fn bop_json(truth: &moire_model::Truth) -> (serde_json::Value, serde_json::Value) {
    let k: Vec<f64> = truth.K.iter().flatten().copied().collect();
    let r: Vec<f64> = truth.R_w2c.iter().flatten().copied().collect();
    let camera = serde_json::json!({ "0": { "cam_K": k, "depth_scale": 1.0 } });
    let gt = serde_json::json!({ "0": [ {
        "cam_R_m2c": r,
        "cam_t_m2c": truth.t_w2c_mm,
        "obj_id": 1,
    } ] });
    (camera, gt)
}

/// The DNG description of a photo's raw mosaic.
pub fn dng_info(photo: &Photo) -> crate::dng::DngInfo {
    let t = &photo.truth;
    let period = t.cfa_period_px;
    let scene = &t.scene;
    let cam = &scene["camera"];
    let mut cfa = Vec::with_capacity((period * period) as usize);
    // Colour of photo pixel (x, y) from the photo's 2×2 phase and the cell size.
    let cell = period / 2;
    let names: Vec<u8> = t
        .cfa_pattern
        .bytes()
        .map(|c| match c {
            b'R' => 0,
            b'G' => 1,
            _ => 2,
        })
        .collect();
    for y in 0..period {
        for x in 0..period {
            cfa.push(names[((y / cell) * 2 + x / cell) as usize]);
        }
    }
    let crosstalk: [[f64; 3]; 3] = serde_json::from_value(cam["crosstalk"].clone()).unwrap_or([
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ]);
    let name = cam["name"].as_str().unwrap_or("").to_string();
    let (make, model) = match name.split_once(' ') {
        Some((a, b)) => (a.to_string(), b.to_string()),
        None => (
            "moire".to_string(),
            if name.is_empty() {
                t.camera_id.clone()
            } else {
                name
            },
        ),
    };
    crate::dng::DngInfo {
        size: t.image_size,
        cfa,
        period,
        black_level: t.black_level_dn,
        white_level: t.white_level_dn,
        crosstalk,
        exposure_s: t.exposure_ms * 1e-3,
        iso: t.iso,
        make,
        model,
    }
}

/// Writes a rendered photo into `dir` (created if missing).
///
/// # Errors
/// [`RenderError::Write`] / [`RenderError::Encode`]; files already renamed into place by this
/// call are removed again, so either all files are new or none is. A stale `photo.png` /
/// `photo.jpg` of the other format is removed after a successful write.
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
    let (photo_name, png) = match &photo.jpeg {
        Some(j) => ("photo.jpg", j.clone()),
        None => (
            "photo.png",
            encode_png_rgb8(&photo.rgb, w, h).map_err(|reason| RenderError::Encode {
                path: "photo.png".into(),
                reason,
            })?,
        ),
    };
    let raw = encode_png_l16(&photo.raw_dn, w, h).map_err(|reason| RenderError::Encode {
        path: "raw.png".into(),
        reason,
    })?;
    let dng = crate::dng::encode(&photo.raw_dn, &dng_info(photo));
    let json = |v: &serde_json::Value, name: &str| {
        serde_json::to_vec_pretty(v)
            .map(|mut b| {
                b.push(b'\n');
                b
            })
            .map_err(|e| RenderError::Encode {
                path: name.into(),
                reason: e.to_string(),
            })
    };
    let (bop_cam, bop_gt) = bop_json(&photo.truth);
    let bop_cam = json(&bop_cam, "scene_camera.json")?;
    let bop_gt = json(&bop_gt, "scene_gt.json")?;
    let mut truth = serde_json::to_vec_pretty(&photo.truth).map_err(|e| RenderError::Encode {
        path: "truth.json".into(),
        reason: e.to_string(),
    })?;
    truth.push(b'\n');
    let files: [(&str, &[u8]); 6] = [
        (photo_name, &png),
        ("raw.png", &raw),
        ("raw.dng", &dng),
        ("truth.json", &truth),
        ("scene_camera.json", &bop_cam),
        ("scene_gt.json", &bop_gt),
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
    let stale = if photo.jpeg.is_some() {
        "photo.png"
    } else {
        "photo.jpg"
    };
    let _ = std::fs::remove_file(dir.join(stale));
    Ok(Written {
        photo: finals[0].clone(),
        raw: finals[1].clone(),
        dng: finals[2].clone(),
        truth: finals[3].clone(),
        bop_camera: finals[4].clone(),
        bop_gt: finals[5].clone(),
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
