//! The sensor stage's aperture integral on the CPU cores in f32, tile by tile, as a sum of 2-D
//! screen harmonics: the fast CPU twin of the f64 reference ([`Setup::expected_electrons_cpu`]).
//!
//! **Why it is exact algebra, not a new model.** Where a primary is separable (locally one
//! drive value `d`, both axes on the Fourier series: the GPU's [`TileClass::Fourier`] tiles), the
//! reference evaluates `d · Σ_{u,v} w_u w_v Sx(qx(u, v)) Sy(qy(u, v))` over the `n × n`
//! Gauss–Legendre nodes of the aperture, with `S(t) = w + Σ_k A_k cos 2πk(t − c)` and
//! `q(u, v) = q₀ + J·a·(t_u, t_v)`. Expanding both series, the node sum of one 2-D harmonic
//! `e^{2πi (kx qx + ky qy)}` factorises into `e^{2πi k·q₀} · G(f_u) · G(f_v)` with
//! `f_u = kx J₀₀ + ky J₁₀`, `f_v = kx J₀₁ + ky J₁₁` (cycles/px) and
//! `G(f) = Σ_n w_n cos(2π f a t_n)`, the rule's transfer function of the box aperture. So the
//! reference's pixel value is exactly
//!
//! `Σ_p m_p [wx wy + 2 Σ_{(kx,ky) half-plane} ax_|kx| ay_|ky| G(f_u) G(f_v) cos 2π(kx(qx − cx) + ky(qy − cy))]`
//!
//! (`m_p` = crosstalk × drive / subpixel area of the pixel's filter). Per tile the amplitudes are
//! combined over the primaries into one complex coefficient per harmonic and filter colour, so a
//! pixel costs two `sincos`, a few powers and one complex multiply-add per harmonic, instead of
//! 3 primaries × 2 axes × 16 nodes × K Clenshaw steps.
//!
//! **What is approximated, and how much** (bounded by `tests::matches_reference_on_full_frames`
//! and the parity tests): the amplitudes use the Jacobian and σ of the tile's centre (they change
//! by ≈ 10⁻⁴ relative over 8 px); harmonics whose combined amplitude is below [`TERM_CUT`] are
//! dropped; the footprint is the GPU kernel's biquadratic per-tile interpolation; the sum is in
//! f32. Tiles of smooth content, whose drive is one affine function of the cell index over their
//! reach (to [`AFFINE_CUT`]), take the harmonics of that affine drive ([`Affine`]). Tiles that are
//! neither (screen border, content edges and texture, tiny σ, no PSF) are computed pixel by pixel
//! by the f64 reference itself, except for the pixels whose own reach is flat, and tiles whose
//! every reach is off the screen are exactly zero, as on the GPU.

use rayon::prelude::*;

use crate::aperture::{
    FAST_REACH_SIGMAS, FOURIER_K_MAX, FastErf, Harmonics, blur_norm, cis_turns, cmul, floor_i64,
    fourier_terms,
};
use crate::errors::RenderError;
use crate::gpu::{
    CLASS_MARGIN_CELLS, Classifier, TILE, TileClass, lagrange, node_spacing, tile_nodes,
};
use crate::has_avx2;
use crate::sensor::Setup;

/// Harmonics whose coefficient (relative radiance, the cell average of full white = 1) is below
/// this in every filter colour are dropped: a bound far below 1 DN of any catalogue camera
/// (10-bit ADC: 1 DN ≈ 10⁻³ of full scale) even when hundreds are dropped.
pub const TERM_CUT: f64 = 1e-7;
/// A harmonic's change across the tile (its gradient times the half tile) below this is
/// dropped: the gradients correct ≈ 10⁻⁴ relative changes of the amplitudes, so far fewer of
/// them matter than harmonics.
pub const GRADIENT_CUT: f64 = 1e-6;
/// A general tile whose drive, over every cell its pixels' blur reaches, departs from one affine
/// function of the cell index by at most this (relative drive, full white = 1) per primary is
/// evaluated by harmonics of that affine drive ([`Affine`]). The value of a pixel is a positive
/// kernel summed over cells times their drive, so it changes by at most this fraction of its
/// full-white value: ≈ 10⁻⁵ of full scale, far below 1 DN. Smooth content (gradients) passes;
/// edges and texture do not.
pub const AFFINE_CUT: f64 = 1e-5;
/// The SIMD backend's exposure time rule for the pixels it hands to the f64 reference (the
/// screen's border, content edges) has a transfer within this of the motion OTF, behind the
/// frame's smallest PSF ([`crate::motion::time_nodes_within`]), instead of the reference's
/// 1e-6: a pixel's value is a sum of its content's harmonics (relative radiance, full
/// white = 1) times the PSF's transfer times the rule's, so it moves by this fraction of full
/// white at most per unit of harmonic amplitude, a tenth of the backend's 1e-4-of-full-well
/// parity bound. The harmonic tiles take the OTF itself.
pub const FALLBACK_TIME_TOL: f64 = 1e-5;
/// SIMD lanes: pixels of one filter colour evaluated together.
const LANES: usize = 8;
/// Highest harmonic index + 1 of the power tables.
const KN: usize = FOURIER_K_MAX + 1;

/// Where the time of one render on this backend went, seconds of wall time, and its tiles.
#[derive(Debug, Clone, Copy, Default)]
pub struct SpectralTimings {
    /// The whole integral (tiles are independent: setup, classification and evaluation
    /// interleave on the thread pool).
    pub total_s: f64,
    /// Tiles of each class, [zero, Fourier, general].
    pub tiles: [u64; 3],
    /// Harmonics kept per tile and filter colour, summed over the tiles evaluated by
    /// harmonics: [coefficients, gradients].
    pub harmonics: [u64; 2],
    /// Pixels evaluated by harmonics, by the reference, and set to zero (every reach off the
    /// screen) inside the general tiles.
    pub general_pixels: [u64; 3],
    /// General tiles evaluated by the harmonics of an affine drive ([`AFFINE_CUT`]).
    pub affine_tiles: u64,
}

/// Per-render constants.
struct Frame<'a> {
    setup: &'a Setup,
    harmonics: Harmonics,
    classifier: Classifier<'a>,
    /// Per primary: `e^{−2πi (kx cx + ky cy)}` at `[ky][kx + K]` (`c` the subpixel centre).
    rot: Vec<[[[f64; 2]; 2 * KN - 1]; KN]>,
    /// Per filter colour k and primary p: crosstalk / subpixel area.
    mix: [[f64; 3]; 3],
    /// Per primary: the subpixel centre `[cx, cy]` in its cell (cells).
    centre: [[f64; 2]; 3],
    /// Per primary and axis: the undamped odd amplitudes `b_k` of the subpixel's first moment
    /// ([`Affine`]).
    odd: [[[f64; KN]; 2]; 3],
    /// The CPU runs AVX2 ([`eval_lanes_best`]).
    avx2: bool,
    /// With camera motion, the time rule of the pixels computed by the reference
    /// ([`FALLBACK_TIME_TOL`]; never more nodes than the motion's own rule).
    time_rule: Option<Vec<(f64, f64)>>,
}

/// Expected photo-electrons of every pixel of the window (row-major), as
/// [`Setup::expected_electrons_cpu`] to well within 1 DN.
///
/// # Errors
/// [`RenderError::NotInView`] when a pixel misses the screen plane.
pub fn expected_electrons(setup: &Setup) -> Result<Vec<f32>, RenderError> {
    expected_electrons_timed(setup).map(|(e, _)| e)
}

/// [`expected_electrons`] with its timing and tile counts.
///
/// # Errors
/// As [`expected_electrons`].
pub fn expected_electrons_timed(setup: &Setup) -> Result<(Vec<f32>, SpectralTimings), RenderError> {
    integrate(setup, has_avx2())
}

/// The integral with the AVX2 evaluation (`avx2`, when the CPU has it) or the baseline one.
fn integrate(setup: &Setup, avx2: bool) -> Result<(Vec<f32>, SpectralTimings), RenderError> {
    let t0 = std::time::Instant::now();
    let frame = Frame::new(setup, avx2 && has_avx2());
    let [_, _, w, h] = setup.window_px;
    let (w, h) = (w as usize, h as usize);
    let mut out = vec![0.0f32; w * h];
    let band = TILE as usize * w;
    let parts: Vec<SpectralTimings> = out
        .par_chunks_mut(band)
        .enumerate()
        .map(|(ty, rows)| frame.tile_row(ty as u32 * TILE, rows))
        .collect::<Result<_, _>>()?;
    let mut tm = SpectralTimings::default();
    for p in parts {
        for k in 0..3 {
            tm.tiles[k] += p.tiles[k];
            tm.general_pixels[k] += p.general_pixels[k];
        }
        for k in 0..2 {
            tm.harmonics[k] += p.harmonics[k];
        }
        tm.affine_tiles += p.affine_tiles;
    }
    tm.total_s = t0.elapsed().as_secs_f64();
    Ok((out, tm))
}

/// The harmonics of one tile for one filter colour: per `ky` row, the `kx` values and their
/// coefficients. A pixel's value is `dc + Re Σ C · e^{2πi (kx qx + ky qy)}` (q relative to the
/// tile's origin cell); `C` holds `[Re C, Im C]`, or for the gradient list
/// `[Re ∂C/∂u, Im ∂C/∂u, Re ∂C/∂v, Im ∂C/∂v]` per pixel of offset from the tile's centre.
#[derive(Default)]
struct Terms<const N: usize> {
    dc: f32,
    /// `∂dc/∂u`, `∂dc/∂v` per pixel of offset (non-zero only for an affine drive).
    dc_grad: [f32; 2],
    /// (ky, first term, end) per row.
    rows: Vec<(usize, usize, usize)>,
    kx: Vec<i32>,
    c: Vec<[f32; N]>,
    kx_max: usize,
    ky_max: usize,
}

impl<const N: usize> Terms<N> {
    fn clear(&mut self) {
        self.dc = 0.0;
        self.dc_grad = [0.0; 2];
        self.rows.clear();
        self.kx.clear();
        self.c.clear();
        self.kx_max = 0;
        self.ky_max = 0;
    }

