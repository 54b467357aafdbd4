//! Frequency analysis (§5.2, §6.2.2): Hann-windowed 2-D FFT, adaptive binarisation of the
//! spectrum into impulse clusters, sub-bin peak refinement on the continuous DTFT, the relative
//! phase of the B and R moiré, and a Cramér–Rao-style frequency error.
//!
//! Frequencies are vectors `[k_col, k_row]` in cycles per pixel along image columns (right) and
//! rows (down). A real image's spectrum is symmetric, so each physical cluster is reported once,
//! by its member in the canonical half-plane (`k_col > 0`, or `k_col = 0` and `k_row > 0`).

use std::f64::consts::PI;

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::Serialize;

use crate::image_ops::{Plane, gaussian_blur_into};
pub use crate::pool::Pool;

/// Windowed, mean-removed analysis planes of one region, ready for FFT and DTFT evaluation.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// One windowed zero-mean sample vector per plane, row-major.
    pub planes: Vec<Vec<f64>>,
    /// Sum of the 2-D window weights.
    pub window_sum: f64,
    /// Sum of the squared window weights.
    pub window_sq_sum: f64,
}

/// Periodic-symmetric Hann window of length `n` (symmetric about `(n−1)/2`, so that the DTFT
/// phase refers to the region's centre).
fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * PI * (i as f64 + 0.5) / n as f64).cos())
        .collect()
}

/// Independent partial sums per row of [`prepare_in`]'s window-weighted mean.
const MEAN_LANES: usize = 8;

/// Applies a 2-D Hann window to each plane after removing its window-weighted mean (so the DC
/// impulse and its leakage vanish).
pub fn prepare(planes: &[Plane]) -> Prepared {
    prepare_in(planes, &Pool::default())
}

/// [`prepare`] into buffers from `pool`.
pub fn prepare_in(planes: &[Plane], pool: &Pool) -> Prepared {
    let (w, h) = planes
        .first()
        .map(|p| (p.width, p.height))
        .unwrap_or((0, 0));
    let (hx, hy) = (hann(w), hann(h));
    // The 2-D window is the product of the 1-D ones, and so are its sums.
    let sum = |v: &[f64]| v.iter().sum::<f64>();
    let sum_sq = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    let window_sum = sum(&hx) * sum(&hy);
    let window_sq_sum = sum_sq(&hx) * sum_sq(&hy);
    let planes = planes
        .iter()
        .map(|p| {
            // Σ_y w_y·Σ_x w_x·v, each row's sum in independent lanes (one running sum over a
            // megasample would wait on the adder's latency at every sample).
            let mut acc = 0.0;
            for (row, wy) in p.data.chunks_exact(w.max(1)).zip(&hy) {
                let mut lanes = [0.0f64; MEAN_LANES];
                let (chunks, weights) = (
                    row.as_chunks::<MEAN_LANES>().0,
                    hx.as_chunks::<MEAN_LANES>().0,
                );
                for (v, wx) in chunks.iter().zip(weights) {
                    for l in 0..MEAN_LANES {
                        lanes[l] += wx[l] * v[l];
                    }
                }
                let mut r = lanes.iter().sum::<f64>();
                let done = chunks.len() * MEAN_LANES;
                for (v, wx) in row[done..].iter().zip(&hx[done..]) {
                    r += wx * v;
                }
                acc += wy * r;
            }
            let mean = if window_sum > 0.0 {
                acc / window_sum
            } else {
                0.0
            };
            let mut out = pool.real(w * h);
            for (row, wy) in p.data.chunks_exact(w.max(1)).zip(&hy) {
                out.extend(row.iter().zip(&hx).map(|(v, wx)| (v - mean) * wx * wy));
            }
            out
        })
        .collect();
    Prepared {
        width: w,
        height: h,
        planes,
        window_sum,
        window_sq_sum,
    }
}

/// A power spectrum on the FFT grid, summed over planes.
#[derive(Debug, Clone)]
pub struct PowerGrid {
    /// Columns of the grid (= region width).
    pub nx: usize,
    /// Rows of the grid (= region height).
    pub ny: usize,
    /// `|F|²` per bin, row-major in unshifted FFT order.
    pub power: Vec<f64>,
    /// Smallest background power SNRs are taken against: white noise of [`NOISE_FLOOR_RMS`]
    /// per sample. Keeps float round-off on a flat image from looking like a clean peak.
    pub noise_floor: f64,
}

/// RMS noise per sample (linear intensity) assumed at least present in any photo; far below
/// 8-bit quantisation noise (≈ 3·10⁻⁴ linear at mid-grey), far above float round-off.
pub const NOISE_FLOOR_RMS: f64 = 1e-6;

impl Prepared {
    /// Expected `Σ_planes |F|²` of white noise with [`NOISE_FLOOR_RMS`] per sample.
    pub fn noise_floor_power(&self) -> f64 {
        NOISE_FLOOR_RMS * NOISE_FLOOR_RMS * self.window_sq_sum * self.planes.len() as f64
    }
}

/// Signed frequency in cycles per sample of FFT bin `i` of `n`.
pub fn bin_frequency(i: usize, n: usize) -> f64 {
    let i = i as f64;
    let n_f = n as f64;
    if i >= n_f / 2.0 {
        (i - n_f) / n_f
    } else {
        i / n_f
    }
}

/// FFT plans (one per length), scratch buffers and a [`Pool`] of region-sized arrays, kept
/// across regions and photos by the [`crate::Estimator`]: planning a length costs as much as a
/// small transform, and fresh megasample buffers cost page faults. The buffers returned by
/// its transforms come from the pool; give them back when done.
pub struct Fft {
    /// Region-sized buffers reused across regions and photos.
    pub pool: Pool,
    planner: std::cell::RefCell<FftPlanner<f64>>,
    scratch: std::cell::RefCell<Vec<Complex64>>,
}

