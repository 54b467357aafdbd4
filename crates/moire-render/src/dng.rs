//! Stage 6b — the raw mosaic as a DNG (TIFF/EP, DNG 1.4): one little-endian IFD with one
//! uncompressed 16-bit CFA strip, and the tags a raw developer needs: `CFARepeatPatternDim`,
//! `CFAPattern` (the photo's phase, 2×2 for Bayer, 4×4 for Quad Bayer), `BlackLevel`,
//! `WhiteLevel`, `ColorMatrix1` (XYZ → camera, from the crosstalk matrix and sRGB primaries, D65),
//! `AsShotNeutral` (the camera's response to the screen white), `ExposureTime`,
//! `ISOSpeedRatings`. Written here (a small TIFF writer), no dependency.

use nalgebra::Matrix3;

/// TIFF field types.
#[derive(Clone, Copy)]
enum Ty {
    Byte = 1,
    Ascii = 2,
    Short = 3,
    Long = 4,
    Rational = 5,
    SRational = 10,
}

struct Entry {
    tag: u16,
    ty: Ty,
    count: u32,
    data: Vec<u8>,
}

fn shorts(tag: u16, v: &[u16]) -> Entry {
    Entry {
        tag,
        ty: Ty::Short,
        count: v.len() as u32,
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}
fn longs(tag: u16, v: &[u32]) -> Entry {
    Entry {
        tag,
        ty: Ty::Long,
        count: v.len() as u32,
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}
fn bytes(tag: u16, v: &[u8]) -> Entry {
    Entry {
        tag,
        ty: Ty::Byte,
        count: v.len() as u32,
        data: v.to_vec(),
    }
}
fn ascii(tag: u16, s: &str) -> Entry {
    let mut d: Vec<u8> = s.bytes().filter(|b| b.is_ascii() && *b != 0).collect();
    d.push(0);
    Entry {
        tag,
        ty: Ty::Ascii,
        count: d.len() as u32,
        data: d,
    }
}
fn rationals(tag: u16, v: &[f64]) -> Entry {
    const DEN: u32 = 1_000_000;
    Entry {
        tag,
        ty: Ty::Rational,
        count: v.len() as u32,
        data: v
            .iter()
            .flat_map(|x| {
                let n = (x.max(0.0) * DEN as f64).round().min(u32::MAX as f64) as u32;
                [n.to_le_bytes(), DEN.to_le_bytes()].concat()
            })
            .collect(),
    }
}
fn srationals(tag: u16, v: &[f64]) -> Entry {
    const DEN: i32 = 1_000_000;
    Entry {
        tag,
        ty: Ty::SRational,
        count: v.len() as u32,
        data: v
            .iter()
            .flat_map(|x| {
                let n = (x * DEN as f64)
                    .round()
                    .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                [n.to_le_bytes(), DEN.to_le_bytes()].concat()
            })
            .collect(),
    }
}

/// What the DNG records besides the pixels.
#[derive(Debug, Clone)]
pub struct DngInfo {
    /// Width, height in pixels.
    pub size: [u32; 2],
    /// Colour (0 R, 1 G, 2 B) of the pattern cell `(x, y)` for `x, y < period`.
    pub cfa: Vec<u8>,
    /// CFA period in pixels (2 Bayer, 4 Quad Bayer).
    pub period: u32,
    /// Black level, DN.
    pub black_level: u32,
    /// White level (largest code), DN.
    pub white_level: u32,
    /// Crosstalk: filter k's response to screen primary p (the screen's primaries are taken as
    /// sRGB/Rec. 709 with a D65 white).
    pub crosstalk: [[f64; 3]; 3],
    /// Exposure time, s.
    pub exposure_s: f64,
    /// ISO.
    pub iso: f64,
    /// Camera make, model.
    pub make: String,
    /// Camera model.
    pub model: String,
}

/// XYZ (D65) → linear sRGB (IEC 61966-2-1).
const XYZ_TO_SRGB: [[f64; 3]; 3] = [
    [3.2406, -1.5372, -0.4986],
    [-0.9689, 1.8758, 0.0415],
    [0.0557, -0.2040, 1.0570],
];

/// `ColorMatrix1` (XYZ → camera, row-major) and `AsShotNeutral` of a camera.
pub fn color_matrix(crosstalk: &[[f64; 3]; 3]) -> ([f64; 9], [f64; 3]) {
    let m = Matrix3::from_fn(|r, c| crosstalk[r][c]);
    let x = Matrix3::from_fn(|r, c| XYZ_TO_SRGB[r][c]);
    let cm = m * x;
    // Normalise so D65 white maps to a largest camera channel of 1.
    let d65 = nalgebra::Vector3::new(0.950_47, 1.0, 1.088_83);
    let white = cm * d65;
    let cm = cm / white.max();
    let neutral = m * nalgebra::Vector3::new(1.0, 1.0, 1.0);
    let n = neutral / neutral.max();
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 3 + c] = cm[(r, c)];
        }
    }
    (out, [n[0], n[1], n[2]])
}

