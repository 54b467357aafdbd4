//! Stage 4a — the pixel aperture integral: the irradiance blurred by the PSF and integrated
//! over each pixel's aperture, per primary (the f64 reference of the GPU kernel in
//! `shaders/integrate.wgsl`; the functions carry the names of their WGSL counterparts).
//!
//! **Integration method.** The pixel value is `∫ box(x − x_c) (g ⊛ E)(x) dx`: the irradiance
//! blurred by the Gaussian PSF `g`, integrated over the pixel's square aperture. Over one pixel
//! the map from sensor to screen is affine to within 10⁻⁴ px (the Jacobians of the homography
//! and of the distortion barely change over 1 px), so:
//! - the PSF, pulled back to the screen, is a Gaussian of covariance `σ² J Jᵀ`; its diagonal
//!   (exact for any roll and for tilt about one screen axis, a sub-percent approximation of σ
//!   otherwise) blurs each axis-aligned subpixel rectangle into a product of two erf steps, in
//!   closed form. Where the drive is one value over every cell the blur reaches (solid
//!   content away from the screen's border; patterned content where it is locally flat), the
//!   sum over cells separates per axis into a 1-periodic function with a closed-form Fourier
//!   series (see [`Harmonics`]), evaluated with a handful of harmonics instead of erf calls;
//!   where it depends on one cell index only ([`DriveProfile`]) it separates into one axis of
//!   erf steps times the other axis's raster;
//! - that blurred raster is smooth (scale σ), so the aperture integral converges fast under an
//!   `n × n` Gauss–Legendre rule over the box (`render.aperture_nodes = n`, the convergence
//!   knob; see `docs/physics.md` for the measured convergence);
//! - without a PSF (`optics.psf = "none"`) the raster is piecewise constant and the aperture
//!   integral is computed *exactly*: the area of the aperture's parallelogram image clipped
//!   against each subpixel rectangle.

use moire_model::SubpixelRect;
use rayon::prelude::*;

use crate::errors::RenderError;
use crate::screen::ScreenRadiance;
use crate::sensor::Setup;
use nalgebra::DMatrix;

impl Setup {
    /// Box-and-PSF-filtered relative radiance of the three primaries at full-image pixel
    /// `(x, y)`, and the relative illumination there. `None` when the pixel misses the screen
    /// plane. With camera motion ([`Setup::motion`]), the radiance is the exposure's average
    /// over the pixel's time rule.
    pub fn primaries_at(&self, x: u32, y: u32) -> Option<([f64; 3], f64)> {
        self.primaries_with::<ExactErf>(&Harmonics::new(&self.screen.rects), x, y, false, None)
    }

    /// [`Setup::primaries_at`] by the original method, erf steps everywhere (no Fourier path):
    /// the reference the fast path is tested against.
    #[doc(hidden)]
    pub fn primaries_at_erf(&self, x: u32, y: u32) -> Option<([f64; 3], f64)> {
        self.primaries_with::<ExactErf>(&Harmonics::new(&self.screen.rects), x, y, true, None)
    }

    /// `time_nodes`: the exposure's time rule `(τ, w)` in place of the motion's own
    /// ([`crate::motion::ImageMotion::nodes`]); unused for a still camera.
    fn primaries_with<E: Erf>(
        &self,
        h: &Harmonics,
        x: u32,
        y: u32,
        erf_only: bool,
        time_nodes: Option<&[(f64, f64)]>,
    ) -> Option<([f64; 3], f64)> {
        let Some(m) = &self.motion else {
            return self.primaries_still::<E>(h, x as f64, y as f64, erf_only);
        };
        // The exposure's time rule over the still image at each instant's sample point; the
        // relative illumination is the pixel's own (fixed to the sensor).
        let mut acc = [0.0; 3];
        for &(tau, w) in time_nodes.unwrap_or(&m.nodes) {
            let [sx, sy] = m.sample_px(x as f64, y as f64, tau);
            let (prim, _) = self.primaries_still::<E>(h, sx, sy, erf_only)?;
            for (a, v) in acc.iter_mut().zip(prim) {
                *a += w * v;
            }
        }
        Some((acc, self.relative_illumination_px(x as f64, y as f64)))
    }

    /// [`Setup::primaries_with`] of a still camera at full-image pixel position `(x, y)` (may be
    /// fractional).
    fn primaries_still<E: Erf>(
        &self,
        h: &Harmonics,
        x: f64,
        y: f64,
        erf_only: bool,
    ) -> Option<([f64; 3], f64)> {
        let f = footprint_values(self, x, y)?;
        Some(self.primaries_of::<E>(h, &f, erf_only))
    }

    /// The aperture rule of each primary at a pixel whose footprint is `f`
    /// ([`footprint_values`]: cell coordinates, Jacobian in cells/px, σ per primary in px,
    /// relative illumination), and the relative illumination.
    pub(crate) fn primaries_of<E: Erf>(
        &self,
        h: &Harmonics,
        f: &[f64; 10],
        erf_only: bool,
    ) -> ([f64; 3], f64) {
        // Cell coordinates run along +X and −Y.
        let jq = [[f[2], f[3]], [f[4], f[5]]];
        let q0 = [f[0], f[1]];
        let a = self.aperture_px;
        let mut phases = None;
        let mut out = [0.0; 3];
        for (p, value) in out.iter_mut().enumerate() {
            let rect = self.screen.rects[p];
            let sigma = f[6 + p];
            let acc = if sigma > 0.0 {
                // PSF covariance pulled back to the screen: σ² J Jᵀ (cells²); its diagonal.
                let sx = sigma * blur_norm(jq[0][0], jq[0][1]);
                let sy = sigma * blur_norm(jq[1][0], jq[1][1]);
                if erf_only {
                    self.general_aperture::<E>(q0, jq, sx, sy, p)
                } else {
                    self.psf_aperture::<E>(h, &mut phases, q0, jq, [sx, sy], p)
                }
            } else {
                let area_par = (jq[0][0] * jq[1][1] - jq[0][1] * jq[1][0]).abs() * a * a;
                self.box_integral(q0, jq, a / 2.0, rect, p) / area_par
            };
            *value = acc / rect.area();
        }
        (out, f[9])
    }

    /// `Σ_nodes w_u w_v · (blurred raster of primary p)(q(u, v))`, the aperture rule with a PSF.
    ///
    /// Where the drive is constant over every cell any node's blur reaches (always for solid
    /// content, up to the screen border), the raster separates: `d · Sx(q_x) · Sy(q_y)` with
    /// `S(t) = Σ_i step(i + x0, i + x1; t, σ)`. Away from the border that sum is 1-periodic and
    /// each axis is evaluated from its Fourier series (see [`Harmonics`]); near the border, or
    /// when σ is so small that more than [`FOURIER_K_MAX`] harmonics would be needed, from the
    /// erf steps clamped to the screen. Otherwise (patterned content) the erf double sum.
    fn psf_aperture<E: Erf>(
        &self,
        h: &Harmonics,
        phases: &mut Option<NodePhases>,
        q0: [f64; 2],
        jq: [[f64; 2]; 2],
        s: [f64; 2],
        p: usize,
    ) -> f64 {
        let rect = self.screen.rects[p];
        let n = self.nodes.len();
        let a = self.aperture_px;
        let tm = a * self.nodes[0].0.abs();
        let lo = [rect.x0, rect.y0];
        let hi = [rect.x1, rect.y1];
        let res = self.screen.resolution_px.map(i64::from);
        // Cells the erf sum of any node can touch, and whether they all lie on the screen.
        let mut range = [[0i64; 2]; 2];
        let mut inside = [false; 2];
        for ax in 0..2 {
            let b = tm * (jq[ax][0].abs() + jq[ax][1].abs());
            let reach = E::REACH_SIGMAS * s[ax];
            let c0 = floor_i64(q0[ax] - b - reach - hi[ax]);
            let c1 = floor_i64(q0[ax] + b + reach - lo[ax]);
            range[ax] = [c0, c1];
            inside[ax] = c0 >= 0 && c1 < res[ax];
        }
        let drive = match self.screen.drive() {
            None => Some(self.screen.uniform[p]),
            Some(_) if inside[0] && inside[1] => self.screen.uniform_over(range, p),
            Some(_) => None,
        };
        let Some(d) = drive else {
            return match DriveProfile::of(&self.screen, range, p) {
                Some(pr) => self.psf_aperture_profile::<E>(h, phases, q0, jq, s, p, &pr, inside),
                None => self.general_aperture::<E>(q0, jq, s[0], s[1], p),
            };
        };
        if d == 0.0 {
            return 0.0;
        }
        // Per axis: its Fourier series, or None for the erf steps. (An axis clamped to the
        // screen gets its series too when the erf sums can use the unclamped sum:
        // `Erf::USES_PERIODIC`.)
        let terms = [0, 1].map(|ax| {
            if inside[ax] || E::USES_PERIODIC {
                fourier_terms(s[ax])
            } else {
                None
            }
        });
        let ph = if terms.iter().any(Option::is_some) {
            Some(&*phases.get_or_insert_with(|| self.node_phases(q0, jq)))
        } else {
            None
        };
        let series = [0, 1].map(|ax| Some(AxisSeries::new(h, ph?, p, ax, s[ax], terms[ax]?, n)));
        // Nodes in blocks of BLOCK, row-major (u fastest).
        let nn = n * n;
        let mut acc = 0.0;
        let mut m0 = 0;
        while m0 < nn {
            let len = (nn - m0).min(BLOCK);
            let NodeBlock { uv, t, wm } = self.node_block(q0, jq, m0, len);
            let mut vals = [[0.0f64; BLOCK]; 2];
            for ax in 0..2 {
                // The axis's unclamped sum from its series (on the screen: the value itself).
                let mut periodic = None;
                if let Some(sr) = &series[ax] {
                    let per = sr.at(&uv, len);
                    if inside[ax] {
                        vals[ax] = per;
                        continue;
                    }
                    periodic = Some(per);
                }
                let (sa, la, ha, na) = (s[ax], lo[ax], hi[ax], res[ax]);
                E::step_sum_block(
                    &t[ax],
                    len,
                    sa,
                    la,
                    ha,
                    na,
                    periodic.as_ref(),
                    &mut vals[ax],
                );
            }
            for l in 0..BLOCK {
                acc += wm[l] * vals[0][l] * vals[1][l];
            }
            m0 += len;
        }
        d as f64 * acc
    }

