// GPU twin of `Setup::expected_electrons_cpu` (crates/moire-render/src/sensor.rs), in f32.
//
// One invocation per delivered pixel of a band of rows. The CPU prepares, in f64, per 8×8-pixel
// tile: an integer cell origin and, at a 3×3 grid of nodes over the tile, the footprint's cell
// coordinates relative to that origin, the Jacobian (cells/px), the PSF σ of each primary and the
// relative illumination. The kernel interpolates them biquadratically (Lagrange), so it only
// handles small local numbers; the raster phase never loses precision in f32.
//
// Same method as the CPU: with a PSF (σ > 0) the subpixel raster blurred by the pulled-back
// Gaussian (diagonal of σ² J Jᵀ) is a sum of erf-step products, integrated over the aperture by
// an n × n Gauss–Legendre rule; where the drive is locally one value it separates per axis, and
// away from the screen border each axis is the closed-form Fourier series of its 1-periodic
// blurred subpixel row (`prim_setup`, `sep_block`; erf steps near the border and for tiny σ).
// Without a PSF the aperture integral is exact: the area of
// (aperture parallelogram ∩ subpixel rectangle), summed over cells with the drive as weight.
// That area is computed with Green's theorem:
// area(P ∩ R) = |∮_{∂P} (clamp(x, x0, x1) − x0) · 1[y0 ≤ y ≤ y1] dy|, edge by edge, in closed
// form and branch-free (no clipping arrays: SIMD-friendly on lavapipe).
//
// No f64 anywhere (lavapipe's f64 transcendentals are broken, PHYSICS.md §3).
//
// Specialisation. Lavapipe (gallivm) runs every branch of a shader under a lane mask, so code
// that no pixel takes still costs every pixel. The host therefore builds one pipeline per
// variant with the pipeline-overridable constants below (naga substitutes them and the driver
// folds the dead branches away), and dispatches one workgroup per 8×8 tile from a list of tile
// indices per class: the CPU classifies each tile conservatively (f64, margins) as "zero" (every
// blur or aperture reach off the screen: cleared, no dispatch), "Fourier only" (FOURIER_ONLY:
// every primary separable with both axes on the Fourier series) or "general" (everything else,
// with HAS_PSF / HAS_BOX saying which of the PSF and exact-box paths the class needs).

struct Params {
    // window width, first row of this band (window-relative), rows in this band, tiles across
    win: vec4<u32>,
    // screen width, screen height (cells), uniform-drive flag, number of Gauss–Legendre aperture nodes
    screen: vec4<i32>,
    // CFA colour of 2×2 block position (c, r): index r * 2 + c
    cfa: vec4<u32>,
    // CFA cell side (px), window x0, window y0 (full image), exposure time nodes (MOTION)
    cfa2: vec4<u32>,
    // uniform drive r, g, b; electrons per unit
    uni: vec4<f32>,
    // half aperture (px), aperture side² (px²), aperture side (px)
    aper: vec4<f32>,
    // subpixel rectangle per primary: x0, y0, x1, y1 (cell units)
    rects: array<vec4<f32>, 3>,
    // subpixel rectangle areas
    rect_area: vec4<f32>,
    // crosstalk row per filter colour k: response to primaries 0..2
    xtalk: array<vec4<f32>, 3>,
    // Gauss–Legendre nodes on [−1/2, 1/2]: (t, w)
    nodes: array<vec4<f32>, 16>,
    // Fourier path: per primary p and axis a (x 0, y 1), the harmonic amplitudes 2 sin(πkw)/(πk)
    // of the subpixel width w, k = 1..K_MAX, at flat index (p * 2 + a) * K_MAX + k − 1
    harm: array<vec4<f32>, 36>,
    // per primary: e^{−2πi c} of the subpixel centre c along x (cos, sin) and along y (cos, sin)
    rot: array<vec4<f32>, 3>,
    // tile list: Fourier-only tiles, general tiles (they follow the Fourier ones), unused ×2
    list: vec4<u32>,
    // camera motion (MOTION): per exposure time node (cfa2.w of them), the pixel offset
    // (Δu, Δv) at which the tile's mid-exposure footprint gives the node's sample point, and its
    // weight
    motion: array<vec4<f32>, 64>,
}

// Per-tile record, TILE_STRIDE floats:
//   [0] origin cell i (i32 bits), [1] origin cell j (i32 bits), [2] node spacing x (px), [3] node spacing y (px)
//   [4 + 10 k ..] node k = 3 * b + a (a along x, b along y):
//       q0, q1 (relative to the origin), j00, j01, j10, j11, σ_R, σ_G, σ_B, relative illumination
const TILE: u32 = 8u;
const TILE_STRIDE: u32 = 96u;