/// DNG bytes of a DN mosaic (row-major, `info.size`).
pub fn encode(raw: &[u16], info: &DngInfo) -> Vec<u8> {
    let [w, h] = info.size;
    let strip_len = 2 * raw.len() as u32;
    let (cm, neutral) = color_matrix(&info.crosstalk);
    let p = info.period as u16;
    // Strip placed right after the 8-byte header; the IFD follows it.
    let strip_offset = 8u32;
    let exposure = info.exposure_s;
    let mut entries = vec![
        longs(254, &[0]),
        longs(256, &[w]),
        longs(257, &[h]),
        shorts(258, &[16]),
        shorts(259, &[1]),
        shorts(262, &[32803]),
        ascii(271, &info.make),
        ascii(272, &info.model),
        longs(273, &[strip_offset]),
        shorts(274, &[1]),
        shorts(277, &[1]),
        longs(278, &[h]),
        longs(279, &[strip_len]),
        shorts(284, &[1]),
        ascii(305, concat!("moire ", env!("CARGO_PKG_VERSION"))),
        shorts(33421, &[p, p]),
        bytes(33422, &info.cfa),
        rationals(33434, &[exposure]),
        shorts(34855, &[info.iso.round().clamp(1.0, 65535.0) as u16]),
        bytes(50706, &[1, 4, 0, 0]),
        bytes(50707, &[1, 1, 0, 0]),
        ascii(50708, &format!("{} {}", info.make, info.model)),
        bytes(50710, &[0, 1, 2]),
        shorts(50711, &[1]),
        shorts(50713, &[1, 1]),
        longs(50714, &[info.black_level]),
        longs(50717, &[info.white_level]),
        srationals(50721, &cm),
        rationals(50728, &neutral),
        shorts(50778, &[21]),
    ];
    entries.sort_by_key(|e| e.tag);
    let mut ifd_offset = strip_offset + strip_len;
    ifd_offset += ifd_offset & 1; // word alignment
    let ifd_len = 2 + 12 * entries.len() as u32 + 4;
    let mut extra_offset = ifd_offset + ifd_len;
    let mut out = Vec::with_capacity(extra_offset as usize + 512);
    out.extend_from_slice(b"II");
    out.extend_from_slice(&42u16.to_le_bytes());
    out.extend_from_slice(&ifd_offset.to_le_bytes());
    out.extend(raw.iter().flat_map(|v| v.to_le_bytes()));
    out.resize(ifd_offset as usize, 0);
    let mut extra = Vec::new();
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for e in &entries {
        out.extend_from_slice(&e.tag.to_le_bytes());
        out.extend_from_slice(&(e.ty as u16).to_le_bytes());
        out.extend_from_slice(&e.count.to_le_bytes());
        if e.data.len() <= 4 {
            let mut v = e.data.clone();
            v.resize(4, 0);
            out.extend_from_slice(&v);
        } else {
            out.extend_from_slice(&extra_offset.to_le_bytes());
            extra.extend_from_slice(&e.data);
            if extra.len() % 2 == 1 {
                extra.push(0);
            }
            extra_offset = ifd_offset + ifd_len + extra.len() as u32;
        }
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&extra);
    out
}

/// A parsed IFD0 entry: `(type, count, value bytes)`.
pub type TagValue = (u16, u32, Vec<u8>);

