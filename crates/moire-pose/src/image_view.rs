//! A borrowed view of a photo's pixels: 8-bit sRGB or 16-bit linear RGB, any row stride.
//!
//! The estimator reads only the regions it analyses (the centre part and the ROIs), so it never
//! converts or copies the whole frame: [`ImageView::rgb_planes`] linearises one rectangle.

use image::RgbImage;

use crate::errors::EstimateError;
use crate::image_ops::{Plane, Rect};
use crate::pool::Pool;

/// How the samples of an [`ImageView`] encode intensity.
#[derive(Debug, Clone, Copy)]
enum Samples<'a> {
    /// Interleaved R, G, B bytes, sRGB transfer curve.
    Srgb8(&'a [u8]),
    /// Interleaved R, G, B 16-bit values, linear in intensity (`65535` = full scale).
    Linear16(&'a [u16]),
}

/// A borrowed, interleaved RGB image: `width_px × height_px` pixels, row `y` starting at sample
/// `y · stride` (stride in samples, not pixels, so padded rows are allowed).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    samples: Samples<'a>,
    width_px: u32,
    height_px: u32,
    stride: usize,
}

/// Checks that `len` samples hold `height_px` rows of `stride` samples with `3·width_px` used.
fn check_layout(
    len: usize,
    width_px: u32,
    height_px: u32,
    stride: usize,
) -> Result<(), EstimateError> {
    let row = 3 * width_px as usize;
    let need = if height_px == 0 {
        0
    } else {
        (height_px as usize - 1)
            .checked_mul(stride)
            .and_then(|v| v.checked_add(row))
            .unwrap_or(usize::MAX)
    };
    if stride < row || len < need {
        return Err(EstimateError::InvalidImage(format!(
            "{width_px}×{height_px} px with a stride of {stride} samples needs {need} samples \
             (rows of at least {row}), the buffer has {len}"
        )));
    }
    Ok(())
}

/// sRGB code value (0–255) → linear intensity in [0, 1].
fn srgb_lut() -> [f64; 256] {
    let mut lut = [0.0; 256];
    for (i, v) in lut.iter_mut().enumerate() {
        let c = i as f64 / 255.0;
        *v = if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        };
    }
    lut
}

impl<'a> ImageView<'a> {
    /// A view of an `image` crate RGB image (8-bit sRGB, packed rows).
    pub fn from_rgb8(image: &'a RgbImage) -> ImageView<'a> {
        let (w, h) = image.dimensions();
        ImageView {
            samples: Samples::Srgb8(image.as_raw()),
            width_px: w,
            height_px: h,
            stride: 3 * w as usize,
        }
    }

    /// A view of interleaved 8-bit sRGB samples, `stride` bytes per row.
    ///
    /// # Errors
    /// [`EstimateError::InvalidImage`] when the buffer is too short for the layout.
    pub fn srgb8(
        data: &'a [u8],
        width_px: u32,
        height_px: u32,
        stride: usize,
    ) -> Result<ImageView<'a>, EstimateError> {
        check_layout(data.len(), width_px, height_px, stride)?;
        Ok(ImageView {
            samples: Samples::Srgb8(data),
            width_px,
            height_px,
            stride,
        })
    }

