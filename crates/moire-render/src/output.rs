//! Stage 6 — output: `photo.png` (or `photo.jpg` with `isp.jpeg`), `raw.png`, `raw.dng`,
//! `truth.json`, and the truth in BOP format (`scene_camera.json`, `scene_gt.json`), each
//! written to a temporary name in the output folder and renamed, so a failed render leaves no
//! partial file and no mix of old and new files.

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

/// Which files [`write_photo_with`] writes (default: all).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outputs {
    /// `photo.png` / `photo.jpg`.
    pub photo: bool,
    /// `raw.png`.
    pub raw: bool,
    /// `raw.dng`.
    pub dng: bool,
    /// `truth.json`, `scene_camera.json`, `scene_gt.json`.
    pub truth: bool,
}

impl Default for Outputs {
    fn default() -> Outputs {
        Outputs {
            photo: true,
            raw: true,
            dng: true,
            truth: true,
        }
    }
}

impl Outputs {
    /// Parses a comma-separated list of `photo`, `raw`, `dng`, `truth` (or `all`).
    ///
    /// # Errors
    /// The unknown name, with the accepted ones.
    pub fn parse(list: &str) -> Result<Outputs, String> {
        let mut o = Outputs {
            photo: false,
            raw: false,
            dng: false,
            truth: false,
        };
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "photo" => o.photo = true,
                "raw" => o.raw = true,
                "dng" => o.dng = true,
                "truth" => o.truth = true,
                "all" => o = Outputs::default(),
                other => {
                    return Err(format!(
                        "unknown output `{other}` (expected photo, raw, dng, truth or all)"
                    ));
                }
            }
        }
        if o == (Outputs {
            photo: false,
            raw: false,
            dng: false,
            truth: false,
        }) {
            return Err("no output named (expected photo, raw, dng, truth or all)".into());
        }
        Ok(o)
    }
}

/// Writes a rendered photo into `dir` (created if missing): every file of [`Outputs`].
///
/// # Errors
/// [`RenderError::Write`] / [`RenderError::Encode`]; files already renamed into place by this
/// call are removed again, so either all files are new or none is. A stale `photo.png` /
/// `photo.jpg` of the other format is removed after a successful write.
pub fn write_photo(photo: &Photo, dir: &Path) -> Result<Written, RenderError> {
    write_photo_with(
        photo,
        dir,
        Outputs::default(),
        &mut crate::Timings::default(),
    )
}

/// One output file of [`write_photo_with`]: its name, whether it is wanted, its encoder.
type File<'a> = (
    &'static str,
    bool,
    &'a (dyn Fn() -> Result<Vec<u8>, RenderError> + Sync),
);

/// A file written and synced under its temporary name, not yet renamed into place.
struct Staged {
    name: &'static str,
    tmp: PathBuf,
    encode_s: f64,
    write_s: f64,
}

