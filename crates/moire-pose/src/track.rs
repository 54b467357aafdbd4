//! Which labelled features of a raster hypothesis are refined and followed into the ROIs.

use crate::geometry::{self};
use crate::lattice;
use crate::spectrum::{self};

/// Sub-bin refinement of a hypothesis' features on the centre's DTFT, then its projected
/// raster `M` again by least squares over them.
pub(crate) fn refine_hypothesis(
    h: &mut lattice::Hypothesis,
    memo: &spectrum::Memo<'_>,
    subbin: bool,
) {
    refine_features(h, memo, subbin);
    if let Some((x, y)) = lattice::solve_features(&h.features, 1e-3) {
        h.fpx = x;
        h.fpy = y;
    }
}

/// Sub-bin refinement of each explained feature on the centre's DTFT (the sign is kept).
pub(crate) fn refine_features(
    h: &mut lattice::Hypothesis,
    memo: &spectrum::Memo<'_>,
    subbin: bool,
) {
    let prep = memo.prep;
    for f in &mut h.features {
        if !subbin {
            continue;
        }
        let r = memo.refine(f.k);
        if geometry::dist2(r.k, f.k) < 2.0 / prep.width.min(prep.height).max(1) as f64 {
            if r.start_power > 0.0 {
                f.snr *= r.power / r.start_power;
            }
            f.k = r.k;
        }
    }
}

/// The features followed into the ROIs: the best of each pure raster; the strongest other
/// one only when a pure raster was not seen.
pub(crate) fn tracked_features(h: &lattice::Hypothesis) -> Vec<lattice::Feature> {
    let mut v: Vec<lattice::Feature> = Vec::new();
    for f in [h.best_pure(true), h.best_pure(false)]
        .into_iter()
        .flatten()
    {
        v.push(f);
    }
    // A harmonic of the raster that was seen adds nothing about the missing one (and its peak
    // is the one most biased by neighbouring aliases): only cross terms qualify.
    let (has_x, has_y) = (h.best_pure(true).is_some(), h.best_pure(false).is_some());
    let mut rest: Vec<lattice::Feature> = h
        .features
        .iter()
        .filter(|f| !v.iter().any(|g| g.n == f.n && g.m == f.m))
        .filter(|f| !(has_x && f.pure(true) || has_y && f.pure(false)))
        .copied()
        .collect();
    rest.sort_by(|a, b| b.snr.total_cmp(&a.snr));
    // Extra (cross/harmonic) features only when a pure raster is missing: on rendered photos
    // their local peaks are weaker and biased by neighbouring aliases.
    let limit = if v.len() >= 2 { 2 } else { 3 };
    for f in rest {
        if v.len() >= limit {
            break;
        }
        if !v.iter().any(|g| g.n == f.n && g.m == f.m) {
            v.push(f);
        }
    }
    v
}

/// The features the full model follows over the image: [`tracked_features`], except that
/// with one raster seen it follows that raster alone. The other raster's cross terms hang on
/// the centre's guess of it: on a 14.6° tilt at 436 mm a weak (2, −1) label set every start's
/// fit off by 10⁻²–2·10⁻² cycles/px RMS, while the seen raster's field alone fitted from the
/// same starts to 4·10⁻⁵ (it fixes distance, tilt and roll through the perspective).
pub(crate) fn full_track(h: &lattice::Hypothesis) -> Vec<lattice::Feature> {
    match (h.best_pure(true), h.best_pure(false)) {
        (Some(f), None) | (None, Some(f)) => vec![f],
        _ => tracked_features(h),
    }
}