    /// A view of interleaved 16-bit linear samples (`65535` = full scale), `stride` samples per
    /// row.
    ///
    /// # Errors
    /// [`EstimateError::InvalidImage`] when the buffer is too short for the layout.
    pub fn linear16(
        data: &'a [u16],
        width_px: u32,
        height_px: u32,
        stride: usize,
    ) -> Result<ImageView<'a>, EstimateError> {
        check_layout(data.len(), width_px, height_px, stride)?;
        Ok(ImageView {
            samples: Samples::Linear16(data),
            width_px,
            height_px,
            stride,
        })
    }

    /// `(width, height)` in pixels.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }

    /// The linear R, G, B planes of `rect` (which must lie inside the image). 8-bit samples are
    /// decoded from sRGB so that the moiré is a linear superposition again (the frequency does
    /// not depend on it, the harmonic content does).
    pub fn rgb_planes(&self, rect: Rect) -> [Plane; 3] {
        self.rgb_planes_in(rect, &Pool::default())
    }

    /// [`ImageView::rgb_planes`] into buffers from `pool`.
    pub fn rgb_planes_in(&self, rect: Rect, pool: &Pool) -> [Plane; 3] {
        let (w, h) = (rect.width as usize, rect.height as usize);
        let mut data = [pool.real(w * h), pool.real(w * h), pool.real(w * h)];
        let x0 = 3 * rect.x0 as usize;
        let rows = (0..h).map(|y| (rect.y0 as usize + y) * self.stride + x0);
        // Each plane's row from the row's samples in one pass (the row is in cache; the planes
        // are written once, with no per-sample push).
        match self.samples {
            Samples::Srgb8(samples) => {
                let lut = srgb_lut();
                for start in rows {
                    let src = &samples[start..start + 3 * w];
                    for (c, plane) in data.iter_mut().enumerate() {
                        plane.extend(src.chunks_exact(3).map(|px| lut[px[c] as usize]));
                    }
                }
            }
            Samples::Linear16(samples) => {
                for start in rows {
                    let src = &samples[start..start + 3 * w];
                    for (c, plane) in data.iter_mut().enumerate() {
                        plane.extend(src.chunks_exact(3).map(|px| px[c] as f64 / 65535.0));
                    }
                }
            }
        }
        data.map(|data| Plane {
            width: w,
            height: h,
            data,
        })
    }
}

impl<'a> From<&'a RgbImage> for ImageView<'a> {
    fn from(image: &'a RgbImage) -> Self {
        ImageView::from_rgb8(image)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_views_read_the_same_planes() {
        let (w, h) = (5u32, 4u32);
        let mut img = RgbImage::new(w, h);
        for (i, p) in img.pixels_mut().enumerate() {
            *p = image::Rgb([
                (i * 7 % 256) as u8,
                (i * 13 % 256) as u8,
                (i * 29 % 256) as u8,
            ]);
        }
        // The same pixels with 2 bytes of padding per row.
        let stride = 3 * w as usize + 2;
        let mut padded = vec![0u8; stride * h as usize];
        for y in 0..h as usize {
            let row = &img.as_raw()[y * 3 * w as usize..(y + 1) * 3 * w as usize];
            padded[y * stride..y * stride + row.len()].copy_from_slice(row);
        }
        let rect = Rect {
            x0: 1,
            y0: 1,
            width: 3,
            height: 2,
        };
        let a = ImageView::from_rgb8(&img).rgb_planes(rect);
        let b = ImageView::srgb8(&padded, w, h, stride)
            .expect("layout fits")
            .rgb_planes(rect);
        assert_eq!(a, b);
        // Pixel (2, 1) is sample index 7: its red code 49 decodes through the sRGB curve.
        let c = 49.0 / 255.0;
        let lin = ((c + 0.055) / 1.055f64).powf(2.4);
        assert!((a[0].data[1] - lin).abs() < 1e-15);
    }

    #[test]
    fn linear16_is_scaled_not_decoded() {
        let data: Vec<u16> = vec![65535, 0, 32768, 1, 2, 3];
        let v = ImageView::linear16(&data, 2, 1, 6).expect("layout fits");
        let p = v.rgb_planes(Rect {
            x0: 0,
            y0: 0,
            width: 2,
            height: 1,
        });
        assert_eq!(p[0].data, vec![1.0, 1.0 / 65535.0]);
        assert_eq!(p[2].data[0], 32768.0 / 65535.0);
    }

    #[test]
    fn short_buffers_are_refused() {
        let data = vec![0u8; 3 * 4 * 3 - 1];
        assert!(matches!(
            ImageView::srgb8(&data, 4, 3, 12),
            Err(EstimateError::InvalidImage(_))
        ));
        assert!(matches!(
            ImageView::srgb8(&[0u8; 64], 4, 3, 11),
            Err(EstimateError::InvalidImage(_))
        ));
    }
}
