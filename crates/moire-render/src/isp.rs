//! Stage 5 — ISP: black level, exposure normalisation, demosaic, white balance, colour
//! correction, tone curve, 8-bit quantisation.

use moire_model::{Demosaic, Scene, Tone, WhiteBalance};
use nalgebra::Matrix3;
use rayon::prelude::*;

/// A linear RGB image, planar, row-major.
#[derive(Debug, Clone)]
pub struct Planes {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// R, G, B planes.
    pub rgb: [Vec<f32>; 3],
}

/// The mosaic to be processed: values and the filter colour of each pixel.
pub struct Mosaic<'a> {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Linear values, row-major.
    pub values: &'a [f32],
    /// Filter colour (0 R, 1 G, 2 B) of pixel `(x, y)` of this mosaic.
    pub color: &'a (dyn Fn(usize, usize) -> usize + Sync),
    /// Colour cell side (1 Bayer, 2 Quad Bayer).
    pub cell: usize,
}

impl Mosaic<'_> {
    /// Value at `(x, y)` with a mirror that keeps the CFA phase at the borders.
    #[inline]
    fn at(&self, x: isize, y: isize) -> f32 {
        let p = 2 * self.cell as isize;
        let fold = |v: isize, n: isize| -> usize {
            let mut v = v;
            // Reflect by whole CFA periods so the colour at the mirrored site is unchanged.
            while v < 0 {
                v += p;
            }
            while v >= n {
                v -= p;
            }
            v.clamp(0, n - 1) as usize
        };
        let (x, y) = (fold(x, self.width as isize), fold(y, self.height as isize));
        self.values[y * self.width + x]
    }

    #[inline]
    fn color_wrapped(&self, x: isize, y: isize) -> usize {
        let p = 2 * self.cell as isize;
        (self.color)(x.rem_euclid(p) as usize, y.rem_euclid(p) as usize)
    }
}

/// Normalised-convolution bilinear demosaic: each colour plane is the tent-weighted mean of the
/// same-colour samples around the pixel (the classic bilinear for Bayer; its generalisation with
/// a tent of radius `2·cell` for Quad Bayer).
pub fn demosaic_bilinear(m: &Mosaic<'_>) -> Planes {
    let r = 2 * m.cell as isize;
    let planes: Vec<[f32; 3]> = (0..m.width * m.height)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % m.width) as isize, (i / m.width) as isize);
            let mut acc = [0.0f64; 3];
            let mut wsum = [0.0f64; 3];
            for dy in -(r - 1)..r {
                for dx in -(r - 1)..r {
                    let w = ((r - dx.abs()) * (r - dy.abs())) as f64;
                    let c = m.color_wrapped(x + dx, y + dy);
                    acc[c] += w * m.at(x + dx, y + dy) as f64;
                    wsum[c] += w;
                }
            }
            [0, 1, 2].map(|c| (acc[c] / wsum[c]) as f32)
        })
        .collect();
    to_planes(m.width, m.height, &planes)
}

/// Malvar–He–Cutler (ICASSP 2004) gradient-corrected bilinear demosaic, for Bayer mosaics.
/// Quad Bayer mosaics fall back to [`demosaic_bilinear`].
pub fn demosaic_malvar(m: &Mosaic<'_>) -> Planes {
    if m.cell != 1 {
        return demosaic_bilinear(m);
    }
    // Kernels ×8, indexed [dy + 2][dx + 2].
    const G_AT_RB: [[f32; 5]; 5] = [
        [0.0, 0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 2.0, 0.0, 0.0],
        [-1.0, 2.0, 4.0, 2.0, -1.0],
        [0.0, 0.0, 2.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0, 0.0],
    ];
    const RB_AT_G_ROW: [[f32; 5]; 5] = [
        [0.0, 0.0, 0.5, 0.0, 0.0],
        [0.0, -1.0, 0.0, -1.0, 0.0],
        [-1.0, 4.0, 5.0, 4.0, -1.0],
        [0.0, -1.0, 0.0, -1.0, 0.0],
        [0.0, 0.0, 0.5, 0.0, 0.0],
    ];
    const RB_AT_G_COL: [[f32; 5]; 5] = [
        [0.0, 0.0, -1.0, 0.0, 0.0],
        [0.0, -1.0, 4.0, -1.0, 0.0],
        [0.5, 0.0, 5.0, 0.0, 0.5],
        [0.0, -1.0, 4.0, -1.0, 0.0],
        [0.0, 0.0, -1.0, 0.0, 0.0],
    ];
    const RB_AT_BR: [[f32; 5]; 5] = [
        [0.0, 0.0, -1.5, 0.0, 0.0],
        [0.0, 2.0, 0.0, 2.0, 0.0],
        [-1.5, 0.0, 6.0, 0.0, -1.5],
        [0.0, 2.0, 0.0, 2.0, 0.0],
        [0.0, 0.0, -1.5, 0.0, 0.0],
    ];
    let apply = |k: &[[f32; 5]; 5], x: isize, y: isize| -> f32 {
        let mut s = 0.0;
        for (dy, row) in k.iter().enumerate() {
            for (dx, w) in row.iter().enumerate() {
                if *w != 0.0 {
                    s += w * m.at(x + dx as isize - 2, y + dy as isize - 2);
                }
            }
        }
        s / 8.0
    };
    let px: Vec<[f32; 3]> = (0..m.width * m.height)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % m.width) as isize, (i / m.width) as isize);
            let c = m.color_wrapped(x, y);
            let v = m.at(x, y);
            let mut out = [0.0; 3];
            out[c] = v;
            if c == 1 {
                // Which colour shares this row?
                let row_c = m.color_wrapped(x + 1, y);
                let col_c = 2 - row_c;
                out[row_c] = apply(&RB_AT_G_ROW, x, y);
                out[col_c] = apply(&RB_AT_G_COL, x, y);
            } else {
                out[1] = apply(&G_AT_RB, x, y);
                out[2 - c] = apply(&RB_AT_BR, x, y);
            }
            out
        })
        .collect();
    to_planes(m.width, m.height, &px)
}

