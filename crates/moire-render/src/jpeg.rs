//! Stage 5b — JPEG, as phones save it: baseline JPEG (JFIF, YCbCr, IJG-scaled Annex K
//! quantisation tables, standard Huffman tables) with 4:2:0 chroma subsampling by box averaging
//! (libjpeg's `h2v2_downsample`).
//!
//! Encoder: the pure-Rust `jpeg-encoder` crate (0.7, no SIMD, so the bytes are the same on every
//! machine). The `image` crate's own encoder was not used because it writes only 4:4:4
//! (every component with sampling factors 1×1). Decoding back (for the in-memory photo) uses the
//! `image` crate's decoder (zune-jpeg).

use jpeg_encoder::{ChromaSubsamplingMethod, ColorType, Encoder, SamplingFactor};
use moire_model::ChromaSubsampling;

/// Baseline JPEG bytes of an 8-bit RGB image (row-major) at `quality` (1–100).
///
/// # Errors
/// The encoder's message (e.g. an image side above 65535).
pub fn encode_rgb8(
    rgb: &[u8],
    width: u32,
    height: u32,
    quality: u32,
    chroma: ChromaSubsampling,
) -> Result<Vec<u8>, String> {
    let (w, h) = (
        u16::try_from(width).map_err(|_| format!("width {width} exceeds 65535"))?,
        u16::try_from(height).map_err(|_| format!("height {height} exceeds 65535"))?,
    );
    let mut out = Vec::new();
    let mut enc = Encoder::new(&mut out, quality.clamp(1, 100) as u8);
    enc.set_sampling_factor(match chroma {
        ChromaSubsampling::S420 => SamplingFactor::R_4_2_0,
        ChromaSubsampling::S422 => SamplingFactor::R_4_2_2,
        ChromaSubsampling::S444 => SamplingFactor::R_4_4_4,
    });
    enc.set_chroma_subsampling_method(ChromaSubsamplingMethod::Average);
    enc.encode(rgb, w, h, ColorType::Rgb)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Decodes JPEG bytes to 8-bit RGB (row-major).
///
/// # Errors
/// The decoder's message.
pub fn decode_rgb8(bytes: &[u8]) -> Result<Vec<u8>, String> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
        .map_err(|e| e.to_string())?;
    Ok(img.into_rgb8().into_raw())
}

/// The sampling factors `(h, v)` of each component in the first SOF0/SOF2 segment of a JPEG
/// (for tests and tools): 4:2:0 is `[(2, 2), (1, 1), (1, 1)]`.
pub fn sampling_factors(bytes: &[u8]) -> Option<Vec<(u8, u8)>> {
    let mut i = 2;
    while i + 4 <= bytes.len() {
        if bytes[i] != 0xFF {
            return None;
        }
        let marker = bytes[i + 1];
        let len = u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]) as usize;
        if marker == 0xC0 || marker == 0xC2 {
            let n = *bytes.get(i + 9)? as usize;
            return (0..n)
                .map(|k| {
                    let f = *bytes.get(i + 11 + 3 * k)?;
                    Some((f >> 4, f & 15))
                })
                .collect();
        }
        i += 2 + len;
    }
    None
}