impl Default for Fft {
    fn default() -> Self {
        Fft {
            pool: Pool::default(),
            planner: std::cell::RefCell::new(FftPlanner::new()),
            scratch: Default::default(),
        }
    }
}

impl std::fmt::Debug for Fft {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Fft")
    }
}

/// A 1-D transform of one length.
type Plan = std::sync::Arc<dyn rustfft::Fft<f64>>;

/// Rows per block of [`Fft::fft2_half`]'s row pass (an even number: the rows go in pairs).
const HALF_ROW_BLOCK: usize = 8;

/// The half of a real `nx × ny` array's 2-D spectrum that determines the rest: the columns
/// `0..half` (`half = nx/2 + 1`) of the FFT grid, column by column; a spectrum of real
/// samples is Hermitian, `F(−k) = F̄(k)`, so the other columns are the conjugates of their
/// mirrors.
#[derive(Debug)]
pub struct HalfSpectrum {
    /// Columns of the whole grid.
    pub nx: usize,
    /// Rows of the grid.
    pub ny: usize,
    /// Columns kept, `nx/2 + 1`.
    pub half: usize,
    /// `F` of bins `(i, j)`, `i < half`, column-major (`i·ny + j`): the column transforms'
    /// own layout, so no transpose back is made.
    pub data: Vec<Complex64>,
}

impl HalfSpectrum {
    /// Index into [`HalfSpectrum::data`] of grid bin `(i, j)`, or of its mirror where
    /// `i ≥ half` (whose `F` is the conjugate of the bin's: the same power).
    #[inline]
    pub fn index(&self, i: usize, j: usize) -> usize {
        if i < self.half {
            i * self.ny + j
        } else {
            let jm = if j == 0 { 0 } else { self.ny - j };
            (self.nx - i) * self.ny + jm
        }
    }
}

/// Side of the square tiles [`to_grid`] transposes (8 × 8 bytes = one cache line per tile
/// row).
const TRANSPOSE_TILE: usize = 8;

/// The whole row-major `nx × ny` grid (`out[j·nx + i]`, resized to fit) of a quantity that is
/// symmetric under `k → −k`, from its values `half_vals` on the columns `i < half` in
/// column-major order (`i·ny + j`, as [`HalfSpectrum::data`]); every other column is its
/// mirror's.
pub fn to_grid(out: &mut Vec<f64>, nx: usize, ny: usize, half: usize, half_vals: &[f64]) {
    out.clear();
    out.resize(nx * ny, 0.0);
    let half = half.min(nx);
    // Tile by tile, so that both sides are read and written a cache line at a time.
    for j0 in (0..ny).step_by(TRANSPOSE_TILE) {
        let j1 = (j0 + TRANSPOSE_TILE).min(ny);
        for i0 in (0..half).step_by(TRANSPOSE_TILE) {
            for i in i0..(i0 + TRANSPOSE_TILE).min(half) {
                let col = &half_vals[i * ny + j0..i * ny + j1];
                for (j, &v) in (j0..j1).zip(col) {
                    out[j * nx + i] = v;
                }
            }
        }
    }
    for j in 0..ny {
        let jm = if j == 0 { 0 } else { ny - j };
        for i in half..nx {
            out[j * nx + i] = out[jm * nx + nx - i];
        }
    }
}

impl Pool {
    /// Returns a prepared region's planes for reuse.
    pub fn give_prepared(&self, prep: Prepared) {
        for p in prep.planes {
            self.give_real(p);
        }
    }
}

impl Fft {
    /// The 2-D FFT of a real row-major `nx × ny` array as its [`HalfSpectrum`] (the buffer
    /// from the pool: give it back when done).
    ///
    /// Half of the transform is done: the rows two at a time as one complex transform `Z` of
    /// `a + i·b` (then `A(k) = (Z(k) + Z̄(−k))/2`, `B(k) = (Z(k) − Z̄(−k))/(2i)`), and the
    /// columns `0..half` of that half-spectrum only (as rows of its transpose), about half the
    /// work of the complex transform of the same array; the same spectrum to round-off.
    pub fn fft2_half(&self, data: &[f64], nx: usize, ny: usize) -> HalfSpectrum {
        let zero = Complex64::new(0.0, 0.0);
        let half = nx / 2 + 1;
        let mut cols = self.pool.complex(half * ny);
        if nx == 0 || ny == 0 {
            return HalfSpectrum {
                nx,
                ny,
                half,
                data: cols,
            };
        }
        // Every element is overwritten by the row pass.
        cols.resize(half * ny, zero);
        let (row_fft, col_fft, mut scratch) = self.plans(nx, ny);
        // A block of rows at a time, so that the transposed writes fill whole cache lines.
        let mut block = self.pool.complex(HALF_ROW_BLOCK * nx);
        block.resize(HALF_ROW_BLOCK * nx, zero);
        for y0 in (0..ny).step_by(HALF_ROW_BLOCK) {
            let rows = HALF_ROW_BLOCK.min(ny - y0);
            for r in (0..rows).step_by(2) {
                let (y, pair) = (y0 + r, r + 1 < rows);
                let (z, rest) = block[r * nx..].split_at_mut(nx);
                let a = &data[y * nx..(y + 1) * nx];
                if pair {
                    let b = &data[(y + 1) * nx..(y + 2) * nx];
                    for ((z, &re), &im) in z.iter_mut().zip(a).zip(b) {
                        *z = Complex64::new(re, im);
                    }
                } else {
                    for (z, &re) in z.iter_mut().zip(a) {
                        *z = Complex64::new(re, 0.0);
                    }
                }
                row_fft.process_with_scratch(z, &mut scratch);
                // Bins `0..half` of both rows: bin k's mirror `nx − k` lies at or above
                // `half` (or is k itself), so `z` is read there before it is overwritten.
                for k in 0..half {
                    let (zk, zm) = (z[k], z[if k == 0 { 0 } else { nx - k }].conj());
                    z[k] = (zk + zm) * 0.5;
                    if pair {
                        rest[k] = (zk - zm) * Complex64::new(0.0, -0.5);
                    }
                }
            }
            for (k, col) in cols.chunks_exact_mut(ny).enumerate() {
                for (r, c) in col[y0..y0 + rows].iter_mut().enumerate() {
                    *c = block[r * nx + k];
                }
            }
        }
        self.pool.give_complex(block);
        col_fft.process_with_scratch(&mut cols, &mut scratch);
        HalfSpectrum {
            nx,
            ny,
            half,
            data: cols,
        }
    }