fn to_planes(width: usize, height: usize, px: &[[f32; 3]]) -> Planes {
    let plane = |c: usize| px.iter().map(|p| p[c]).collect::<Vec<f32>>();
    Planes {
        width,
        height,
        rgb: [plane(0), plane(1), plane(2)],
    }
}

/// sRGB encoding of a linear value in [0, 1].
pub fn srgb_encode(v: f64) -> f64 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Linear output level of the cell-average of full white. Below 1 so that the moiré, whose
/// extremes reach about twice the mean on a white screen, is not clipped in the photo.
pub const MEAN_WHITE_LINEAR: f64 = 0.5;

/// The ISP constants of a scene.
#[derive(Debug, Clone)]
pub struct Isp {
    /// Settings.
    pub settings: moire_model::Isp,
    /// Black level, DN.
    pub black_dn: f32,
    /// DN that maps to linear 1.0: the brightest channel's mean response to full white maps to
    /// [`MEAN_WHITE_LINEAR`].
    pub white_dn: f32,
    /// White-balance gains per filter.
    pub wb: [f32; 3],
    /// Colour-correction matrix (camera RGB after WB → screen primaries).
    pub ccm: Matrix3<f64>,
}

impl Isp {
    /// Builds the ISP for a scene whose full white yields `white_e` electrons per unit drive.
    pub fn new(scene: &Scene, electrons_per_unit: f64, gain_dn_per_e: f64) -> Isp {
        let m = Matrix3::from_fn(|r, c| scene.camera.crosstalk[r][c]);
        let white = m * nalgebra::Vector3::new(1.0, 1.0, 1.0);
        let max = white.max();
        let wb = match scene.isp.white_balance {
            WhiteBalance::Screen => [0, 1, 2].map(|k| (max / white[k]) as f32),
            WhiteBalance::None => [1.0; 3],
        };
        let ccm = if scene.isp.ccm {
            let g_inv =
                Matrix3::from_diagonal(&nalgebra::Vector3::from_fn(|k, _| 1.0 / wb[k] as f64));
            m.try_inverse()
                .map(|mi| mi * g_inv * max)
                .unwrap_or_else(Matrix3::identity)
        } else {
            Matrix3::identity()
        };
        Isp {
            settings: scene.isp,
            black_dn: scene.camera.black_level_dn as f32,
            white_dn: (electrons_per_unit * max * gain_dn_per_e / MEAN_WHITE_LINEAR) as f32,
            wb,
            ccm,
        }
    }

    /// DN mosaic → 8-bit sRGB photo (row-major RGB).
    pub fn process(
        &self,
        dn: &[u16],
        width: usize,
        height: usize,
        color: &(dyn Fn(usize, usize) -> usize + Sync),
        cell: usize,
    ) -> Vec<u8> {
        let scale = 1.0 / self.white_dn.max(1e-6);
        let lin: Vec<f32> = dn
            .iter()
            .map(|&v| (v as f32 - self.black_dn) * scale)
            .collect();
        let mosaic = Mosaic {
            width,
            height,
            values: &lin,
            color,
            cell,
        };
        let planes = match self.settings.demosaic {
            Demosaic::Malvar => demosaic_malvar(&mosaic),
            Demosaic::Bilinear => demosaic_bilinear(&mosaic),
        };
        let ccm = self.ccm;
        let tone = self.settings.tone;
        let wb = self.wb;
        let mut out = vec![0u8; width * height * 3];
        out.par_chunks_mut(3).enumerate().for_each(|(i, px)| {
            let cam = nalgebra::Vector3::from_fn(|k, _| (planes.rgb[k][i] * wb[k]) as f64);
            let rgb = ccm * cam;
            for k in 0..3 {
                let v = match tone {
                    Tone::Srgb => srgb_encode(rgb[k]),
                    Tone::Linear => rgb[k].clamp(0.0, 1.0),
                };
                px[k] = (v * 255.0).round() as u8;
            }
        });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rggb(x: usize, y: usize) -> usize {
        moire_model::CfaPattern::Rggb.color_at(x as u32, y as u32)
    }

    #[test]
    fn demosaics_reproduce_a_linear_ramp() {
        // A ramp that is linear in x and y in every channel is reproduced exactly by both
        // methods away from the border (Malvar's corrections vanish on linear signals).
        let (w, h) = (16, 12);
        let f = |c: usize, x: usize, y: usize| {
            0.1 + 0.02 * x as f32 + 0.01 * y as f32 + 0.05 * c as f32
        };
        let vals: Vec<f32> = (0..w * h)
            .map(|i| f(rggb(i % w, i / w), i % w, i / w))
            .collect();
        for planes in [
            demosaic_bilinear(&Mosaic {
                width: w,
                height: h,
                values: &vals,
                color: &rggb,
                cell: 1,
            }),
            demosaic_malvar(&Mosaic {
                width: w,
                height: h,
                values: &vals,
                color: &rggb,
                cell: 1,
            }),
        ] {
            for y in 2..h - 2 {
                for x in 2..w - 2 {
                    for c in 0..3 {
                        let got = planes.rgb[c][y * w + x];
                        assert!(
                            (got - f(c, x, y)).abs() < 1e-5,
                            "c{c} ({x},{y}) {got} vs {}",
                            f(c, x, y)
                        );
                    }
                }
            }
        }
    }
}
