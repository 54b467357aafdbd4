//! The colour phase of the moiré (the Eq. 14 side decision): the expected phase of the B alias
//! relative to the R alias of each raster feature, from the subpixel layout of the screen and
//! the CFA layout of the camera. It flips sign across the critical distance, which the power
//! spectrum cannot tell.

use moire_model::{Camera, Screen};
use serde::Serialize;

use crate::geometry::wrap_pi;

/// Expected relative phase (degrees) of the B alias with respect to the R alias for feature
/// label `(n, m)` with lattice point `g`, measured at the signed `k = G − (n f_pX + m f_pY)`:
/// `2π(n·Δξ_X + m·Δξ_Y) − 2π G·(r_B − r_R)`, with `Δξ` the B−R subpixel-centre offsets in cell
/// units along screen X and Y (screen +Y is cell −y) and `r` the mean CFA site of each colour.
/// For `(1, 0)`, `G = g_X` this is [`expected_phases_deg`]'s X value.
pub fn expected_phase_deg(layout: &PhaseLayout, n: i32, m: i32, g: [f64; 2]) -> f64 {
    let tau = 360.0;
    let d = tau * (n as f64 * layout.dxi[0] + m as f64 * layout.dxi[1])
        - tau * (g[0] * layout.dr[0] + g[1] * layout.dr[1]);
    wrap_pi(d.to_radians()).to_degrees()
}

/// Whether feature `(n, m)`'s expected colour phase is the CFA term alone: the B−R subpixel
/// offsets add a whole number of cycles along its raster (e.g. `m` alone for an RGB stripe,
/// whose subpixels share one row). Such a phase is exact whatever the colour crosstalk,
/// demosaicing and colour matrix mix, since every primary has the same phase there.
pub fn cfa_only_phase(layout: &PhaseLayout, n: i32, m: i32) -> bool {
    let t = n as f64 * layout.dxi[0] + m as f64 * layout.dxi[1];
    (t - t.round()).abs() < 1e-6
}

/// Subpixel and CFA offsets between B and R (see [`expected_phase_deg`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhaseLayout {
    /// `(ξ_B − ξ_R)` along screen X and screen Y, screen-pixel units.
    pub dxi: [f64; 2],
    /// Mean B site minus mean R site of the CFA, `(col, row)` px.
    pub dr: [f64; 2],
}

impl PhaseLayout {
    /// From the devices.
    pub fn new(camera: &moire_model::Camera, screen: &moire_model::Screen) -> PhaseLayout {
        let rects = screen.subpixel_rects();
        // `subpixel_rects` returns one rectangle per primary, indexed by primary.
        let centre = |prim: usize| rects[prim].centre();
        let (xr, yr) = centre(0);
        let (xb, yb) = centre(2);
        let p = camera.cfa_period_px();
        let mean_pos = |colour: usize| {
            let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
            for row in 0..p {
                for col in 0..p {
                    if camera.color_at(col, row) == colour {
                        sx += col as f64;
                        sy += row as f64;
                        n += 1.0;
                    }
                }
            }
            if n > 0.0 {
                (sx / n, sy / n)
            } else {
                (0.0, 0.0)
            }
        };
        let (cr, rr) = mean_pos(0);
        let (cb, rb) = mean_pos(2);
        PhaseLayout {
            dxi: [xb - xr, -(yb - yr)],
            dr: [cb - cr, rb - rr],
        }
    }
}

/// Expected relative phase (degrees) of the B moiré with respect to the R moiré, measured at
/// the signed moiré vector `f_m = g − f_p`, for the X raster and the Y raster.
///
/// Derivation: primary `k` of the raster is `cos(2π(f_p·r) − 2πξ_k)` with `ξ_k` its subpixel
/// centre in cell units along the raster direction; sampled on its CFA sub-lattice (offset `r_k`,
/// lattice vector `g`) and interpolated it becomes `cos(2π f_m·r − 2π g·r_k + 2πξ_k)`, so
/// `Δ = 2π(ξ_B − ξ_R) − 2π g·(r_B − r_R)`. RGB stripe on RGGB: X raster `240° − 180° = +60°`,
/// Y raster `0° + 180° = 180°` (no information on the side). The far side has `f_m` reversed,
/// so at a fixed measured vector the X-raster phase flips sign across `d_c`.
pub fn expected_phases_deg(camera: &Camera, screen: &Screen) -> (f64, f64) {
    let layout = PhaseLayout::new(camera, screen);
    let fc = 1.0 / camera.cfa_period_px() as f64;
    let tau = 2.0 * std::f64::consts::PI;
    // X raster: ξ along screen +X = cell x; g = (f_c, 0).
    let dx = tau * layout.dxi[0] - tau * fc * layout.dr[0];
    // Y raster: screen +Y is cell −y; g = (0, −f_c).
    let dy = tau * layout.dxi[1] + tau * fc * layout.dr[1];
    (wrap_pi(dx).to_degrees(), wrap_pi(dy).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expected_phases_rgb_stripe_rggb() {
        let cat = moire_model::Catalog::builtin();
        let (c, s) = (cat.camera("C1").expect("C1"), cat.screen("S1").expect("S1"));
        let (px, py) = expected_phases_deg(&c, &s);
        assert!((px - 60.0).abs() < 1e-9, "{px}");
        assert!((py.abs() - 180.0).abs() < 1e-9, "{py}");
        // The X raster's fundamental at its lattice point is the same expression.
        let layout = PhaseLayout::new(&c, &s);
        let fc = 1.0 / c.cfa_period_px() as f64;
        assert!((expected_phase_deg(&layout, 1, 0, [fc, 0.0]) - px).abs() < 1e-9);
    }
}
