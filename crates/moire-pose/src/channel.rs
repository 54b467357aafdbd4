//! The analysis channel (§5.1): which colour combination of the centre part carries the
//! moiré best.

use crate::image_ops::{self, Channel, Plane};
use crate::spectrum::{self, Cluster};

/// The analysis channel and, where it was chosen by [`select_channel`], the chosen candidate's
/// spectrum of the centre part and its clusters (which the centre measurement reuses).
pub struct ChannelChoice {
    /// The channel.
    pub channel: Channel,
    /// Each candidate's score (empty when the channel was requested).
    pub scores: Vec<(Channel, f64)>,
    /// The chosen candidate's power spectrum and its clusters in the searched band.
    pub spectrum: Option<(spectrum::PowerGrid, spectrum::ClusterSearch)>,
}

/// Chooses the analysis channel: for [`Channel::Auto`] the candidate whose two moiré clusters
/// (strongest and its ≈ 90° partner) have the highest smaller peak-to-background ratio. The
/// candidates are linear combinations of R, G and B, so R, G and B are transformed once (R and
/// G together as one complex transform) and each candidate's spectrum is combined from them.
pub fn select_channel(
    fft: &spectrum::Fft,
    rgb: &[Plane; 3],
    requested: Channel,
    band_lo: f64,
    band_hi: f64,
) -> ChannelChoice {
    if requested != Channel::Auto {
        return ChannelChoice {
            channel: requested,
            scores: Vec::new(),
            spectrum: None,
        };
    }
    let prep = spectrum::prepare(rgb);
    let (nx, ny) = (prep.width, prep.height);
    let (fr, fg) = fft.fft2_pair(&prep.planes[0], &prep.planes[1], nx, ny);
    let ffts = [fr, fg, fft.fft2(&prep.planes[2], nx, ny)];
    // The noise floor of one plane of this region (`noise_floor_power` sums over planes).
    let floor_per_plane = prep.noise_floor_power() / prep.planes.len().max(1) as f64;
    let mut scores = Vec::new();
    let mut best: Option<(Channel, f64, spectrum::PowerGrid, spectrum::ClusterSearch)> = None;
    // One power buffer is refilled per candidate; the leader's is kept.
    let mut spare: Vec<f64> = Vec::new();
    for ch in Channel::CANDIDATES {
        let weights = ch.weights();
        let mut power = std::mem::take(&mut spare);
        power.clear();
        power.resize(nx * ny, 0.0);
        for wt in &weights {
            for (i, a) in power.iter_mut().enumerate() {
                let c = ffts[0][i] * wt[0] + ffts[1][i] * wt[1] + ffts[2][i] * wt[2];
                *a += c.norm_sqr();
            }
        }
        let grid = spectrum::PowerGrid {
            nx,
            ny,
            power,
            noise_floor: floor_per_plane * weights.len() as f64,
        };
        let s = spectrum::find_clusters(&grid, band_lo, band_hi, 4.0);
        let score = pair_score(&s.clusters);
        scores.push((ch, score));
        // The first candidate with the highest score wins.
        if best.as_ref().is_none_or(|b| score > b.1) {
            if let Some((_, _, old, _)) = best.replace((ch, score, grid, s)) {
                spare = old.power;
            }
        } else {
            spare = grid.power;
        }
    }
    match best {
        Some((channel, _, grid, search)) => ChannelChoice {
            channel,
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
pub(crate) fn pair_score(clusters: &[Cluster]) -> f64 {
    let Some(a) = clusters.first() else {
        return 0.0;
    };
    let fa = a.k[0].hypot(a.k[1]);
    let b = clusters.iter().skip(1).find(|c| {
        let f = c.k[0].hypot(c.k[1]);
        line_angle_deg(c.k, a.k) > 60.0 && f > 0.6 * fa && f < fa / 0.6
    });
    b.map_or(0.0, |b| a.snr.min(b.snr))
}

/// The analysis planes of a region: the channel's combinations, optionally enhanced.
pub fn analysis_planes(rgb: &[Plane; 3], channel: Channel, enhance: bool) -> Vec<Plane> {
    let planes = channel.planes(rgb);
    if enhance {
        planes.iter().map(image_ops::enhance_paper).collect()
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
