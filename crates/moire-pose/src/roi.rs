//! ROI spectra (§6.2.1): one windowed spectrum per ROI, searched for the labelled features a
//! raster hypothesis predicts there.

use crate::centre::peak_report;
use crate::channel::analysis_planes;
use crate::diagnostics::PeakReport;
use crate::errors::EstimateError;
use crate::geometry::{self};
use crate::image_ops::{Channel, Rect};
use crate::image_view::ImageView;
use crate::lattice;
use crate::options::EstimateOptions;
use crate::spectrum::{self, Prepared};

/// ROI side (px) for a moiré of vector `k`: enough for `roi_cycles` cycles, at least
/// `roi_min_side_px`, at most the centre part's side (the paper's tentative ROI). The paper's
/// `R' = 4f'` (Nyquist with margin) would give too few cycles for a sub-bin estimate.
pub fn roi_side_px(k: [f64; 2], options: &EstimateOptions, centre_side_px: u32) -> u32 {
    let f = (k[0] * k[0] + k[1] * k[1]).sqrt().max(1e-6);
    let want = (options.roi_cycles / f).ceil();
    let lo = options.roi_min_side_px.min(centre_side_px) as f64;
    want.clamp(lo, centre_side_px as f64) as u32
}

/// Features measured in one ROI.
pub(crate) struct LocalFeatures {
    /// Measured features (label, lattice point and signed `k`), those above the SNR floor.
    pub features: Vec<lattice::Feature>,
    /// Reports in the order measured, `None` where too weak or blended.
    pub reports: Vec<Option<PeakReport>>,
}

impl LocalFeatures {
    /// The report of the best measured pure-raster feature (X or Y), else the first one.
    pub fn primary(&self, y_raster: bool) -> PeakReport {
        let pick = self
            .features
            .iter()
            .zip(self.reports.iter().flatten())
            .filter(|(f, _)| f.pure(!y_raster))
            .max_by(|a, b| a.0.snr.total_cmp(&b.0.snr))
            .map(|(_, r)| *r);
        pick.or_else(|| self.reports.iter().flatten().next().copied())
            .unwrap_or(peak_report([0.0; 2], 0.0, f64::INFINITY))
    }
}

/// The windowed spectrum of one ROI and its background level, measured once and searched for
/// the features of any number of raster hypotheses.
pub(crate) struct RoiSpectrum {
    prep: Prepared,
    grid: spectrum::PowerGrid,
    /// Median power over the band above 2 cycles per ROI.
    bg: f64,
    /// Sub-bin refinements by start bin: the fits from rival readings search the same ROIs
    /// and mostly land on the same bins (each refinement is several passes over the ROI).
    refined: spectrum::Refinements,
}