// Every pixel of the dispatch is separable with both axes on the Fourier series (mode 1,
// kx, ky ≥ 0, for every primary): no erf steps, no box integral.
override FOURIER_ONLY: bool = false;
// Uniform content: the drive buffer is a dummy, the drive is P.uni.
override UNIFORM: bool = false;
// Some pixel of the dispatch has σ > 0 (PSF paths) / σ ≤ 0 (exact box integral).
override HAS_PSF: bool = true;
override HAS_BOX: bool = true;
// Gauss–Legendre aperture nodes per axis (P.screen.w).
override N_NODES: u32 = 4u;
// The camera moves during the exposure: each pixel is the weighted sum of its still values at
// the exposure's time nodes (P.motion), the footprint interpolated at each node's offset.
override MOTION: bool = false;
// Largest number of exposure time nodes (P.motion).
const MAX_TIME: u32 = 64u;
// Workgroups per row of a dispatch: tile list entry = workgroup_id.y * LIST_STRIDE + workgroup_id.x.
const LIST_STRIDE: u32 = 32768u;

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> tiles: array<f32>;
// Per-cell linear drive r, g, b (row-major from the top-left); a single dummy entry when uniform.
@group(0) @binding(2) var<storage, read> drive: array<f32>;
@group(0) @binding(3) var<storage, read_write> out_e: array<f32>;
// Tile indices (within the band) of the dispatched classes, see P.list.
@group(0) @binding(4) var<storage, read> tile_list: array<u32>;

fn lagrange(t: f32) -> vec3<f32> {
    return vec3<f32>(0.5 * t * (t - 1.0), 1.0 - t * t, 0.5 * t * (t + 1.0));
}

fn drive_at(i: i32, j: i32, p: u32) -> f32 {
    if (i < 0 || j < 0 || i >= P.screen.x || j >= P.screen.y) {
        return 0.0;
    }
    if (UNIFORM) {
        return P.uni[p];
    }
    return drive[(u32(j) * u32(P.screen.x) + u32(i)) * 3u + p];
}

// Mean of h(x) = clamp(x, x0, x1) − x0 along a segment whose x runs linearly from a to b.
fn mean_h(a: f32, b: f32, x0: f32, x1: f32) -> f32 {
    let lo = min(a, b);
    let hi = max(a, b);
    let d = hi - lo;
    let cl = clamp(lo, x0, x1);
    let ch = clamp(hi, x0, x1);
    let above = max(hi - max(lo, x1), 0.0);
    let m = ((ch - cl) * (0.5 * (cl + ch) - x0) + (x1 - x0) * above) / max(d, 1e-30);
    return select(clamp(lo, x0, x1) - x0, m, d > 0.0);
}

// Abramowitz & Stegun 7.1.26 (|error| ≤ 1.5e-7), odd-extended.
fn erf_f32(x: f32) -> f32 {
    let z = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * z);
    let poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
    let r = 1.0 - poly * exp(-z * z);
    return select(-r, r, x >= 0.0);
}

// Gaussian-blurred box [lo, hi] at t: ½ (erf((hi − t) k) − erf((lo − t) k)), k = 1/(√2 s).
fn step(lo: f32, hi: f32, t: f32, k: f32) -> f32 {
    return 0.5 * (erf_f32((hi - t) * k) - erf_f32((lo - t) * k));
}

const MAX_CACHE: i32 = 48;

// Fourier path (the CPU's `Harmonics`): highest harmonic, and the cut exp(−2π²σ²k²) < e^−20.7.
const K_MAX: i32 = 24;
const FOURIER_CUT: f32 = 20.7;
const TWO_PI_SQ: f32 = 19.7392088;
const TAU: f32 = 6.28318531;
// Erf steps beyond this many σ are dropped: the fast reach (aperture.rs FAST_REACH_SIGMAS), whose
// tail Q(5) = 2.9e-7 per side is of the order of one f32 erf evaluation's error.
const REACH: f32 = 5.0;