    fn push(&mut self, kx: i64, ky: usize, c: [f32; N]) {
        match self.rows.last_mut() {
            Some(r) if r.0 == ky => r.2 += 1,
            _ => self.rows.push((ky, self.kx.len(), self.kx.len() + 1)),
        }
        self.kx.push(kx as i32);
        self.c.push(c);
        self.kx_max = self.kx_max.max(kx.unsigned_abs() as usize);
        self.ky_max = self.ky_max.max(ky);
    }
}

impl Terms<4> {
    /// Pushes the gradient of harmonic `(kx, ky)` per pixel along u and v, the differences
    /// `ahead − behind` over `span` pixels, unless its change across `spacing` is below
    /// [`GRADIENT_CUT`].
    fn push_gradient(
        &mut self,
        kx: i64,
        ky: usize,
        ahead: [[f64; 2]; 2],
        behind: [[f64; 2]; 2],
        span: [f64; 2],
        spacing: [f64; 2],
    ) {
        let [cu, cv] = ahead;
        let [bu, bv] = behind;
        let du = [(cu[0] - bu[0]) / span[0], (cu[1] - bu[1]) / span[0]];
        let dv = [(cv[0] - bv[0]) / span[1], (cv[1] - bv[1]) / span[1]];
        let reach =
            (du[0].abs() + du[1].abs()) * spacing[0] + (dv[0].abs() + dv[1].abs()) * spacing[1];
        if reach >= GRADIENT_CUT {
            self.push(kx, ky, [du[0], du[1], dv[0], dv[1]].map(|v| v as f32));
        }
    }
}

/// The amplitude model of a tile at one footprint node: what the harmonic coefficients depend on
/// besides the phase (the Jacobian through the aperture transfer and the blur, σ).
struct Model {
    /// Per primary and axis: the half-amplitudes `a_k` (`a_0` = the subpixel width), zero past
    /// the tile's harmonic count.
    amp: [[[f64; KN]; 2]; 3],
    /// Per primary and axis: the odd part `b_k` of the first-moment series (see [`Affine`]),
    /// damped like `amp`; filled only for an affine drive.
    odd: [[[f64; KN]; 2]; 3],
    /// Per primary and axis: the blur σ² in cells².
    var: [[f64; 2]; 3],
    /// The node's cell coordinates and Jacobian (cells/px) `[qx, qy, J00, J01, J10, J11]`.
    at: [f64; 6],
    /// Per node with `t ≥ 0`: its offset `a t` in pixels.
    offset: Vec<f64>,
    /// Per node with `t ≥ 0`, column (0: `f_u`, 1: `f_v`) and axis: `e^{2πi J[ax][col] a t}^k`.
    pw: Vec<[[[[f64; 2]; KN]; 2]; 2]>,
    /// Weight of each such node in `G`: `2 w` (`w` for the middle node of an odd rule).
    gw: Vec<f64>,
}

impl Model {
    fn new() -> Model {
        Model {
            amp: [[[0.0; KN]; 2]; 3],
            odd: [[[0.0; KN]; 2]; 3],
            var: [[0.0; 2]; 3],
            at: [0.0; 6],
            offset: Vec::new(),
            pw: Vec::new(),
            gw: Vec::new(),
        }
    }

    /// Sets the model from a node's footprint values ([`crate::aperture::footprint_values`]) with
    /// `k[p][ax]` harmonics.
    fn set(&mut self, frame: &Frame<'_>, node: &[f64; 10], k: &[[usize; 2]; 3], affine: bool) {
        let s = frame.setup;
        let jq = [[node[2], node[3]], [node[4], node[5]]];
        self.at = [node[0], node[1], node[2], node[3], node[4], node[5]];
        for p in 0..3 {
            for ax in 0..2 {
                let sc = node[6 + p] * blur_norm(jq[ax][0], jq[ax][1]);
                self.var[p][ax] = sc * sc;
                let beta = 2.0 * std::f64::consts::PI.powi(2) * sc * sc;
                let a = &mut self.amp[p][ax];
                *a = [0.0; KN];
                a[0] = frame.harmonics.width[p][ax];
                let b = &mut self.odd[p][ax];
                if affine {
                    *b = [0.0; KN];
                }
                // exp(−βk²) by the ratio recurrence.
                let e = (-beta).exp();
                let (mut g, mut rr) = (1.0, e);
                for kk in 1..=k[p][ax] {
                    g *= rr;
                    rr *= e * e;
                    a[kk] = 0.5 * frame.harmonics.amp[p][ax][kk] * g;
                    if affine {
                        b[kk] = frame.odd[p][ax][kk] * g;
                    }
                }
            }
        }
        let kmax = [0, 1].map(|ax| (0..3).map(|p| k[p][ax]).max().unwrap_or(0));
        let half: Vec<(f64, f64)> = s.nodes.iter().copied().filter(|n| n.0 >= 0.0).collect();
        self.pw.resize(half.len(), [[[[0.0; 2]; KN]; 2]; 2]);
        self.gw.clear();
        self.offset.clear();
        for (i, &(t, w)) in half.iter().enumerate() {
            self.gw.push(if t == 0.0 { w } else { 2.0 * w });
            self.offset.push(s.aperture_px * t);
            for col in 0..2 {
                for ax in 0..2 {
                    let z = cis_turns(jq[ax][col] * s.aperture_px * t);
                    let mut acc = [1.0, 0.0];
                    for kk in 0..=kmax[ax] {
                        self.pw[i][col][ax][kk] = acc;
                        acc = cmul(acc, z);
                    }
                }
            }
        }
    }

    /// The aperture rule's transfer `G(f)` and its first moment `H(f) = Σ_n w_n (a t_n)
    /// sin(2π f a t_n)` (so that `Σ_n w_n (a t_n) e^{2πi f a t_n} = i H`) at
    /// `f = kx J[0][col] + ky J[1][col]`.
    fn gh(&self, kx: i64, ky: usize, col: usize) -> (f64, f64) {
        let ukx = kx.unsigned_abs() as usize;
        let (mut g, mut h) = (0.0, 0.0);
        for ((table, w), t) in self.pw.iter().zip(&self.gw).zip(&self.offset) {
            let x = table[col][0][ukx];
            let xi = if kx < 0 { -x[1] } else { x[1] };
            let y = table[col][1][ky];
            g += w * (x[0] * y[0] - xi * y[1]);
            h += w * t * (x[0] * y[1] + xi * y[0]);
        }
        (g, h)
    }

    /// Per primary, the coefficients of the harmonic `(kx, ky)` that multiply the drive
    /// gradient of an affine drive, per axis `[x, y]` (see [`Affine`]): with `z = 2 ax ay G_u
    /// G_v R` the flat coefficient ([`Model::primaries`]),
    /// `y_ax = 2 R [ax ay (i 2π k_ax σ_ax² G_u G_v + i (J[ax][0] H_u G_v + J[ax][1] G_u H_v))
    /// − G_u G_v P_ax]`, `P_x = cx ax ay + i bx ay`, `P_y = cy ax ay + i ax by`.
    fn affine_primaries(
        &self,
        frame: &Frame<'_>,
        kx: i64,
        ky: usize,
    ) -> ([[f64; 2]; 3], [[[f64; 2]; 2]; 3]) {
        let ukx = kx.unsigned_abs() as usize;
        let (g0, h0) = self.gh(kx, ky, 0);
        let (g1, h1) = self.gh(kx, ky, 1);
        let gg = g0 * g1;
        let i = (kx + FOURIER_K_MAX as i64) as usize;
        let j = [[self.at[2], self.at[3]], [self.at[4], self.at[5]]];
        let kv = [kx as f64, ky as f64];
        let flat = [0, 1, 2].map(|p| {
            let a = 2.0 * self.amp[p][0][ukx] * self.amp[p][1][ky] * gg;
            let r = frame.rot[p][ky][i];
            [a * r[0], a * r[1]]
        });
        let grad = [0, 1, 2].map(|p| {
            let r = frame.rot[p][ky][i];
            let (ax, ay) = (self.amp[p][0][ukx], self.amp[p][1][ky]);
            let bx = if kx < 0 {
                -self.odd[p][0][ukx]
            } else {
                self.odd[p][0][ukx]
            };
            let by = self.odd[p][1][ky];
            let c = frame.centre[p];
            [0, 1].map(|a| {
                // The bracket as re + i im.
                let moment = j[a][0] * h0 * g1 + j[a][1] * g0 * h1;
                let blur = std::f64::consts::TAU * kv[a] * self.var[p][a] * gg;
                let (pr, pi) = if a == 0 {
                    (c[0] * ax * ay, bx * ay)
                } else {
                    (c[1] * ax * ay, ax * by)
                };
                let re = -gg * pr;
                let im = ax * ay * (blur + moment) - gg * pi;
                [2.0 * (re * r[0] - im * r[1]), 2.0 * (re * r[1] + im * r[0])]
            })
        });
        (flat, grad)
    }

    /// The aperture rule's transfer `G(f)` at `f = kx J[0][col] + ky J[1][col]`.
    fn g(&self, kx: i64, ky: usize, col: usize) -> f64 {
        let ukx = kx.unsigned_abs() as usize;
        let mut sum = 0.0;
        for (table, w) in self.pw.iter().zip(&self.gw) {
            let x = table[col][0][ukx];
            let xi = if kx < 0 { -x[1] } else { x[1] };
            let y = table[col][1][ky];
            sum += w * (x[0] * y[0] - xi * y[1]);
        }
        sum
    }

    /// Per primary: the complex amplitude `2 a_x a_y G(f_u) G(f_v) e^{−2πi (kx cx + ky cy)}` of
    /// a still camera (the motion's terms: [`Frame::motion_terms`]).
    fn primaries(&self, frame: &Frame<'_>, kx: i64, ky: usize) -> [[f64; 2]; 3] {
        let ukx = kx.unsigned_abs() as usize;
        let gg = self.g(kx, ky, 0) * self.g(kx, ky, 1);
        let i = (kx + FOURIER_K_MAX as i64) as usize;
        [0, 1, 2].map(|p| {
            let a = 2.0 * self.amp[p][0][ukx] * self.amp[p][1][ky] * gg;
            let r = frame.rot[p][ky][i];
            [a * r[0], a * r[1]]
        })
    }