    /// [`Setup::psf_aperture`] where the drive over the reach depends on one cell index only
    /// (`pr`: a column profile near a vertical edge or for a horizontal ramp, a row profile near
    /// a horizontal edge): the double sum over cells separates into the profile-weighted erf
    /// steps along that axis times the other axis's raster, from its Fourier series away from
    /// the screen's border and from its screen-clamped erf steps near it. The same integral as
    /// the double sum, with one axis's steps instead of two and no product over cells.
    #[allow(clippy::too_many_arguments)]
    fn psf_aperture_profile<E: Erf>(
        &self,
        h: &Harmonics,
        phases: &mut Option<NodePhases>,
        q0: [f64; 2],
        jq: [[f64; 2]; 2],
        s: [f64; 2],
        p: usize,
        pr: &DriveProfile,
        inside: [bool; 2],
    ) -> f64 {
        let rect = self.screen.rects[p];
        let lo = [rect.x0, rect.y0];
        let hi = [rect.x1, rect.y1];
        let res = self.screen.resolution_px.map(i64::from);
        let (va, ot) = (pr.axis, 1 - pr.axis);
        // The other axis: its harmonics when every cell it reaches is on the screen.
        let terms = if inside[ot] {
            fourier_terms(s[ot])
        } else {
            None
        };
        // The profile's own axis, for the fast erf with every cell it reaches on the screen:
        // the profile is its most common value `base` over every cell (that axis's Fourier
        // series) plus the differences from it, so the erf steps run over the cells that
        // differ only (near a content edge, the cells on its far side).
        // A base of 0 (the dark side of an edge) needs no series: the plain sum skips the
        // cells of value 0 itself.
        let base = if E::USES_PERIODIC && inside[va] {
            fourier_terms(s[va]).zip(pr.mode().filter(|&b| b != 0.0))
        } else {
            None
        };
        let ph = if terms.is_some() || base.is_some() {
            Some(&*phases.get_or_insert_with(|| self.node_phases(q0, jq)))
        } else {
            None
        };
        let n = self.nodes.len();
        let other_series = ph
            .zip(terms)
            .map(|(ph, k)| AxisSeries::new(h, ph, p, ot, s[ot], k, n));
        let base_series = ph
            .zip(base)
            .map(|(ph, (k, b))| (AxisSeries::new(h, ph, p, va, s[va], k, n), b));
        // Nodes in blocks of BLOCK, row-major (u fastest), as in `psf_aperture`.
        let nn = n * n;
        let mut acc = 0.0;
        let mut m0 = 0;
        while m0 < nn {
            let len = (nn - m0).min(BLOCK);
            let NodeBlock { uv, t, wm } = self.node_block(q0, jq, m0, len);
            let other = match &other_series {
                Some(sr) => sr.at(&uv, len),
                None => {
                    let mut other = [0.0f64; BLOCK];
                    let (so, lo_o, hi_o, no) = (s[ot], lo[ot], hi[ot], res[ot]);
                    E::step_sum_block(&t[ot], len, so, lo_o, hi_o, no, None, &mut other);
                    other
                }
            };
            let mut along = [0.0f64; BLOCK];
            match &base_series {
                Some((sr, base)) => {
                    let per = sr.at(&uv, len);
                    E::profile_sum_block(&t[va], len, s[va], lo[va], hi[va], pr, *base, &mut along);
                    for (al, pl) in along.iter_mut().zip(per) {
                        *al += base * pl;
                    }
                }
                None => {
                    E::profile_sum_block(&t[va], len, s[va], lo[va], hi[va], pr, 0.0, &mut along)
                }
            }
            for l in 0..len {
                acc += wm[l] * along[l] * other[l];
            }
            m0 += len;
        }
        acc
    }

    /// The per-pixel phase factors shared by every primary of the Fourier path: the 2 + 4·⌈n/2⌉
    /// angles (turns) in one call of the lanes' sine and cosine.
    fn node_phases(&self, q0: [f64; 2], jq: [[f64; 2]; 2]) -> NodePhases {
        let n = self.nodes.len();
        let half = n.div_ceil(2);
        let a = self.aperture_px;
        // Two for q0, then per node offset u ≤ n/2 two per axis.
        const TURNS: usize = 2 + 4 * MAX_NODES.div_ceil(2);
        let mut turns = [0.0f64; TURNS];
        turns[..2].copy_from_slice(&q0);
        for u in 0..half {
            let t = a * self.nodes[u].0;
            for (ax, row) in jq.iter().enumerate() {
                turns[2 + 4 * u + 2 * ax] = row[0] * t;
                turns[3 + 4 * u + 2 * ax] = row[1] * t;
            }
        }
        let m = 2 + 4 * half;
        let (mut sin, mut cos) = ([0.0f64; TURNS], [0.0f64; TURNS]);
        moire_model::math::sin_cos_turns_in_place(&turns[..m], &mut sin[..m], &mut cos[..m]);
        let cis = |i: usize| [cos[i], sin[i]];
        let mut ph = NodePhases {
            z: [cis(0), cis(1)],
            a: [[[0.0; 2]; MAX_NODES]; 2],
            b: [[[0.0; 2]; MAX_NODES]; 2],
        };
        // The nodes are symmetric about 0: the mirrored node's factor is the conjugate.
        for u in 0..half {
            for ax in 0..2 {
                let (fa, fb) = (cis(2 + 4 * u + 2 * ax), cis(3 + 4 * u + 2 * ax));
                ph.a[ax][u] = fa;
                ph.b[ax][u] = fb;
                ph.a[ax][n - 1 - u] = [fa[0], -fa[1]];
                ph.b[ax][n - 1 - u] = [fb[0], -fb[1]];
            }
        }
        ph
    }

    /// The aperture rule over the erf-blurred raster, node by node (the original method; any
    /// content). With patterned content, an [`Erf`] with a block form of the double sum
    /// ([`Erf::raster_sum_block`]) takes the nodes [`BLOCK`] at a time.
    fn general_aperture<E: Erf>(
        &self,
        q0: [f64; 2],
        jq: [[f64; 2]; 2],
        sx: f64,
        sy: f64,
        p: usize,
    ) -> f64 {
        let rect = self.screen.rects[p];
        let a = self.aperture_px;
        let n = self.nodes.len();
        if let Some(drive) = self.screen.drive() {
            let res = self.screen.resolution_px.map(i64::from);
            let (lo, hi) = ([rect.x0, rect.y0], [rect.x1, rect.y1]);
            let (nn, mut m0, mut acc) = (n * n, 0, 0.0);
            while m0 < nn {
                let len = (nn - m0).min(BLOCK);
                let NodeBlock { t, wm, .. } = self.node_block(q0, jq, m0, len);
                let mut vals = [0.0f64; BLOCK];
                if !E::raster_sum_block(&t, len, [sx, sy], lo, hi, drive, res, p, &mut vals) {
                    for l in 0..len {
                        vals[l] = self.blurred_raster::<E>([t[0][l], t[1][l]], sx, sy, rect, p);
                    }
                }
                for l in 0..len {
                    acc += wm[l] * vals[l];
                }
                m0 += len;
            }
            return acc;
        }
        let mut acc = 0.0;
        for &(v, wv) in &self.nodes {
            for &(u, wu) in &self.nodes {
                let (du, dv) = (a * u, a * v);
                let q = [
                    q0[0] + jq[0][0] * du + jq[0][1] * dv,
                    q0[1] + jq[1][0] * du + jq[1][1] * dv,
                ];
                acc += wu * wv * self.blurred_raster::<E>(q, sx, sy, rect, p);
            }
        }
        acc
    }

    /// Radiance of primary `p` at cell point `q` after a Gaussian blur of σ = (`sx`, `sy`)
    /// cells: each axis-aligned subpixel rectangle blurs to a product of two erf steps.
    fn blurred_raster<E: Erf>(
        &self,
        q: [f64; 2],
        sx: f64,
        sy: f64,
        rect: SubpixelRect,
        p: usize,
    ) -> f64 {
        let [w, h] = self.screen.resolution_px.map(i64::from);
        let Some(drive) = self.screen.drive() else {
            // Uniform drive: the double sum separates, except at the screen's border.
            return self.screen.uniform[p] as f64
                * clamped_step_sum::<E>(q[0], sx, rect.x0, rect.x1, w)
                * clamped_step_sum::<E>(q[1], sy, rect.y0, rect.y1, h);
        };
        let reach_x = E::REACH_SIGMAS * sx;
        let reach_y = E::REACH_SIGMAS * sy;
        // Off-screen cells have zero drive: clamp the ranges.
        let i0 = (floor_i64(q[0] - reach_x - rect.x1)).max(0);
        let i1 = (floor_i64(q[0] + reach_x - rect.x0)).min(w - 1);
        let j0 = (floor_i64(q[1] - reach_y - rect.y1)).max(0);
        let j1 = (floor_i64(q[1] + reach_y - rect.y0)).min(h - 1);
        if i1 < i0 || j1 < j0 {
            return 0.0;
        }
        let nx = (i1 - i0 + 1) as usize;
        let mut stack = [0.0f64; 64];
        let mut heap = Vec::new();
        let hxs: &mut [f64] = if nx <= stack.len() {
            &mut stack[..nx]
        } else {
            heap.resize(nx, 0.0);
            &mut heap
        };
        for (k, hx) in hxs.iter_mut().enumerate() {
            let i = i0 + k as i64;
            *hx = step::<E>(i as f64 + rect.x0, i as f64 + rect.x1, q[0], sx);
        }
        let mut acc = 0.0;
        for j in j0..=j1 {
            let vy = step::<E>(j as f64 + rect.y0, j as f64 + rect.y1, q[1], sy);
            if vy == 0.0 {
                continue;
            }
            let row = &drive[(j * w + i0) as usize..][..nx];
            for (d, hx) in row.iter().zip(hxs.iter()) {
                let d = d[p] as f64;
                if d != 0.0 {
                    acc += d * hx * vy;
                }
            }
        }
        acc
    }