    /// The row and column plans for an `nx × ny` array and a scratch buffer long enough for
    /// both.
    fn plans(&self, nx: usize, ny: usize) -> (Plan, Plan, std::cell::RefMut<'_, Vec<Complex64>>) {
        let (row_fft, col_fft) = {
            let mut planner = self.planner.borrow_mut();
            (planner.plan_fft_forward(nx), planner.plan_fft_forward(ny))
        };
        let mut scratch = self.scratch.borrow_mut();
        let need = row_fft
            .get_inplace_scratch_len()
            .max(col_fft.get_inplace_scratch_len());
        scratch.resize(need, Complex64::new(0.0, 0.0));
        (row_fft, col_fft, scratch)
    }

    /// Power spectrum of prepared planes (sum of `|F|²` over planes) on the whole grid, from
    /// their [`HalfSpectrum`]s (the other half mirrored: exactly symmetric).
    pub fn power_grid(&self, prep: &Prepared) -> PowerGrid {
        let (nx, ny) = (prep.width, prep.height);
        let half = nx / 2 + 1;
        let mut sum = self.pool.real(half * ny);
        sum.resize(half * ny, 0.0);
        for p in prep.planes.iter().filter(|_| nx > 0 && ny > 0) {
            let f = self.fft2_half(p, nx, ny);
            for (a, c) in sum.iter_mut().zip(&f.data) {
                *a += c.norm_sqr();
            }
            self.pool.give_complex(f.data);
        }
        let mut power = self.pool.real(nx * ny);
        to_grid(&mut power, nx, ny, half, &sum);
        self.pool.give_real(sum);
        PowerGrid {
            nx,
            ny,
            power,
            noise_floor: prep.noise_floor_power(),
        }
    }
}

/// The element at index `len/2` of `v` sorted by [`f64::total_cmp`] (the upper median), found
/// by selection in O(n) rather than by sorting; `v` may be reordered.
///
/// Non-negative values (sign bit clear, as powers are) order by `total_cmp` as their bits do
/// as integers: a histogram of the top 16 bits below the sign finds the bucket holding the
/// median, and only that bucket (values within a factor `2^(1/32)`) is selected.
pub fn median_of(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    const SHIFT: u32 = 47;
    if v.len() < 1 << 12 || v.iter().any(|x| x.is_sign_negative()) {
        return *v.select_nth_unstable_by(mid, f64::total_cmp).1;
    }
    let mut counts = vec![0u32; 1 << 16];
    for x in v.iter() {
        counts[(x.to_bits() >> SHIFT) as usize] += 1;
    }
    let (mut below, mut bucket) = (0usize, 0u64);
    for (i, &c) in counts.iter().enumerate() {
        if below + c as usize > mid {
            bucket = i as u64;
            break;
        }
        below += c as usize;
    }
    let mut inside: Vec<f64> = v
        .iter()
        .copied()
        .filter(|x| x.to_bits() >> SHIFT == bucket)
        .collect();
    *inside.select_nth_unstable_by(mid - below, f64::total_cmp).1
}

/// One impulse cluster of the binarised spectrum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cluster {
    /// Peak location, cycles/px `[k_col, k_row]`, parabolic sub-bin estimate on the grid.
    pub k: [f64; 2],
    /// Peak bin power `|F|²`.
    pub peak_power: f64,
    /// Peak power over the median power of the band (the background).
    pub snr: f64,
    /// Number of foreground bins in the cluster and its mirror.
    pub n_bins: usize,
}

/// Result of the spectrum analysis of one region.
#[derive(Debug, Clone)]
pub struct ClusterSearch {
    /// Clusters in the canonical half-plane, strongest first.
    pub clusters: Vec<Cluster>,
    /// Median power over the band: the background level SNRs refer to.
    pub background_power: f64,
}

/// Most clusters [`find_clusters`] keeps (strongest first) before pairing mirror images.
pub const MAX_CLUSTERS: usize = 256;