    /// The harmonic's wave vector `(f_u, f_v)` in cycles/px at this node.
    fn wave_px(&self, kx: i64, ky: usize) -> [f64; 2] {
        let (k0, k1) = (kx as f64, ky as f64);
        [
            k0 * self.at[2] + k1 * self.at[4],
            k0 * self.at[3] + k1 * self.at[5],
        ]
    }
}

/// Where a tile's harmonics are taken: the footprint values at the anchor and at the points
/// `spacing` pixels to its right (`u`) and below (`v`), for the gradients.
struct Anchor<'n> {
    at: &'n [f64; 10],
    u: &'n [f64; 10],
    v: &'n [f64; 10],
    spacing: [f64; 2],
    /// Per cell axis, the second derivatives `[∂²/∂u², ∂²/∂u∂v, ∂²/∂v²]` of the footprint's cell
    /// coordinate over the tile (cells/px²): the curvature of a harmonic's phase along the
    /// motion blur.
    hess: [[f64; 3]; 2],
    /// The nodes `spacing` to the anchor's left and above it: the gradients are then central
    /// differences (used for an affine drive, whose coefficients vary across the tile by the
    /// drive's change times the amplitudes' change, a product a one-sided difference misses
    /// twice as much at the far side).
    back: Option<(&'n [f64; 10], &'n [f64; 10])>,
}

/// An affine drive over a tile's reach, per primary: `d(c) = d_ref + g · (c − c_ref)` at cell
/// index `c` (the drive of the cell `[i, i + 1) × [j, j + 1)`).
///
/// Exact algebra, as for a flat drive: with `S(r) = Σ_c s(r − c)` the raster of one primary
/// (`s` its subpixel box) and `T(r) = Σ_c (r − c) s(r − c)` its first moment (1-periodic too),
/// `Σ_c d(c) s(r − c) = (d_ref + g·(r − c_ref)) S(r) − g·T(r)`. The Gaussian blur of `r·S` is
/// `r (G∗S) + σ² ∇(G∗S)`, and the aperture rule of `(r − q₀)·X(r)` is, per harmonic, the
/// rule's first moment `i H(f)` times `J`. So each harmonic gains a coefficient linear in
/// `g` ([`Model::affine_primaries`]), and the flat coefficient takes the drive at the pixel
/// (`d_ref + g·(q₀ − c_ref)`, linear across the tile: carried by the gradients). The series of
/// `T` per axis: `P_k = ∫ t e^{−2πikt} dt` over the box `[c − h, c + h]`
/// `= e^{−2πikc} (c a_k + i b_k)`, with `a_k = 2 sin(ωh)/ω` the half-amplitude of [`Harmonics`] and
/// `b_k = −2 (sin(ωh)/ω² − h cos(ωh)/ω)`, `ω = 2πk`.
#[derive(Debug, Clone, Copy)]
struct Affine {
    c_ref: [f64; 2],
    d_ref: [f64; 3],
    g: [[f64; 2]; 3],
}

impl Affine {
    /// The drive of primary `p` at cell coordinates `q`.
    fn at(&self, p: usize, q: [f64; 2]) -> f64 {
        self.d_ref[p]
            + self.g[p][0] * (q[0] - self.c_ref[0])
            + self.g[p][1] * (q[1] - self.c_ref[1])
    }
}

/// Per-worker buffers, reused from tile to tile.
struct Scratch {
    terms: [Terms<2>; 3],
    grads: [Terms<4>; 3],
    models: [Model; 5],
    powers: Box<Powers>,
    /// Per filter colour: (output index, qx, qy, relative illumination, du, dv).
    pixels: [Vec<(usize, [f32; 5])>; 3],
    /// The drive the harmonics in `terms` were computed for.
    drive: [f32; 3],
}

impl Scratch {
    /// Adds the harmonics and gradients kept in `terms` and `grads` to the tile statistics.
    fn count_harmonics(&self, st: &mut SpectralTimings) {
        for (t, g) in self.terms.iter().zip(&self.grads) {
            st.harmonics[0] += t.kx.len() as u64;
            st.harmonics[1] += g.kx.len() as u64;
        }
    }

    fn new() -> Scratch {
        Scratch {
            terms: Default::default(),
            grads: Default::default(),
            models: std::array::from_fn(|_| Model::new()),
            powers: Powers::new(),
            pixels: Default::default(),
            drive: [0.0; 3],
        }
    }
}

impl<'a> Frame<'a> {
    fn new(setup: &'a Setup, avx2: bool) -> Frame<'a> {
        let harmonics = Harmonics::new(&setup.screen.rects);
        let mut axis = [[[[0.0; 2]; KN]; 2]; 3];
        for p in 0..3 {
            for ax in 0..2 {
                let z = harmonics.rot[p][ax];
                let mut acc = [1.0, 0.0];
                for k in 0..KN {
                    axis[p][ax][k] = acc;
                    acc = cmul(acc, z);
                }
            }
        }
        let mut rot = vec![[[[0.0; 2]; 2 * KN - 1]; KN]; 3];
        for (p, table) in rot.iter_mut().enumerate() {
            for (ky, row) in table.iter_mut().enumerate() {
                for (i, v) in row.iter_mut().enumerate() {
                    let kx = i as i64 - FOURIER_K_MAX as i64;
                    let rx = axis[p][0][kx.unsigned_abs() as usize];
                    let rx = if kx < 0 { [rx[0], -rx[1]] } else { rx };
                    *v = cmul(rx, axis[p][1][ky]);
                }
            }
        }
        let mix = [0, 1, 2]
            .map(|k| [0, 1, 2].map(|p| setup.crosstalk[k][p] / setup.screen.rects[p].area()));
        let centre = setup
            .screen
            .rects
            .map(|r| [0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1)]);
        let odd = [0, 1, 2].map(|p| {
            [0, 1].map(|ax| {
                let h = 0.5 * harmonics.width[p][ax];
                std::array::from_fn(|k| {
                    let om = std::f64::consts::TAU * k as f64;
                    if k == 0 {
                        0.0
                    } else {
                        -2.0 * ((om * h).sin() / (om * om) - h * (om * h).cos() / om)
                    }
                })
            })
        });
        Frame {
            setup,
            harmonics,
            classifier: Classifier::new(setup),
            rot,
            mix,
            centre,
            odd,
            avx2,
            time_rule: setup.motion.as_ref().map(|m| {
                let b = m.blur_px();
                let rule = crate::motion::time_nodes_within(
                    b[0].hypot(b[1]),
                    FALLBACK_TIME_TOL,
                    setup.optics.min_sigma_px(),
                );
                if rule.len() < m.nodes.len() {
                    rule
                } else {
                    m.nodes.clone()
                }
            }),
        }
    }

    /// One row of tiles: `rows` holds the window rows `row0 ..` (up to [`TILE`] of them).
    /// One row of tiles: `rows` holds the window rows `row0 ..` (up to [`TILE`] of them).
    /// Two neighbouring Fourier tiles of the same drive share one set of harmonics (anchored
    /// between them, with gradients across both): the amplitudes change by ≈ 10⁻⁴ over 16 px.
    fn tile_row(&self, row0: u32, rows: &mut [f32]) -> Result<SpectralTimings, RenderError> {
        let [_, _, w, _] = self.setup.window_px;
        let nh = (rows.len() / w as usize) as u32;
        let mut st = SpectralTimings::default();
        let mut sc = Scratch::new();
        let tiles_x = w.div_ceil(TILE);
        let tile_at = |tx: u32| -> Result<([u32; 4], [[f64; 10]; 9], TileClass), RenderError> {
            let px = tx * TILE;
            let tile = [px, row0, TILE.min(w - px), nh];
            if self.far_off_screen(tile) {
                return Ok((tile, [[0.0; 10]; 9], TileClass::Zero));
            }
            let nodes = tile_nodes(self.setup, px, row0, tile[2], nh)?;
            let class = self.classifier.classify(&nodes).0;
            Ok((tile, nodes, class))
        };
        let mut next = None;
        let mut tx = 0;
        while tx < tiles_x {
            let (tile, nodes, class) = match next.take() {
                Some(t) => t,
                None => tile_at(tx)?,
            };
            let (mx, my) = (node_spacing(tile[2]), node_spacing(nh));
            if class == TileClass::Fourier && tile[2] == TILE && tx + 1 < tiles_x {
                let right = tile_at(tx + 1)?;
                if right.2 == TileClass::Fourier
                    && right.0[2] == TILE
                    && self.same_drive(&nodes[4], &right.1[4])
                {
                    // Anchor at the right-middle node of the left tile (pixel (2m, m)); the u
                    // gradient from the right tile's right-middle node one tile further, the v
                    // gradient from the left tile's bottom-right node.
                    let anchor = Anchor {
                        at: &nodes[5],
                        u: &right.1[5],
                        v: &nodes[8],
                        spacing: [TILE as f64, my],
                        hess: hessian(&nodes, mx, my),
                        back: None,
                    };
                    if self.tile_terms(&anchor, &mut sc, &mut st) {
                        st.tiles[1] += 2;
                        self.eval_tile(&nodes, tile, [2.0 * mx, my], rows, &mut sc, None)?;
                        let (rt, rn, _) = &right;
                        self.eval_tile(rn, *rt, [2.0 * mx - TILE as f64, my], rows, &mut sc, None)?;
                        tx += 2;
                        continue;
                    }
                }
                next = Some(right);
            }
            let mut anchor = Anchor {
                at: &nodes[4],
                u: &nodes[5],
                v: &nodes[7],
                spacing: [mx, my],
                hess: hessian(&nodes, mx, my),
                back: None,
            };
            let affine = if class == TileClass::General {
                self.affine_fit(&nodes)
            } else {
                None
            };
            if affine.is_some() {
                anchor.back = Some((&nodes[3], &nodes[1]));
            }
            if let Some(a) = &affine
                && self.tile_terms_affine(&anchor, a, &mut sc, &mut st)
            {
                // Smooth content: the whole tile from the harmonics of its affine drive.
                st.tiles[2] += 1;
                st.affine_tiles += 1;
                st.general_pixels[0] += (tile[2] * nh) as u64;
                self.eval_tile(&nodes, tile, [mx, my], rows, &mut sc, None)?;
                tx += 1;
                continue;
            }
            match class {
                TileClass::Zero => st.tiles[0] += 1,
                TileClass::Fourier if self.tile_terms(&anchor, &mut sc, &mut st) => {
                    st.tiles[1] += 1;
                    self.eval_tile(&nodes, tile, [mx, my], rows, &mut sc, None)?;
                }
                TileClass::General if self.tile_terms(&anchor, &mut sc, &mut st) => {
                    // The screen's border, or an edge of the content: the pixels whose every
                    // primary the reference itself sums by the Fourier series, with the drive of
                    // the tile's harmonics, go to the harmonics.
                    st.tiles[2] += 1;
                    let route = Some(&mut st.general_pixels);
                    self.eval_tile(&nodes, tile, [mx, my], rows, &mut sc, route)?;
                }
                _ => {
                    st.tiles[2] += 1;
                    st.general_pixels[1] += (tile[2] * nh) as u64;
                    self.reference_tile(tile, rows)?;
                }
            }
            tx += 1;
        }
        Ok(st)
    }

