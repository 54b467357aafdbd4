//! The analysis channel (§5.1): which colour combination of the centre part carries the
//! moiré best.

use crate::image_ops::{self, Channel, Plane};
use serde::Serialize;

use crate::spectrum::{self, Cluster};

/// One candidate channel's score in [`select_channel`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChannelScore {
    /// The candidate.
    pub channel: Channel,
    /// Its pair score ([`pair_score`]: the smaller SNR of its two moiré clusters), `None` where
    /// it was not searched because its `bound` was below the winner's score.
    pub score: Option<f64>,
    /// Upper bound of the score ([`pair_snr_bound`]).
    pub bound: f64,
}

/// The analysis channel and, where it was chosen by [`select_channel`], the chosen candidate's
/// spectrum of the centre part and its clusters (which the centre measurement reuses).
pub struct ChannelChoice {
    /// The channel.
    pub channel: Channel,
    /// Each candidate's score, in [`Channel::CANDIDATES`] order (empty when the channel was
    /// requested).
    pub scores: Vec<ChannelScore>,
    /// The chosen candidate's power spectrum and its clusters in the searched band.
    pub spectrum: Option<(spectrum::PowerGrid, spectrum::ClusterSearch)>,
}

/// Chooses the analysis channel: for [`Channel::Auto`] the candidate whose two moiré clusters
/// (strongest and its ≈ 90° partner) have the highest smaller peak-to-background ratio (the
/// first in [`Channel::CANDIDATES`] order among equals). The candidates are linear combinations
/// of R, G and B, so R, G and B are transformed once and each candidate's spectrum is
/// combined from them.
///
/// The cluster search (§6.2.2) is the costly part, and [`pair_snr_bound`] bounds the
/// score from above without it: the candidates are searched in the order of that bound, and
/// those whose bound is below the best score found are not searched (they cannot win, so the
/// choice is the one an exhaustive search makes).
///
/// `prep` holds the centre part's prepared R, G and B planes.
pub fn select_channel(
    fft: &spectrum::Fft,
    prep: &spectrum::Prepared,
    requested: Channel,
    band_lo: f64,
    band_hi: f64,
    rule: &PairRule,
) -> ChannelChoice {
    if requested != Channel::Auto {
        return ChannelChoice {
            channel: requested,
            scores: Vec::new(),
            spectrum: None,
        };
    }
    let (nx, ny) = (prep.width, prep.height);
    let ffts = [0, 1, 2].map(|i| fft.fft2_half(&prep.planes[i], nx, ny));
    let half = ffts[0].half;
    // The noise floor of one plane of this region (`noise_floor_power` sums over planes).
    let floor_per_plane = prep.noise_floor_power() / prep.planes.len().max(1) as f64;
    // A candidate's power at index `h` of the half spectra, and at grid bin `b` (its mirror's
    // where it is not in the half: with real weights the candidates' powers are exactly
    // symmetric). The bound reads only the band and the neighbours of its strong bins; the
    // whole grid of a searched candidate goes in a buffer refilled per candidate (the
    // leader's is kept).
    let power_half = |weights: &[[f64; 3]], h: usize| {
        let f = [ffts[0].data[h], ffts[1].data[h], ffts[2].data[h]];
        weights
            .iter()
            .map(|wt| (f[0] * wt[0] + f[1] * wt[1] + f[2] * wt[2]).norm_sqr())
            .fold(0.0, |a, p| a + p)
    };
    let power_at =
        |weights: &[[f64; 3]], b: usize| power_half(weights, ffts[0].index(b % nx, b / nx));
    let mut spare: Vec<f64> = fft.pool.real(nx * ny);
    let grid_of = |ch: Channel, spare: &mut Vec<f64>| {
        let weights = ch.weights();
        let mut power = std::mem::take(spare);
        let mut half_power = fft.pool.real(half * ny);
        half_power.extend((0..half * ny).map(|h| power_half(&weights, h)));
        spectrum::to_grid(&mut power, nx, ny, half, &half_power);
        fft.pool.give_real(half_power);
        spectrum::PowerGrid {
            nx,
            ny,
            power,
            noise_floor: floor_per_plane * weights.len() as f64,
        }
    };
    let band = band_bins(nx, ny, band_lo, band_hi);
    // Every candidate's band powers in one pass over the three transforms (they are each
    // larger than the cache; a pass per candidate reads them nine times).
    let weights: Vec<Vec<[f64; 3]>> = Channel::CANDIDATES.iter().map(|ch| ch.weights()).collect();
    let mut band_powers: Vec<Vec<f64>> =
        weights.iter().map(|_| fft.pool.real(band.len())).collect();
    for &b in &band {
        // Band bins lie in the canonical half: `b = j·nx + i` with `i < half`.
        let h = ffts[0].index(b % nx, b / nx);
        for (powers, wts) in band_powers.iter_mut().zip(&weights) {
            powers.push(power_half(wts, h));
        }
    }
    let mut scores: Vec<ChannelScore> = Channel::CANDIDATES
        .iter()
        .zip(&weights)
        .zip(band_powers)
        .map(|((&ch, weights), powers)| {
            let floor = floor_per_plane * weights.len() as f64;
            let bound = pair_snr_bound(
                |b| power_at(weights, b),
                (nx, ny),
                floor,
                &band,
                &powers,
                rule,
                &fft.pool,
            );
            fft.pool.give_real(powers);
            ChannelScore {
                channel: ch,
                score: None,
                bound,
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..scores.len()).collect();
    // Highest bound first; equal bounds in candidate order.
    order.sort_by(|&a, &b| scores[b].bound.total_cmp(&scores[a].bound).then(a.cmp(&b)));
    let mut best: Option<(usize, f64, spectrum::PowerGrid, spectrum::ClusterSearch)> = None;
    for i in order {
        if best.as_ref().is_some_and(|b| scores[i].bound < b.1) {
            // This and every later candidate (lower bounds) cannot reach the best score.
            break;
        }
        let grid = grid_of(scores[i].channel, &mut spare);
        let s = spectrum::find_clusters(&grid, band_lo, band_hi, rule.min_bin_snr);
        let score = pair_score(&s.clusters, rule);
        scores[i].score = Some(score);
        // The first candidate (in candidate order) with the highest score wins.
        if best
            .as_ref()
            .is_none_or(|b| score > b.1 || (score == b.1 && i < b.0))
        {
            if let Some((_, _, old, _)) = best.replace((i, score, grid, s)) {
                spare = old.power;
            }
        } else {
            spare = grid.power;
        }
    }
    fft.pool.give_real(spare);
    for f in ffts {
        fft.pool.give_complex(f.data);
    }
    match best {
        Some((i, _, grid, search)) => ChannelChoice {
            channel: Channel::CANDIDATES[i],
            scores,
            spectrum: Some((grid, search)),
        },
        None => ChannelChoice {
            channel: Channel::ChromaPair,
            scores,
            spectrum: None,
        },
    }
}

/// Score of a cluster list for channel selection: the smaller SNR of the strongest cluster and
/// its best partner (≈ 90° away, similar magnitude), so that a channel in which one raster's
/// moiré cancels (R+B for the Y raster of an RGB stripe, whose R and B moiré are in antiphase)
/// is not chosen.
pub(crate) fn pair_score(clusters: &[Cluster], rule: &PairRule) -> f64 {
    let Some(a) = clusters.first() else {
        return 0.0;
    };
    let b = clusters.iter().skip(1).find(|c| is_partner(a.k, c.k, rule));
    b.map_or(0.0, |b| a.snr.min(b.snr))
}

/// The tests of the channel selection's pair score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PairRule {
    /// Smallest power of a cluster bin, band medians (4: a bin of exponential noise exceeds
    /// it with probability 1/16, and the local-contrast test removes most of those).
    pub min_bin_snr: f64,
    /// Smallest angle between the lines of a cluster and its partner, degrees (60: the two
    /// rasters' moiré are about 90° apart; a harmonic of one raster is ≈ 0°).
    pub min_angle_deg: f64,
    /// Smallest magnitude of a partner relative to the cluster's, and largest inverted (0.6:
    /// the two rasters' moiré have similar frequencies at tilts within the working range).
    pub magnitude_ratio: f64,
}

impl Default for PairRule {
    fn default() -> Self {
        PairRule {
            min_bin_snr: 4.0,
            min_angle_deg: 60.0,
            magnitude_ratio: 0.6,
        }
    }
}

/// Whether `b` is a partner of the cluster at `a` in [`pair_score`]: their lines more than
/// `rule.min_angle_deg` apart and their magnitudes within a factor `rule.magnitude_ratio`.
pub(crate) fn is_partner(a: [f64; 2], b: [f64; 2], rule: &PairRule) -> bool {
    let (fa, f) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
    line_angle_deg(b, a) > rule.min_angle_deg
        && f > rule.magnitude_ratio * fa
        && f < fa / rule.magnitude_ratio
}

/// [`is_partner`] for some `a'`, `b'` within `slack` cycles/px of `a` and `b` (loosened
/// tests, for the bound [`pair_snr_bound`]).
pub(crate) fn may_be_partner(a: [f64; 2], b: [f64; 2], slack: f64, rule: &PairRule) -> bool {
    let (fa, f) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
    let turn = |f: f64| {
        if f > slack {
            (slack / f).asin().to_degrees()
        } else {
            90.0
        }
    };
    let eps = 1e-9;
    line_angle_deg(b, a) + turn(fa) + turn(f) + eps > rule.min_angle_deg
        && f + slack + eps > rule.magnitude_ratio * (fa - slack)
        && f - slack - eps < (fa + slack) / rule.magnitude_ratio
}

/// The analysis planes of a region: the channel's combinations, optionally enhanced.
pub fn analysis_planes(
    rgb: &[Plane; 3],
    channel: Channel,
    enhance: bool,
    pool: &spectrum::Pool,
) -> Vec<Plane> {
    let planes = channel.planes_in(rgb, pool);
    if enhance {
        let enhanced = planes.iter().map(image_ops::enhance_paper).collect();
        pool.give_planes(planes);
        enhanced
    } else {
        planes
    }
}

/// Angle in degrees between the lines of `a` and `b` (0–90).
pub(crate) fn line_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let d =
        (a[0] * b[0] + a[1] * b[1]).abs() / ((a[0].hypot(a[1])) * (b[0].hypot(b[1]))).max(1e-300);
    d.clamp(0.0, 1.0).acos().to_degrees()
}