/// Adaptive binarisation of the spectrum and its impulse clusters (§6.2.2).
///
/// The log power is compared with its local mean (a Gaussian of σ = n/40 bins): bins more than
/// `ln 4` above it (4× the local background) *and* above `min_bin_snr` × the band median are
/// foreground, following the principle that impulses are brighter than their surroundings.
/// Foreground bins are grouped into 8-connected clusters; only frequencies with magnitude in
/// `[band_lo, band_hi]` cycles/px take part (this masks DC, screen content and the first alias).
pub fn find_clusters(
    grid: &PowerGrid,
    band_lo: f64,
    band_hi: f64,
    min_bin_snr: f64,
) -> ClusterSearch {
    let (nx, ny) = (grid.nx, grid.ny);
    // Shift so that DC is at (nx/2, ny/2) and the band is contiguous.
    let sx = |i: usize| (i + nx - nx / 2) % nx;
    let sy = |j: usize| (j + ny - ny / 2) % ny;
    let freq =
        |i: usize, j: usize| -> [f64; 2] { [bin_frequency(sx(i), nx), bin_frequency(sy(j), ny)] };
    let sigma = (nx.min(ny) as f64 / 40.0).max(2.0);
    // Only the band's bounding square and the blur's reach around it (plus the one bin the peak
    // tests look past a foreground bin) are transformed: the rest of the grid takes no part in
    // the result. Where the square reaches the grid's edge it is clamped there, as the blur is.
    let margin = 3 * crate::image_ops::gaussian_box_radius_px(sigma) as isize + 2;
    let span = |n: usize| {
        let half = (band_hi.max(0.0) * n as f64).ceil().min(n as f64) as isize + 1;
        let c = (n / 2) as isize;
        (
            (c - half - margin).max(0) as usize,
            ((c + half + margin + 1).min(n as isize)).max(0) as usize,
        )
    };
    let ((i0, i1), (j0, j1)) = (span(nx), span(ny));
    let (rw, rh) = (i1 - i0, j1 - j0);
    // The per-bin buffers are kept per thread: the channel selection searches nine spectra of
    // the same size per photo, and fresh buffers of that size are page-faulted in each time.
    let mut scratch = CLUSTER_SCRATCH.with(std::cell::Cell::take);
    let ClusterScratch {
        logp,
        local,
        in_band,
        fg,
        label,
        band_powers,
    } = &mut scratch;
    in_band.clear();
    in_band.resize(rw * rh, false);
    logp.resize(rw * rh, 0.0);
    band_powers.clear();
    // Each axis' frequencies once (the same values `freq` gives per bin).
    let fx: Vec<f64> = (i0..i1).map(|i| bin_frequency(sx(i), nx)).collect();
    // The grid column of each window column (a modulo per bin costs as much as its log).
    let src: Vec<usize> = (i0..i1).map(sx).collect();
    for j in j0..j1 {
        let fy = bin_frequency(sy(j), ny);
        let row = &grid.power[sy(j) * nx..(sy(j) + 1) * nx];
        for i in i0..i1 {
            let kx = fx[i - i0];
            let m = (kx * kx + fy * fy).sqrt();
            let p = row[src[i - i0]];
            let b = (j - j0) * rw + (i - i0);
            logp[b] = p + 1e-300;
            if m >= band_lo && m <= band_hi {
                in_band[b] = true;
                band_powers.push(p);
            }
        }
    }
    if band_powers.is_empty() {
        CLUSTER_SCRATCH.with(|c| c.set(scratch));
        return ClusterSearch {
            clusters: Vec::new(),
            background_power: 0.0,
        };
    }
    let median = median_of(band_powers).max(grid.noise_floor).max(1e-300);
    // The logs four at a time (`math::ln`: the same bits on every CPU).
    moire_model::math::ln_in_place(logp);
    gaussian_blur_into(logp, rw, rh, sigma, local);
    let gate = moire_model::math::ln(median * min_bin_snr);
    fg.clear();
    fg.extend((0..rw * rh).map(|b| in_band[b] && logp[b] > local[b] + 4f64.ln() && logp[b] > gate));
    // From here on, (nx, ny) are the window's and `freq` takes window indices.
    let (nx_grid, ny_grid) = (nx, ny);
    let (nx, ny) = (rw, rh);
    let freq = |i: usize, j: usize| freq(i + i0, j + j0);
    // 8-connected components by flood fill.
    label.clear();
    label.resize(nx * ny, usize::MAX);
    let mut clusters = Vec::new();
    let mut stack = Vec::new();
    for start in 0..nx * ny {
        if !fg[start] || label[start] != usize::MAX {
            continue;
        }
        let id = clusters.len();
        label[start] = id;
        stack.push(start);
        let (mut best, mut best_b, mut count) = (f64::NEG_INFINITY, start, 0usize);
        while let Some(b) = stack.pop() {
            count += 1;
            if logp[b] > best {
                best = logp[b];
                best_b = b;
            }
            let (i, j) = ((b % nx) as isize, (b / nx) as isize);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (ii, jj) = (i + di, j + dj);
                    if ii < 0 || jj < 0 || ii >= nx as isize || jj >= ny as isize {
                        continue;
                    }
                    let nb = jj as usize * nx + ii as usize;
                    if fg[nb] && label[nb] == usize::MAX {
                        label[nb] = id;
                        stack.push(nb);
                    }
                }
            }
        }
        let (i, j) = (best_b % nx, best_b / nx);
        // A cluster whose peak is not a local maximum of the unmasked spectrum is the shoulder
        // of a peak outside the band (e.g. a moiré too coarse to resolve leaking over the low
        // band edge): not an impulse of its own.
        let is_local_max = (-1isize..=1).all(|dj| {
            (-1isize..=1).all(|di| {
                let (ii, jj) = (i as isize + di, j as isize + dj);
                ii < 0
                    || jj < 0
                    || ii >= nx as isize
                    || jj >= ny as isize
                    || logp[jj as usize * nx + ii as usize] <= best
            })
        });
        if !is_local_max {
            continue;
        }
        // Parabolic interpolation of the log power across the peak bin, per axis.
        let lp = |ii: isize, jj: isize| -> f64 {
            let ii = ii.clamp(0, nx as isize - 1) as usize;
            let jj = jj.clamp(0, ny as isize - 1) as usize;
            logp[jj * nx + ii]
        };
        let para = |a: f64, b: f64, c: f64| {
            let den = a - 2.0 * b + c;
            if den < 0.0 {
                (0.5 * (a - c) / den).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        };
        let (ii, jj) = (i as isize, j as isize);
        let dx = para(lp(ii - 1, jj), lp(ii, jj), lp(ii + 1, jj));
        let dy = para(lp(ii, jj - 1), lp(ii, jj), lp(ii, jj + 1));
        let k0 = freq(i, j);
        let k = [k0[0] + dx / nx_grid as f64, k0[1] + dy / ny_grid as f64];
        let peak_power = best.exp();
        clusters.push(Cluster {
            k,
            peak_power,
            snr: peak_power / median,
            n_bins: count,
        });
    }
    // Keep one member of each mirror pair, mapped to the canonical half-plane (the two members
    // can also be one component, joined through the window's leakage cross).
    clusters.sort_by(|a, b| b.peak_power.total_cmp(&a.peak_power));
    // A noisy spectrum has thousands of one-bin clusters; only the strongest can be impulses,
    // and the pairing below is quadratic in their number.
    clusters.truncate(MAX_CLUSTERS);
    let bin = 1.5 / nx_grid.min(ny_grid) as f64;
    let mut out: Vec<Cluster> = Vec::new();
    for mut c in clusters {
        if !(c.k[0] > 1e-12 || (c.k[0].abs() <= 1e-12 && c.k[1] > 0.0)) {
            c.k = [-c.k[0], -c.k[1]];
        }
        if let Some(o) = out
            .iter_mut()
            .find(|o| crate::geometry::nearer_than(o.k, c.k, bin))
        {
            o.n_bins += c.n_bins;
        } else {
            out.push(c);
        }
    }

    CLUSTER_SCRATCH.with(|c| c.set(scratch));
    ClusterSearch {
        clusters: out,
        background_power: median,
    }
}