    /// Whether a tile lies so far off the screen that every reach of every pixel misses it (a
    /// [`TileClass::Zero`] tile), judged from its centre's footprint alone with wide margins
    /// (1.5× the Jacobian over the tile, 2 cells): most of a frame that the screen does not fill
    /// then costs one footprint per tile instead of nine.
    fn far_off_screen(&self, [px, row0, nw, nh]: [u32; 4]) -> bool {
        let s = self.setup;
        let [x0, y0, _, _] = s.window_px;
        let (cx, cy) = (
            (x0 + px) as f64 + (nw as f64 - 1.0) / 2.0,
            (y0 + row0) as f64 + (nh as f64 - 1.0) / 2.0,
        );
        let [mx, my] = s.mid_exposure_px(cx, cy);
        let Some(f) = crate::aperture::footprint_values(s, mx, my) else {
            return false;
        };
        let res = s.screen.resolution_px.map(f64::from);
        let sigma = f[6].max(f[7]).max(f[8]);
        let half_px = nw.max(nh) as f64 / 2.0 + s.aperture_px + s.motion_reach_px();
        (0..2).any(|ax| {
            let (ja, jb) = (f[2 + 2 * ax].abs(), f[3 + 2 * ax].abs());
            let reach = 1.5 * ((ja + jb) * half_px + FAST_REACH_SIGMAS * sigma * (ja + jb)) + 2.0;
            f[ax] + reach < 0.0 || f[ax] - reach > res[ax]
        })
    }

