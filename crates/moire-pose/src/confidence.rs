//! The heuristic confidence of an estimate (see the crate docs).

use crate::diagnostics::Diagnostics;
use crate::options::EstimateOptions;

/// Heuristic confidence (see the crate docs).
pub(crate) fn confidence(d: &Diagnostics, options: &EstimateOptions, distance_mm: f64) -> f64 {
    let snr_min = d
        .pois
        .iter()
        .map(|p| p.peak.snr)
        .chain([d.centre_x.snr, d.centre_y.snr])
        .fold(f64::INFINITY, f64::min);
    let s_snr = ((snr_min / options.min_snr).log10() / 2.0).clamp(0.0, 1.0);
    let s_cons = (-(d.multilateration_residual_mm / (0.01 * distance_mm)).powi(2)).exp();
    let s_col = match d.colour_phase.indicated_side {
        Some(side) if d.colour_phase.conclusive => {
            if side == d.branch.side {
                1.0
            } else {
                0.4
            }
        }
        _ => 0.7,
    };
    let s_full = d.full.as_ref().map_or(1.0, |f| {
        (-(f.residual_rms_cyc_per_px / 0.002).powi(2)).exp()
    });
    let c = s_snr * s_cons * s_col * s_full;
    if c.is_finite() { c } else { 0.0 }
}