/// Reads IFD0 of a little-endian TIFF back into `tag → (type, count, bytes)` (for tests and
/// tools; only what [`encode`] writes).
///
/// # Errors
/// A message when the bytes are not such a TIFF.
pub fn read_tags(b: &[u8]) -> Result<std::collections::BTreeMap<u16, TagValue>, String> {
    let u16_at = |i: usize| -> Result<u16, String> {
        b.get(i..i + 2)
            .map(|s| u16::from_le_bytes([s[0], s[1]]))
            .ok_or_else(|| format!("truncated at {i}"))
    };
    let u32_at = |i: usize| -> Result<u32, String> {
        b.get(i..i + 4)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
            .ok_or_else(|| format!("truncated at {i}"))
    };
    if b.get(0..4) != Some(b"II*\0") {
        return Err("not a little-endian TIFF".into());
    }
    let ifd = u32_at(4)? as usize;
    let n = u16_at(ifd)? as usize;
    let mut tags = std::collections::BTreeMap::new();
    let mut last = 0u16;
    for k in 0..n {
        let e = ifd + 2 + 12 * k;
        let (tag, ty, count) = (u16_at(e)?, u16_at(e + 2)?, u32_at(e + 4)?);
        if tag <= last && k > 0 {
            return Err(format!("tags not ascending at {tag}"));
        }
        last = tag;
        let size = match ty {
            1 | 2 | 6 | 7 => 1,
            3 | 8 => 2,
            4 | 9 | 11 => 4,
            5 | 10 | 12 => 8,
            _ => return Err(format!("tag {tag}: unknown type {ty}")),
        } * count as usize;
        let data = if size <= 4 {
            b[e + 8..e + 8 + size].to_vec()
        } else {
            let o = u32_at(e + 8)? as usize;
            b.get(o..o + size)
                .ok_or_else(|| format!("tag {tag}: value out of the file"))?
                .to_vec()
        };
        tags.insert(tag, (ty, count, data));
    }
    Ok(tags)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dng_round_trips_its_tags_and_pixels() {
        let (w, h) = (6u32, 4u32);
        let raw: Vec<u16> = (0..w * h).map(|i| 64 + 7 * i as u16).collect();
        let info = DngInfo {
            size: [w, h],
            cfa: vec![0, 1, 1, 2],
            period: 2,
            black_level: 64,
            white_level: 1023,
            crosstalk: [[0.9, 0.12, 0.02], [0.1, 0.85, 0.1], [0.02, 0.12, 0.88]],
            exposure_s: 0.005,
            iso: 100.0,
            make: "Samsung".into(),
            model: "Galaxy Note8".into(),
        };
        let b = encode(&raw, &info);
        let t = read_tags(&b).expect("parse");
        let u32v = |tag: u16| u32::from_le_bytes(t[&tag].2[..4].try_into().expect("4"));
        let u16v =
            |tag: u16, i: usize| u16::from_le_bytes([t[&tag].2[2 * i], t[&tag].2[2 * i + 1]]);
        assert_eq!((u32v(256), u32v(257)), (w, h));
        assert_eq!(u16v(262, 0), 32803);
        assert_eq!((u16v(33421, 0), u16v(33421, 1)), (2, 2));
        assert_eq!(t[&33422].2, [0, 1, 1, 2]);
        assert_eq!(t[&50706].2, [1, 4, 0, 0]);
        assert_eq!((u32v(50714), u32v(50717)), (64, 1023));
        assert_eq!(t[&50721].1, 9);
        let off = u32v(273) as usize;
        let pix: Vec<u16> = b[off..off + 2 * raw.len()]
            .chunks(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(pix, raw);
        // The colour matrix maps D65 to the camera's neutral.
        let (cm, neutral) = color_matrix(&info.crosstalk);
        let d65 = [0.950_47, 1.0, 1.088_83];
        for k in 0..3 {
            let v: f64 = (0..3).map(|c| cm[k * 3 + c] * d65[c]).sum();
            assert!((v - neutral[k]).abs() < 2e-3, "{k}: {v} vs {}", neutral[k]);
        }
    }
}