    /// The affine drive of a general tile when its content is smooth: every cell that any of
    /// its pixels' blur and aperture reach (taken over its nine footprint nodes, plus the
    /// classifier's margin) lies on the screen, and per primary the drive there departs from
    /// one affine function of the cell index by at most [`AFFINE_CUT`] (the slope from the
    /// range's ends through its centre, the offset centred between the extreme residuals).
    fn affine_fit(&self, nodes: &[[f64; 10]; 9]) -> Option<Affine> {
        let s = self.setup;
        let d = s.screen.drive()?;
        let [w, h] = s.screen.resolution_px.map(i64::from);
        // The aperture's and the exposure's time nodes' reach from the mid-exposure point.
        let tm = s.aperture_px * s.nodes.first().map_or(0.0, |n| n.0.abs()) + s.motion_reach_px();
        let (mut lo_c, mut hi_c) = ([i64::MAX; 2], [i64::MIN; 2]);
        for n in nodes {
            for p in 0..3 {
                if !(n[6 + p] > 0.0) {
                    return None;
                }
                let r = s.screen.rects[p];
                let (lo, hi) = ([r.x0, r.y0], [r.x1, r.y1]);
                for ax in 0..2 {
                    let (ja, jb) = (n[2 + 2 * ax], n[3 + 2 * ax]);
                    let sc = n[6 + p] * blur_norm(ja, jb);
                    let reach =
                        FAST_REACH_SIGMAS * sc + tm * (ja.abs() + jb.abs()) + CLASS_MARGIN_CELLS;
                    lo_c[ax] = lo_c[ax].min(floor_i64(n[ax] - reach - hi[ax]));
                    hi_c[ax] = hi_c[ax].max(floor_i64(n[ax] + reach - lo[ax]));
                }
            }
        }
        let ([i0, j0], [i1, j1]) = (lo_c, hi_c);
        if i0 < 0 || j0 < 0 || i1 >= w || j1 >= h {
            return None;
        }
        let (ic, jc) = ((i0 + i1) / 2, (j0 + j1) / 2);
        let at = |i: i64, j: i64, p: usize| d[(j * w + i) as usize][p] as f64;
        let mut fit = Affine {
            c_ref: [ic as f64, jc as f64],
            d_ref: [0.0; 3],
            g: [[0.0; 2]; 3],
        };
        for p in 0..3 {
            let gx = if i1 > i0 {
                (at(i1, jc, p) - at(i0, jc, p)) / (i1 - i0) as f64
            } else {
                0.0
            };
            let gy = if j1 > j0 {
                (at(ic, j1, p) - at(ic, j0, p)) / (j1 - j0) as f64
            } else {
                0.0
            };
            let base = at(ic, jc, p);
            let (mut rmin, mut rmax) = (f64::INFINITY, f64::NEG_INFINITY);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let r = at(i, j, p) - base - gx * (i - ic) as f64 - gy * (j - jc) as f64;
                    rmin = rmin.min(r);
                    rmax = rmax.max(r);
                }
            }
            if rmax - rmin > 2.0 * AFFINE_CUT {
                return None;
            }
            fit.d_ref[p] = base + 0.5 * (rmin + rmax);
            fit.g[p] = [gx, gy];
        }
        Some(fit)
    }

    /// The drive (per primary) of the cells under two footprint nodes: one value when uniform.
    fn same_drive(&self, a: &[f64; 10], b: &[f64; 10]) -> bool {
        let s = &self.setup.screen;
        s.drive().is_none()
            || s.drive_at(floor_i64(a[0]), floor_i64(a[1]))
                == s.drive_at(floor_i64(b[0]), floor_i64(b[1]))
    }

    /// A tile pixel by pixel with the f64 reference.
    fn reference_tile(
        &self,
        [px, row0, nw, nh]: [u32; 4],
        rows: &mut [f32],
    ) -> Result<(), RenderError> {
        for v in 0..nh {
            for u in 0..nw {
                self.reference_pixel(px + u, row0 + v, rows)?;
            }
        }
        Ok(())
    }

    /// Window pixel `(x, y)` (row `y` relative to the tile row) by the f64 reference.
    fn reference_pixel(&self, x: u32, y: u32, rows: &mut [f32]) -> Result<(), RenderError> {
        let s = self.setup;
        let [x0, y0, w, _] = s.window_px;
        let row0 = y - y % TILE;
        let (gx, gy) = (x0 + x, y0 + y);
        rows[((y - row0) * w + x) as usize] = s
            .pixel_electrons_with::<FastErf>(&self.harmonics, gx, gy, self.time_rule.as_deref())
            .ok_or(RenderError::NotInView { x: gx, y: gy })?;
        Ok(())
    }

    /// The harmonic coefficients per filter colour at an anchor node, and their gradients from
    /// the anchor's right and lower nodes; `false` when a primary at the anchor has no PSF or
    /// needs more harmonics than the Fourier path has (the tile then goes to the reference).
    fn tile_terms(&self, anchor: &Anchor<'_>, sc: &mut Scratch, st: &mut SpectralTimings) -> bool {
        let s = self.setup;
        let c = anchor.at;
        let (oi, oj) = (c[0].floor(), c[1].floor());
        let Some(k) = harmonic_counts(c) else {
            return false;
        };
        let drive = [0, 1, 2].map(|p| match s.screen.drive() {
            None => s.screen.uniform[p] as f64,
            // Flat over the tile's reach (the classifier checked): the centre cell's value.
            Some(_) => s.screen.drive_at(oi as i64, oj as i64)[p] as f64,
        });
        sc.drive = drive.map(|d| d as f32);
        let [m0, mu, mv, ..] = &mut sc.models;
        m0.set(self, c, &k, false);
        mu.set(self, anchor.u, &k, false);
        mv.set(self, anchor.v, &k, false);
        let spacing = anchor.spacing;
        let weights: [[f64; 3]; 3] =
            [0, 1, 2].map(|k| [0, 1, 2].map(|p| self.mix[k][p] * drive[p]));
        let wmax = [0, 1, 2].map(|p| (0..3).map(|k| weights[k][p].abs()).fold(0.0, f64::max));
        for (col, (t, g)) in sc.terms.iter_mut().zip(sc.grads.iter_mut()).enumerate() {
            t.clear();
            g.clear();
            t.dc = (0..3)
                .map(|p| weights[col][p] * m0.amp[p][0][0] * m0.amp[p][1][0])
                .sum::<f64>() as f32;
        }
        let kmax = [0, 1].map(|ax| (0..3).map(|p| k[p][ax]).max().unwrap_or(0));
        // 2 |a_x a_y| w bounds each primary's term (|G| ≤ 1): rows and terms that cannot pass
        // the cut skip the transfer functions.
        let bx = [0, 1, 2].map(|p| m0.amp[p][0].map(|a| (2.0 * a * wmax[p]).abs()));
        let bx_max = bx.map(|b| b.iter().fold(0.0f64, |m, &v| m.max(v)));
        for ky in 0..=kmax[1] {
            let ay = [0, 1, 2].map(|p| m0.amp[p][1][ky].abs());
            if (0..3).map(|p| bx_max[p] * ay[p]).sum::<f64>() < TERM_CUT {
                continue;
            }
            let kx_lo = if ky == 0 { 1 } else { -(kmax[0] as i64) };
            for kx in kx_lo..=kmax[0] as i64 {
                let ukx = kx.unsigned_abs() as usize;
                let bound = bx[0][ukx] * ay[0] + bx[1][ukx] * ay[1] + bx[2][ukx] * ay[2];
                if bound < TERM_CUT {
                    continue;
                }
                let mut z0 = m0.primaries(self, kx, ky);
                let mut zg: Option<([[f64; 2]; 3], [[f64; 2]; 3])> = None;
                // With motion: the motion transfer on the anchor's and its neighbours'
                // coefficients, and at the anchor the time rule's amplitude-change and curvature
                // terms (`zc`; the gradients across the tile are those of the transferred
                // coefficients: the terms change little across a tile).
                let mut zc = z0;
                if let Some(m) = &s.motion {
                    let still = [z0, mu.primaries(self, kx, ky), mv.primaries(self, kx, ky)];
                    let moving = self.motion_terms(m, anchor, [&*m0, &*mu, &*mv], kx, ky, still);
                    (z0, zc) = (moving[0], moving[3]);
                    zg = Some((moving[1], moving[2]));
                }
                for col in 0..3 {
                    let mix = |z: &[[f64; 2]; 3]| {
                        let mut v = [0.0f64; 2];
                        for p in 0..3 {
                            v[0] += weights[col][p] * z[p][0];
                            v[1] += weights[col][p] * z[p][1];
                        }
                        v
                    };
                    let c0 = mix(&zc);
                    if c0[0].abs() + c0[1].abs() < TERM_CUT {
                        continue;
                    }
                    sc.terms[col].push(kx, ky, [c0[0] as f32, c0[1] as f32]);
                    let (zu, zv) = zg.get_or_insert_with(|| {
                        (mu.primaries(self, kx, ky), mv.primaries(self, kx, ky))
                    });
                    let (cu, cv, cp) = (mix(zu), mix(zv), mix(&z0));
                    sc.grads[col].push_gradient(kx, ky, [cu, cv], [cp, cp], spacing, spacing);
                }
            }
        }
        sc.count_harmonics(st);
        true
    }

    /// The moving coefficients of harmonic `(kx, ky)` per primary from the still ones `still`
    /// at the anchor and its `u` and `v` neighbours (`models`): `[anchor, u, v]` times the motion
    /// OTF `M(φ)` (`φ = f·b`, `f` the wave vector at each; `M` at the neighbours by its slope
    /// `−2π S` from the anchor's), and the anchor's with what the exposure adds beyond a plane
    /// wave of fixed amplitude: along the blur the sample point is `P − b τ`, where the still
    /// coefficient is `C − (∇C·b) τ` and the phase gains `½ κ τ²` cycles
    /// (`κ = Σ_ax k_ax bᵀ H_ax b`, `H` the footprint's curvature), so the exposure gives
    /// `C M(φ) + i S(φ) (∇C·b) + i π κ C₂(φ) C` with `S = ∫ τ sin 2πφτ`, `C₂ = ∫ τ² cos 2πφτ`
    /// ([`crate::motion::ImageMotion::otf_moments`]: the limits of the reference's time rule).
    fn motion_terms(
        &self,
        m: &crate::motion::ImageMotion,
        anchor: &Anchor<'_>,
        models: [&Model; 3],
        kx: i64,
        ky: usize,
        still: [[[f64; 2]; 3]; 3],
    ) -> [[[f64; 2]; 3]; 4] {
        let b = m.blur_px();
        let phi = models.map(|md| {
            let f = md.wave_px(kx, ky);
            f[0] * b[0] + f[1] * b[1]
        });
        let [otf, sin1, cos2] = crate::motion::ImageMotion::otf_moments(phi[0]);
        let slope = -std::f64::consts::TAU * sin1;
        let scale = |z: &[[f64; 2]; 3], t: f64| z.map(|c| [c[0] * t, c[1] * t]);
        let [c, cu, cv] = still;
        let mut out = [
            scale(&c, otf),
            scale(&cu, otf + slope * (phi[1] - phi[0])),
            scale(&cv, otf + slope * (phi[2] - phi[0])),
            scale(&c, otf),
        ];
        let bhb = |h: &[f64; 3]| h[0] * b[0] * b[0] + 2.0 * h[1] * b[0] * b[1] + h[2] * b[1] * b[1];
        let kappa = kx as f64 * bhb(&anchor.hess[0]) + ky as f64 * bhb(&anchor.hess[1]);
        let curv = std::f64::consts::PI * kappa * cos2;
        let [su, sv] = anchor.spacing;
        for p in 0..3 {
            let grad_b =
                [0, 1].map(|r| (cu[p][r] - c[p][r]) / su * b[0] + (cv[p][r] - c[p][r]) / sv * b[1]);
            // i·(x + iy) = −y + ix.
            out[3][p][0] += -sin1 * grad_b[1] - curv * c[p][1];
            out[3][p][1] += sin1 * grad_b[0] + curv * c[p][0];
        }
        out
    }

    /// [`Frame::tile_terms`] for an affine drive ([`Affine`]): the coefficients at the anchor
    /// with their drive-gradient terms, carried across the tile by central differences (the
    /// anchor's `back` nodes); `false` also when they bend across the tile by more than
    /// [`AFFINE_CUT`].
    fn tile_terms_affine(
        &self,
        anchor: &Anchor<'_>,
        fit: &Affine,
        sc: &mut Scratch,
        st: &mut SpectralTimings,
    ) -> bool {
        let c = anchor.at;
        let Some(k) = harmonic_counts(c) else {
            return false;
        };
        let drive = [0, 1, 2].map(|p| fit.at(p, [c[0], c[1]]));
        sc.drive = drive.map(|d| d as f32);
        let [m0, mu, mv, mub, mvb] = &mut sc.models;
        m0.set(self, c, &k, true);
        mu.set(self, anchor.u, &k, true);
        mv.set(self, anchor.v, &k, true);
        let Some((ub, vb)) = anchor.back else {
            return false;
        };
        mub.set(self, ub, &k, true);
        mvb.set(self, vb, &k, true);
        let (mub, mvb) = (&*mub, &*mvb);
        let spacing = anchor.spacing;
        // The drive at the model nodes.
        let node_drive = |n: &[f64; 10]| [0, 1, 2].map(|p| fit.at(p, [n[0], n[1]]));
        let (d0, du_, dv_) = (drive, node_drive(anchor.u), node_drive(anchor.v));
        let (dub, dvb) = (node_drive(ub), node_drive(vb));
        let span = [2.0 * spacing[0], 2.0 * spacing[1]];
        let g = fit.g;
        // DC per colour at a node of drive `d`: `Σ_p m_p (d_p wx wy − g_p · T₀)`,
        // `T₀ = wx wy (cx, cy)`.
        let dc = |col: usize, d: &[f64; 3]| -> f64 {
            (0..3)
                .map(|p| {
                    let area = m0.amp[p][0][0] * m0.amp[p][1][0];
                    let [cx, cy] = self.centre[p];
                    self.mix[col][p] * area * (d[p] - g[p][0] * cx - g[p][1] * cy)
                })
                .sum()
        };
        for (col, (t, gr)) in sc.terms.iter_mut().zip(sc.grads.iter_mut()).enumerate() {
            t.clear();
            gr.clear();
            let at = dc(col, &d0);
            t.dc = at as f32;
            let (bu, bv) = (dc(col, &dub), dc(col, &dvb));
            t.dc_grad = [
                ((dc(col, &du_) - bu) / span[0]) as f32,
                ((dc(col, &dv_) - bv) / span[1]) as f32,
            ];
        }
        let kmax = [0, 1].map(|ax| (0..3).map(|p| k[p][ax]).max().unwrap_or(0));
        let mut curvature = [0.0f64; 3];
        // A bound of every colour's coefficient of harmonic (kx, ky) from |G| ≤ 1 and
        // |H| ≤ Σ_n w_n |a t_n| ([`Model::affine_primaries`]): terms that cannot pass the cut
        // skip the transfer functions.
        let h_max: f64 = m0.gw.iter().zip(&m0.offset).map(|(w, t)| w * t.abs()).sum();
        let mix_max = [0, 1, 2].map(|p| (0..3).map(|k| self.mix[k][p].abs()).fold(0.0, f64::max));
        let jabs = [
            m0.at[2].abs() + m0.at[3].abs(),
            m0.at[4].abs() + m0.at[5].abs(),
        ];
        let affine_bound = |kx: i64, ky: usize| -> f64 {
            let ukx = kx.unsigned_abs() as usize;
            let kv = [ukx as f64, ky as f64];
            (0..3)
                .map(|p| {
                    let (ax, ay) = (m0.amp[p][0][ukx].abs(), m0.amp[p][1][ky].abs());
                    let odd = [m0.odd[p][0][ukx].abs() * ay, ax * m0.odd[p][1][ky].abs()];
                    let mut b = ax * ay * drive[p].abs();
                    for a in 0..2 {
                        let moments = std::f64::consts::TAU * kv[a] * m0.var[p][a]
                            + jabs[a] * h_max
                            + self.centre[p][a].abs();
                        b += g[p][a].abs() * (ax * ay * moments + odd[a]);
                    }
                    2.0 * mix_max[p] * b
                })
                .sum()
        };
        for ky in 0..=kmax[1] {
            let kx_lo = if ky == 0 { 1 } else { -(kmax[0] as i64) };
            for kx in kx_lo..=kmax[0] as i64 {
                if affine_bound(kx, ky) < TERM_CUT {
                    continue;
                }
                // The anchor's flat and drive-gradient coefficients per primary.
                let c0s = m0.affine_primaries(self, kx, ky);
                // The other nodes: the flat coefficients; the gradient ones of the anchor (they
                // are ~10⁻³ of the flat ones and change by ~10⁻⁴ across a tile).
                let coefs = |m: &Model| (m.primaries(self, kx, ky), c0s.1);
                let mut cuv: Option<[_; 4]> = None;
                for col in 0..3 {
                    let mix = |(z, y): &([[f64; 2]; 3], [[[f64; 2]; 2]; 3]), d: &[f64; 3]| {
                        let mut v = [0.0f64; 2];
                        for p in 0..3 {
                            let m = self.mix[col][p];
                            for ri in 0..2 {
                                v[ri] += m
                                    * (d[p] * z[p][ri]
                                        + g[p][0] * y[p][0][ri]
                                        + g[p][1] * y[p][1][ri]);
                            }
                        }
                        v
                    };
                    let c0 = mix(&c0s, &d0);
                    if c0[0].abs() + c0[1].abs() < TERM_CUT {
                        continue;
                    }
                    let [zu, zv, zub, zvb] =
                        cuv.get_or_insert_with(|| [mu, mv, mub, mvb].map(|m| coefs(m)));
                    let (cu, cv) = (mix(zu, &du_), mix(zv, &dv_));
                    let (bu, bv) = (mix(zub, &dub), mix(zvb, &dvb));
                    // With motion: each node's coefficient times the motion OTF, and the
                    // anchor's with the exposure's terms beyond a plane wave (`cm`).
                    let (c0, cm, cu, cv, bu, bv) = match &self.setup.motion {
                        None => (c0, c0, cu, cv, bu, bv),
                        Some(m) => {
                            let models: [&Model; 5] = [&*m0, &*mu, &*mv, mub, mvb];
                            let phi = models.map(|md| {
                                let f = md.wave_px(kx, ky);
                                let b = m.blur_px();
                                f[0] * b[0] + f[1] * b[1]
                            });
                            let [c0, cm, cu, cv, bu, bv] = affine_motion(
                                m,
                                &anchor.hess,
                                phi,
                                [kx as f64, ky as f64],
                                [c0, cu, cv, bu, bv],
                                span,
                            );
                            (c0, cm, cu, cv, bu, bv)
                        }
                    };
                    sc.terms[col].push(kx, ky, [cm[0] as f32, cm[1] as f32]);
                    // What the linear model misses at the tile's edges: half the second
                    // difference along each axis.
                    for (c1, c2) in [(cu, bu), (cv, bv)] {
                        curvature[col] += 0.5
                            * ((c1[0] + c2[0] - 2.0 * c0[0]).abs()
                                + (c1[1] + c2[1] - 2.0 * c0[1]).abs());
                    }
                    sc.grads[col].push_gradient(kx, ky, [cu, cv], [bu, bv], span, spacing);
                }
            }
        }
        if curvature.iter().any(|&c| c > AFFINE_CUT) {
            // The coefficients bend across the tile more than the linear model may ignore (a
            // steep drive times amplitudes that change with the perspective).
            return false;
        }
        sc.count_harmonics(st);
        true
    }

    /// Evaluates a tile's pixels from the harmonics in `sc`, colour by colour, [`LANES`] at a
    /// time; `anchor_px` is where (in pixels from the tile's first pixel) the harmonics' anchor
    /// lies, from which the gradients count.
    /// With `route`, each pixel is first checked to be one the reference sums by the Fourier
    /// series for every primary and both axes; the others are computed by the reference.
    /// `tile` = `[px, row0, nw, nh]`: its first column and row in the window, and its size.
    fn eval_tile(
        &self,
        nodes: &[[f64; 10]; 9],
        [px, row0, nw, nh]: [u32; 4],
        anchor_px: [f64; 2],
        rows: &mut [f32],
        sc: &mut Scratch,
        mut route: Option<&mut [u64; 3]>,
    ) -> Result<(), RenderError> {
        let s = self.setup;
        let [x0, y0, w, _] = s.window_px;
        let (mx, my) = (node_spacing(nw), node_spacing(nh));
        let (oi, oj) = (nodes[4][0].floor(), nodes[4][1].floor());
        for list in sc.pixels.iter_mut() {
            list.clear();
        }
        // The interpolated values: q relative to the origin cell and the relative illumination.
        let rel = nodes.map(|n| [n[0] - oi, n[1] - oj, n[9]]);
        let wxs: Vec<[f64; 3]> = (0..nw).map(|u| lagrange((u as f64 - mx) / mx)).collect();
        for v in 0..nh {
            let wy = lagrange((v as f64 - my) / my);
            for (u, wx) in (0..nw).zip(&wxs) {
                let mut q = [0.0f64; 3];
                for b in 0..3 {
                    for a in 0..3 {
                        let wgt = wx[a] * wy[b];
                        let nd = &rel[b * 3 + a];
                        for c in 0..3 {
                            q[c] += wgt * nd[c];
                        }
                    }
                }
                if let Some(count) = route.as_deref_mut() {
                    let mut f = [0.0f64; 10];
                    for b in 0..3 {
                        for a in 0..3 {
                            let wgt = wx[a] * wy[b];
                            for (fc, nc) in f.iter_mut().zip(&nodes[b * 3 + a]) {
                                *fc += wgt * nc;
                            }
                        }
                    }
                    match self.pixel_path(&f, &sc.drive) {
                        PixelPath::Harmonics => count[0] += 1,
                        PixelPath::Reference if s.motion.is_none() => {
                            // The interpolated footprint the harmonic pixels take as well.
                            count[1] += 1;
                            let (gx, gy) = (x0 + px + u, y0 + row0 + v);
                            rows[(v * w + px + u) as usize] =
                                s.pixel_electrons_of::<FastErf>(&self.harmonics, gx, gy, &f);
                            continue;
                        }
                        PixelPath::Reference => {
                            count[1] += 1;
                            self.reference_pixel(px + u, row0 + v, rows)?;
                            continue;
                        }
                        PixelPath::Zero => {
                            count[2] += 1;
                            rows[(v * w + px + u) as usize] = 0.0;
                            continue;
                        }
                    }
                }
                let k = s.color_at(x0 + px + u, y0 + row0 + v);
                sc.pixels[k].push((
                    (v * w + px + u) as usize,
                    [
                        q[0] as f32,
                        q[1] as f32,
                        q[2] as f32,
                        (u as f64 - anchor_px[0]) as f32,
                        (v as f64 - anchor_px[1]) as f32,
                    ],
                ));
            }
        }
        let e = s.electrons_per_unit as f32;
        for (k, pixels) in sc.pixels.iter().enumerate() {
            for chunk in pixels.chunks(LANES) {
                let mut lanes = [[0.0f32; LANES]; 4];
                for (l, (_, q)) in chunk.iter().enumerate() {
                    lanes[0][l] = q[0];
                    lanes[1][l] = q[1];
                    lanes[2][l] = q[3];
                    lanes[3][l] = q[4];
                }
                let val = eval_lanes_best(
                    self.avx2,
                    &sc.terms[k],
                    &sc.grads[k],
                    &lanes,
                    &mut sc.powers,
                );
                for (l, &(idx, q)) in chunk.iter().enumerate() {
                    rows[idx] = e * q[2] * val[l];
                }
            }
        }
        Ok(())
    }

    /// How a pixel of a general tile, footprint values `f`, is computed: by the harmonics
    /// (computed for the drive `drive`) when the reference sums every primary by the Fourier
    /// series along both axes — σ > 0, within the harmonic limit, every cell its nodes' blur
    /// reaches (plus a margin) on the screen and of that one drive value; zero when every
    /// primary's reach lies off the screen or holds only cells of zero drive (the reference's
    /// sums are then exactly 0); else by the reference.
    fn pixel_path(&self, f: &[f64; 10], drive: &[f32; 3]) -> PixelPath {
        let s = self.setup;
        let [w, h] = s.screen.resolution_px.map(i64::from);
        let res = [w, h];
        // The aperture's and the exposure's time nodes' reach from the mid-exposure point.
        let tm = s.aperture_px * s.nodes.first().map_or(0.0, |n| n.0.abs()) + s.motion_reach_px();
        let (mut harmonics, mut zero) = (true, true);
        for p in 0..3 {
            let r = s.screen.rects[p];
            let (lo, hi) = ([r.x0, r.y0], [r.x1, r.y1]);
            let mut range = [[0i64; 2]; 2];
            let mut p_inside = f[6 + p] > 0.0;
            for ax in 0..2 {
                let (ja, jb) = (f[2 + 2 * ax], f[3 + 2 * ax]);
                let sc = f[6 + p] * blur_norm(ja, jb);
                let reach =
                    FAST_REACH_SIGMAS * sc + tm * (ja.abs() + jb.abs()) + CLASS_MARGIN_CELLS;
                let c0 = floor_i64(f[ax] - reach - hi[ax]);
                let c1 = floor_i64(f[ax] + reach - lo[ax]);
                p_inside &= fourier_terms(sc).is_some() && c0 >= 0 && c1 < res[ax];
                range[ax] = [c0.max(0), c1.min(res[ax] - 1)];
            }
            // The drive over the reach (clamped to the screen): one value, or none.
            let [[i0, i1], [j0, j1]] = range;
            let value = if i1 < i0 || j1 < j0 {
                Some(0.0)
            } else {
                s.screen.uniform_over(range, p)
            };
            harmonics &= p_inside && value == Some(drive[p]);
            zero &= f[6 + p] > 0.0 && value == Some(0.0);
        }
        if harmonics {
            PixelPath::Harmonics
        } else if zero {
            PixelPath::Zero
        } else {
            PixelPath::Reference
        }
    }
}