    /// `Σ_cells drive · area(parallelogram ∩ subpixel)` for a box of half side `half` px centred
    /// at cell coordinates `c`.
    fn box_integral(
        &self,
        c: [f64; 2],
        jq: [[f64; 2]; 2],
        half: f64,
        rect: SubpixelRect,
        p: usize,
    ) -> f64 {
        // Local origin at the containing cell keeps the clipping arithmetic small.
        let (ox, oy) = (c[0].floor(), c[1].floor());
        let (lx, ly) = (c[0] - ox, c[1] - oy);
        let ex = [jq[0][0] * half, jq[1][0] * half];
        let ey = [jq[0][1] * half, jq[1][1] * half];
        let quad = [
            [lx - ex[0] - ey[0], ly - ex[1] - ey[1]],
            [lx + ex[0] - ey[0], ly + ex[1] - ey[1]],
            [lx + ex[0] + ey[0], ly + ex[1] + ey[1]],
            [lx - ex[0] + ey[0], ly - ex[1] + ey[1]],
        ];
        let rx = ex[0].abs() + ey[0].abs();
        let ry = ex[1].abs() + ey[1].abs();
        let (i0, i1) = (floor_i64(lx - rx), floor_i64(lx + rx));
        let (j0, j1) = (floor_i64(ly - ry), floor_i64(ly + ry));
        let mut acc = 0.0;
        for j in j0..=j1 {
            for i in i0..=i1 {
                let drive = self.screen.drive_at(ox as i64 + i, oy as i64 + j)[p] as f64;
                if drive == 0.0 {
                    continue;
                }
                let (x0, x1) = (i as f64 + rect.x0, i as f64 + rect.x1);
                let (y0, y1) = (j as f64 + rect.y0, j as f64 + rect.y1);
                if x1 <= lx - rx || x0 >= lx + rx || y1 <= ly - ry || y0 >= ly + ry {
                    continue;
                }
                acc += drive * clip_area(&quad, x0, y0, x1, y1);
            }
        }
        acc
    }

    /// Expected photo-electrons of every pixel of the window (row-major), before clipping and
    /// noise: the CPU reference of the GPU kernel.
    ///
    /// # Errors
    /// [`RenderError::NotInView`] when a pixel misses the screen plane.
    pub fn expected_electrons_cpu(&self) -> Result<Vec<f32>, RenderError> {
        let [x0, y0, w, h] = self.window_px;
        let harmonics = Harmonics::new(&self.screen.rects);
        let mut out = vec![0.0f32; w as usize * h as usize];
        out.par_chunks_mut(w as usize)
            .enumerate()
            .try_for_each(|(r, row)| {
                let y = y0 + r as u32;
                for (i, v) in row.iter_mut().enumerate() {
                    let x = x0 + i as u32;
                    *v = self
                        .pixel_electrons(&harmonics, x, y)
                        .ok_or(RenderError::NotInView { x, y })?;
                }
                Ok(())
            })?;
        Ok(out)
    }

    /// Expected photo-electrons of full-image pixel `(x, y)` by the reference method; `None`
    /// when it misses the screen plane.
    pub(crate) fn pixel_electrons(&self, harmonics: &Harmonics, x: u32, y: u32) -> Option<f32> {
        self.pixel_electrons_with::<ExactErf>(harmonics, x, y, None)
    }

    /// [`Setup::pixel_electrons`] with the erf steps evaluated by `E` and, with camera motion,
    /// the exposure's time rule `time_nodes` (`(τ, w)` on `[−½, ½]`; `None`: the motion's own).
    pub(crate) fn pixel_electrons_with<E: Erf>(
        &self,
        harmonics: &Harmonics,
        x: u32,
        y: u32,
        time_nodes: Option<&[(f64, f64)]>,
    ) -> Option<f32> {
        let (prim, ri) = self.primaries_with::<E>(harmonics, x, y, false, time_nodes)?;
        Some(self.electrons_of(x, y, prim, ri))
    }

    /// [`Setup::pixel_electrons_with`] of a still camera from the pixel's footprint `f`
    /// ([`footprint_values`]), e.g. a tile's interpolated one.
    pub(crate) fn pixel_electrons_of<E: Erf>(
        &self,
        harmonics: &Harmonics,
        x: u32,
        y: u32,
        f: &[f64; 10],
    ) -> f32 {
        let (prim, ri) = self.primaries_of::<E>(harmonics, f, false);
        self.electrons_of(x, y, prim, ri)
    }

    /// The photo-electrons of pixel `(x, y)` from its primaries' filtered radiance and its
    /// relative illumination: through its filter's crosstalk row.
    fn electrons_of(&self, x: u32, y: u32, prim: [f64; 3], ri: f64) -> f32 {
        let m = self.crosstalk[self.color_at(x, y)];
        let s = m[0] * prim[0] + m[1] * prim[1] + m[2] * prim[2];
        (self.electrons_per_unit * ri * s) as f32
    }
}

/// Footprint data of full-image pixel position `(x, y)` (may be fractional): cell coordinates
/// q, Jacobian `[j00, j01, j10, j11]` (cells/px), σ per primary (px), relative illumination —
/// the inputs of [`Setup::primaries_at`]'s aperture rule. Every backend and the tile
/// classifier take them from here.
pub fn footprint_values(setup: &Setup, x: f64, y: f64) -> Option<[f64; 10]> {
    let fp = setup.proj.footprint(x, y)?;
    let t = setup.screen.pitch_mm;
    let jm = fp.jacobian_mm_per_px;
    let q = setup.screen.to_cell(fp.point_mm[0], fp.point_mm[1]);
    Some([
        q[0],
        q[1],
        jm[(0, 0)] / t,
        jm[(0, 1)] / t,
        -jm[(1, 0)] / t,
        -jm[(1, 1)] / t,
        setup.optics.sigma_px(0, fp.depth_mm, [x, y]),
        setup.optics.sigma_px(1, fp.depth_mm, [x, y]),
        setup.optics.sigma_px(2, fp.depth_mm, [x, y]),
        setup.optics.relative_illumination(fp.cos_field),
    ])
}

/// Gauss–Legendre nodes and weights on `[−½, ½]`, weights summing to 1 (Golub–Welsch).
pub fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let n = n.max(1);
    let mut j = DMatrix::<f64>::zeros(n, n);
    for k in 1..n {
        let b = k as f64 / ((4 * k * k - 1) as f64).sqrt();
        j[(k - 1, k)] = b;
        j[(k, k - 1)] = b;
    }
    let eig = j.symmetric_eigen();
    let mut nodes: Vec<(f64, f64)> = (0..n)
        .map(|i| (eig.eigenvalues[i] / 2.0, eig.eigenvectors[(0, i)].powi(2)))
        .collect();
    nodes.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Symmetrise against round-off so a symmetric pixel stays exactly symmetric.
    for i in 0..n / 2 {
        let (t, w) = (
            (nodes[n - 1 - i].0 - nodes[i].0) / 2.0,
            (nodes[i].1 + nodes[n - 1 - i].1) / 2.0,
        );
        nodes[i] = (-t, w);
        nodes[n - 1 - i] = (t, w);
    }
    if n % 2 == 1 {
        nodes[n / 2].0 = 0.0;
    }
    let total: f64 = nodes.iter().map(|x| x.1).sum();
    nodes.iter().map(|&(t, w)| (t, w / total)).collect()
}

/// The reference's erf steps beyond this many σ are dropped (tails below 1e-9).
pub(crate) const REACH_SIGMAS: f64 = 6.0;
/// The fast backends' reach (the SIMD [`FastErf`] path, the tile classification and the GPU
/// kernel): the tail it drops beyond 5σ, `Q(5)` = 2.9·10⁻⁷ of a cell's step per side, is no
/// larger than the error of one of the fast erf's own evaluations (≤ 4·10⁻⁷), where the
/// reference's 6σ drops 1·10⁻⁹. The reach sets which pixels see a content edge and leave the
/// Fourier path, so 5σ instead of 6σ sends fewer of them to the erf steps, and each of their
/// sums is shorter.
pub(crate) const FAST_REACH_SIGMAS: f64 = 5.0;
/// Highest harmonic the Fourier path evaluates; a blur that would need more (σ below
/// ≈ 0.043 cell) uses the erf steps instead.
pub const FOURIER_K_MAX: usize = 24;
/// Harmonics whose Gaussian factor `exp(−2π²σ²k²)` is below `exp(−FOURIER_CUT)` ≈ 1e-9 are
/// dropped.
pub const FOURIER_CUT: f64 = 20.7;
/// Largest number of Gauss–Legendre nodes per axis (`render.aperture_nodes` ≤ 16).
const MAX_NODES: usize = 16;
/// Aperture nodes evaluated together by the Fourier path.
const BLOCK: usize = 16;

/// Per-render constants of the Fourier path of the blurred raster.
///
/// Away from the screen's border the uniform-content raster along one axis is the 1-periodic
/// `S(t) = Σ_i step(i + x0, i + x1; t, σ)` (a box of width `w = x1 − x0` centred at `c`, repeated
/// every cell, blurred by a Gaussian of σ cells), whose Fourier series is, in closed form,
/// `S(t) = w + Σ_{k≥1} (2 sin(πkw)/(πk)) · exp(−2π²σ²k²) · cos(2πk(t − c))`.
#[derive(Debug, Clone)]
pub struct Harmonics {
    /// Per primary and axis (x, y): `2 sin(πkw)/(πk)` at index `k` (index 0 unused).
    pub amp: [[[f64; FOURIER_K_MAX + 1]; 2]; 3],
    /// Per primary and axis: the subpixel width `w` (cells).
    pub width: [[f64; 2]; 3],
    /// Per primary and axis: `e^{−2πi c}` as `[cos, sin]`, `c` the subpixel centre (cells).
    pub rot: [[[f64; 2]; 2]; 3],
}

impl Harmonics {
    /// The constants of the three subpixel rectangles.
    pub fn new(rects: &[SubpixelRect; 3]) -> Harmonics {
        let mut h = Harmonics {
            amp: [[[0.0; FOURIER_K_MAX + 1]; 2]; 3],
            width: [[0.0; 2]; 3],
            rot: [[[0.0; 2]; 2]; 3],
        };
        for (p, r) in rects.iter().enumerate() {
            for (ax, (lo, hi)) in [(r.x0, r.x1), (r.y0, r.y1)].into_iter().enumerate() {
                let w = hi - lo;
                h.width[p][ax] = w;
                let z = cis_turns(-0.5 * (lo + hi));
                h.rot[p][ax] = z;
                for k in 1..=FOURIER_K_MAX {
                    let pk = std::f64::consts::PI * k as f64;
                    h.amp[p][ax][k] = 2.0 * (pk * w).sin() / pk;
                }
            }
        }
        h
    }
}