/// The grid indices of the bins of an `nx × ny` FFT grid whose frequency magnitude lies in
/// `[band_lo, band_hi]` cycles/px (by the membership test of [`spectrum::find_clusters`]), in
/// the canonical half-plane (`k_col > 0`, or `k_col = 0` and `k_row > 0`), column by column
/// (the order of [`spectrum::HalfSpectrum`]'s data).
///
/// The spectra of real planes are Hermitian, and the channel selection's powers are exactly
/// symmetric (`|F(−k)|² = |F(k)|²` to the bit: the transforms' mirror bins are exact
/// conjugates), so the other half repeats each power once: the half band has the whole band's
/// upper median, and its peaks are the whole band's canonical ones. Where a bin that is its
/// own mirror lies in the band (the Nyquist bins, only with `band_hi ≥ 0.5`) the whole band is
/// returned.
pub(crate) fn band_bins(nx: usize, ny: usize, band_lo: f64, band_hi: f64) -> Vec<usize> {
    // Rows and columns beyond `band_hi` hold no band bin.
    let near = |n: usize| -> Vec<(usize, f64)> {
        (0..n)
            .map(|i| (i, spectrum::bin_frequency(i, n)))
            .filter(|(_, k)| k.abs() <= band_hi)
            .collect()
    };
    let (rows, cols) = (near(ny), near(nx));
    let mut bins = Vec::new();
    let mut own_mirror = false;
    for &(i, kx) in &cols {
        for &(j, fy) in &rows {
            let m = (kx * kx + fy * fy).sqrt();
            if m >= band_lo && m <= band_hi {
                own_mirror |= (i == 0 || 2 * i == nx) && (j == 0 || 2 * j == ny);
                bins.push((j * nx + i, kx > 0.0 || (kx == 0.0 && fy > 0.0)));
            }
        }
    }
    bins.into_iter()
        .filter(|&(_, canonical)| canonical || own_mirror)
        .map(|(b, _)| b)
        .collect()
}