/// The moving coefficients of one harmonic and filter colour of an affine tile ([`Affine`])
/// from the still ones `c` = `[anchor, u, v, back u, back v]` (phase rates `phi` = `f·b` there,
/// harmonic `k`): each times the motion OTF `M(φ)`, and — second in the result, after the
/// anchor's transferred value — the anchor's with what the exposure adds beyond a plane wave of
/// fixed amplitude, as in [`Frame::motion_terms`]: `C M(φ) + i S(φ) (∇C·b) + i π κ C₂(φ) C`,
/// `∇C` from the central differences over `span` px (the drive's change across the tile is
/// in it). The DC term, linear across the tile, keeps its mid-exposure value.
fn affine_motion(
    m: &crate::motion::ImageMotion,
    hess: &[[f64; 3]; 2],
    phi: [f64; 5],
    k: [f64; 2],
    c: [[f64; 2]; 5],
    span: [f64; 2],
) -> [[f64; 2]; 6] {
    let b = m.blur_px();
    let [otf, sin1, cos2] = crate::motion::ImageMotion::otf_moments(phi[0]);
    let t = |i: usize| {
        let o = crate::motion::ImageMotion::otf_moments(phi[i])[0];
        [c[i][0] * o, c[i][1] * o]
    };
    let a = [c[0][0] * otf, c[0][1] * otf];
    let bhb = |h: &[f64; 3]| h[0] * b[0] * b[0] + 2.0 * h[1] * b[0] * b[1] + h[2] * b[1] * b[1];
    let curv = std::f64::consts::PI * (k[0] * bhb(&hess[0]) + k[1] * bhb(&hess[1])) * cos2;
    let grad_b =
        [0, 1].map(|r| (c[1][r] - c[3][r]) / span[0] * b[0] + (c[2][r] - c[4][r]) / span[1] * b[1]);
    // i·(x + iy) = −y + ix.
    let cm = [
        a[0] - sin1 * grad_b[1] - curv * c[0][1],
        a[1] + sin1 * grad_b[0] + curv * c[0][0],
    ];
    [a, cm, t(1), t(2), t(3), t(4)]
}