/// Per-pixel phase factors of the Fourier path, shared by the three primaries: per axis
/// `e^{2πi q0}` and, per node offset `a t`, `e^{2πi J[ax][0] a t}` (`a`) and
/// `e^{2πi J[ax][1] a t}` (`b`), so that the phase at node `(u, v)` is `z · a[u] · b[v]`.
struct NodePhases {
    z: [[f64; 2]; 2],
    a: [[[f64; 2]; MAX_NODES]; 2],
    b: [[[f64; 2]; MAX_NODES]; 2],
}

impl NodePhases {
    /// Per node row `v` of primary `p`'s Fourier axis `ax`: `e^{2πi (q0 − c)} · b[v]` (`c` the
    /// subpixel centre), the factor the node's column factor `a[u]` completes.
    fn row_factors(&self, h: &Harmonics, p: usize, ax: usize, n: usize) -> [[f64; 2]; MAX_NODES] {
        let mut zv = [[0.0f64; 2]; MAX_NODES];
        let z0 = cmul(self.z[ax], h.rot[p][ax]);
        for (zb, &b) in zv.iter_mut().zip(&self.b[ax]).take(n) {
            *zb = cmul(z0, b);
        }
        zv
    }
}

/// One axis's blurred raster from its Fourier series at the aperture nodes: the Gaussian-damped
/// amplitudes of primary `p` and the node-row phase factors
/// `e^{2πi (q0 − c)} · e^{2πi jq[ax][1] a t_v}` ([`NodePhases::row_factors`]).
struct AxisSeries<'a> {
    ph: &'a NodePhases,
    ax: usize,
    terms: usize,
    width: f64,
    coef: [f64; FOURIER_K_MAX + 1],
    zv: [[f64; 2]; MAX_NODES],
}

impl<'a> AxisSeries<'a> {
    /// The series of primary `p` along `ax` for a blur of `s` cells with `terms` harmonics
    /// ([`fourier_terms`]) and `n` nodes per axis.
    fn new(
        h: &Harmonics,
        ph: &'a NodePhases,
        p: usize,
        ax: usize,
        s: f64,
        terms: usize,
        n: usize,
    ) -> Self {
        let mut coef = [0.0f64; FOURIER_K_MAX + 1];
        damped_amplitudes(&h.amp[p][ax], s, terms, &mut coef);
        AxisSeries {
            ph,
            ax,
            terms,
            width: h.width[p][ax],
            coef,
            zv: ph.row_factors(h, p, ax, n),
        }
    }

    /// The series at the first `len` nodes `uv` of a block (Clenshaw on the cosine of each
    /// node's phase `zv[v] · a[u]`; the padding lanes at phase cosine 0).
    #[inline]
    fn at(&self, uv: &[(usize, usize); BLOCK], len: usize) -> [f64; BLOCK] {
        let mut x = [0.0f64; BLOCK];
        for (xl, &(u, v)) in x.iter_mut().zip(uv).take(len) {
            let (zb, za) = (self.zv[v], self.ph.a[self.ax][u]);
            *xl = zb[0] * za[0] - zb[1] * za[1];
        }
        let mut out = [0.0f64; BLOCK];
        clenshaw_block(&self.coef, self.terms, self.width, &x, &mut out);
        out
    }
}

/// One block of the `n × n` aperture rule's nodes `m0 .. m0 + len` in row-major order (`u`
/// fastest): their indices `(u, v)`, their cell coordinates per axis
/// `q0 + J·a·(t_u, t_v)`, and their weights `w_u·w_v`. Padding entries are node (0, 0) at
/// weight 0 and coordinate 0.
struct NodeBlock {
    uv: [(usize, usize); BLOCK],
    t: [[f64; BLOCK]; 2],
    wm: [f64; BLOCK],
}

impl Setup {
    /// The [`NodeBlock`] from node `m0`, one integer division per block (none for the first,
    /// the only block up to 4 × 4 nodes) instead of two per node.
    #[inline]
    fn node_block(&self, q0: [f64; 2], jq: [[f64; 2]; 2], m0: usize, len: usize) -> NodeBlock {
        let (n, a) = (self.nodes.len(), self.aperture_px);
        let mut b = NodeBlock {
            uv: [(0, 0); BLOCK],
            t: [[0.0; BLOCK]; 2],
            wm: [0.0; BLOCK],
        };
        let (mut u, mut v) = if m0 == 0 { (0, 0) } else { (m0 % n, m0 / n) };
        for l in 0..len {
            b.uv[l] = (u, v);
            let (du, dv) = (a * self.nodes[u].0, a * self.nodes[v].0);
            for (ax, ta) in b.t.iter_mut().enumerate() {
                ta[l] = q0[ax] + jq[ax][0] * du + jq[ax][1] * dv;
            }
            b.wm[l] = self.nodes[u].1 * self.nodes[v].1;
            u += 1;
            if u == n {
                (u, v) = (0, v + 1);
            }
        }
        b
    }
}

/// `e^{2πi x}` as `[cos, sin]` ([`moire_model::math::sin_cos_turns`]: reduced in turns, exactly,
/// the same bits on every CPU as the lanes of [`Setup::node_phases`]).
#[inline]
pub(crate) fn cis_turns(x: f64) -> [f64; 2] {
    let (s, c) = moire_model::math::sin_cos_turns(x);
    [c, s]
}

#[inline]
pub(crate) fn cmul(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]]
}

/// Length of a Jacobian row (cells/px): the factor that pulls the PSF's σ back to the screen
/// along that axis (the diagonal of σ² J Jᵀ). Every backend computes it with this expression,
/// so they decide the harmonic count alike.
#[inline]
pub(crate) fn blur_norm(a: f64, b: f64) -> f64 {
    (a.powi(2) + b.powi(2)).sqrt()
}

/// Number of harmonics of the Fourier path for a blur of `s` cells, `None` when more than
/// [`FOURIER_K_MAX`] would be needed.
#[inline]
pub(crate) fn fourier_terms(s: f64) -> Option<usize> {
    let beta = 2.0 * std::f64::consts::PI.powi(2) * s * s;
    let k = (FOURIER_CUT / beta).sqrt();
    (k <= FOURIER_K_MAX as f64).then_some(k as usize)
}

/// `amp[k] · exp(−2π²s²k²)` for `k = 1..=terms` (one exp, then the ratio recurrence).
#[inline]
fn damped_amplitudes(amp: &[f64; FOURIER_K_MAX + 1], s: f64, terms: usize, out: &mut [f64]) {
    let beta = 2.0 * std::f64::consts::PI.powi(2) * s * s;
    let e = (-beta).exp();
    let e2 = e * e;
    let (mut g, mut r) = (1.0, e);
    for k in 1..=terms {
        g *= r;
        r *= e2;
        out[k] = amp[k] * g;
    }
}

/// `out[l] = w + Σ_{k=1..terms} coef[k] T_k(x[l])` (Clenshaw), with `x = cos θ`.
#[inline]
fn clenshaw_block(
    coef: &[f64; FOURIER_K_MAX + 1],
    terms: usize,
    w: f64,
    x: &[f64; BLOCK],
    out: &mut [f64; BLOCK],
) {
    let mut b1 = [0.0f64; BLOCK];
    let mut b2 = [0.0f64; BLOCK];
    let x2 = x.map(|v| 2.0 * v);
    for &c in coef[1..=terms].iter().rev() {
        for l in 0..BLOCK {
            let b0 = c + x2[l] * b1[l] - b2[l];
            b2[l] = b1[l];
            b1[l] = b0;
        }
    }
    for l in 0..BLOCK {
        out[l] = w + x[l] * b1[l] - b2[l];
    }
}

/// An implementation of the error function for the erf steps.
pub(crate) trait Erf {
    fn erf(x: f64) -> f64;

    /// Whether [`Erf::step_sum_block`] uses the unclamped (1-periodic) sums when given them.
    const USES_PERIODIC: bool = false;

    /// The erf steps are summed over the cells within this many σ of a point.
    const REACH_SIGMAS: f64 = REACH_SIGMAS;

    /// [`clamped_step_sum`] at the first `len` of the points `t` (the rest of `out` is
    /// unspecified): one aperture block's screen-clamped erf steps along one axis.
    /// `periodic`, when given, holds the same sums over every integer cell (the axis's
    /// Fourier series at the same points), which an implementation may use to sum the few
    /// cells beyond the screen instead of the many on it.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn step_sum_block(
        t: &[f64; BLOCK],
        len: usize,
        s: f64,
        lo: f64,
        hi: f64,
        n: i64,
        periodic: Option<&[f64; BLOCK]>,
        out: &mut [f64; BLOCK],
    ) where
        Self: Sized,
    {
        let _ = periodic;
        for (o, &tl) in out.iter_mut().zip(t).take(len) {
            *o = clamped_step_sum::<Self>(tl, s, lo, hi, n);
        }
    }

    /// The patterned content's erf double sum of [`Setup::blurred_raster`] at the first `len`
    /// points `t` (cell coordinates per axis; the rest of `out` is unspecified): `false` when
    /// this implementation has no block form, and the caller sums point by point.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn raster_sum_block(
        t: &[[f64; BLOCK]; 2],
        len: usize,
        s: [f64; 2],
        lo: [f64; 2],
        hi: [f64; 2],
        drive: &[[f32; 3]],
        res: [i64; 2],
        p: usize,
        out: &mut [f64; BLOCK],
    ) -> bool
    where
        Self: Sized,
    {
        let _ = (t, len, s, lo, hi, drive, res, p, out);
        false
    }

    /// `Σ_c d_c · step(c + lo, c + hi; t, s)` over the cells of the drive profile `pr` within
    /// reach of each of the first `len` points `t` (the rest of `out` is unspecified).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn profile_sum_block(
        t: &[f64; BLOCK],
        len: usize,
        s: f64,
        lo: f64,
        hi: f64,
        pr: &DriveProfile,
        base: f64,
        out: &mut [f64; BLOCK],
    ) where
        Self: Sized,
    {
        let reach = Self::REACH_SIGMAS * s;
        for (o, &tt) in out.iter_mut().zip(t).take(len) {
            let c0 = floor_i64(tt - reach - hi).max(pr.first);
            let c1 = floor_i64(tt + reach - lo).min(pr.first + pr.len as i64 - 1);
            let mut along = 0.0;
            for c in c0..=c1 {
                let dv = pr.values[(c - pr.first) as usize] - base;
                if dv != 0.0 {
                    along += dv * step::<Self>(c as f64 + lo, c as f64 + hi, tt, s);
                }
            }
            *o = along;
        }
    }
}