/// Candidate peaks [`pair_snr_bound`] orders at a time.
const CANDIDATE_BLOCK: usize = 256;

/// An upper bound of [`pair_score`] of the clusters [`spectrum::find_clusters`] finds under
/// `rule` in a power spectrum (`power` of each bin of the `nx × ny` grid, its background at
/// least `noise_floor`), without its blur and flood fill; `band` holds the band's bins of the
/// canonical half-plane ([`band_bins`]; the powers must be symmetric, `power(−k) = power(k)`).
///
/// A cluster's peak is a foreground bin (above `rule.min_bin_snr` × the band's median) that no
/// 8-neighbour exceeds; the candidates are every such bin, with margins for the rounding of the
/// log power `find_clusters` compares, so they include every cluster's peak. The score pairs the
/// strongest cluster with a partner ([`is_partner`], here with the slack of the
/// clusters' sub-bin offsets); the bound is the best `min(a, b)` over candidate pairs that could
/// be partners, over the background `find_clusters` takes. `0` when no pair qualifies.
/// `band_powers` holds `power` of each bin of `band`, in its order.
pub fn pair_snr_bound(
    power: impl Fn(usize) -> f64,
    (nx, ny): (usize, usize),
    noise_floor: f64,
    band: &[usize],
    band_powers: &[f64],
    rule: &PairRule,
    pool: &spectrum::Pool,
) -> f64 {
    if band.is_empty() {
        return 0.0;
    }
    let mut sorted = pool.real(band.len());
    sorted.extend_from_slice(band_powers);
    let median = spectrum::median_of(&mut sorted)
        .max(noise_floor)
        .max(1e-300);
    pool.give_real(sorted);
    const MARGIN: f64 = 1e-9;
    let gate = median * rule.min_bin_snr * (1.0 - MARGIN);
    // Shifted coordinates (DC at (n/2, n/2)), where `find_clusters` looks for neighbours
    // (those beyond the grid's edge do not count).
    let to_shifted = |g: usize, n: usize| ((g + n / 2) % n) as isize;
    let to_grid = |s: isize, n: usize| (s as usize + n - n / 2) % n;
    let (cx, cy) = ((nx / 2) as isize, (ny / 2) as isize);
    // The canonical bin of a candidate peak, `None` where a neighbour beats it.
    let classify = |b: usize, p: f64| -> Option<(isize, isize)> {
        let (i, j) = (b % nx, b / nx);
        let (si, sj) = (to_shifted(i, nx), to_shifted(j, ny));
        let beaten = (-1isize..=1).any(|dj| {
            (-1isize..=1).any(|di| {
                let (ii, jj) = (si + di, sj + dj);
                (di, dj) != (0, 0)
                    && ii >= 0
                    && jj >= 0
                    && ii < nx as isize
                    && jj < ny as isize
                    && power(to_grid(jj, ny) * nx + to_grid(ii, nx)) > p * (1.0 + MARGIN)
            })
        });
        let (ki, kj) = (si - cx, sj - cy);
        (!beaten).then_some(if ki > 0 || (ki == 0 && kj > 0) {
            (ki, kj)
        } else {
            (-ki, -kj)
        })
    };
    // Bins above the gate, strongest first; they become peaks (one per canonical bin, its
    // larger member) only as far as the pair search below reaches down the list.
    let mut cand: Vec<(f64, usize)> = band
        .iter()
        .zip(band_powers)
        .filter(|&(_, &p)| p > gate)
        .map(|(&b, &p)| (p, b))
        .collect();
    // The search reads the list from the top and rarely far: it is ordered a block at a time
    // (the bound is the same for any order of equal powers).
    let strongest_first = |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0);
    let (mut next, mut ordered) = (0usize, 0usize);
    let mut peaks: Vec<((isize, isize), f64)> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut peak = |i: usize, peaks: &mut Vec<((isize, isize), f64)>| {
        while peaks.len() <= i {
            if next == ordered {
                let rest = &mut cand[ordered..];
                let k = CANDIDATE_BLOCK.min(rest.len());
                if k == 0 {
                    return None;
                }
                if k < rest.len() {
                    rest.select_nth_unstable_by(k - 1, strongest_first);
                }
                rest[..k].sort_unstable_by(strongest_first);
                ordered += k;
            }
            let (p, b) = cand[next];
            next += 1;
            if let Some(key) = classify(b, p)
                && seen.insert(key)
            {
                peaks.push((key, p));
            }
        }
        Some(peaks[i])
    };
    // A cluster's `k` is its peak bin's centre moved by at most half a bin per axis.
    let slack = (0.5 / nx as f64).hypot(0.5 / ny as f64);
    let k_of = |(ki, kj): (isize, isize)| [ki as f64 / nx as f64, kj as f64 / ny as f64];
    let mut best = 0.0f64;
    let mut a_i = 0;
    while let Some((ka, pa)) = peak(a_i, &mut peaks) {
        if pa <= best {
            break;
        }
        let mut b_i = 0;
        while let Some((kb, pb)) = peak(b_i, &mut peaks) {
            if pb <= best {
                break;
            }
            if b_i != a_i && may_be_partner(k_of(ka), k_of(kb), slack, rule) {
                best = best.max(pa.min(pb));
                break;
            }
            b_i += 1;
        }
        a_i += 1;
    }
    best / median * (1.0 + MARGIN)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn bounds_skip_only_candidates_that_cannot_win() {
        // Two gratings 90° apart, in antiphase between R and B (a chroma moiré), a weak one in
        // G, and noise.
        let n = 160;
        let mut rgb = [Plane::zeros(n, n), Plane::zeros(n, n), Plane::zeros(n, n)];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut noise = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for y in 0..n {
            for x in 0..n {
                let (xf, yf) = (x as f64, y as f64);
                let a = (2.0 * PI * (0.11 * xf + 0.02 * yf)).cos();
                let b = (2.0 * PI * (-0.02 * xf + 0.11 * yf) + 1.0).cos();
                let i = y * n + x;
                rgb[0].data[i] = 0.5 + 0.1 * a + 0.05 * b + 0.02 * noise();
                rgb[1].data[i] = 0.5 + 0.01 * a + 0.02 * noise();
                rgb[2].data[i] = 0.5 - 0.1 * a + 0.05 * b + 0.02 * noise();
            }
        }
        let fft = spectrum::Fft::default();
        let rule = PairRule::default();
        let (lo, hi) = (6.0 / n as f64, 0.3);
        let choice = select_channel(&fft, &spectrum::prepare(&rgb), Channel::Auto, lo, hi, &rule);
        // Every candidate searched the long way: its planes transformed on their own.
        let exhaustive: Vec<f64> = Channel::CANDIDATES
            .iter()
            .map(|ch| {
                let grid = fft.power_grid(&spectrum::prepare(&ch.planes(&rgb)));
                pair_score(
                    &spectrum::find_clusters(&grid, lo, hi, rule.min_bin_snr).clusters,
                    &rule,
                )
            })
            .collect();
        let mut skipped = 0;
        for (s, &full) in choice.scores.iter().zip(&exhaustive) {
            // The two routes to a spectrum differ by rounding only.
            assert!(
                s.bound >= full * (1.0 - 1e-6),
                "{s:?} below its score {full}"
            );
            match s.score {
                Some(v) => assert!((v - full).abs() <= 1e-6 * full.max(1.0), "{s:?} vs {full}"),
                None => skipped += 1,
            }
        }
        let best = exhaustive
            .iter()
            .enumerate()
            .fold(0, |b, (i, &v)| if v > exhaustive[b] { i } else { b });
        assert_eq!(
            choice.channel,
            Channel::CANDIDATES[best],
            "{:?}",
            choice.scores
        );
        assert!(skipped > 0, "no candidate was skipped: {:?}", choice.scores);
    }
}
