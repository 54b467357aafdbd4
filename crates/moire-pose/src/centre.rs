//! The centre part's spectrum and peaks (§5.2, Eq. 5), with the thumbnail path (§6.3) for
//! peaks above the direct band.

use crate::diagnostics::PeakReport;
use crate::errors::EstimateError;
use crate::geometry::{self};
use crate::image_ops::Plane;
use crate::options::EstimateOptions;
use crate::spectrum::{self, Cluster, Prepared};
use crate::{lattice, thumbnail};

/// Canonical member of `±k`: `k_col > 0`, or `k_col = 0` and `k_row > 0`.
pub(crate) fn canonical(k: [f64; 2]) -> [f64; 2] {
    if k[0] < 0.0 || (k[0] == 0.0 && k[1] < 0.0) {
        [-k[0], -k[1]]
    } else {
        k
    }
}

/// The centre part's spectrum and its peaks.
pub(crate) struct CentreMeasurement {
    /// Peaks (canonical, grid/parabolic estimates), strongest first, for the hypothesis search.
    pub(crate) peaks: Vec<lattice::Peak>,
    pub(crate) clusters: Vec<Cluster>,
    pub(crate) thumbnail: Option<(thumbnail::ThumbnailRatio, Vec<thumbnail::ThumbnailPeak>)>,
    pub(crate) prep: Prepared,
    /// Upper band edge the peaks were searched up to, cycles/px.
    pub(crate) band_used: f64,
}

pub(crate) fn peak_report(k: [f64; 2], snr: f64, sigma: f64) -> PeakReport {
    PeakReport {
        k,
        f_cyc_per_px: (k[0] * k[0] + k[1] * k[1]).sqrt(),
        theta_deg: (-k[1]).atan2(k[0]).to_degrees(),
        snr,
        sigma_f_cyc_per_px: sigma,
    }
}