/// [`write_photo`] of the files `outputs` names (the `Written` paths of the others are where
/// they would be, and are not touched), recording each encoder's and the writes' wall time in
/// `tm`. The three image files are encoded, written and synced side by side, each on its own
/// thread, and renamed into place once all of them are.
///
/// # Errors
/// As [`write_photo`].
pub fn write_photo_with(
    photo: &Photo,
    dir: &Path,
    outputs: Outputs,
    tm: &mut crate::Timings,
) -> Result<Written, RenderError> {
    let werr = |p: &Path| {
        let p = p.display().to_string();
        move |source| RenderError::Write {
            path: p.clone(),
            source,
        }
    };
    std::fs::create_dir_all(dir).map_err(werr(dir))?;
    let [w, h] = photo.truth.image_size;
    let photo_name = if photo.jpeg.is_some() {
        "photo.jpg"
    } else {
        "photo.png"
    };
    let enc_err = |path: &str| {
        let path = path.to_string();
        move |reason| RenderError::Encode { path, reason }
    };
    let encode_photo = || -> Result<Vec<u8>, RenderError> {
        match &photo.jpeg {
            Some(j) => Ok(j.clone()),
            None => encode_png_rgb8(photo.rgb()?, w, h).map_err(enc_err("photo.png")),
        }
    };
    let encode_raw = || encode_png_l16(&photo.raw_dn, w, h).map_err(enc_err("raw.png"));
    let encode_dng = || Ok(crate::dng::encode(&photo.raw_dn, &dng_info(photo)));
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
    let encode_truth = || {
        let mut b = serde_json::to_vec_pretty(&photo.truth).map_err(|e| RenderError::Encode {
            path: "truth.json".into(),
            reason: e.to_string(),
        })?;
        b.push(b'\n');
        Ok(b)
    };
    let (bop_cam, bop_gt) = bop_json(&photo.truth);
    let encode_bop_cam = || json(&bop_cam, "scene_camera.json");
    let encode_bop_gt = || json(&bop_gt, "scene_gt.json");
    // Each file is encoded, written under a temporary name and synced on its own thread, so the
    // writes of one overlap the encoding of the others.
    let stage = |(name, wanted, encode): File<'_>| -> Option<Result<Staged, RenderError>> {
        wanted.then(|| {
            let t = std::time::Instant::now();
            let bytes = encode()?;
            let encode_s = t.elapsed().as_secs_f64();
            let t = std::time::Instant::now();
            let tmp = moire_model::files::temp_path(&dir.join(name));
            moire_model::files::write_synced(&tmp, &bytes).map_err(|e| werr(&tmp)(e.source))?;
            Ok(Staged {
                name,
                tmp,
                encode_s,
                write_s: t.elapsed().as_secs_f64(),
            })
        })
    };
    let t_all = std::time::Instant::now();
    let images: [File<'_>; 3] = [
        (photo_name, outputs.photo, &encode_photo),
        ("raw.png", outputs.raw, &encode_raw),
        ("raw.dng", outputs.dng, &encode_dng),
    ];
    let [a, b, c] = images;
    let (sa, (sb, sc)) = rayon::join(|| stage(a), || rayon::join(|| stage(b), || stage(c)));
    let mut results = vec![sa, sb, sc];
    let images_s = t_all.elapsed().as_secs_f64();
    let t_json = std::time::Instant::now();
    let texts: [File<'_>; 3] = [
        ("truth.json", outputs.truth, &encode_truth),
        ("scene_camera.json", outputs.truth, &encode_bop_cam),
        ("scene_gt.json", outputs.truth, &encode_bop_gt),
    ];
    results.extend(texts.map(stage));
    let json_s = t_json.elapsed().as_secs_f64();
    let mut staged = Vec::new();
    let mut failure = None;
    for r in results.into_iter().flatten() {
        match r {
            Ok(s) => staged.push(s),
            Err(e) => failure = failure.or(Some(e)),
        }
    }
    if let Some(e) = failure {
        for s in &staged {
            let _ = std::fs::remove_file(&s.tmp);
        }
        return Err(e);
    }
    for s in staged.iter().filter(|s| !s.name.ends_with(".json")) {
        tm.add(&format!("· encode {}", s.name), s.encode_s);
        tm.add(&format!("· write and fsync {}", s.name), s.write_s);
    }
    tm.add(
        "image files: encode, write, fsync (side by side), wall time",
        images_s,
    );
    if outputs.truth {
        tm.add("truth.json + BOP JSON: encode, write, fsync", json_s);
    }
    let t_write = std::time::Instant::now();
    let temps: Vec<PathBuf> = staged.iter().map(|s| s.tmp.clone()).collect();
    let files: Vec<&str> = staged.iter().map(|s| s.name).collect();
    let finals: Vec<PathBuf> = files.iter().map(|n| dir.join(n)).collect();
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
    if outputs.photo {
        let stale = if photo.jpeg.is_some() {
            "photo.png"
        } else {
            "photo.jpg"
        };
        let _ = std::fs::remove_file(dir.join(stale));
    }
    tm.add("rename", t_write.elapsed().as_secs_f64());
    Ok(Written {
        photo: dir.join(photo_name),
        raw: dir.join("raw.png"),
        dng: dir.join("raw.dng"),
        truth: dir.join("truth.json"),
        bop_camera: dir.join("scene_camera.json"),
        bop_gt: dir.join("scene_gt.json"),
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
