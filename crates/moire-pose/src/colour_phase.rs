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

/// Whether feature `(n, m)`'s B moiré is R's turned by half a turn beside the CFA term: the
/// B−R subpixel offsets add an odd number of half cycles along its raster (PenTile's diagonal
/// fundamentals, B's checkerboard being R's one pixel over). Like a [`cfa_only_phase`] this
/// phase is exact whatever the colour crosstalk mixes (R and B stay in antiphase), and it is
/// its own mirror: it tells which peak is which harmonic, never the side.
pub fn antiphase(layout: &PhaseLayout, n: i32, m: i32) -> bool {
    let t = 2.0 * (n as f64 * layout.dxi[0] + m as f64 * layout.dxi[1]);
    (t - t.round()).abs() < 1e-6 && !cfa_only_phase(layout, n, m)
}

/// Subpixel and CFA offsets between B and R (see [`expected_phase_deg`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhaseLayout {
    /// `(ξ_B − ξ_R)` along screen X and screen Y, in units of the chroma lattice's cell
    /// ([`moire_model::Screen::lattice_pitch_um`]: the screen pixel, or PenTile's 2-pixel
    /// checkerboard cell, in which B's lattice is R's one pixel over: `(0.5, 0)`).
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
        // On a centred (checkerboard) lattice B's emitters are R's one pixel to the right.
        let (over_px, cell_px) = if screen.lattice_centred() {
            (1.0, 2.0)
        } else {
            (0.0, 1.0)
        };
        PhaseLayout {
            dxi: [(xb - xr + over_px) / cell_px, -(yb - yr) / cell_px],
            dr: [cb - cr, rb - rr],
        }
    }
}

/// Expected relative phase (degrees) of the B moiré with respect to the R moiré, measured at
/// the signed moiré vector `f_m = g − f_p`, for the X raster and the Y raster (the chroma
/// lattice's two fundamentals, [`crate::lattice::Harmonics::fundamentals`], each at the lattice
/// point `n·g_X + m·g_Y` it meets at the critical distance).
///
/// Derivation: primary `k` of the raster is `cos(2π(f_p·r) − 2πξ_k)` with `ξ_k` its subpixel
/// centre in cell units along the raster direction; sampled on its CFA sub-lattice (offset `r_k`,
/// lattice vector `g`) and interpolated it becomes `cos(2π f_m·r − 2π g·r_k + 2πξ_k)`, so
/// `Δ = 2π(ξ_B − ξ_R) − 2π g·(r_B − r_R)`. RGB stripe on RGGB: X raster `240° − 180° = +60°`,
/// Y raster `0° + 180° = 180°` (no information on the side). The far side has `f_m` reversed,
/// so at a fixed measured vector the X-raster phase flips sign across `d_c`. PenTile on RGGB:
/// both diagonals `180° − 360° = 180°`: its colour phase never tells the side.
pub fn expected_phases_deg(camera: &Camera, screen: &Screen) -> (f64, f64) {
    let layout = PhaseLayout::new(camera, screen);
    let fc = 1.0 / camera.cfa_period_px() as f64;
    // Screen +Y is image up: g_Y = (0, −f_c).
    let [x, y] = crate::lattice::Harmonics::of(screen)
        .fundamentals()
        .map(|(n, m)| expected_phase_deg(&layout, n, m, [n as f64 * fc, -m as f64 * fc]));
    (x, y)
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

    #[test]
    fn pentile_colour_phase_never_tells_the_side() {
        // B's checkerboard is R's one pixel over: half a cell of the 2-pixel lattice along X.
        let cat = moire_model::Catalog::builtin();
        let (c, s) = (cat.camera("C1").expect("C1"), cat.screen("S5").expect("S5"));
        let layout = PhaseLayout::new(&c, &s);
        assert_eq!(layout.dxi, [0.5, 0.0]);
        // Both diagonals at 180° (their mirror), as the rendered photos measure; the pixel
        // raster's (2, 0) and (0, 2) are CFA-only.
        let (px, py) = expected_phases_deg(&c, &s);
        assert!(
            (px.abs() - 180.0).abs() < 1e-9 && (py.abs() - 180.0).abs() < 1e-9,
            "{px} {py}"
        );
        assert!(cfa_only_phase(&layout, 2, 0) && cfa_only_phase(&layout, 0, 2));
        assert!(!cfa_only_phase(&layout, 1, 1) && antiphase(&layout, 1, 1));
        assert!(antiphase(&layout, 1, -1) && !antiphase(&layout, 2, 0));
        // No stripe feature of order ≤ 3 is in antiphase (their B−R offsets are thirds).
        let stripe = PhaseLayout::new(&c, &cat.screen("S1").expect("S1"));
        assert!((-3..=3).all(|n| (-3..=3).all(|m| !antiphase(&stripe, n, m))));
    }
}