/// Per-bin buffers of [`find_clusters`], reused across calls on one thread.
#[derive(Default)]
struct ClusterScratch {
    logp: Vec<f64>,
    local: Vec<f64>,
    in_band: Vec<bool>,
    fg: Vec<bool>,
    label: Vec<usize>,
    band_powers: Vec<f64>,
}

thread_local! {
    static CLUSTER_SCRATCH: std::cell::Cell<ClusterScratch> = Default::default();
}

/// The DTFT of prepared plane `plane` at continuous frequency `k` and its first and second
/// derivatives with respect to `k`: `(F, [∂F/∂k_col, ∂F/∂k_row], [∂²/∂col², ∂²/∂col∂row,
/// ∂²/∂row²])`. Phases refer to the region's centre.
pub fn dtft_derivs(
    prep: &Prepared,
    plane: usize,
    k: [f64; 2],
) -> (Complex64, [Complex64; 2], [Complex64; 3]) {
    let (w, h) = (prep.width, prep.height);
    let (xc, yc) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    // Real arithmetic on split (re, im) kernels: six independent sums per row, no branches.
    let xs: Vec<f64> = (0..w).map(|x| x as f64 - xc).collect();
    let (er, ei): (Vec<f64>, Vec<f64>) = xs
        .iter()
        .map(|&xp| {
            let (s, c) = (-2.0 * PI * k[0] * xp).sin_cos();
            (c, s)
        })
        .unzip();
    let data = &prep.planes[plane];
    let zero = Complex64::new(0.0, 0.0);
    let (mut f, mut fx, mut fy, mut fxx, mut fxy, mut fyy) = (zero, zero, zero, zero, zero, zero);
    for y in 0..h {
        let row = &data[y * w..(y + 1) * w];
        // Each moment in independent lanes (`simd`): the adds of one sum form a dependency
        // chain, so one sum per moment would run at the adder's latency, not its throughput.
        let acc = crate::simd::row_moments(row, &xs, &er, &ei);
        let (s0, s1, s2) = (
            Complex64::new(acc[0], acc[1]),
            Complex64::new(acc[2], acc[3]),
            Complex64::new(acc[4], acc[5]),
        );
        let yp = y as f64 - yc;
        let ey = Complex64::from_polar(1.0, -2.0 * PI * k[1] * yp);
        f += ey * s0;
        fx += ey * s1;
        fy += ey * s0 * yp;
        fxx += ey * s2;
        fxy += ey * s1 * yp;
        fyy += ey * s0 * (yp * yp);
    }
    let m1 = Complex64::new(0.0, -2.0 * PI);
    let m2 = -4.0 * PI * PI;
    (f, [fx * m1, fy * m1], [fxx * m2, fxy * m2, fyy * m2])
}

/// DTFT of one prepared plane at `k` (phase relative to the region's centre).
pub fn dtft(prep: &Prepared, plane: usize, k: [f64; 2]) -> Complex64 {
    dtft_many(prep, plane, &[k])[0]
}