impl RoiSpectrum {
    /// The analysis planes of `rect`, windowed, and their power spectrum.
    pub fn measure(
        image: ImageView<'_>,
        fft: &spectrum::Fft,
        rect: Rect,
        channel: Channel,
        options: &EstimateOptions,
    ) -> RoiSpectrum {
        let rgb = image.rgb_planes_in(rect, &fft.pool);
        let planes = analysis_planes(&rgb, channel, options.enhance, &fft.pool);
        fft.pool.give_planes(rgb);
        let prep = spectrum::prepare_in(&planes, &fft.pool);
        fft.pool.give_planes(planes);
        let grid = fft.power_grid(&prep);
        let (nx, ny) = (grid.nx, grid.ny);
        let lo = 2.0 / nx.min(ny) as f64;
        let mut band: Vec<f64> = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let k = [
                    spectrum::bin_frequency(i, nx),
                    spectrum::bin_frequency(j, ny),
                ];
                // `|k| ≥ lo`, as `hypot` decides it.
                if !geometry::nearer_than(k, [0.0, 0.0], lo) {
                    band.push(grid.power[j * nx + i]);
                }
            }
        }
        let median = if band.is_empty() {
            0.0
        } else {
            spectrum::median_of(&mut band)
        };
        let bg = median.max(grid.noise_floor).max(1e-300);
        RoiSpectrum {
            prep,
            grid,
            bg,
            refined: Default::default(),
        }
    }

    /// The labelled features `labels`, predicted from the local projected raster
    /// `(fpx, fpy)`: for each, the strongest FFT bin within a search radius of its predicted
    /// alias that is nearer to it than to any other low-order alias of the raster (so a weak
    /// Y-raster peak is not replaced by a strong harmonic), then sub-bin refinement when
    /// `options.subbin`.
    ///
    /// # Errors
    /// [`EstimateError::NoMoire`] when no feature reaches `options.min_snr`;
    /// [`EstimateError::OutOfBand`] when the best one is coarser than `min_cycles` across the
    /// ROI.
    #[allow(clippy::too_many_arguments)]
    pub fn features(
        &self,
        options: &EstimateOptions,
        labels: &[lattice::Feature],
        fpx: [f64; 2],
        fpy: [f64; 2],
        fc: f64,
        lattice: lattice::CfaLattice,
        region: &str,
    ) -> Result<LocalFeatures, EstimateError> {
        let (prep, grid, bg) = (&self.prep, &self.grid, self.bg);
        let (nx, ny) = (grid.nx, grid.ny);
        let nmin = nx.min(ny) as f64;
        let lo = 2.0 / nmin;
        // Every low-order alias of the predicted raster (both signs): the Voronoi competitors.
        let mut all = Vec::new();
        for n in 0..=3i32 {
            for m in -3..=3i32 {
                if n == 0 && m == 0 {
                    continue;
                }
                let (_, k) = lattice::alias(fpx, fpy, n, m, fc, lattice);
                all.push((n, m, k));
                all.push((n, m, [-k[0], -k[1]]));
            }
        }
        let f_p = fpx[0].hypot(fpx[1]);
        let mut out = LocalFeatures {
            features: Vec::new(),
            reports: Vec::new(),
        };
        let mut best_snr = 0.0f64;
        let mut best_f = 0.0;
        for lab in labels {
            let (g, k_pred) = lattice::alias(fpx, fpy, lab.n, lab.m, fc, lattice);
            let radius = 0.05 * f_p * lab.order() as f64 + 4.0 / nmin;
            let mut best = (f64::NEG_INFINITY, k_pred);
            // Only the bins within the radius (frequencies wrap modulo 1 cycle/px).
            let (ri, rj) = (
                (radius * nx as f64).ceil() as isize + 1,
                (radius * ny as f64).ceil() as isize + 1,
            );
            let (ci, cj) = (
                (k_pred[0] * nx as f64).round() as isize,
                (k_pred[1] * ny as f64).round() as isize,
            );
            for dj in -rj..=rj {
                for di in -ri..=ri {
                    let (ii, jj) = (ci + di, cj + dj);
                    let k = [ii as f64 / nx as f64, jj as f64 / ny as f64];
                    if k[0].abs() >= 0.5 || k[1].abs() >= 0.5 {
                        continue;
                    }
                    let d = geometry::dist2(k, k_pred);
                    if d > radius || k[0].hypot(k[1]) < lo {
                        continue;
                    }
                    let i = ii.rem_euclid(nx as isize) as usize;
                    let j = jj.rem_euclid(ny as isize) as usize;
                    let p = grid.power[j * nx + i];
                    if p <= best.0 {
                        continue;
                    }
                    let nearer_other = all.iter().any(|&(n, m, ka)| {
                        !(n == lab.n && m == lab.m) && geometry::dist2(k, ka) < d
                    });
                    if nearer_other {
                        continue;
                    }
                    best = (p, k);
                }
            }
            // The refinement's last evaluation is the power at its `k`.
            let (k, power) = if options.subbin {
                let r = self.refined.refine(prep, best.1);
                (r.k, r.power)
            } else {
                (best.1, spectrum::power_at(prep, best.1))
            };
            let snr = power / bg;
            // The best SNR over every label, accepted or not: the error below reports it.
            if snr > best_snr {
                best_snr = snr;
                best_f = k[0].hypot(k[1]);
            }
            if !(snr.is_finite() && snr >= options.min_snr) {
                out.reports.push(None);
                continue;
            }
            out.features.push(lattice::Feature {
                n: lab.n,
                m: lab.m,
                harmonics: lab.harmonics,
                g,
                k,
                snr,
            });
            out.reports.push(Some(peak_report(
                k,
                snr,
                spectrum::crb_sigma_frequency(prep, snr) / lab.order().max(1) as f64,
            )));
        }
        let f_lo = options.min_cycles / nmin;
        if best_snr >= options.min_snr && best_f < f_lo && out.features.len() == 1 {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: best_f,
                min_cyc_per_px: f_lo,
                max_cyc_per_px: options.max_thumbnail_frac * fc,
            });
        }
        if best_snr < options.min_snr {
            return Err(EstimateError::NoMoire {
                region: region.into(),
                best_snr,
                min_snr: options.min_snr,
            });
        }
        // A peak blended with a stronger raster's harmonic measures neither.
        let test = lattice::BlendTest {
            fpx,
            fpy,
            fc,
            lattice,
            side_px: nmin,
            strengths: lattice::fundamental_snrs(&out.features),
            blend_bins: options.blend_bins,
            source_ratio: options.blend_source_ratio,
        };
        let mut kept = out.features.iter();
        let mut features = Vec::with_capacity(out.features.len());
        for r in &mut out.reports {
            if r.is_none() {
                continue;
            }
            let Some(f) = kept.next() else { break };
            if test.blends(f) {
                *r = None;
            } else {
                features.push(*f);
            }
        }
        out.features = features;
        Ok(out)
    }
}