/// Spectrum of the centre part and its peaks; the thumbnail path when the strongest peak is
/// above the direct band. `harmonics`: the screen raster's ([`lattice::Harmonics`]).
// The centre's planes, their FFT plans and known spectrum, the options, band, lattice and
// raster: each an independent input of the measurement.
#[allow(clippy::too_many_arguments)]
pub(crate) fn measure_centre(
    fft: &spectrum::Fft,
    planes: &[Plane],
    known: Option<(spectrum::PowerGrid, spectrum::ClusterSearch)>,
    options: &EstimateOptions,
    band_lo: f64,
    fc: f64,
    harmonics: lattice::Harmonics,
    cell: geometry::CfaLattice,
    notes: &mut Vec<String>,
) -> Result<CentreMeasurement, EstimateError> {
    let side = planes.first().map_or(0, |p| p.width.min(p.height));
    let band_direct = options.max_direct_frac * fc;
    let band_ext = options.max_thumbnail_frac * fc;
    let prep = spectrum::prepare_in(planes, &fft.pool);
    // The channel selection searched the same band of the same spectrum.
    let (grid, search) = known.unwrap_or_else(|| {
        let grid = fft.power_grid(&prep);
        let search = spectrum::find_clusters(&grid, band_lo, band_ext, 4.0);
        (grid, search)
    });
    let bg = search.background_power.max(1e-300);
    let best_snr = search.clusters.first().map_or(0.0, |c| c.snr);
    if best_snr < options.min_snr {
        // Is there a strong peak below the band (too close to the critical distance)?
        let low = spectrum::find_clusters(&grid, 1.5 / side.max(1) as f64, band_lo, 4.0);
        if let Some(c) = low.clusters.first()
            && c.snr >= options.min_snr
        {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: c.k[0].hypot(c.k[1]),
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_ext,
            });
        }
        return Err(EstimateError::NoMoire {
            region: "centre part".into(),
            best_snr,
            min_snr: options.min_snr,
        });
    }
    // A much stronger peak below the band (too close to the critical distance) leaks over the
    // low band edge: its shoulders are not moiré of their own.
    let (mut low_p, mut low_f) = (0.0f64, 0.0);
    let lo_edge = 1.5 / side.max(1) as f64;
    // Only rows and columns nearer DC than `band_lo` hold such bins (in scan order).
    let low_cols: Vec<(usize, f64)> = (0..grid.nx)
        .map(|i| (i, spectrum::bin_frequency(i, grid.nx)))
        .filter(|(_, k)| k.abs() < band_lo)
        .collect();
    for j in 0..grid.ny {
        let ky = spectrum::bin_frequency(j, grid.ny);
        if ky.abs() >= band_lo {
            continue;
        }
        for &(i, kx) in &low_cols {
            let f = kx.hypot(ky);
            if f >= lo_edge && f < band_lo && grid.power[j * grid.nx + i] > low_p {
                low_p = grid.power[j * grid.nx + i];
                low_f = f;
            }
        }
    }
    let (beyond_p, beyond_f) = beyond_band_peak(&grid, band_ext, fc, cell);
    fft.pool.give_real(grid.power);
    if low_p > 4.0 * search.clusters[0].peak_power {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: low_f,
            min_cyc_per_px: band_lo,
            max_cyc_per_px: band_ext,
        });
    }
    // A moiré beyond the band's far edge but inside the alias cell (a roll of 20–30° puts a
    // fundamental there, up to 0.35 cycles/px on a square cell): the band sees only its
    // harmonics and cross terms, which a raster turned by about 45° also explains (on four
    // 28-pair runs, 7 wrong full-mode poses beyond the band, 1.2–1.4× off).
    if beyond_p > options.max_beyond_band_power_ratio * search.clusters[0].peak_power {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: beyond_f,
            min_cyc_per_px: band_lo,
            max_cyc_per_px: band_ext,
        });
    }
    let a = search.clusters[0];
    let fa = a.k[0].hypot(a.k[1]);
    let mag = |k: [f64; 2]| k[0].hypot(k[1]);
    let mut peaks: Vec<lattice::Peak> = search
        .clusters
        .iter()
        .filter(|c| mag(c.k) <= band_direct)
        .map(|c| lattice::Peak { k: c.k, snr: c.snr })
        .collect();
    let mut thumb = None;
    let mut band_used = band_direct;
    // Peaks weaker than this are likely noise: the band's median-normalised power is
    // exponential, so about N·2^(−t) of N bins exceed t by chance.
    let n_bins = (side * side).max(16) as f64;
    let floor = (options.min_snr / 2.0).max(n_bins.log2() + 4.0);
    let above = search
        .clusters
        .iter()
        .any(|c| mag(c.k) > band_direct && c.snr >= floor);
    if fa > band_direct && !options.thumbnail {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: fa,
            min_cyc_per_px: band_lo,
            max_cyc_per_px: band_direct,
        });
    }
    if options.thumbnail && above {
        // §6.3: the peaks above the direct band are recovered through the thumbnail (Eq. 11).
        let [d_min, d_max] = options.thumbnail_delta_range;
        let ratio = thumbnail::thumbnail_ratio(planes, d_min, d_max);
        let recovered = thumbnail::recover_peaks(fft, planes, &ratio, &prep, band_lo, band_ext, 8);
        if recovered.is_empty() && fa > band_direct {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: fa,
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_direct,
            });
        }
        if fa > band_direct {
            notes.push(format!("moiré at {fa:.4} cycles/px is above the direct band ({band_direct:.4}); thumbnail δ = {:.3}", ratio.delta));
        } else {
            notes.push(format!("peaks above the direct band ({band_direct:.4}) recovered by the thumbnail, δ = {:.3}", ratio.delta));
        }
        let tol = 1.5 / side.max(1) as f64;
        for t in &recovered {
            let k = canonical(t.k);
            if mag(k) <= band_direct || peaks.iter().any(|p| geometry::dist2(p.k, k) < tol) {
                continue;
            }
            peaks.push(lattice::Peak {
                k,
                snr: spectrum::power_at(&prep, k) / bg,
            });
        }
        // The spectrum's strongest cluster is a peak whether or not the thumbnail recovered it
        // (S1 × C1 at 436 mm, roll 1°, tilt 10°: the X raster's fundamental at 0.183
        // cycles/px, SNR 4.5·10⁴, was not recovered, and the reading built without it
        // misfitted its CFA-only colour phases by 144°). Unless a peak lies within two match
        // tolerances of it: the same moiré, whose chirp across a tilted centre part can put the
        // grid's and the thumbnail's estimates several bins apart (S1 × C2 at 428 mm, tilt
        // 15°: 5 bins), and two peaks there would take one label.
        // On a centred lattice (PenTile) the two fundamentals are equally strong (the
        // checkerboard is the same along both diagonals): the strongest cluster's partner
        // ([`crate::channel::is_partner`]) is the other one and is kept the same way (S5 × C1
        // at 165.6 mm, roll 21°, tilt 7°, seed 4545: without it the full mode refused the
        // photo, `field_misfit`; it is the one of 60 S5 photos the rule changed).
        let reach = 2.0 * options.peak_match_bins / side.max(1) as f64;
        let mut kept = vec![a];
        if harmonics == lattice::Harmonics::EvenSum
            && let Some(b) = search
                .clusters
                .iter()
                .skip(1)
                .find(|c| crate::channel::is_partner(a.k, c.k, &options.pair_rule))
        {
            kept.push(*b);
        }
        for c in kept {
            let near = |k: [f64; 2]| {
                geometry::dist2(k, c.k) < reach || geometry::dist2(k, [-c.k[0], -c.k[1]]) < reach
            };
            if !peaks.iter().any(|p| near(p.k)) {
                peaks.push(lattice::Peak { k: c.k, snr: c.snr });
            }
        }
        band_used = band_ext;
        thumb = Some((ratio, recovered));
    }
    peaks.sort_by(|a, b| b.snr.total_cmp(&a.snr));
    // Weak peaks explain little and cost matches by chance.
    peaks.retain(|p| p.snr >= floor);
    peaks.truncate(options.max_peaks);
    Ok(CentreMeasurement {
        peaks,
        clusters: search.clusters,
        thumbnail: thumb,
        prep,
        band_used,
    })
}