/// [`dtft`] of one prepared plane at each of `ks`, in one pass over the plane (each the same
/// sums in the same order as on its own).
pub fn dtft_many(prep: &Prepared, plane: usize, ks: &[[f64; 2]]) -> Vec<Complex64> {
    let (w, h) = (prep.width, prep.height);
    let (xc, yc) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    // Frequencies with the same `k_col` share their row sums, and those with the same `k_row`
    // their row phases: each distinct value is computed once (the same values as for each
    // frequency on its own; the thumbnail's alias orders come three to a component).
    let distinct = |axis: usize| {
        let mut values: Vec<f64> = Vec::new();
        let of: Vec<usize> = ks
            .iter()
            .map(|k| {
                let v = k[axis];
                values
                    .iter()
                    .position(|u| u.to_bits() == v.to_bits())
                    .unwrap_or_else(|| {
                        values.push(v);
                        values.len() - 1
                    })
            })
            .collect();
        (values, of)
    };
    let ((cols, col_of), (rows, row_of)) = (distinct(0), distinct(1));
    let tables: Vec<(Vec<f64>, Vec<f64>)> = cols
        .iter()
        .map(|&kx| {
            (0..w)
                .map(|x| {
                    let (s, c) = (-2.0 * PI * kx * (x as f64 - xc)).sin_cos();
                    (c, s)
                })
                .unzip()
        })
        .collect();
    let data = &prep.planes[plane];
    let zero = Complex64::new(0.0, 0.0);
    let mut out = vec![zero; ks.len()];
    let mut sums = vec![zero; cols.len()];
    let mut phases = vec![zero; rows.len()];
    for y in 0..h {
        let row = &data[y * w..(y + 1) * w];
        for (sum, (er, ei)) in sums.iter_mut().zip(&tables) {
            // In lanes, as in `dtft_derivs`.
            let [a, b] = crate::simd::row_dtft(row, er, ei);
            *sum = Complex64::new(a, b);
        }
        for (e, &ky) in phases.iter_mut().zip(&rows) {
            *e = Complex64::from_polar(1.0, -2.0 * PI * ky * (y as f64 - yc));
        }
        for (f, (&c, &r)) in out.iter_mut().zip(col_of.iter().zip(&row_of)) {
            *f += phases[r] * sums[c];
        }
    }
    out
}

/// A memoised colour phase: frequency, (phase in degrees, amplitude ratio).
type PhaseEntry = ([f64; 2], (f64, f64));

/// Sub-bin refinements ([`refine_peak`]) of one prepared region by start frequency: the raster
/// hypotheses of a photo, or the rival readings' fits in an ROI, share their peaks, and each
/// refinement is several passes over the region. A start at `−k` is served from `k`'s entry,
/// mirrored (the planes are real).
#[derive(Default)]
pub(crate) struct Refinements(std::cell::RefCell<Vec<([f64; 2], RefinedPeak)>>);

impl Refinements {
    /// [`refine_peak`] of `prep` from `k`, memoised (`prep` is the same region at every call).
    pub(crate) fn refine(&self, prep: &Prepared, k: [f64; 2]) -> RefinedPeak {
        memo_at(
            &self.0,
            k,
            |r| RefinedPeak {
                k: [-r.k[0], -r.k[1]],
                ..r
            },
            || refine_peak(prep, k),
        )
    }
}

/// A prepared region with its sub-bin refinements and colour phases memoised by frequency:
/// the raster hypotheses of one photo share their peaks, and each evaluation is a pass over
/// the region. A request at `−k` is served from `k`'s entry, mirrored (the planes are real).
pub struct Memo<'a> {
    /// The region.
    pub prep: &'a Prepared,
    refined: Refinements,
    phases: std::cell::RefCell<Vec<PhaseEntry>>,
}

impl<'a> Memo<'a> {
    /// An empty memo over `prep`.
    pub fn new(prep: &'a Prepared) -> Memo<'a> {
        Memo {
            prep,
            refined: Default::default(),
            phases: Default::default(),
        }
    }

    /// [`refine_peak`] from `k`.
    pub fn refine(&self, k: [f64; 2]) -> RefinedPeak {
        self.refined.refine(self.prep, k)
    }

    /// [`relative_phase_deg`] at `k` (the prepared region holds the R and B planes).
    pub fn relative_phase_deg(&self, k: [f64; 2]) -> (f64, f64) {
        memo_at(
            &self.phases,
            k,
            |(ph, ratio)| {
                (
                    crate::geometry::wrap_pi((-ph).to_radians()).to_degrees(),
                    ratio,
                )
            },
            || relative_phase_deg(self.prep, k),
        )
    }
}

/// The memoised value at `k`, the one at `−k` passed through `mirror`, or `compute()` stored.
fn memo_at<T: Copy>(
    cell: &std::cell::RefCell<Vec<([f64; 2], T)>>,
    k: [f64; 2],
    mirror: impl Fn(T) -> T,
    compute: impl FnOnce() -> T,
) -> T {
    let neg = [-k[0], -k[1]];
    if let Some(v) = cell.borrow().iter().find_map(|(key, v)| {
        if *key == k {
            Some(*v)
        } else if *key == neg {
            Some(mirror(*v))
        } else {
            None
        }
    }) {
        return v;
    }
    let v = compute();
    cell.borrow_mut().push((k, v));
    v
}

/// Summed DTFT power `Σ |F|²` over planes at `k`, with gradient and Hessian.
fn power_derivs(prep: &Prepared, k: [f64; 2]) -> (f64, [f64; 2], [[f64; 2]; 2]) {
    let (mut p, mut g, mut hm) = (0.0, [0.0; 2], [[0.0; 2]; 2]);
    for i in 0..prep.planes.len() {
        let (f, d1, d2) = dtft_derivs(prep, i, k);
        let fc = f.conj();
        p += f.norm_sqr();
        g[0] += 2.0 * (fc * d1[0]).re;
        g[1] += 2.0 * (fc * d1[1]).re;
        hm[0][0] += 2.0 * (d1[0].conj() * d1[0] + fc * d2[0]).re;
        hm[0][1] += 2.0 * (d1[0].conj() * d1[1] + fc * d2[1]).re;
        hm[1][1] += 2.0 * (d1[1].conj() * d1[1] + fc * d2[2]).re;
    }
    hm[1][0] = hm[0][1];
    (p, g, hm)
}

/// Summed DTFT power `Σ |F|²` over planes at `k`.
pub fn power_at(prep: &Prepared, k: [f64; 2]) -> f64 {
    (0..prep.planes.len())
        .map(|i| dtft(prep, i, k).norm_sqr())
        .sum()
}

/// [`power_at`] each of `ks`, one pass over each plane (the same values).
pub fn power_at_many(prep: &Prepared, ks: &[[f64; 2]]) -> Vec<f64> {
    let per_plane: Vec<Vec<Complex64>> = (0..prep.planes.len())
        .map(|i| dtft_many(prep, i, ks))
        .collect();
    (0..ks.len())
        .map(|j| per_plane.iter().map(|f| f[j].norm_sqr()).sum())
        .collect()
}

/// A peak refined to sub-bin precision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RefinedPeak {
    /// Frequency at the maximum of the windowed DTFT power, cycles/px `[k_col, k_row]`.
    pub k: [f64; 2],
    /// Summed DTFT power there.
    pub power: f64,
    /// Summed DTFT power at the start frequency (the iteration's first evaluation: the
    /// value [`power_at`] gives there).
    pub start_power: f64,
    /// Newton iterations used.
    pub iterations: usize,
    /// Whether the step size fell below the tolerance.
    pub converged: bool,
}