// e^{2πi x} as (cos, sin), reduced to one turn first.
fn cis_turns(x: f32) -> vec2<f32> {
    let r = TAU * (x - round(x));
    return vec2<f32>(cos(r), sin(r));
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// Harmonics needed for a blur of s cells; −1 when more than K_MAX.
fn fourier_terms(s: f32) -> i32 {
    let k = sqrt(FOURIER_CUT / (TWO_PI_SQ * s * s));
    return select(-1, i32(k), k <= f32(K_MAX));
}

// Σ_i step(i + lo, i + hi; t) over the cells of the screen within reach (i relative to the
// origin, on screen when −o ≤ i ≤ n − 1 − o).
fn clamped_step_sum(t: f32, s: f32, lo: f32, hi: f32, o: i32, n: i32) -> f32 {
    let reach = REACH * s;
    let i0 = max(i32(floor(t - reach - hi)), -o);
    let i1 = min(i32(floor(t + reach - lo)), n - 1 - o);
    let k = 0.70710678 / s;
    var sum = 0.0;
    for (var i = i0; i <= i1; i++) {
        sum += step(f32(i) + lo, f32(i) + hi, t, k);
    }
    return sum;
}

// Σ_cells drive · (Gaussian-blurred subpixel rectangle)(c), c relative to the cell origin (oi, oj).
fn blurred_raster(c: vec2<f32>, sx: f32, sy: f32, rect: vec4<f32>, p: u32, oi: i32, oj: i32) -> f32 {
    let reach_x = REACH * sx;
    let reach_y = REACH * sy;
    var i0 = i32(floor(c.x - reach_x - rect.z));
    var i1 = i32(floor(c.x + reach_x - rect.x));
    var j0 = i32(floor(c.y - reach_y - rect.w));
    var j1 = i32(floor(c.y + reach_y - rect.y));
    // Outside the active area the drive is zero.
    i0 = max(i0, -oi);
    i1 = min(i1, P.screen.x - 1 - oi);
    j0 = max(j0, -oj);
    j1 = min(j1, P.screen.y - 1 - oj);
    let kx = 0.70710678 / sx;
    let ky = 0.70710678 / sy;
    if (UNIFORM) {
        // Uniform drive: the double sum separates.
        var sum_x = 0.0;
        for (var i = i0; i <= i1; i++) {
            sum_x += step(f32(i) + rect.x, f32(i) + rect.z, c.x, kx);
        }
        var sum_y = 0.0;
        for (var j = j0; j <= j1; j++) {
            sum_y += step(f32(j) + rect.y, f32(j) + rect.w, c.y, ky);
        }
        return P.uni[p] * sum_x * sum_y;
    }
    var hx: array<f32, 48>;
    let cached = i1 - i0 < MAX_CACHE;
    if (cached) {
        for (var i = i0; i <= i1; i++) {
            hx[i - i0] = step(f32(i) + rect.x, f32(i) + rect.z, c.x, kx);
        }
    }
    var acc = 0.0;
    for (var j = j0; j <= j1; j++) {
        let vy = step(f32(j) + rect.y, f32(j) + rect.w, c.y, ky);
        if (vy == 0.0) {
            continue;
        }
        let row = u32(oj + j) * u32(P.screen.x);
        for (var i = i0; i <= i1; i++) {
            let d = drive[(row + u32(oi + i)) * 3u + p];
            if (d != 0.0) {
                var vx: f32;
                if (cached) {
                    vx = hx[i - i0];
                } else {
                    vx = step(f32(i) + rect.x, f32(i) + rect.z, c.x, kx);
                }
                acc += d * vx * vy;
            }
        }
    }
    return acc;
}

// Per primary, what the PSF aperture rule needs (the CPU's `Setup::psf_aperture`): where the
// drive is one value d over every cell any node's blur reaches (solid content up to the screen
// border), the raster separates into d · Sx · Sy (mode 1), each axis from the Fourier series of
// the 1-periodic S(t) = Σ_i step(i + x0, i + x1; t, σ) away from the border while at most K_MAX
// harmonics are needed (kx, ky ≥ 0), else from the erf steps clamped to the screen (−1);
// otherwise (mode 2) the erf double sum node by node. Mode 0: no PSF.
struct Prim {
    mode: i32,
    kx: i32,
    ky: i32,
    d: f32,
    s: vec2<f32>,
    // e^{2πi (q − c)} along x (xy) and y (zw)
    z: vec4<f32>,
    // Clenshaw's descending damping factors: exp(−βK²), exp(β(2K − 1)), exp(−2β), β = 2π²σ²
    gx: vec3<f32>,
    gy: vec3<f32>,
}

fn damping(s: f32, k: i32) -> vec3<f32> {
    let beta = TWO_PI_SQ * s * s;
    let kf = f32(k);
    return vec3<f32>(exp(-beta * kf * kf), exp(beta * (2.0 * kf - 1.0)), exp(-2.0 * beta));
}

fn prim_setup(p: u32, q: vec2<f32>, jm: vec4<f32>, sigma: f32, oi: i32, oj: i32) -> Prim {
    var pr: Prim;
    pr.kx = -1;
    pr.ky = -1;
    if (!FOURIER_ONLY && sigma <= 0.0) {
        pr.mode = 0;
        return pr;
    }
    let rect = P.rects[p];
    // PSF pulled back to the screen: diagonal of σ² J Jᵀ (cells).
    pr.s = sigma * vec2<f32>(sqrt(jm.x * jm.x + jm.y * jm.y), sqrt(jm.z * jm.z + jm.w * jm.w));
    // Cells the erf sum of any node can touch, and whether they all lie on the screen.
    let tm = P.aper.z * abs(P.nodes[0].x);
    let bx = tm * (abs(jm.x) + abs(jm.y));
    let by = tm * (abs(jm.z) + abs(jm.w));
    let i0 = i32(floor(q.x - bx - REACH * pr.s.x - rect.z));
    let i1 = i32(floor(q.x + bx + REACH * pr.s.x - rect.x));
    let j0 = i32(floor(q.y - by - REACH * pr.s.y - rect.w));
    let j1 = i32(floor(q.y + by + REACH * pr.s.y - rect.y));
    let in_x = i0 >= -oi && i1 <= P.screen.x - 1 - oi;
    let in_y = j0 >= -oj && j1 <= P.screen.y - 1 - oj;
    pr.mode = 2;
    if (UNIFORM) {
        pr.d = P.uni[p];
        pr.mode = 1;
    } else if (FOURIER_ONLY) {
        // The host checked that the drive is one value over the reach of every pixel.
        pr.d = drive[(u32(oj + j0) * u32(P.screen.x) + u32(oi + i0)) * 3u + p];
        pr.mode = 1;
    } else if (in_x && in_y) {
        // Patterned content: separable where it is locally one value.
        pr.d = drive[(u32(oj + j0) * u32(P.screen.x) + u32(oi + i0)) * 3u + p];
        pr.mode = 1;
        for (var j = j0; j <= j1 && pr.mode == 1; j++) {
            let row = u32(oj + j) * u32(P.screen.x);
            for (var i = i0; i <= i1; i++) {
                if (drive[(row + u32(oi + i)) * 3u + p] != pr.d) {
                    pr.mode = 2;
                    break;
                }
            }
        }
    }
    if (FOURIER_ONLY || pr.mode == 1) {
        if (FOURIER_ONLY || in_x) {
            pr.kx = fourier_terms(pr.s.x);
        }
        if (FOURIER_ONLY || in_y) {
            pr.ky = fourier_terms(pr.s.y);
        }
        pr.gx = damping(pr.s.x, pr.kx);
        pr.gy = damping(pr.s.y, pr.ky);
        let rot = P.rot[p];
        pr.z = vec4<f32>(cmul(cis_turns(q.x), rot.xy), cmul(cis_turns(q.y), rot.zw));
    }
    return pr;
}

// 16 aperture nodes at a time, node m0 + 4c + r in column c, row r (padding: weight 0).
struct NodeBlock {
    w: mat4x4<f32>,
    du: mat4x4<f32>,
    dv: mat4x4<f32>,
    // e^{2πi (J[·][0] du + J[·][1] dv)}: x axis real, imaginary; y axis real, imaginary
    xr: mat4x4<f32>,
    xi: mat4x4<f32>,
    yr: mat4x4<f32>,
    yi: mat4x4<f32>,
}

fn node_block(m0: u32, n: u32, jm: vec4<f32>) -> NodeBlock {
    if (N_NODES == 4u) {
        return node_block4(jm);
    }
    var nb: NodeBlock;
    let a_px = P.aper.z;
    for (var c = 0u; c < 4u; c++) {
        let m = vec4<u32>(m0 + 4u * c) + vec4<u32>(0u, 1u, 2u, 3u);
        let u = m % n;
        let v = m / n;
        let valid = m < vec4<u32>(n * n);
        let n0 = P.nodes[u.x];
        let n1 = P.nodes[u.y];
        let n2 = P.nodes[u.z];
        let n3 = P.nodes[u.w];
        let v0 = P.nodes[min(v.x, 15u)];
        let v1 = P.nodes[min(v.y, 15u)];
        let v2 = P.nodes[min(v.z, 15u)];
        let v3 = P.nodes[min(v.w, 15u)];
        let du = a_px * vec4<f32>(n0.x, n1.x, n2.x, n3.x);
        let dv = a_px * vec4<f32>(v0.x, v1.x, v2.x, v3.x);
        nb.w[c] = select(vec4<f32>(0.0), vec4<f32>(n0.y * v0.y, n1.y * v1.y, n2.y * v2.y, n3.y * v3.y), valid);
        nb.du[c] = du;
        nb.dv[c] = dv;
        let tx = jm.x * du + jm.y * dv;
        let ty = jm.z * du + jm.w * dv;
        let ax = TAU * (tx - round(tx));
        let ay = TAU * (ty - round(ty));
        nb.xr[c] = cos(ax);
        nb.xi[c] = sin(ax);
        nb.yr[c] = cos(ay);
        nb.yi[c] = sin(ay);
    }
    return nb;
}

// The 4 × 4 rule (the default) in one block: column c is node row v = c, row r is u = r. The
// phase of node (u, v) along an axis is e^{2πi J[ax][0] a t_u} · e^{2πi J[ax][1] a t_v} (the
// CPU's `NodePhases`), and t₃ = −t₀, t₂ = −t₁: 8 sincos per pixel instead of 32.
fn node_block4(jm: vec4<f32>) -> NodeBlock {
    var nb: NodeBlock;
    let a_px = P.aper.z;
    let t = a_px * vec4<f32>(P.nodes[0].x, P.nodes[1].x, P.nodes[2].x, P.nodes[3].x);
    let wt = vec4<f32>(P.nodes[0].y, P.nodes[1].y, P.nodes[2].y, P.nodes[3].y);
    let t0 = t.x;
    let t1 = t.y;
    // Per axis: factors of u (vector over u) and of v (one complex number per v).
    let xa0 = cis_turns(jm.x * t0);
    let xa1 = cis_turns(jm.x * t1);
    let ya0 = cis_turns(jm.z * t0);
    let ya1 = cis_turns(jm.z * t1);
    let xar = vec4<f32>(xa0.x, xa1.x, xa1.x, xa0.x);
    let xai = vec4<f32>(xa0.y, xa1.y, -xa1.y, -xa0.y);
    let yar = vec4<f32>(ya0.x, ya1.x, ya1.x, ya0.x);
    let yai = vec4<f32>(ya0.y, ya1.y, -ya1.y, -ya0.y);
    let xb0 = cis_turns(jm.y * t0);
    let xb1 = cis_turns(jm.y * t1);
    let yb0 = cis_turns(jm.w * t0);
    let yb1 = cis_turns(jm.w * t1);
    let xb = array<vec2<f32>, 4>(xb0, xb1, vec2<f32>(xb1.x, -xb1.y), vec2<f32>(xb0.x, -xb0.y));
    let yb = array<vec2<f32>, 4>(yb0, yb1, vec2<f32>(yb1.x, -yb1.y), vec2<f32>(yb0.x, -yb0.y));
    nb.w = mat4x4<f32>(wt * wt.x, wt * wt.y, wt * wt.z, wt * wt.w);
    nb.du = mat4x4<f32>(t, t, t, t);
    nb.dv = mat4x4<f32>(vec4<f32>(t.x), vec4<f32>(t.y), vec4<f32>(t.z), vec4<f32>(t.w));
    let x0 = xb[0];
    let x1 = xb[1];
    let x2 = xb[2];
    let x3 = xb[3];
    let y0 = yb[0];
    let y1 = yb[1];
    let y2 = yb[2];
    let y3 = yb[3];
    nb.xr = mat4x4<f32>(xar * x0.x - xai * x0.y, xar * x1.x - xai * x1.y, xar * x2.x - xai * x2.y, xar * x3.x - xai * x3.y);
    nb.xi = mat4x4<f32>(xar * x0.y + xai * x0.x, xar * x1.y + xai * x1.x, xar * x2.y + xai * x2.x, xar * x3.y + xai * x3.x);
    nb.yr = mat4x4<f32>(yar * y0.x - yai * y0.y, yar * y1.x - yai * y1.y, yar * y2.x - yai * y2.y, yar * y3.x - yai * y3.y);
    nb.yi = mat4x4<f32>(yar * y0.y + yai * y0.x, yar * y1.y + yai * y1.x, yar * y2.y + yai * y2.x, yar * y3.y + yai * y3.x);
    return nb;
}

// w + Σ_{k=1..terms} c_k T_k(x) for 16 nodes (Clenshaw), c_k = amplitude_k · exp(−βk²) generated
// downwards from g = (exp(−βK²), exp(β(2K − 1)), exp(−2β)).
fn clenshaw16(base: u32, terms: i32, g: vec3<f32>, w: f32, x: mat4x4<f32>) -> mat4x4<f32> {
    var b1 = mat4x4<f32>();
    var b2 = mat4x4<f32>();
    let x2 = 2.0 * x;
    var gk = g.x;
    var r = g.y;
    for (var k = terms; k >= 1; k--) {
        let idx = base + u32(k - 1);
        let c = vec4<f32>(P.harm[idx / 4u][idx % 4u] * gk);
        gk *= r;
        r *= g.z;
        let b00 = c + x2[0] * b1[0] - b2[0];
        let b01 = c + x2[1] * b1[1] - b2[1];
        let b02 = c + x2[2] * b1[2] - b2[2];
        let b03 = c + x2[3] * b1[3] - b2[3];
        b2 = b1;
        b1 = mat4x4<f32>(b00, b01, b02, b03);
    }
    let wv = vec4<f32>(w);
    return mat4x4<f32>(wv + x[0] * b1[0] - b2[0], wv + x[1] * b1[1] - b2[1],
                       wv + x[2] * b1[2] - b2[2], wv + x[3] * b1[3] - b2[3]);
}

// One block's contribution Σ w · Sx · Sy of a separable primary (without d).
fn sep_block(pr: Prim, p: u32, nb: NodeBlock, q: vec2<f32>, jm: vec4<f32>, oi: i32, oj: i32) -> f32 {
    let rect = P.rects[p];
    var vx: mat4x4<f32>;
    var vy: mat4x4<f32>;
    if (FOURIER_ONLY || pr.kx >= 0) {
        // cos θ = Re(z · e^{2πi(...)})
        let x = mat4x4<f32>(pr.z.x * nb.xr[0] - pr.z.y * nb.xi[0], pr.z.x * nb.xr[1] - pr.z.y * nb.xi[1],
                            pr.z.x * nb.xr[2] - pr.z.y * nb.xi[2], pr.z.x * nb.xr[3] - pr.z.y * nb.xi[3]);
        vx = clenshaw16(p * 2u * u32(K_MAX), pr.kx, pr.gx, rect.z - rect.x, x);
    } else {
        for (var l = 0u; l < 16u; l++) {
            let c = l / 4u;
            let r = l % 4u;
            if (nb.w[c][r] != 0.0) {
                let t = q.x + jm.x * nb.du[c][r] + jm.y * nb.dv[c][r];
                vx[c][r] = clamped_step_sum(t, pr.s.x, rect.x, rect.z, oi, P.screen.x);
            }
        }
    }
    if (FOURIER_ONLY || pr.ky >= 0) {
        let y = mat4x4<f32>(pr.z.z * nb.yr[0] - pr.z.w * nb.yi[0], pr.z.z * nb.yr[1] - pr.z.w * nb.yi[1],
                            pr.z.z * nb.yr[2] - pr.z.w * nb.yi[2], pr.z.z * nb.yr[3] - pr.z.w * nb.yi[3]);
        vy = clenshaw16((p * 2u + 1u) * u32(K_MAX), pr.ky, pr.gy, rect.w - rect.y, y);
    } else {
        for (var l = 0u; l < 16u; l++) {
            let c = l / 4u;
            let r = l % 4u;
            if (nb.w[c][r] != 0.0) {
                let t = q.y + jm.z * nb.du[c][r] + jm.w * nb.dv[c][r];
                vy[c][r] = clamped_step_sum(t, pr.s.y, rect.y, rect.w, oj, P.screen.y);
            }
        }
    }
    return dot(nb.w[0], vx[0] * vy[0]) + dot(nb.w[1], vx[1] * vy[1])
        + dot(nb.w[2], vx[2] * vy[2]) + dot(nb.w[3], vx[3] * vy[3]);
}

// The erf double sum node by node (mode 2).
fn general_aperture(q: vec2<f32>, jm: vec4<f32>, s: vec2<f32>, p: u32, oi: i32, oj: i32) -> f32 {
    let n = N_NODES;
    let a_px = P.aper.z;
    var acc = 0.0;
    for (var iv = 0u; iv < n; iv++) {
        let nv = P.nodes[iv];
        for (var iu = 0u; iu < n; iu++) {
            let nu = P.nodes[iu];
            let du = a_px * nu.x;
            let dv = a_px * nv.x;
            let c = q + vec2<f32>(jm.x * du + jm.y * dv, jm.z * du + jm.w * dv);
            acc += nu.y * nv.y * blurred_raster(c, s.x, s.y, P.rects[p], p, oi, oj);
        }
    }
    return acc;
}

// Exact Σ_cells drive · area(aperture parallelogram ∩ subpixel rectangle) for the parallelogram
// centred at c (relative to the cell origin (oi, oj)) with half-edges ex, ey.
fn box_integral(c0: vec2<f32>, ex: vec2<f32>, ey: vec2<f32>, rx: f32, ry: f32, rect: vec4<f32>, p: u32, oi: i32, oj: i32) -> f32 {
    let o = floor(c0);
    let l = c0 - o;
    let v0 = l - ex - ey;
    let v1 = l + ex - ey;
    let v2 = l + ex + ey;
    let v3 = l - ex + ey;
    // Cells whose rectangle can meet the bounding box (the CPU's culling).
    let i_lo = i32(floor(l.x - rx - rect.z)) + 1;
    let i_hi = i32(ceil(l.x + rx - rect.x)) - 1;
    let j_lo = i32(floor(l.y - ry - rect.w)) + 1;
    let j_hi = i32(ceil(l.y + ry - rect.y)) - 1;
    let ci = oi + i32(o.x);
    let cj = oj + i32(o.y);
    var box = 0.0;
    for (var j = j_lo; j <= j_hi; j++) {
        let y0 = f32(j) + rect.y;
        let y1 = f32(j) + rect.w;
        // Clip the four edges to the band y0 ≤ y ≤ y1 once per row.
        var sa: vec4<f32>;
        var sb: vec4<f32>;
        var sdy: vec4<f32>;
        for (var e = 0u; e < 4u; e++) {
            var A: vec2<f32>;
            var B: vec2<f32>;
            switch e {
                case 0u: { A = v0; B = v1; }
                case 1u: { A = v1; B = v2; }
                case 2u: { A = v2; B = v3; }
                default: { A = v3; B = v0; }
            }
            let d = B - A;
            let inv = select(0.0, 1.0 / d.y, d.y != 0.0);
            let ya = clamp(A.y, y0, y1);
            let yb = clamp(B.y, y0, y1);
            sa[e] = A.x + (ya - A.y) * inv * d.x;
            sb[e] = A.x + (yb - A.y) * inv * d.x;
            sdy[e] = yb - ya;
        }
        if (all(sdy == vec4<f32>(0.0))) {
            continue;
        }
        for (var i = i_lo; i <= i_hi; i++) {
            let dr = drive_at(ci + i, cj + j, p);
            if (dr == 0.0) {
                continue;
            }
            let x0 = f32(i) + rect.x;
            let x1 = f32(i) + rect.z;
            let s = sdy[0] * mean_h(sa[0], sb[0], x0, x1)
                + sdy[1] * mean_h(sa[1], sb[1], x0, x1)
                + sdy[2] * mean_h(sa[2], sb[2], x0, x1)
                + sdy[3] * mean_h(sa[3], sb[3], x0, x1);
            box += dr * abs(s);
        }
    }
    return box;
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    // This workgroup's tile: entry g of the class's tile list.
    let g = wg.y * LIST_STRIDE + wg.x;
    var count = P.list.y;
    var first = P.list.x;
    if (FOURIER_ONLY) {
        count = P.list.x;
        first = 0u;
    }
    if (g >= count) {
        return;
    }
    let tile = tile_list[first + g];
    let tx = tile % P.win.w;
    let ty = tile / P.win.w;
    let px = tx * TILE + lid.x;
    let row = ty * TILE + lid.y;
    if (px >= P.win.x || row >= P.win.z) {
        return;
    }
    let py = P.win.y + row;
    // Tiles of this band are indexed from the band's first tile row.
    let base = tile * TILE_STRIDE;
    let oi = bitcast<i32>(tiles[base]);
    let oj = bitcast<i32>(tiles[base + 1u]);
    let mx = tiles[base + 2u];
    let my = tiles[base + 3u];
    let gx = P.cfa2.y + px;
    let gy = P.cfa2.z + py;
    let cell = P.cfa2.x;
    let k = P.cfa[((gy / cell) & 1u) * 2u + ((gx / cell) & 1u)];
    let u = f32(lid.x);
    let v = f32(lid.y);
    if (MOTION) {
        var e = 0.0;
        for (var m = 0u; m < min(P.cfa2.w, MAX_TIME); m++) {
            let o = P.motion[m];
            e += o.z * pixel_e(base, u + o.x, v + o.y, u, v, mx, my, oi, oj, k);
        }
        out_e[row * P.win.x + px] = e;
    } else {
        out_e[row * P.win.x + px] = pixel_e(base, u, v, u, v, mx, my, oi, oj, k);
    }
}

// Expected electrons of the still pixel whose footprint is the tile's interpolant at
// tile-local pixel position (u, v), seen through filter colour k; with MOTION the relative
// illumination is that of the pixel's own position (ru, rv) (it stays with the sensor).
fn pixel_e(base: u32, u: f32, v: f32, ru: f32, rv: f32, mx: f32, my: f32, oi: i32, oj: i32, k: u32) -> f32 {
    let wx = lagrange((u - mx) / mx);
    let wy = lagrange((v - my) / my);

    // Interpolated footprint (vector accumulators: no dynamically indexed private arrays,
    // which lavapipe lowers to per-lane memory traffic).
    var f0 = vec4<f32>(0.0); // q0, q1, j00, j01
    var f1 = vec4<f32>(0.0); // j10, j11, σ_R, σ_G
    var f2 = vec2<f32>(0.0); // σ_B, relative illumination
    for (var b = 0u; b < 3u; b++) {
        for (var a = 0u; a < 3u; a++) {
            let w = wx[a] * wy[b];
            let nb = base + 4u + (b * 3u + a) * 10u;
            f0 += w * vec4<f32>(tiles[nb], tiles[nb + 1u], tiles[nb + 2u], tiles[nb + 3u]);
            f1 += w * vec4<f32>(tiles[nb + 4u], tiles[nb + 5u], tiles[nb + 6u], tiles[nb + 7u]);
            f2 += w * vec2<f32>(tiles[nb + 8u], tiles[nb + 9u]);
        }
    }
    let q = f0.xy;
    let j00 = f0.z;
    let j01 = f0.w;
    let j10 = f1.x;
    let j11 = f1.y;
    let sig = vec3<f32>(f1.z, f1.w, f2.x);
    var ri = f2.y;
    if (MOTION) {
        let rx = lagrange((ru - mx) / mx);
        let ry = lagrange((rv - my) / my);
        ri = 0.0;
        for (var b = 0u; b < 3u; b++) {
            for (var a = 0u; a < 3u; a++) {
                ri += rx[a] * ry[b] * tiles[base + 4u + (b * 3u + a) * 10u + 9u];
            }
        }
    }
    let jm = vec4<f32>(j00, j01, j10, j11);

    var prim = vec3<f32>(0.0);
    if (FOURIER_ONLY) {
        let pr0 = prim_setup(0u, q, jm, sig.x, oi, oj);
        let pr1 = prim_setup(1u, q, jm, sig.y, oi, oj);
        let pr2 = prim_setup(2u, q, jm, sig.z, oi, oj);
        var acc = vec3<f32>(0.0);
        for (var m0 = 0u; m0 < N_NODES * N_NODES; m0 += 16u) {
            let nb = node_block(m0, N_NODES, jm);
            acc.x += sep_block(pr0, 0u, nb, q, jm, oi, oj);
            acc.y += sep_block(pr1, 1u, nb, q, jm, oi, oj);
            acc.z += sep_block(pr2, 2u, nb, q, jm, oi, oj);
        }
        prim = acc * vec3<f32>(pr0.d, pr1.d, pr2.d);
    } else {
        var mode = vec3<i32>(0);
        if (HAS_PSF) {
            let pr0 = prim_setup(0u, q, jm, sig.x, oi, oj);
            let pr1 = prim_setup(1u, q, jm, sig.y, oi, oj);
            let pr2 = prim_setup(2u, q, jm, sig.z, oi, oj);
            mode = vec3<i32>(pr0.mode, pr1.mode, pr2.mode);
            // Separable primaries: the nodes in blocks of 16, their phases shared by the primaries.
            if (any(mode == vec3<i32>(1))) {
                var acc = vec3<f32>(0.0);
                for (var m0 = 0u; m0 < N_NODES * N_NODES; m0 += 16u) {
                    let nb = node_block(m0, N_NODES, jm);
                    if (pr0.mode == 1) {
                        acc.x += sep_block(pr0, 0u, nb, q, jm, oi, oj);
                    }
                    if (pr1.mode == 1) {
                        acc.y += sep_block(pr1, 1u, nb, q, jm, oi, oj);
                    }
                    if (pr2.mode == 1) {
                        acc.z += sep_block(pr2, 2u, nb, q, jm, oi, oj);
                    }
                }
                prim = acc * vec3<f32>(pr0.d, pr1.d, pr2.d);
            }
            // Non-separable primaries (patterned content only): the erf double sum.
            if (!UNIFORM) {
                for (var p = 0u; p < 3u; p++) {
                    if (mode[p] == 2) {
                        var s: vec2<f32>;
                        switch p {
                            case 0u: { s = pr0.s; }
                            case 1u: { s = pr1.s; }
                            default: { s = pr2.s; }
                        }
                        prim[p] = general_aperture(q, jm, s, p, oi, oj);
                    }
                }
            }
        }
        if (HAS_BOX) {
            // No PSF: the exact box integral.
            let half = P.aper.x;
            let area_par = abs(j00 * j11 - j01 * j10) * P.aper.y;
            // Half-edges of the aperture parallelogram (cells).
            let ex = vec2<f32>(j00 * half, j10 * half);
            let ey = vec2<f32>(j01 * half, j11 * half);
            let rx = abs(ex.x) + abs(ey.x);
            let ry = abs(ex.y) + abs(ey.y);
            for (var p = 0u; p < 3u; p++) {
                if (mode[p] == 0) {
                    prim[p] = box_integral(q, ex, ey, rx, ry, P.rects[p], p, oi, oj) / area_par;
                }
            }
        }
    }
    prim = prim / P.rect_area.xyz;
    let m = P.xtalk[k];
    let s = m.x * prim.x + m.y * prim.y + m.z * prim.z;
    return P.uni.w * ri * s;
}