/// The reference's erf (libm, correctly rounded to within an ulp or so).
pub(crate) struct ExactErf;

impl Erf for ExactErf {
    #[inline]
    fn erf(x: f64) -> f64 {
        libm::erf(x)
    }
}

/// Abramowitz & Stegun 7.1.28 in `f32` (|error| ≤ 4·10⁻⁷, [`erf_lane`]): several times
/// cheaper than libm's and free of an exponential, for the fast backend's screen-border and
/// content-edge pixels (the GPU kernel, in f32, takes 7.1.26).
pub(crate) struct FastErf;

impl Erf for FastErf {
    #[inline]
    fn erf(x: f64) -> f64 {
        erf_lane(x)
    }

    const USES_PERIODIC: bool = true;

    const REACH_SIGMAS: f64 = FAST_REACH_SIGMAS;

    /// The same sums as [`clamped_step_sum`] with the A&S formula, lane by lane over the
    /// block so that the compiler vectorises it ([`step_sum_lanes`]; 4 lanes wide where the
    /// CPU has AVX2, with the same results: no fused operations). With `periodic`, a lane
    /// whose reach has fewer cells beyond the screen than on it takes the periodic sum minus
    /// those cells.
    #[inline]
    fn step_sum_block(
        t: &[f64; BLOCK],
        len: usize,
        s: f64,
        lo: f64,
        hi: f64,
        n: i64,
        periodic: Option<&[f64; BLOCK]>,
        out: &mut [f64; BLOCK],
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::has_avx2() {
            #[allow(unsafe_code)]
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe {
                step_sum_lanes_avx2(t, len, s, lo, hi, n, periodic, out)
            };
            return;
        }
        step_sum_lanes(t, len, s, lo, hi, n, periodic, out);
    }

    /// The double sum lane by lane over the block ([`raster_sum_lanes`], 4 lanes wide with
    /// AVX2, same results), for reaches of up to [`RASTER_CELLS`] cells per axis.
    #[inline]
    fn raster_sum_block(
        t: &[[f64; BLOCK]; 2],
        len: usize,
        s: [f64; 2],
        lo: [f64; 2],
        hi: [f64; 2],
        drive: &[[f32; 3]],
        res: [i64; 2],
        p: usize,
        out: &mut [f64; BLOCK],
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if crate::has_avx2() {
            #[allow(unsafe_code)]
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { raster_sum_lanes_avx2(t, len, s, lo, hi, drive, res, p, out) };
        }
        raster_sum_lanes(t, len, s, lo, hi, drive, res, p, out)
    }

    /// The same cells and formula per point as the scalar profile sum, lane by lane over the
    /// block ([`profile_sum_lanes`], 4 lanes wide with AVX2, same results).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn profile_sum_block(
        t: &[f64; BLOCK],
        len: usize,
        s: f64,
        lo: f64,
        hi: f64,
        pr: &DriveProfile,
        base: f64,
        out: &mut [f64; BLOCK],
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::has_avx2() {
            #[allow(unsafe_code)]
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe {
                profile_sum_lanes_avx2(t, len, s, lo, hi, pr, base, out)
            };
            return;
        }
        profile_sum_lanes(t, len, s, lo, hi, pr, base, out);
    }
}

/// Longest reach per axis (cells) of [`raster_sum_lanes`]; longer ones are summed point by
/// point.
const RASTER_CELLS: usize = 32;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn raster_sum_lanes_avx2(
    t: &[[f64; BLOCK]; 2],
    len: usize,
    s: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
    drive: &[[f32; 3]],
    res: [i64; 2],
    p: usize,
    out: &mut [f64; BLOCK],
) -> bool {
    raster_sum_lanes(t, len, s, lo, hi, drive, res, p, out)
}

/// [`FastErf`]'s [`Erf::raster_sum_block`]: per lane `Σ_j sy_j Σ_i d_ij sx_i` over the on-screen
/// cells within reach of the lane's point (the steps `sx`, `sy` of the A&S erf; zero outside
/// the lane's own reach), the loops over the union of the lanes' reaches. A row of the same
/// drive as the row before reuses its inner sums: near a content corner the rows come in two
/// kinds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn raster_sum_lanes(
    t: &[[f64; BLOCK]; 2],
    len: usize,
    s: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
    drive: &[[f32; 3]],
    res: [i64; 2],
    p: usize,
    out: &mut [f64; BLOCK],
) -> bool {
    // Per axis: the lanes' steps at the cells of the union of their reaches.
    let mut steps = [[[0.0f64; BLOCK]; RASTER_CELLS]; 2];
    let mut first = [0i64; 2];
    let mut count = [0usize; 2];
    for ax in 0..2 {
        let reach = FAST_REACH_SIGMAS * s[ax];
        let k = std::f64::consts::FRAC_1_SQRT_2 / s[ax];
        // Padding lanes repeat the first point, so they widen no range.
        let mut tl = [t[ax][0]; BLOCK];
        tl[..len].copy_from_slice(&t[ax][..len]);
        let (mut from, mut to) = ([0.0f64; BLOCK], [0.0f64; BLOCK]);
        let (mut u0, mut u1) = (f64::INFINITY, f64::NEG_INFINITY);
        for l in 0..BLOCK {
            from[l] = floor_i64(tl[l] - reach - hi[ax]).max(0) as f64;
            to[l] = floor_i64(tl[l] + reach - lo[ax]).min(res[ax] - 1) as f64;
            if from[l] <= to[l] {
                u0 = u0.min(from[l]);
                u1 = u1.max(to[l]);
            }
        }
        if u0 > u1 {
            *out = [0.0; BLOCK];
            return true;
        }
        let n = (u1 - u0) as usize + 1;
        if n > RASTER_CELLS {
            return false;
        }
        (first[ax], count[ax]) = (u0 as i64, n);
        for (ci, row) in steps[ax].iter_mut().take(n).enumerate() {
            let c = u0 + ci as f64;
            let e = cell_erf_diffs(c, &tl, k, lo[ax], hi[ax]);
            for l in 0..BLOCK {
                let w = if c >= from[l] && c <= to[l] { 0.5 } else { 0.0 };
                row[l] = w * e[l];
            }
        }
    }
    let ([i0, j0], [nx, ny]) = (first, count);
    let w = res[0];
    let mut acc = [0.0f64; BLOCK];
    let mut inner = [0.0f64; BLOCK];
    let mut previous: Option<&[[f32; 3]]> = None;
    for (jj, sy) in steps[1].iter().take(ny).enumerate() {
        let at = ((j0 + jj as i64) * w + i0) as usize;
        let row = &drive[at..at + nx];
        let same = previous.is_some_and(|r| r.iter().zip(row).all(|(a, b)| a[p] == b[p]));
        if !same {
            inner = [0.0; BLOCK];
            for (d, sx) in row.iter().zip(&steps[0]) {
                let d = d[p] as f64;
                if d != 0.0 {
                    for l in 0..BLOCK {
                        inner[l] += d * sx[l];
                    }
                }
            }
            previous = Some(row);
        }
        for l in 0..BLOCK {
            acc[l] += sy[l] * inner[l];
        }
    }
    *out = acc;
    true
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn profile_sum_lanes_avx2(
    t: &[f64; BLOCK],
    len: usize,
    s: f64,
    lo: f64,
    hi: f64,
    pr: &DriveProfile,
    base: f64,
    out: &mut [f64; BLOCK],
) {
    profile_sum_lanes(t, len, s, lo, hi, pr, base, out);
}

/// [`FastErf`]'s [`Erf::profile_sum_block`]: as [`step_sum_lanes`], with the profile's drive
/// of each cell as its weight.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn profile_sum_lanes(
    t: &[f64; BLOCK],
    len: usize,
    s: f64,
    lo: f64,
    hi: f64,
    pr: &DriveProfile,
    base: f64,
    out: &mut [f64; BLOCK],
) {
    let reach = FAST_REACH_SIGMAS * s;
    let k = std::f64::consts::FRAC_1_SQRT_2 / s;
    let (p0, p1) = (pr.first, pr.first + pr.len as i64 - 1);
    let mut tl = [t[0]; BLOCK];
    tl[..len].copy_from_slice(&t[..len]);
    let (mut from, mut to) = ([0.0f64; BLOCK], [0.0f64; BLOCK]);
    for l in 0..BLOCK {
        from[l] = floor_i64(tl[l] - reach - hi).max(p0) as f64;
        to[l] = floor_i64(tl[l] + reach - lo).min(p1) as f64;
    }
    let mut acc = [0.0f64; BLOCK];
    let drive = |c: i64| pr.values[(c - p0) as usize] - base;
    masked_steps(&tl, k, lo, hi, &from, &to, &[0.5; BLOCK], drive, &mut acc);
    *out = acc;
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn step_sum_lanes_avx2(
    t: &[f64; BLOCK],
    len: usize,
    s: f64,
    lo: f64,
    hi: f64,
    n: i64,
    periodic: Option<&[f64; BLOCK]>,
    out: &mut [f64; BLOCK],
) {
    step_sum_lanes(t, len, s, lo, hi, n, periodic, out);
}

/// [`FastErf`]'s [`Erf::step_sum_block`]. Per lane the cells within reach `[u0, u1]` split
/// into those on the screen `[max(u0, 0), min(u1, n − 1)]` and those beyond it; the lane sums
/// the smaller set (the ones beyond subtracted from `periodic`) and every loop runs over the
/// union of its lanes' ranges with the other cells masked to zero.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn step_sum_lanes(
    t: &[f64; BLOCK],
    len: usize,
    s: f64,
    lo: f64,
    hi: f64,
    n: i64,
    periodic: Option<&[f64; BLOCK]>,
    out: &mut [f64; BLOCK],
) {
    let reach = FAST_REACH_SIGMAS * s;
    let k = std::f64::consts::FRAC_1_SQRT_2 / s;
    // Plain loops, not `array::map`: its closures are not inlined into the AVX2 copy.
    // Padding lanes repeat the first point, so they widen no range.
    let mut tl = [t[0]; BLOCK];
    tl[..len].copy_from_slice(&t[..len]);
    let last_cell = (n - 1) as f64;
    // Per lane and loop: the cells summed [from, to] and their weight.
    let mut on = (
        [f64::INFINITY; BLOCK],
        [f64::NEG_INFINITY; BLOCK],
        [0.5f64; BLOCK],
    );
    let mut below = (
        [f64::INFINITY; BLOCK],
        [f64::NEG_INFINITY; BLOCK],
        [-0.5f64; BLOCK],
    );
    let mut above = (
        [f64::INFINITY; BLOCK],
        [f64::NEG_INFINITY; BLOCK],
        [-0.5f64; BLOCK],
    );
    let mut base = [0.0f64; BLOCK];
    for l in 0..BLOCK {
        let u0 = floor_i64(tl[l] - reach - hi) as f64;
        let u1 = floor_i64(tl[l] + reach - lo) as f64;
        let (i0, i1) = (u0.max(0.0), u1.min(last_cell));
        let inside = (i1 - i0 + 1.0).max(0.0);
        let beyond = (u1 - u0 + 1.0) - inside;
        match periodic {
            Some(per) if beyond < inside => {
                base[l] = per[l];
                (below.0[l], below.1[l]) = (u0, u1.min(-1.0));
                (above.0[l], above.1[l]) = (u0.max(last_cell + 1.0), u1);
            }
            _ => (on.0[l], on.1[l]) = (i0, i1),
        }
    }
    let mut acc = base;
    for (from, to, weight) in [&on, &below, &above] {
        masked_steps(&tl, k, lo, hi, from, to, weight, |_| 1.0, &mut acc);
    }
    *out = acc;
}