/// Sub-bin refinement: maximises the windowed DTFT power `Σ_planes |F(k)|²` over continuous
/// `k` by a safeguarded Newton iteration with analytic gradient and Hessian (one pass over
/// the region per evaluation). Steps are limited to a quarter of a bin (a limit that doubles
/// after each full step it cut short, up to a bin, and returns to a quarter after a halving)
/// and are halved until the power increases; a non-concave point falls back to a gradient
/// step. The iteration stops when a step (proposed or accepted) is below 10⁻⁹ bins. Starting
/// within about half a bin of the peak (which the parabolic grid estimate gives) it converges
/// in a few iterations to the estimator whose error for a clean windowed cosine is ≪ 10⁻³
/// relative.
pub fn refine_peak(prep: &Prepared, k0: [f64; 2]) -> RefinedPeak {
    /// Longest step, in quarter-bin steps: one bin, within the main lobe of the window.
    const MAX_CAP_STEPS: f64 = 4.0;
    let n_min = prep.width.min(prep.height).max(1) as f64;
    let max_step = 0.25 / n_min;
    let tol = 1e-9 / n_min;
    let mut cap = max_step;
    let mut k = k0;
    let (mut p, mut g, mut hm) = power_derivs(prep, k);
    let start_power = p;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < 30 {
        iterations += 1;
        let det = hm[0][0] * hm[1][1] - hm[0][1] * hm[1][0];
        let mut step = if hm[0][0] < 0.0 && det > 0.0 {
            // Newton: solve H·s = −g.
            [
                (-g[0] * hm[1][1] + g[1] * hm[0][1]) / det,
                (-g[1] * hm[0][0] + g[0] * hm[1][0]) / det,
            ]
        } else {
            let gn = (g[0] * g[0] + g[1] * g[1]).sqrt();
            if gn == 0.0 || !gn.is_finite() {
                converged = true;
                break;
            }
            [g[0] / gn * max_step * 0.5, g[1] / gn * max_step * 0.5]
        };
        let sn = (step[0] * step[0] + step[1] * step[1]).sqrt();
        if !sn.is_finite() {
            break;
        }
        let capped = sn > cap;
        if capped {
            step = [step[0] * cap / sn, step[1] * cap / sn];
        }
        if sn < tol {
            // The maximum is within the tolerance of `k`: a step this small changes the power
            // by less than its round-off, so evaluating it (and halving it while round-off
            // says the power fell) would only move `k` by less than `tol`.
            converged = true;
            break;
        }
        let mut accepted = false;
        for halvings in 0..12 {
            let kn = [k[0] + step[0], k[1] + step[1]];
            let (pn, gn, hn) = power_derivs(prep, kn);
            if pn >= p {
                k = kn;
                p = pn;
                g = gn;
                hm = hn;
                accepted = true;
                // A full capped step that raised the power: the peak is farther than the cap,
                // so the next step may be twice as long (up to a bin); a halved one resets it.
                cap = if halvings > 0 {
                    max_step
                } else if capped {
                    (2.0 * cap).min(MAX_CAP_STEPS * max_step)
                } else {
                    cap
                };
                break;
            }
            step = [step[0] * 0.5, step[1] * 0.5];
        }
        let sn = (step[0] * step[0] + step[1] * step[1]).sqrt();
        if !accepted || sn < tol {
            converged = true;
            break;
        }
    }
    RefinedPeak {
        k,
        power: p,
        start_power,
        iterations,
        converged,
    }
}

/// Relative phase, in degrees in (−180, 180], of the B moiré with respect to the R moiré at
/// frequency `k`: `arg(F_B(k)·conj(F_R(k)))`, with `prep` holding the R plane at index 0 and
/// the B plane at index 1. Evaluating at `−k` negates it. Also returns `|F_B|/|F_R|`.
pub fn relative_phase_deg(prep: &Prepared, k: [f64; 2]) -> (f64, f64) {
    let fr = dtft(prep, 0, k);
    let fb = dtft(prep, 1, k);
    let d = fb * fr.conj();
    let ratio = if fr.norm() > 0.0 {
        fb.norm() / fr.norm()
    } else {
        f64::INFINITY
    };
    (d.im.atan2(d.re).to_degrees(), ratio)
}