/// How [`Frame::pixel_path`] computes one pixel.
enum PixelPath {
    Harmonics,
    Reference,
    Zero,
}

/// The second derivatives `[∂²/∂u², ∂²/∂u∂v, ∂²/∂v²]` of the two cell coordinates over a tile
/// from its 3 × 3 footprint nodes (spacing `mx`, `my` px).
fn hessian(nodes: &[[f64; 10]; 9], mx: f64, my: f64) -> [[f64; 3]; 2] {
    [0, 1].map(|ax| {
        let q = |k: usize| nodes[k][ax];
        [
            (q(3) - 2.0 * q(4) + q(5)) / (mx * mx),
            (q(8) - q(6) - q(2) + q(0)) / (4.0 * mx * my),
            (q(1) - 2.0 * q(4) + q(7)) / (my * my),
        ]
    })
}

/// The harmonic count per primary and axis at footprint node `c`; `None` when a primary has no
/// PSF there or needs more harmonics than the Fourier path has.
fn harmonic_counts(c: &[f64; 10]) -> Option<[[usize; 2]; 3]> {
    let mut k = [[0usize; 2]; 3];
    for p in 0..3 {
        for ax in 0..2 {
            let sigma = c[6 + p] * blur_norm(c[2 + 2 * ax], c[3 + 2 * ax]);
            match fourier_terms(sigma) {
                Some(n) if c[6 + p] > 0.0 => k[p][ax] = n,
                _ => return None,
            }
        }
    }
    Some(k)
}

/// Per-worker power tables of [`eval_lanes`]: `e^{2πi k qx}` for `k = −K..=K` at index
/// `k + K`, and `e^{2πi k qy}` for `k = 0..=K`.
struct Powers {
    xr: [[f32; LANES]; 2 * KN + 1],
    xi: [[f32; LANES]; 2 * KN + 1],
    yr: [[f32; LANES]; KN],
    yi: [[f32; LANES]; KN],
}

impl Powers {
    fn new() -> Box<Powers> {
        Box::new(Powers {
            xr: [[0.0; LANES]; 2 * KN + 1],
            xi: [[0.0; LANES]; 2 * KN + 1],
            yr: [[0.0; LANES]; KN],
            yi: [[0.0; LANES]; KN],
        })
    }
}