/// The strongest bin of `grid` beyond the band's far edge `band_ext` (cycles/px) that is
/// still inside the analysis channel's alias cell, the frequencies whose nearest point of
/// `cell` (lattice frequency `fc`) is the origin: `(power, |k| in cycles/px)`, `(0, 0)` when
/// there is none. An in-band moiré's replicas across the cell's edge lie outside the cell and
/// are not counted; its leakage over the band's edge is weaker than its peak.
fn beyond_band_peak(
    grid: &spectrum::PowerGrid,
    band_ext: f64,
    fc: f64,
    cell: geometry::CfaLattice,
) -> (f64, f64) {
    let (mut best_p, mut best_f) = (0.0f64, 0.0);
    // Only bins within the cell's reach along each axis can be inside it.
    let reach = cell.cell_axis_reach(fc) + 1e-12;
    let within = |n: usize| {
        (0..n)
            .map(move |i| (i, spectrum::bin_frequency(i, n)))
            .filter(move |(_, k)| k.abs() <= reach)
    };
    let cols: Vec<(usize, f64)> = within(grid.nx).collect();
    for (j, ky) in within(grid.ny) {
        for &(i, kx) in &cols {
            let f = kx.hypot(ky);
            if f <= band_ext || cell.nearest([kx, ky], fc) != [0.0, 0.0] {
                continue;
            }
            let p = grid.power[j * grid.nx + i];
            if p > best_p {
                best_p = p;
                best_f = f;
            }
        }
    }
    (best_p, best_f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::CfaLattice;

    /// A 100 × 100 grid (bins 0.01 cycles/px apart), dark but for `bins` (col, row, power).
    fn grid(bins: &[(usize, usize, f64)]) -> spectrum::PowerGrid {
        let mut power = vec![0.0; 100 * 100];
        for &(i, j, p) in bins {
            power[j * 100 + i] = p;
        }
        spectrum::PowerGrid {
            nx: 100,
            ny: 100,
            power,
            noise_floor: 0.0,
        }
    }

    #[test]
    fn the_beyond_band_peak_is_sought_inside_the_alias_cell_only() {
        // (0.22, 0.14): |k| = 0.261, beyond a 0.245 band, nearest the origin of the square
        // cell of f_c = 0.5 (R or B). (0.27, 0): nearer (0.5, 0), a replica, not counted
        // however strong. (0.20, 0.10): in band.
        let g = grid(&[(22, 14, 5.0), (27, 0, 50.0), (20, 10, 2.0)]);
        let (p, f) = beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Square);
        assert_eq!(p, 5.0);
        assert!((f - 0.22f64.hypot(0.14)).abs() < 1e-12, "{f}");
        // The row of (0.22, −0.14) is bin 86 (unshifted order).
        let g = grid(&[(22, 86, 3.0)]);
        assert_eq!(beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Square).0, 3.0);
        // Green's quincunx cell is the diamond |k_col| + |k_row| ≤ f_c: (0.30, 0.10) is inside
        // it (outside the square), (0.30, 0.25) is not.
        let g = grid(&[(30, 10, 4.0), (30, 25, 40.0)]);
        assert_eq!(
            beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Quincunx).0,
            4.0
        );
        assert_eq!(beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Square).0, 0.0);
        // The diamond reaches f_c along both axes: (0.05, 0.40) and (0.40, 0.05) are inside it,
        // past the square's diagonal reach of 0.354.
        for (i, j) in [(5, 40), (40, 5)] {
            let g = grid(&[(i, j, 6.0), (20, 10, 2.0)]);
            let (p, f) = beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Quincunx);
            assert_eq!(p, 6.0, "({i}, {j})");
            assert!((f - 0.05f64.hypot(0.40)).abs() < 1e-12, "{f}");
        }
        // Nothing beyond the band.
        let g = grid(&[(20, 10, 2.0)]);
        assert_eq!(
            beyond_band_peak(&g, 0.245, 0.5, CfaLattice::Square),
            (0.0, 0.0)
        );
    }
}