/// Cramér–Rao-style standard error (cycles/px, per axis) of a sinusoid's frequency measured in
/// a region of `prep`'s size, from the spectral peak-to-background ratio `snr` (peak power over
/// the band's median power).
///
/// The per-pixel SNR is `η = A²/(2σ²) = 2·snr_mean·Σw²/(Σw)²`, with `snr_mean = snr·ln 2` since
/// the median of an exponential (noise) power is `ln 2` times its mean. The bound for a real
/// sinusoid on an `N_x × N_y` grid is `var(f_x) = 12 / ((2π)²·η·N_x·N_y·(N_x² − 1))`; the window
/// and a non-white background make the true error larger, so treat this as a floor.
pub fn crb_sigma_frequency(prep: &Prepared, snr: f64) -> f64 {
    let (nx, ny) = (prep.width as f64, prep.height as f64);
    let n = nx.min(ny);
    if prep.window_sum <= 0.0 || snr <= 0.0 || n < 2.0 {
        return f64::INFINITY;
    }
    let eta = 2.0 * snr * std::f64::consts::LN_2 * prep.window_sq_sum
        / (prep.window_sum * prep.window_sum);
    (12.0 / ((2.0 * PI).powi(2) * eta * nx * ny * (n * n - 1.0))).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cosine_plane(w: usize, h: usize, k: [f64; 2], phase: f64) -> Plane {
        let mut p = Plane::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                p.data[y * w + x] =
                    0.5 + 0.3 * (2.0 * PI * (k[0] * x as f64 + k[1] * y as f64) + phase).cos();
            }
        }
        p
    }

    #[test]
    fn subbin_frequency_accuracy_on_clean_cosine() {
        // Off-grid frequencies in different directions; relative error must be ≲ 1e-3.
        for (k, n) in [
            ([0.0731, 0.0123], 160usize),
            ([-0.0417, 0.1189], 200),
            ([0.1913, -0.0311], 128),
            ([0.031, 0.0], 256),
        ] {
            let prep = prepare(&[cosine_plane(n, n, k, 0.7)]);
            let grid = Fft::default().power_grid(&prep);
            let search = find_clusters(&grid, 0.01, 0.24, 8.0);
            let c = search.clusters.first().copied().expect("a cluster");
            let r = refine_peak(&prep, c.k);
            // The canonical member may be −k.
            let s = if r.k[0] * k[0] + r.k[1] * k[1] < 0.0 {
                -1.0
            } else {
                1.0
            };
            let err = ((r.k[0] * s - k[0]).powi(2) + (r.k[1] * s - k[1]).powi(2)).sqrt();
            let mag = (k[0] * k[0] + k[1] * k[1]).sqrt();
            eprintln!(
                "sub-bin: k {k:?} n {n}: relative error {:.2e} (grid estimate {:.2e})",
                err / mag,
                {
                    let s0 = if c.k[0] * k[0] + c.k[1] * k[1] < 0.0 {
                        -1.0
                    } else {
                        1.0
                    };
                    ((c.k[0] * s0 - k[0]).powi(2) + (c.k[1] * s0 - k[1]).powi(2)).sqrt() / mag
                }
            );
            assert!(
                err / mag < 2e-4,
                "k {k:?}: got {:?}, rel err {}",
                r.k,
                err / mag
            );
            assert!(r.converged);
        }
    }

    #[test]
    fn median_by_buckets_is_the_selected_one() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in [4096usize, 4097, 10_000, 65_537] {
            // Exponential-like powers over many octaves, with repeated values and zeros.
            let v: Vec<f64> = (0..len)
                .map(|i| match i % 97 {
                    0 => 0.0,
                    1 => 1.5,
                    _ => (-((next() >> 11) as f64 / (1u64 << 53) as f64 + 1e-300).ln()) * 1e-7,
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let mut w = v.clone();
            assert_eq!(
                median_of(&mut w).to_bits(),
                sorted[len / 2].to_bits(),
                "len {len}"
            );
        }
        // A negative value takes the plain selection, with the same answer.
        let mut v: Vec<f64> = (0..5000).map(|i| (i as f64 - 100.0) * 0.5).collect();
        assert_eq!(median_of(&mut v), 1200.0);
    }

    #[test]
    fn relative_phase_sign_flips_with_k() {
        let k = [0.08, 0.02];
        let n = 128;
        let r = cosine_plane(n, n, k, 0.0);
        let b = cosine_plane(n, n, k, 60f64.to_radians());
        let prep = prepare(&[r, b]);
        let (d, ratio) = relative_phase_deg(&prep, k);
        assert!((d - 60.0).abs() < 0.5, "{d}");
        assert!((ratio - 1.0).abs() < 1e-2);
        let (dm, _) = relative_phase_deg(&prep, [-k[0], -k[1]]);
        assert!((dm + 60.0).abs() < 0.5, "{dm}");
    }

    #[test]
    fn crb_decreases_with_snr_and_size() {
        let small = prepare(&[Plane::zeros(64, 64)]);
        let large = prepare(&[Plane::zeros(256, 256)]);
        assert!(crb_sigma_frequency(&small, 100.0) > crb_sigma_frequency(&small, 1000.0));
        assert!(crb_sigma_frequency(&small, 100.0) > crb_sigma_frequency(&large, 100.0));
    }
}