/// [`eval_lanes`] compiled for AVX2 when the CPU has it (one instruction per lane group instead
/// of two SSE2 ones), else for the baseline. The two give the same bits: Rust contracts no
/// multiply-add into an FMA, and the lanes are independent.
fn eval_lanes_best(
    avx2: bool,
    t: &Terms<2>,
    g: &Terms<4>,
    lanes: &[[f32; LANES]; 4],
    pw: &mut Powers,
) -> [f32; LANES] {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        return eval_lanes_avx2_call(t, g, lanes, pw);
    }
    let _ = avx2;
    eval_lanes(t, g, lanes, pw)
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
fn eval_lanes_avx2_call(
    t: &Terms<2>,
    g: &Terms<4>,
    lanes: &[[f32; LANES]; 4],
    pw: &mut Powers,
) -> [f32; LANES] {
    // SAFETY: only called when `has_avx2()` found the feature on this CPU.
    unsafe { eval_lanes_avx2(t, g, lanes, pw) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn eval_lanes_avx2(
    t: &Terms<2>,
    g: &Terms<4>,
    lanes: &[[f32; LANES]; 4],
    pw: &mut Powers,
) -> [f32; LANES] {
    eval_lanes(t, g, lanes, pw)
}

/// `dc + Re Σ C e^{2πi (kx qx + ky qy)} + du · Re Σ ∂C/∂u e^{…} + dv · Re Σ ∂C/∂v e^{…}` for
/// [`LANES`] pixels; `lanes` = qx, qy, du, dv.
#[inline(always)]
fn eval_lanes(
    t: &Terms<2>,
    g: &Terms<4>,
    lanes: &[[f32; LANES]; 4],
    pw: &mut Powers,
) -> [f32; LANES] {
    let kxn = t.kx_max.max(g.kx_max);
    let kyn = t.ky_max.max(g.ky_max);
    let Powers { xr, xi, yr, yi } = pw;
    let ex = cis_lanes(&lanes[0]);
    let ey = cis_lanes(&lanes[1]);
    powers(&ex, kxn, &mut xr[kxn..], &mut xi[kxn..]);
    for k in 1..=kxn {
        xr[kxn - k] = xr[kxn + k];
        xi[kxn - k] = xi[kxn + k].map(|v| -v);
    }
    powers(&ey, kyn, yr, yi);
    let (du, dv) = (&lanes[2], &lanes[3]);
    let mut acc: [f32; LANES] =
        std::array::from_fn(|l| t.dc + t.dc_grad[0] * du[l] + t.dc_grad[1] * dv[l]);
    for &(ky, a, b) in &t.rows {
        let mut ir = [0.0f32; LANES];
        let mut ii = [0.0f32; LANES];
        for j in a..b {
            let idx = (t.kx[j] + kxn as i32) as usize;
            let [cr, ci] = t.c[j];
            let (pr, pi) = (&xr[idx], &xi[idx]);
            for l in 0..LANES {
                ir[l] += cr * pr[l] - ci * pi[l];
                ii[l] += cr * pi[l] + ci * pr[l];
            }
        }
        let (pr, pi) = (&yr[ky], &yi[ky]);
        for l in 0..LANES {
            acc[l] += ir[l] * pr[l] - ii[l] * pi[l];
        }
    }
    for &(ky, a, b) in &g.rows {
        let mut ir = [0.0f32; LANES];
        let mut ii = [0.0f32; LANES];
        for j in a..b {
            let idx = (g.kx[j] + kxn as i32) as usize;
            let [ur, ui, vr, vi] = g.c[j];
            let (pr, pi) = (&xr[idx], &xi[idx]);
            for l in 0..LANES {
                // The coefficient at this pixel's offset from the centre, times e^{2πi kx qx}.
                let (cr, ci) = (ur * du[l] + vr * dv[l], ui * du[l] + vi * dv[l]);
                ir[l] += cr * pr[l] - ci * pi[l];
                ii[l] += cr * pi[l] + ci * pr[l];
            }
        }
        let (pr, pi) = (&yr[ky], &yi[ky]);
        for l in 0..LANES {
            acc[l] += ir[l] * pr[l] - ii[l] * pi[l];
        }
    }
    acc
}

/// `out[k] = z^k` for `k = 0..=n` (real parts in `re`, imaginary in `im`).
#[inline(always)]
fn powers(
    z: &([f32; LANES], [f32; LANES]),
    n: usize,
    re: &mut [[f32; LANES]],
    im: &mut [[f32; LANES]],
) {
    re[0] = [1.0; LANES];
    im[0] = [0.0; LANES];
    for k in 1..=n {
        let (pr, pi) = (re[k - 1], im[k - 1]);
        for l in 0..LANES {
            re[k][l] = pr[l] * z.0[l] - pi[l] * z.1[l];
            im[k][l] = pr[l] * z.1[l] + pi[l] * z.0[l];
        }
    }
}

/// `e^{2πi x}` per lane: the turn is reduced to [−½, ½], a quarter of it evaluated by Taylor
/// polynomials (|θ| ≤ π/4, error < 3·10⁻⁸) and squared twice.
#[inline(always)]
fn cis_lanes(x: &[f32; LANES]) -> ([f32; LANES], [f32; LANES]) {
    let mut c = [0.0f32; LANES];
    let mut s = [0.0f32; LANES];
    for l in 0..LANES {
        // Round to nearest by the 1.5·2²³ trick (|x| ≪ 2²²: q is relative to the tile).
        let r = x[l] - ((x[l] + 12_582_912.0) - 12_582_912.0);
        let t = r * (std::f32::consts::TAU / 4.0);
        let t2 = t * t;
        let mut cl = 1.0
            + t2 * (-1.0 / 2.0
                + t2 * (1.0 / 24.0
                    + t2 * (-1.0 / 720.0 + t2 * (1.0 / 40320.0 - t2 * (1.0 / 3628800.0)))));
        let mut sl = t
            * (1.0
                + t2 * (-1.0 / 6.0
                    + t2 * (1.0 / 120.0 + t2 * (-1.0 / 5040.0 + t2 * (1.0 / 362880.0)))));
        for _ in 0..2 {
            (cl, sl) = (cl * cl - sl * sl, 2.0 * cl * sl);
        }
        c[l] = cl;
        s[l] = sl;
    }
    (c, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testutil::default_setup as setup;

    /// Largest and RMS |fast − reference| of `s` as a fraction of the full well, and the fast
    /// path's timings.
    fn deviation(s: &Setup) -> (f64, f64, SpectralTimings) {
        let (fast, tm) = expected_electrons_timed(s).expect("fast");
        let reference = s.expected_electrons_cpu().expect("reference");
        let (mut max, mut sq) = (0.0f64, 0.0f64);
        for (a, b) in fast.iter().zip(&reference) {
            let d = (*a as f64 - *b as f64).abs() / s.full_well_e;
            max = max.max(d);
            sq += d * d;
        }
        (max, (sq / fast.len() as f64).sqrt(), tm)
    }

    /// [`deviation`] of the default set-up with `extra` keys, and the tile counts.
    fn compare(extra: &[&str]) -> (f64, f64, [u64; 3]) {
        let (max, rms, tm) = deviation(&setup(extra));
        (max, rms, tm.tiles)
    }

    /// The tile kernel agrees with the f64 reference far inside 1 DN (10⁻³ of full scale at
    /// 10 bits) on windows that take every tile class: the screen's interior, its corner, a
    /// strong tilt with distortion, a rolled LED wall, a flat-patterned content and a Quad
    /// Bayer sensor.
    #[test]
    fn matches_reference_on_windows() {
        let cases: [&[&str]; 6] = [
            &["render.window_px=[1888,1384,128,128]"],
            &["render.window_px=[0,0,256,256]", "pose.distance_mm=300"],
            &[
                "render.window_px=[1500,900,128,128]",
                "camera.distortion=[0.05,-0.02,0.001,0.0005,0.0]",
                "pose.yaw_deg=25.0",
                "pose.pitch_deg=-15.0",
                "pose.roll_deg=21.0",
            ],
            &[
                "screen.id=\"S4\"",
                "pose.distance_mm=3300",
                "pose.yaw_deg=-4.0",
                "pose.roll_deg=3.0",
                "render.window_px=[1950,1450,128,128]",
            ],
            &[
                "screen.content=\"checkerboard:64\"",
                "render.window_px=[1900,1400,128,128]",
            ],
            &["camera.id=\"C6\"", "render.window_px=[3900,2900,128,128]"],
        ];
        for extra in cases {
            let (max, rms, tiles) = compare(extra);
            eprintln!("{extra:?}: max {max:.2e}, RMS {rms:.2e} of full well, tiles {tiles:?}");
            assert!(
                max < 2e-5 && rms < 5e-6,
                "{extra:?}: max {max:.2e}, RMS {rms:.2e}"
            );
        }
    }

    /// With hand shake, the pixels handed to the reference (the screen's corner and border, a
    /// strongly tilted and rolled pose) take the time rule sized to [`FALLBACK_TIME_TOL`],
    /// fewer nodes than the reference's own, and the backend stays within its parity bounds
    /// (1e-4 max, 1e-5 RMS of full well) of the reference.
    #[test]
    fn moving_border_pixels_match_reference() {
        // A window on the screen's top-left corner (origin on the mosaic's period), per pose.
        let corner_window = |pose: &[&str], side: u32| -> String {
            let full = setup(pose);
            let t = full.screen.pitch_mm;
            let [sw, sh] = full.screen.resolution_px;
            let corner = nalgebra::Vector3::new(-(sw as f64) * t / 2.0, sh as f64 * t / 2.0, 0.0);
            let [cx, cy] = full.proj.project(corner).expect("corner in view");
            let period = 2.0 * full.cfa_cell as f64;
            let at = |c: f64| ((c - side as f64 / 2.0).max(0.0) / period).floor() * period;
            format!("render.window_px=[{}, {}, {side}, {side}]", at(cx), at(cy))
        };
        let tilted = [
            "pose.yaw_deg=20.0",
            "pose.pitch_deg=-12.0",
            "pose.roll_deg=14.0",
        ];
        let w0 = corner_window(&[], 192);
        let w1 = corner_window(&tilted, 192);
        let cases: [Vec<&str>; 3] = [
            vec![
                w0.as_str(),
                "motion.angular_velocity_deg_per_s=[2.0,-3.0]",
                "sensor.exposure_ms=8.0",
            ],
            // The phone lens's wider PSF damps the fast phase rates: fewer nodes still.
            vec![
                w0.as_str(),
                "optics.lens=\"phone\"",
                "motion.angular_velocity_deg_per_s=[2.0,-3.0]",
                "sensor.exposure_ms=8.0",
            ],
            vec![
                w1.as_str(),
                tilted[0],
                tilted[1],
                tilted[2],
                "motion.angular_velocity_deg_per_s=[1.2,1.2]",
            ],
        ];
        for extra in &cases {
            let s = setup(extra);
            let frame = Frame::new(&s, has_avx2());
            let (rule, own) = (
                frame.time_rule.as_ref().expect("moving").len(),
                s.motion.as_ref().expect("moving").nodes.len(),
            );
            let (max, rms, tm) = deviation(&s);
            eprintln!(
                "{extra:?}: {rule} fallback time nodes ({own} in the reference), general-tile pixels {:?}, max {max:.2e}, RMS {rms:.2e} of full well",
                tm.general_pixels
            );
            assert!(rule < own, "{extra:?}: {rule} vs {own} nodes");
            assert!(tm.general_pixels[1] > 1000, "{:?}", tm.general_pixels);
            assert!(
                max < 1e-4 && rms < 1e-5,
                "{extra:?}: max {max:.2e}, RMS {rms:.2e}"
            );
        }
    }

    /// Checks the fast path against the reference within `(max, rms)` of full well and returns
    /// its number of affine tiles.
    fn affine_check(s: &Setup, label: &str, bound: (f64, f64)) -> u64 {
        let (max, rms, tm) = deviation(s);
        eprintln!(
            "{label}: max {max:.2e}, RMS {rms:.2e}, affine tiles {}",
            tm.affine_tiles
        );
        assert!(
            max < bound.0 && rms < bound.1,
            "{label}: max {max:.2e}, RMS {rms:.2e}"
        );
        tm.affine_tiles
    }

    /// The default set-up tilted (yaw 9°) and rolled (17°) over a gradient window whose drive is
    /// replaced by a synthetic ramp of `slope` per screen pixel, sloped in x and y, with `extra`
    /// keys.
    fn tilted_ramp(slope: f64, extra: &[&str]) -> Setup {
        let mut keys = vec![
            "screen.content=\"gradient\"",
            "pose.roll_deg=17.0",
            "pose.yaw_deg=9.0",
            "render.window_px=[1900,1400,128,128]",
        ];
        keys.extend_from_slice(extra);
        let mut s = setup(&keys);
        let [w, h] = s.screen.resolution_px.map(|v| v as usize);
        let drive: Vec<[f32; 3]> = (0..w * h)
            .map(|n| {
                let (i, j) = ((n % w) as f64 - 960.0, (n / w) as f64 - 540.0);
                [
                    0.5 + slope * (1.0 * i - 0.5 * j),
                    0.6 + slope * (-0.75 * i + 0.6 * j),
                    0.4 + slope * (0.5 * i + 1.0 * j),
                ]
                .map(|v| v as f32)
            })
            .collect();
        s.screen.set_drive(Some(drive));
        s
    }

    /// Under hand shake, smooth content keeps the harmonics of its affine drive (each node's
    /// coefficient times the motion OTF, the anchor's with the change along the blur) and the
    /// backend stays within its parity bounds of the reference's time rule: the gradient
    /// content, and tilted and rolled with a synthetic ramp sloped in x and y.
    #[test]
    fn moving_affine_drive_matches_reference() {
        let bound = (1e-4, 1e-5);
        for shake in ["[1.2,1.2]", "[4.0,-6.0]"] {
            let w = format!("motion.angular_velocity_deg_per_s={shake}");
            let s = setup(&[
                "screen.content=\"gradient\"",
                "render.window_px=[1900,1400,128,128]",
                w.as_str(),
            ]);
            assert!(affine_check(&s, &format!("gradient, shake {shake}"), bound) > 200);
            let s = tilted_ramp(5e-3, &[w.as_str()]);
            assert!(affine_check(&s, &format!("steep ramp, shake {shake}"), bound) > 100);
        }
    }

    /// Smooth content goes to the harmonics of its affine drive and agrees with the reference
    /// as closely as flat content: the built-in gradient (sRGB-decoded ramp, its curvature within
    /// [`AFFINE_CUT`] over a tile's reach), and, tilted and rolled, a synthetic ramp five times
    /// steeper than the gradient's steepest part and sloped in y too, so that every term of the
    /// affine expansion (drive at the pixel, blur moment, aperture moment, subpixel moment)
    /// carries weight. Four times steeper again, the tiles' coefficients bend too much for the
    /// linear model and the curvature gate sends every tile to the reference.
    #[test]
    fn affine_drive_matches_reference() {
        let bound = (2e-5, 5e-6);
        let gradient = &[
            "screen.content=\"gradient\"",
            "render.window_px=[1900,1400,128,128]",
        ];
        assert_eq!(affine_check(&setup(gradient), "gradient", bound), 256);
        assert!(affine_check(&tilted_ramp(5e-3, &[]), "steep ramp", bound) > 150);
        assert_eq!(
            affine_check(&tilted_ramp(2e-2, &[]), "steeper ramp", bound),
            0
        );
    }

    /// The AVX2 and baseline evaluations give the same bits (no FMA contraction, independent
    /// lanes), so a photo does not depend on the CPU it was rendered on.
    #[test]
    fn avx2_and_baseline_agree_bit_for_bit() {
        if !has_avx2() {
            eprintln!("SKIPPED: this CPU has no AVX2");
            return;
        }
        let s = setup(&["render.window_px=[1500,900,128,128]", "pose.roll_deg=21.0"]);
        let (a, _) = integrate(&s, false).expect("baseline");
        let (b, _) = integrate(&s, true).expect("avx2");
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    /// The vector `sincos` is accurate to a few f32 ulps over whole turns.
    #[test]
    fn cis_lanes_is_accurate() {
        let mut worst = 0.0f64;
        for i in 0..10_000 {
            let x: [f32; LANES] = std::array::from_fn(|l| (i * LANES + l) as f32 * 7.3e-4 - 29.0);
            let (c, s) = cis_lanes(&x);
            for l in 0..LANES {
                let a = std::f64::consts::TAU * x[l] as f64;
                worst = worst.max(
                    (c[l] as f64 - a.cos())
                        .abs()
                        .max((s[l] as f64 - a.sin()).abs()),
                );
            }
        }
        assert!(worst < 2e-6, "worst error {worst:.2e}");
    }
}