/// `acc[l] += weight[l] · cell(c) · (erf((c + hi − t_l)k) − erf((c + lo − t_l)k))` over the
/// cells `from[l] ≤ c ≤ to[l]` of each lane, one loop over the union of the lanes' ranges
/// (cells whose `cell(c)` is 0 skipped).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn masked_steps(
    tl: &[f64; BLOCK],
    k: f64,
    lo: f64,
    hi: f64,
    from: &[f64; BLOCK],
    to: &[f64; BLOCK],
    weight: &[f64; BLOCK],
    cell: impl Fn(i64) -> f64,
    acc: &mut [f64; BLOCK],
) {
    let (mut first, mut last) = (f64::INFINITY, f64::NEG_INFINITY);
    for l in 0..BLOCK {
        if from[l] <= to[l] {
            first = first.min(from[l]);
            last = last.max(to[l]);
        }
    }
    let mut c = first;
    while c <= last {
        let d = cell(c as i64);
        if d != 0.0 {
            let e = cell_erf_diffs(c, tl, k, lo, hi);
            for l in 0..BLOCK {
                let w = if c >= from[l] && c <= to[l] {
                    weight[l] * d
                } else {
                    0.0
                };
                acc[l] += w * e[l];
            }
        }
        c += 1.0;
    }
}

/// [`FastErf::erf`] without branches: Abramowitz & Stegun 7.1.28,
/// `1 − (1 + a₁z + … + a₆z⁶)^−16` (|error| ≤ 3·10⁻⁷; ≤ 4·10⁻⁷ with the rounding of `f32`,
/// tested), odd by `copysign`: a polynomial, four steps and a division, with no exponential,
/// so a loop over lanes vectorises. The argument is taken in `f64` (a cell's distance to the
/// point keeps its precision) and the formula runs in `f32`, whose lanes are twice as many.
/// With `p = 1 + ε` the 16th power's excess `u = p¹⁶ − 1` comes from four steps
/// `u ← u(2 + u)` and `erf = u / (1 + u)`: in `1 − 1/p¹⁶` the rounding of `p` would be
/// multiplied by 16 (≈ 2·10⁻⁶ near 0 in `f32`). `|x|` is clamped to 6, where `erf` is 1 in
/// `f32` and `p¹⁶` is far below overflow.
#[inline(always)]
fn erf_lane(x: f64) -> f64 {
    erf_f32(x as f32) as f64
}

/// The `f32` formula of [`erf_lane`].
#[inline(always)]
fn erf_f32(x: f32) -> f32 {
    let z = x.abs();
    let z = if z < 6.0 { z } else { 6.0 };
    let mut u = z
        * (0.070_523_08
            + z * (0.042_282_01
                + z * (0.009_270_527
                    + z * (0.000_152_014_3 + z * (0.000_276_567_2 + z * 0.000_043_063_8)))));
    for _ in 0..4 {
        u *= 2.0 + u;
    }
    (u / (1.0 + u)).copysign(x)
}

/// Cell `c`'s erf step at each lane's point of a block before its ½:
/// `erf((c + hi − t_l)k) − erf((c + lo − t_l)k)` by the [`erf_lane`] formula, the erfs as one
/// loop of `2·BLOCK` `f32` values, which the compiler vectorises 8 wide (a loop that converts
/// lane by lane stays 4 wide).
#[inline(always)]
fn cell_erf_diffs(c: f64, tl: &[f64; BLOCK], k: f64, lo: f64, hi: f64) -> [f64; BLOCK] {
    let mut x = [0.0f32; 2 * BLOCK];
    for l in 0..BLOCK {
        x[l] = ((c + hi - tl[l]) * k) as f32;
        x[BLOCK + l] = ((c + lo - tl[l]) * k) as f32;
    }
    for v in x.iter_mut() {
        *v = erf_f32(*v);
    }
    std::array::from_fn(|l| x[l] as f64 - x[BLOCK + l] as f64)
}

/// `x.floor() as i64` (saturating, NaN → 0, as the cast), without the libm call `floor` is on
/// baseline x86-64.
#[inline(always)]
pub(crate) fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i.saturating_sub(1)
    } else {
        i
    }
}

/// Gaussian-blurred box `[lo, hi]` at `t`: `½ (erf((hi − t)/(√2 s)) − erf((lo − t)/(√2 s)))`.
#[inline]
fn step<E: Erf>(lo: f64, hi: f64, t: f64, s: f64) -> f64 {
    let k = std::f64::consts::FRAC_1_SQRT_2 / s;
    0.5 * (E::erf((hi - t) * k) - E::erf((lo - t) * k))
}

/// `Σ_i step(i + lo, i + hi; t, s)` over the cells `0 ≤ i < n` within reach (the screen's
/// cells along one axis).
#[inline]
fn clamped_step_sum<E: Erf>(t: f64, s: f64, lo: f64, hi: f64, n: i64) -> f64 {
    let reach = E::REACH_SIGMAS * s;
    let i0 = floor_i64(t - reach - hi).max(0);
    let i1 = floor_i64(t + reach - lo).min(n - 1);
    (i0..=i1)
        .map(|i| step::<E>(i as f64 + lo, i as f64 + hi, t, s))
        .sum()
}

/// The drive of one primary over a pixel's reach when it depends on one cell index only: the
/// axis it varies along (0: columns, 1: rows), the first cell (on the screen) and the values
/// (cells off the screen have zero drive and are left out).
pub(crate) struct DriveProfile {
    axis: usize,
    first: i64,
    len: usize,
    values: [f64; DriveProfile::MAX],
}

impl DriveProfile {
    /// Longest profile kept (cells): longer reaches take the double sum.
    const MAX: usize = 64;

    /// The more common of the profile's two end values, when it covers at least two cells:
    /// the base its sums are taken relative to, so that they skip every cell of that value
    /// (for a ramp, whose cells all differ, the base would save no erf step).
    fn mode(&self) -> Option<f64> {
        let v = &self.values[..self.len];
        let (a, b) = (v[0], v[v.len() - 1]);
        let count = |x: f64| v.iter().filter(|&&y| y == x).count();
        let (na, nb) = (count(a), count(b));
        let (base, n) = if nb > na { (b, nb) } else { (a, na) };
        (n >= 2).then_some(base)
    }

    /// The profile of `range` (clipped to the screen), when the content is patterned and every
    /// column (or else every row) of it holds one drive value
    /// ([`ScreenRadiance::constant_along`]). Inlined, so that the
    /// profile is built in its caller's frame instead of copied out.
    #[inline(always)]
    fn of(screen: &ScreenRadiance, range: [[i64; 2]; 2], p: usize) -> Option<Self> {
        let drive = screen.drive()?;
        let res = screen.resolution_px.map(i64::from);
        let [[i0, i1], [j0, j1]] = range;
        let (i0, i1, j0, j1) = (i0.max(0), i1.min(res[0] - 1), j0.max(0), j1.min(res[1] - 1));
        if i1 < i0 || j1 < j0 {
            return None;
        }
        let clipped = [[i0, i1], [j0, j1]];
        let w = res[0];
        let mut values = [0.0f64; Self::MAX];
        // Axis 0: every column is one value (the drive depends on the column only).
        let len = (i1 - i0 + 1) as usize;
        if len <= Self::MAX && screen.constant_along(clipped, 1, p) {
            let first = &drive[(j0 * w + i0) as usize..=(j0 * w + i1) as usize];
            for (v, c) in values.iter_mut().zip(first) {
                *v = c[p] as f64;
            }
            return Some(DriveProfile {
                axis: 0,
                first: i0,
                len,
                values,
            });
        }
        // Axis 1: every row is one value (the drive depends on the row only).
        let len = (j1 - j0 + 1) as usize;
        if len <= Self::MAX && screen.constant_along(clipped, 0, p) {
            for (v, j) in values.iter_mut().zip(j0..=j1) {
                *v = drive[(j * w + i0) as usize][p] as f64;
            }
            return Some(DriveProfile {
                axis: 1,
                first: j0,
                len,
                values,
            });
        }
        None
    }
}

