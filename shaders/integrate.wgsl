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
// an n × n Gauss–Legendre rule; without a PSF the aperture integral is exact: the area of
// (aperture parallelogram ∩ subpixel rectangle), summed over cells with the drive as weight.
// That area is computed with Green's theorem:
// area(P ∩ R) = |∮_{∂P} (clamp(x, x0, x1) − x0) · 1[y0 ≤ y ≤ y1] dy|, edge by edge, in closed
// form and branch-free (no clipping arrays: SIMD-friendly on lavapipe).
//
// No f64 anywhere (lavapipe's f64 transcendentals are broken, PHYSICS.md §3).

struct Params {
    // window width, first row of this band (window-relative), rows in this band, tiles across
    win: vec4<u32>,
    // screen width, screen height (cells), uniform-drive flag, number of Gauss–Legendre aperture nodes
    screen: vec4<i32>,
    // CFA colour of 2×2 block position (c, r): index r * 2 + c
    cfa: vec4<u32>,
    // CFA cell side (px), window x0, window y0 (full image), unused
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
}

// Per-tile record, TILE_STRIDE floats:
//   [0] origin cell i (i32 bits), [1] origin cell j (i32 bits), [2] node spacing x (px), [3] node spacing y (px)
//   [4 + 10 k ..] node k = 3 * b + a (a along x, b along y):
//       q0, q1 (relative to the origin), j00, j01, j10, j11, σ_R, σ_G, σ_B, relative illumination
const TILE: u32 = 8u;
const TILE_STRIDE: u32 = 96u;

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> tiles: array<f32>;
// Per-cell linear drive r, g, b (row-major from the top-left); a single dummy entry when uniform.
@group(0) @binding(2) var<storage, read> drive: array<f32>;
@group(0) @binding(3) var<storage, read_write> out_e: array<f32>;

fn lagrange(t: f32) -> vec3<f32> {
    return vec3<f32>(0.5 * t * (t - 1.0), 1.0 - t * t, 0.5 * t * (t + 1.0));
}

fn drive_at(i: i32, j: i32, p: u32) -> f32 {
    if (i < 0 || j < 0 || i >= P.screen.x || j >= P.screen.y) {
        return 0.0;
    }
    if (P.screen.z != 0) {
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

// Σ_cells drive · (Gaussian-blurred subpixel rectangle)(c), c relative to the cell origin (oi, oj).
fn blurred_raster(c: vec2<f32>, sx: f32, sy: f32, rect: vec4<f32>, p: u32, oi: i32, oj: i32) -> f32 {
    let reach_x = 6.0 * sx;
    let reach_y = 6.0 * sy;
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
    if (P.screen.z != 0) {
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
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let px = gid.x;
    let row = gid.y;
    if (px >= P.win.x || row >= P.win.z) {
        return;
    }
    let py = P.win.y + row;
    // Tiles of this band are indexed from the band's first tile row.
    let tx = px / TILE;
    let ty = row / TILE;
    let base = (ty * P.win.w + tx) * TILE_STRIDE;
    let oi = bitcast<i32>(tiles[base]);
    let oj = bitcast<i32>(tiles[base + 1u]);
    let mx = tiles[base + 2u];
    let my = tiles[base + 3u];
    let u = f32(px - tx * TILE);
    let v = f32(row - ty * TILE);
    let wx = lagrange((u - mx) / mx);
    let wy = lagrange((v - my) / my);

    // Interpolated footprint.
    var f: array<f32, 10>;
    for (var c = 0u; c < 10u; c++) {
        f[c] = 0.0;
    }
    for (var b = 0u; b < 3u; b++) {
        for (var a = 0u; a < 3u; a++) {
            let w = wx[a] * wy[b];
            let nb = base + 4u + (b * 3u + a) * 10u;
            for (var c = 0u; c < 10u; c++) {
                f[c] += w * tiles[nb + c];
            }
        }
    }
    let q = vec2<f32>(f[0], f[1]);
    let j00 = f[2];
    let j01 = f[3];
    let j10 = f[4];
    let j11 = f[5];
    let ri = f[9];

    let half = P.aper.x;
    let area_par = abs(j00 * j11 - j01 * j10) * P.aper.y;
    // Half-edges of the aperture parallelogram (cells).
    let ex = vec2<f32>(j00 * half, j10 * half);
    let ey = vec2<f32>(j01 * half, j11 * half);
    let rx = abs(ex.x) + abs(ey.x);
    let ry = abs(ex.y) + abs(ey.y);

    let n_nodes = u32(P.screen.w);
    let a_px = P.aper.z;

    var prim = vec3<f32>(0.0);
    for (var p = 0u; p < 3u; p++) {
        let rect = P.rects[p];
        let sigma = f[6u + p];
        if (sigma > 0.0) {
            // PSF pulled back to the screen: diagonal of σ² J Jᵀ (cells).
            let sx = sigma * sqrt(j00 * j00 + j01 * j01);
            let sy = sigma * sqrt(j10 * j10 + j11 * j11);
            var acc = 0.0;
            for (var iv = 0u; iv < n_nodes; iv++) {
                let nv = P.nodes[iv];
                for (var iu = 0u; iu < n_nodes; iu++) {
                    let nu = P.nodes[iu];
                    let du = a_px * nu.x;
                    let dv = a_px * nv.x;
                    let c = q + vec2<f32>(j00 * du + j01 * dv, j10 * du + j11 * dv);
                    acc += nu.y * nv.y * blurred_raster(c, sx, sy, rect, p, oi, oj);
                }
            }
            prim[p] = acc / P.rect_area[p];
        } else {
            prim[p] = box_integral(q, ex, ey, rx, ry, rect, p, oi, oj) / (area_par * P.rect_area[p]);
        }
    }
    let gx = P.cfa2.y + px;
    let gy = P.cfa2.z + py;
    let cell = P.cfa2.x;
    let k = P.cfa[((gy / cell) & 1u) * 2u + ((gx / cell) & 1u)];
    let m = P.xtalk[k];
    let s = m.x * prim.x + m.y * prim.y + m.z * prim.z;
    out_e[row * P.win.x + px] = P.uni.w * ri * s;
}