/// Area of a convex quadrilateral ∩ the axis-aligned rectangle `[x0, x1] × [y0, y1]`
/// (Sutherland–Hodgman clipping, then the shoelace formula).
pub fn clip_area(quad: &[[f64; 2]; 4], x0: f64, y0: f64, x1: f64, y1: f64) -> f64 {
    let mut a = [[0.0; 2]; 8];
    let mut b = [[0.0; 2]; 8];
    a[..4].copy_from_slice(quad);
    let mut n = 4;
    // (axis, bound, keep-below?)
    for (axis, bound, below) in [
        (0usize, x0, false),
        (0, x1, true),
        (1, y0, false),
        (1, y1, true),
    ] {
        let inside = |p: &[f64; 2]| {
            if below {
                p[axis] <= bound
            } else {
                p[axis] >= bound
            }
        };
        let mut m = 0;
        for k in 0..n {
            let cur = a[k];
            let prev = a[(k + n - 1) % n];
            let (ci, pi) = (inside(&cur), inside(&prev));
            if ci != pi {
                let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
                b[m] = [
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ];
                b[m][axis] = bound;
                m += 1;
            }
            if ci {
                b[m] = cur;
                m += 1;
            }
        }
        n = m;
        if n == 0 {
            return 0.0;
        }
        std::mem::swap(&mut a, &mut b);
    }
    let mut s = 0.0;
    for k in 0..n {
        let (p, q) = (a[k], a[(k + 1) % n]);
        s += p[0] * q[1] - q[0] * p[1];
    }
    (s / 2.0).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast erf is within 4e-7 of libm's (A&S 7.1.28's 3e-7 and the rounding of its `f32`
    /// evaluation) over and beyond the erf steps' range (and odd, and ±1 far out), and
    /// `floor_i64` is `floor`.
    #[test]
    fn fast_erf_and_floor_match_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -12.0 + 24.0 * i as f64 / 200_000.0;
            worst = worst.max((FastErf::erf(x) - libm::erf(x)).abs());
            assert_eq!(FastErf::erf(-x), -FastErf::erf(x), "{x}");
        }
        assert!(worst <= 4e-7, "{worst:.2e}");
        for x in [30.0, 1e3, 1e200, f64::INFINITY] {
            assert_eq!(FastErf::erf(x), 1.0, "{x}");
        }
        for x in [
            -3.5,
            -3.0,
            -0.25,
            -0.0,
            0.0,
            0.25,
            2.0,
            2.999_999,
            1e9 + 0.5,
            -1e9 - 0.5,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1e300,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    /// The AVX2 copies of the erf lanes give the baseline build's bits (no fused operations),
    /// so a photo's bytes do not depend on the CPU.
    #[cfg(target_arch = "x86_64")]
    #[test]
    #[allow(unsafe_code)]
    fn erf_lanes_avx2_and_baseline_agree_bit_for_bit() {
        if !crate::has_avx2() {
            return;
        }
        let mut values = [0.0; DriveProfile::MAX];
        for (i, v) in values.iter_mut().enumerate().take(9) {
            *v = 0.1 + 0.1 * i as f64;
        }
        let pr = DriveProfile {
            axis: 1,
            first: 3,
            len: 9,
            values,
        };
        for s in [0.05, 0.3, 0.9] {
            for start in [-2.0, 0.3, 6.0, 11.7, 39.2] {
                let t: [f64; BLOCK] = std::array::from_fn(|l| start + 0.091 * l as f64);
                let periodic: [f64; BLOCK] = std::array::from_fn(|l| 0.3 + 0.01 * l as f64);
                for per in [None, Some(&periodic)] {
                    let (mut a, mut b) = ([0.0; BLOCK], [0.0; BLOCK]);
                    step_sum_lanes(&t, 13, s, 0.2, 0.5, 40, per, &mut a);
                    // SAFETY: the CPU has AVX2 (checked above).
                    unsafe { step_sum_lanes_avx2(&t, 13, s, 0.2, 0.5, 40, per, &mut b) };
                    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{s} {start}");
                }
                let (mut a, mut b) = ([0.0; BLOCK], [0.0; BLOCK]);
                profile_sum_lanes(&t, BLOCK, s, 0.2, 0.5, &pr, 0.0, &mut a);
                // SAFETY: as above.
                unsafe { profile_sum_lanes_avx2(&t, BLOCK, s, 0.2, 0.5, &pr, 0.0, &mut b) };
                assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{s} {start}");
            }
        }
    }

    /// The fast erf's block of drive-profile step sums equals the reference's point-by-point
    /// sums to 3e-7 per erf (times the drive), at and beyond both ends of the profile.
    #[test]
    fn profile_sum_block_matches_the_point_sums() {
        let mut values = [0.0; DriveProfile::MAX];
        for (i, v) in values.iter_mut().enumerate().take(12) {
            *v = if i % 4 < 2 {
                1.0
            } else {
                0.25 * (i % 3) as f64
            };
        }
        let pr = DriveProfile {
            axis: 0,
            first: 5,
            len: 12,
            values,
        };
        let (lo, hi) = (0.6, 0.93);
        for s in [0.05, 0.2, 0.7] {
            for start in [1.0, 4.6, 9.95, 16.2, 19.0] {
                for len in [1, 9, BLOCK] {
                    let t: [f64; BLOCK] = std::array::from_fn(|l| start + 0.113 * l as f64);
                    let mut fast = [f64::NAN; BLOCK];
                    let mut exact = [f64::NAN; BLOCK];
                    FastErf::profile_sum_block(&t, len, s, lo, hi, &pr, 0.0, &mut fast);
                    ExactErf::profile_sum_block(&t, len, s, lo, hi, &pr, 0.0, &mut exact);
                    let cells = (2.0 * REACH_SIGMAS * s + 2.0).ceil();
                    for l in 0..len {
                        assert!(
                            (fast[l] - exact[l]).abs() <= 3e-7 * cells,
                            "{s} {start} {l}: {} vs {}",
                            fast[l],
                            exact[l]
                        );
                    }
                }
            }
        }
    }

    /// A profile's sums relative to a base value are the plain sums less the base times the
    /// sums of a profile of ones (to round-off), and skip the base's cells.
    #[test]
    fn profile_sums_relative_to_a_base() {
        let mut values = [0.0; DriveProfile::MAX];
        for (i, v) in values.iter_mut().enumerate().take(12) {
            *v = if i < 7 { 0.8 } else { 0.1 };
        }
        let pr = DriveProfile {
            axis: 0,
            first: 5,
            len: 12,
            values,
        };
        assert_eq!(pr.mode(), Some(0.8));
        let ones = DriveProfile {
            values: [1.0; DriveProfile::MAX],
            ..pr
        };
        let (lo, hi) = (0.6, 0.93);
        for s in [0.05, 0.2, 0.7] {
            for start in [4.6, 9.95, 12.1, 16.2] {
                let t: [f64; BLOCK] = std::array::from_fn(|l| start + 0.113 * l as f64);
                let (mut plain, mut rel, mut one) = ([0.0; BLOCK], [0.0; BLOCK], [0.0; BLOCK]);
                FastErf::profile_sum_block(&t, BLOCK, s, lo, hi, &pr, 0.0, &mut plain);
                FastErf::profile_sum_block(&t, BLOCK, s, lo, hi, &pr, 0.8, &mut rel);
                FastErf::profile_sum_block(&t, BLOCK, s, lo, hi, &ones, 0.0, &mut one);
                for l in 0..BLOCK {
                    let got = rel[l] + 0.8 * one[l];
                    assert!(
                        (got - plain[l]).abs() < 1e-14,
                        "{s} {start} {l}: {got} vs {}",
                        plain[l]
                    );
                }
            }
        }
        // A ramp has no value on two cells: no base.
        let mut ramp = pr;
        for (i, v) in ramp.values.iter_mut().enumerate() {
            *v = i as f64 * 0.01;
        }
        assert_eq!(ramp.mode(), None);
    }

    /// The fast erf's block of the double sum over a patterned drive (a corner, a ramp in both
    /// directions, the screen's edge) equals the point-by-point sum with libm's erf to the A&S
    /// formula's 3e-7 per erf, and the AVX2 copy gives the baseline's bits.
    #[test]
    fn raster_sum_block_matches_the_point_sums() {
        let res = [30i64, 20i64];
        let (w, h) = (res[0] as usize, res[1] as usize);
        let drive: Vec<[f32; 3]> = (0..w * h)
            .map(|n| {
                let (i, j) = (n % w, n / w);
                let corner = if (i < 12) ^ (j < 9) { 1.0 } else { 0.2 };
                [corner, 0.03 * i as f32 + 0.02 * j as f32, 0.5]
            })
            .collect();
        let (lo, hi) = ([0.1, 0.05], [0.43, 0.9]);
        for s in [[0.05, 0.07], [0.2, 0.3], [0.7, 0.5]] {
            for start in [[11.7, 8.6], [0.2, 0.1], [29.4, 19.5], [5.0, 14.2]] {
                for p in 0..3 {
                    let t: [[f64; BLOCK]; 2] = std::array::from_fn(|ax| {
                        std::array::from_fn(|l| start[ax] + 0.071 * l as f64 * (ax as f64 + 0.5))
                    });
                    let mut fast = [f64::NAN; BLOCK];
                    assert!(FastErf::raster_sum_block(
                        &t, BLOCK, s, lo, hi, &drive, res, p, &mut fast
                    ));
                    let mut base = [f64::NAN; BLOCK];
                    assert!(raster_sum_lanes(
                        &t, BLOCK, s, lo, hi, &drive, res, p, &mut base
                    ));
                    assert_eq!(fast.map(f64::to_bits), base.map(f64::to_bits));
                    for l in 0..BLOCK {
                        let mut exact = 0.0;
                        let mut cells = 0.0;
                        let range = |ax: usize| {
                            let reach = REACH_SIGMAS * s[ax];
                            let c0 = floor_i64(t[ax][l] - reach - hi[ax]).max(0);
                            let c1 = floor_i64(t[ax][l] + reach - lo[ax]).min(res[ax] - 1);
                            c0..=c1
                        };
                        for j in range(1) {
                            let sy =
                                step::<ExactErf>(j as f64 + lo[1], j as f64 + hi[1], t[1][l], s[1]);
                            for i in range(0) {
                                let sx = step::<ExactErf>(
                                    i as f64 + lo[0],
                                    i as f64 + hi[0],
                                    t[0][l],
                                    s[0],
                                );
                                exact += drive[j as usize * w + i as usize][p] as f64 * sx * sy;
                                cells += 1.0;
                            }
                        }
                        assert!(
                            (fast[l] - exact).abs() <= 3e-7 * (cells + 2.0),
                            "{s:?} {start:?} {p} {l}: {} vs {exact}",
                            fast[l]
                        );
                    }
                }
            }
        }
    }

    /// The fast erf's block of screen-clamped step sums equals its point-by-point sums (same
    /// cells, same formula) to 1e-15 per cell, and the reference's libm erf to 3e-7 per erf; near, across and beyond both ends of the screen and for padding lanes; and
    /// so does its sum from the unclamped (periodic) one minus the cells beyond the screen.
    #[test]
    fn step_sum_block_matches_the_point_sums() {
        let (lo, hi, n) = (0.1, 0.43, 40i64);
        for s in [0.05, 0.2, 0.7] {
            for start in [-3.0, -0.4, 0.0, 17.3, 38.6, 41.0] {
                for len in [1, 7, BLOCK] {
                    let t: [f64; BLOCK] = std::array::from_fn(|l| start + 0.137 * l as f64);
                    let mut out = [f64::NAN; BLOCK];
                    FastErf::step_sum_block(&t, len, s, lo, hi, n, None, &mut out);
                    for l in 0..len {
                        let point = clamped_step_sum::<FastErf>(t[l], s, lo, hi, n);
                        let exact = clamped_step_sum::<ExactErf>(t[l], s, lo, hi, n);
                        let cells = (2.0 * REACH_SIGMAS * s + 2.0).ceil();
                        assert!((out[l] - point).abs() <= 1e-15 * cells, "{s} {start} {l}");
                        assert!((out[l] - exact).abs() <= 3e-7 * cells, "{s} {start} {l}");
                    }
                    // Given the unclamped sums, lanes near the border subtract the cells
                    // beyond it instead: the same value to the erf's accuracy.
                    let periodic: [f64; BLOCK] = std::array::from_fn(|l| {
                        clamped_step_sum::<ExactErf>(t[l] + 1000.0, s, lo, hi, 3000)
                    });
                    FastErf::step_sum_block(&t, len, s, lo, hi, n, Some(&periodic), &mut out);
                    for l in 0..len {
                        let exact = clamped_step_sum::<ExactErf>(t[l], s, lo, hi, n);
                        let cells = (2.0 * REACH_SIGMAS * s + 2.0).ceil();
                        assert!(
                            (out[l] - exact).abs() <= 3e-7 * cells,
                            "{s} {start} {l}: {} vs {exact}",
                            out[l]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn clip_area_of_unit_square_pieces() {
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert!((clip_area(&sq, -1.0, -1.0, 2.0, 2.0) - 1.0).abs() < 1e-15);
        assert!((clip_area(&sq, 0.25, 0.0, 0.75, 0.5) - 0.25).abs() < 1e-15);
        assert_eq!(clip_area(&sq, 2.0, 2.0, 3.0, 3.0), 0.0);
        // A diamond of area 2 centred at (1, 1): the right half of [0,2]x[0,2] holds half of it.
        let d = [[1.0, 0.0], [2.0, 1.0], [1.0, 2.0], [0.0, 1.0]];
        assert!((clip_area(&d, 1.0, 0.0, 2.0, 2.0) - 1.0).abs() < 1e-15);
        assert!((clip_area(&d, 0.0, 0.0, 1.0, 1.0) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in 1..10 {
            let q = gauss_legendre(n);
            for p in 0..(2 * n as i32) {
                // ∫_{−½}^{½} t^p dt.
                let exact = if p % 2 == 1 {
                    0.0
                } else {
                    2.0 * 0.5f64.powi(p + 1) / (p + 1) as f64
                };
                let got: f64 = q.iter().map(|&(t, w)| w * t.powi(p)).sum();
                assert!((got - exact).abs() < 1e-13, "n={n} p={p}: {got} vs {exact}");
            }
        }
    }

    /// The closed-form Fourier series of the periodic blurred subpixel row (as the fast path
    /// evaluates it: damped amplitudes, Clenshaw on cos 2π(t − c)) equals the erf sum away from
    /// the border, for σ from the smallest the Fourier path takes to several cells.
    #[test]
    fn fourier_series_matches_erf_steps() {
        let rects = [
            (0.0333, 0.3, 0.06, 0.94),
            (0.4, 0.6, 0.0, 1.0),
            (0.7, 0.9667, 0.2, 0.5),
        ]
        .map(|(x0, x1, y0, y1)| SubpixelRect {
            primary: 0,
            x0,
            y0,
            x1,
            y1,
        });
        let h = Harmonics::new(&rects);
        let mut worst = 0.0f64;
        for s in [0.045, 0.07, 0.12, 0.173, 0.3, 0.6, 1.5, 4.0] {
            let k = fourier_terms(s).expect("within the Fourier path");
            for (p, r) in rects.iter().enumerate() {
                for (ax, (lo, hi)) in [(r.x0, r.x1), (r.y0, r.y1)].into_iter().enumerate() {
                    let mut coef = [0.0; FOURIER_K_MAX + 1];
                    damped_amplitudes(&h.amp[p][ax], s, k, &mut coef);
                    let mut x = [0.0; BLOCK];
                    let mut ts = [0.0; BLOCK];
                    for (l, (xl, tl)) in x.iter_mut().zip(ts.iter_mut()).enumerate() {
                        *tl = 500.0 + 0.0617 * l as f64 + 0.37 * s;
                        let z = cmul(cis_turns(*tl), h.rot[p][ax]);
                        *xl = z[0];
                    }
                    let mut out = [0.0; BLOCK];
                    clenshaw_block(&coef, k, h.width[p][ax], &x, &mut out);
                    for (t, f) in ts.iter().zip(out) {
                        let e = clamped_step_sum::<ExactErf>(*t, s, lo, hi, 1000);
                        worst = worst.max((f - e).abs());
                    }
                }
            }
        }
        eprintln!("Fourier vs erf sum: max |Δ| {worst:.2e}");
        assert!(worst < 1e-8, "{worst}");
        // Tiny blurs go to the erf steps.
        assert!(fourier_terms(0.03).is_none());
    }

    fn scene_setup(text: &str, extra: &[&str]) -> Setup {
        let ov: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let scene =
            moire_model::Scene::from_toml(text, "inline.toml", std::path::Path::new("."), &ov)
                .expect("scene");
        Setup::new(&scene).expect("setup")
    }

    /// Expected electrons of `(x, y)` by the fast path and by the erf-only reference, in full
    /// wells.
    fn both_paths(s: &Setup, x: u32, y: u32) -> Option<(f64, f64)> {
        let e = |(prim, ri): ([f64; 3], f64)| {
            let m = s.crosstalk[s.color_at(x, y)];
            s.electrons_per_unit * ri * (m[0] * prim[0] + m[1] * prim[1] + m[2] * prim[2])
                / s.full_well_e
        };
        Some((e(s.primaries_at(x, y)?), e(s.primaries_at_erf(x, y)?)))
    }

    /// The Fourier fast path agrees with the original erf path to ≤ 1e-7 of full well (RMS and
    /// max), on a grid over the default scene's frame, on the pixels along the screen's border
    /// (where the erf fallback takes over), on a tilted defocused pose, and for patterned
    /// content (locally uniform cells take the fast path).
    #[test]
    fn fourier_path_matches_erf_path() {
        let default = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scenes/default.toml"
        ))
        .expect("default scene");
        let near = "seed = 1\n[screen]\nid = \"S1\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = 260.0\nyaw_deg = 20.0\npitch_deg = -12.0\nroll_deg = 30.0\n";
        let checker = "seed = 1\n[screen]\nid = \"S2\"\ncontent = \"checkerboard:8\"\n[camera]\nid = \"C2\"\n[pose]\ndistance_mm = 300.0\nroll_deg = 4.0\n";
        for (name, text, extra) in [
            ("default", default.as_str(), vec![]),
            (
                "default, 5 nodes",
                default.as_str(),
                vec!["render.aperture_nodes=5"],
            ),
            ("near, tilted", near, vec![]),
            ("checkerboard", checker, vec![]),
            (
                "gradient",
                default.as_str(),
                vec!["screen.content=\"gradient\""],
            ),
            (
                "stripes, rolled",
                checker,
                vec!["screen.content=\"stripes_h:3\"", "pose.roll_deg=31.0"],
            ),
        ] {
            let s = scene_setup(text, &extra);
            let [w, h] = s.screen.resolution_px;
            let t = s.screen.pitch_mm;
            let (iw, ih) = (s.window_px[2], s.window_px[3]);
            let mut pixels: Vec<(u32, u32)> = (0..24)
                .flat_map(|j| (0..24).map(move |i| (i * (iw - 1) / 23, j * (ih - 1) / 23)))
                .collect();
            // Pixels around the projected screen border.
            let (hw, hh) = (w as f64 * t / 2.0, h as f64 * t / 2.0);
            for k in 0..=40 {
                let f = k as f64 / 40.0;
                for pt in [
                    [-hw + 2.0 * hw * f, hh],
                    [-hw + 2.0 * hw * f, -hh],
                    [-hw, -hh + 2.0 * hh * f],
                    [hw, -hh + 2.0 * hh * f],
                ] {
                    let Some([px, py]) = s.proj.project(nalgebra::Vector3::new(pt[0], pt[1], 0.0))
                    else {
                        continue;
                    };
                    for d in -3..=3 {
                        let (x, y) = (px.round() as i64 + d, py.round() as i64 + d / 2);
                        if x >= 0 && y >= 0 && x < iw as i64 && y < ih as i64 {
                            pixels.push((x as u32, y as u32));
                        }
                    }
                }
            }
            let (mut ss, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
            for &(x, y) in &pixels {
                if let Some((fast, erf)) = both_paths(&s, x, y) {
                    let d = fast - erf;
                    ss += d * d;
                    max = max.max(d.abs());
                    n += 1;
                }
            }
            let rms = (ss / n.max(1) as f64).sqrt();
            eprintln!("{name}: {n} pixels, fast vs erf max {max:.2e} RMS {rms:.2e} of full well");
            assert!(n > 500, "{name}: only {n} pixels in view");
            assert!(
                rms <= 1e-7 && max <= 1e-7,
                "{name}: max {max:e}, RMS {rms:e}"
            );
        }
    }
}
