//! Identification of the centre part's spectral peaks as aliases of the screen raster's harmonics.
//!
//! The displayed raster of a screen is a 2-D grating with projected fundamentals `f_pX`, `f_pY`
//! (cycles/px, the columns of `M = [f_pX f_pY]`). Its harmonic `(n, m)` has frequency
//! `n·f_pX + m·f_pY`; sampled by a CFA colour lattice of period `P` it aliases to
//! `k = G − (n·f_pX + m·f_pY)`, with `G` the nearest point of the reciprocal lattice
//! `(a, b)/P` (so `k` lies in the cell `|k_col|, |k_row| ≤ 1/(2P)`). The paper's moiré is
//! the `(1, 0)` and `(0, 1)` aliases with `G = g_X, g_Y`. On real photos (stripe subpixels,
//! a thin black matrix, pixel-aperture integration) the `(2, 0)`, `(3, 0)`, `(1, ±1)`, `(2, ±1)`,
//! … aliases are often as strong as the weak Y-raster fundamental, and when the roll moves a
//! fundamental near the colour lattice's Nyquist (roll ≈ 25° at `d ≈ 1.15·d_c`) the strongest
//! low-frequency peak is a harmonic's alias. Taking "the strongest peak and its ≈ 90° partner"
//! as the two fundamentals then gives a wrong distance and roll.
//!
//! [`search`] therefore explains the whole peak list: hypotheses `M` are seeded from one
//! cluster under each low-order label and lattice point, scored by the evidence
//! `Σ ln SNR` of the clusters they explain (within a few bins), refined by linear least
//! squares on every explained cluster (`n·f_pX + m·f_pY = G − k` is linear in `M`), and
//! penalised when they predict an in-band fundamental that is absent. A subharmonic hypothesis
//! predicts peaks that are missing; a harmonic (doubled) one explains fewer peaks.
//!
//! Power cannot tell the side of `d_c`: the mirror `M' = 2·[g_X g_Y] − M` predicts exactly the
//! negated alias set ([`Hypothesis::mirror`]). The colour phase of the labelled features decides
//! ([`crate::colour_phase::expected_phase_deg`]).

use nalgebra::{Matrix4, Vector4};
use serde::Serialize;

pub use crate::geometry::CfaLattice;
use crate::geometry::nearer_than;

/// Which harmonics `(n, m)` of the chroma lattice's cell (frequencies `(n, m)/T`, `T` the cell
/// of [`moire_model::Screen::lattice_pitch_um`]) the screen's raster carries, and which of them
/// are its fundamentals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Harmonics {
    /// Every `(n, m)`: a plain square lattice (stripes, LED clusters), fundamentals `(1, 0)`
    /// (the X raster) and `(0, 1)` (the Y raster).
    #[default]
    All,
    /// Those with `n + m` even: the centred square lattice of PenTile's R (and B) emitters, a
    /// checkerboard of cell `2·pitch`. Its fundamentals are the diagonals `(1, 1)` (read as the
    /// "X raster") and `(1, −1)` (the "Y raster"); `(2, 0)`, `(0, 2)` are the pixel raster.
    EvenSum,
}

impl Harmonics {
    /// The harmonics of `screen`'s chroma lattice.
    pub fn of(screen: &moire_model::Screen) -> Harmonics {
        if screen.lattice_centred() {
            Harmonics::EvenSum
        } else {
            Harmonics::All
        }
    }

    /// Whether harmonic `(n, m)` exists.
    pub fn carries(self, n: i32, m: i32) -> bool {
        match self {
            Harmonics::All => true,
            Harmonics::EvenSum => (n + m).rem_euclid(2) == 0,
        }
    }

    /// The fundamentals `[(n, m) of the X raster, (n, m) of the Y raster]`.
    pub fn fundamentals(self) -> [(i32, i32); 2] {
        match self {
            Harmonics::All => [(1, 0), (0, 1)],
            Harmonics::EvenSum => [(1, 1), (1, -1)],
        }
    }

    /// `(n, m)` in the basis of the fundamentals: `(a, b)` with `(n, m) = a·X + b·Y`.
    fn in_fundamentals(self, n: i32, m: i32) -> (i32, i32) {
        match self {
            Harmonics::All => (n, m),
            // (n, m) = a(1, 1) + b(1, −1); n + m is even for every carried label.
            Harmonics::EvenSum => ((n + m).div_euclid(2), (n - m).div_euclid(2)),
        }
    }

    /// Harmonic order: `|a| + |b|` in the fundamentals' basis (`|n| + |m|` on a plain lattice,
    /// `max(|n|, |m|)` on a centred one).
    pub fn order(self, n: i32, m: i32) -> i32 {
        let (a, b) = self.in_fundamentals(n, m);
        a.abs() + b.abs()
    }

    /// The paper-model aliases of the two fundamentals: each `(n, m)` against
    /// `n·g_X + m·g_Y` (`g_X = (f_c, 0)`, `g_Y = (0, −f_c)`), the lattice point it meets at
    /// the critical distance of a fronto-parallel view without roll.
    pub fn natural_aliases(self, fpx: [f64; 2], fpy: [f64; 2], fc: f64) -> [[f64; 2]; 2] {
        self.fundamentals().map(|(n, m)| {
            let (n, m) = (n as f64, m as f64);
            [
                n * fc - n * fpx[0] - m * fpy[0],
                -m * fc - n * fpx[1] - m * fpy[1],
            ]
        })
    }

    /// Whether `(n, m)` is a harmonic of the X raster's fundamental alone (`x_raster`), or of
    /// the Y raster's.
    pub fn pure(self, n: i32, m: i32, x_raster: bool) -> bool {
        let (a, b) = self.in_fundamentals(n, m);
        if x_raster { b == 0 } else { a == 0 }
    }
}

/// One labelled spectral feature: the alias of raster harmonic `(n, m)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Feature {
    /// Harmonic order along the lattice cell's X frequency `1/T`.
    pub n: i32,
    /// Harmonic order along the lattice cell's Y frequency.
    pub m: i32,
    /// Which harmonics the raster carries (how `(n, m)` splits into the fundamentals).
    pub harmonics: Harmonics,
    /// Reciprocal-lattice point `G` the harmonic aliased against, cycles/px.
    pub g: [f64; 2],
    /// Signed measured alias `k = G − (n·f_pX + m·f_pY)`, cycles/px.
    pub k: [f64; 2],
    /// Peak-to-background ratio of its cluster.
    pub snr: f64,
}

impl Feature {
    /// `n·f_pX + m·f_pY` implied by the measured alias: `G − k`.
    pub fn raster(&self) -> [f64; 2] {
        [self.g[0] - self.k[0], self.g[1] - self.k[1]]
    }

    /// Predicted signed alias of this label under `fpx`, `fpy` (same lattice point `G`).
    pub fn predict(&self, fpx: [f64; 2], fpy: [f64; 2]) -> [f64; 2] {
        let (n, m) = (self.n as f64, self.m as f64);
        [
            self.g[0] - n * fpx[0] - m * fpy[0],
            self.g[1] - n * fpx[1] - m * fpy[1],
        ]
    }

    /// Harmonic order ([`Harmonics::order`]: `|n| + |m|` on a plain lattice).
    pub fn order(&self) -> i32 {
        self.harmonics.order(self.n, self.m)
    }

    /// Whether this is a harmonic of the X raster's fundamental alone (`x_raster`), or of the
    /// Y raster's ([`Harmonics::pure`]).
    pub fn pure(&self, x_raster: bool) -> bool {
        self.harmonics.pure(self.n, self.m, x_raster)
    }
}

/// How much weaker than a raster's strongest pure feature another may be and still be chosen to
/// represent the raster ([`Hypothesis::best_pure`]).
pub const PURE_SNR_SPAN: f64 = 4.0;

/// A hypothesis for the centre's projected raster and the peaks it explains.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hypothesis {
    /// Projected X-raster fundamental, cycles/px.
    pub fpx: [f64; 2],
    /// Projected Y-raster fundamental, cycles/px.
    pub fpy: [f64; 2],
    /// Explained clusters, labelled (index into the cluster list in `cluster`).
    pub features: Vec<Feature>,
    /// Index of each feature's cluster.
    pub cluster: Vec<usize>,
    /// Evidence: `Σ ln SNR / order` over explained clusters minus penalties.
    pub score: f64,
}

impl Hypothesis {
    /// The far/near mirror: `M' = 2·[g_X g_Y] − M`, every feature's `k` negated and `G`
    /// replaced by `2(n·g_X + m·g_Y) − G`. It predicts the same peaks up to sign.
    pub fn mirror(&self, fc: f64) -> Hypothesis {
        let fpx = [2.0 * fc - self.fpx[0], -self.fpx[1]];
        let fpy = [-self.fpy[0], -2.0 * fc - self.fpy[1]];
        let features = self
            .features
            .iter()
            .map(|f| Feature {
                g: [
                    2.0 * f.n as f64 * fc - f.g[0],
                    -2.0 * f.m as f64 * fc - f.g[1],
                ],
                k: [-f.k[0], -f.k[1]],
                ..*f
            })
            .collect();
        Hypothesis {
            fpx,
            fpy,
            features,
            cluster: self.cluster.clone(),
            score: self.score,
        }
    }

    /// The strongest explained feature of a pure raster ([`Feature::pure`]: `m = 0` for X,
    /// `n = 0` for Y on a plain lattice),
    /// ranked by `order²·SNR` (the precision of `f_p` from order `n` scales as `n·√SNR`)
    /// among those within [`PURE_SNR_SPAN`] of the raster's strongest: a weak harmonic's peak
    /// is the one most biased by neighbouring aliases (a Y-raster 3rd harmonic at SNR 38 beat
    /// its fundamental at SNR 325 on `order²·SNR` and misled every ROI at 436 mm, tilt 12.9°).
    pub fn best_pure(&self, x_raster: bool) -> Option<Feature> {
        let pure = || self.features.iter().filter(move |f| f.pure(x_raster));
        let strongest = pure().map(|f| f.snr).fold(0.0, f64::max);
        pure()
            .filter(|f| f.snr * PURE_SNR_SPAN >= strongest)
            .copied()
            .max_by(|a, b| {
                let sa = (a.order() as f64).powi(2) * a.snr;
                let sb = (b.order() as f64).powi(2) * b.snr;
                sa.total_cmp(&sb)
            })
    }

    /// Roll (rad) of the closest rotation to `M·diag(1, −1)` (the fronto-parallel
    /// `M = f_p·R(θ)·diag(1, −1)`, see [`crate::geometry`]).
    pub fn polar_roll(&self) -> f64 {
        // B = M·diag(1, −1) = [[fpx0, −fpy0], [fpx1, −fpy1]].
        let (b00, b01, b10, b11) = (self.fpx[0], -self.fpy[0], self.fpx[1], -self.fpy[1]);
        (b10 - b01).atan2(b00 + b11)
    }
}

/// All plausible hypotheses that predict the same aliases as `h`: `±M + [G₁ G₂]` for
/// reciprocal-lattice vectors `G₁, G₂` (the alias set is invariant under both, so the spectrum
/// alone cannot tell them; the prior and the colour phase can). Includes the near/far mirror.
/// On a centred raster ([`Harmonics::EvenSum`]) `G₁, G₂` may also be half-lattice vectors
/// whose sum and difference are lattice vectors: every carried `n·G₁ + m·G₂` (`n + m` even)
/// is then a lattice point.
pub fn equivalents(h: &Hypothesis, prior: &Prior) -> Vec<Hypothesis> {
    // Shifts in units of `step`: the lattice's own, or half of it on a centred raster.
    let (step, r) = match prior.harmonics {
        Harmonics::All => (prior.fc, 3i32),
        Harmonics::EvenSum => (prior.fc / 2.0, 6i32),
    };
    let shift_ok = |a1: i32, b1: i32, a2: i32, b2: i32| match prior.harmonics {
        Harmonics::All => {
            prior.lattice.carries(a1 as i64, b1 as i64)
                && prior.lattice.carries(a2 as i64, b2 as i64)
        }
        // On the quincunx (a green analysis plane) no shift is taken, not even the identity:
        // the reading's equivalents are left to the branch's fallback (the reading as found).
        Harmonics::EvenSum => {
            prior.lattice == CfaLattice::Square
                && (a1 - a2).rem_euclid(2) == 0
                && (b1 - b2).rem_euclid(2) == 0
        }
    };
    let mut out: Vec<Hypothesis> = Vec::new();
    for s in [1.0, -1.0] {
        for a1 in -r..=r {
            for b1 in -r..=r {
                let g1 = [a1 as f64 * step, b1 as f64 * step];
                let fpx = [s * h.fpx[0] + g1[0], s * h.fpx[1] + g1[1]];
                let f = fpx[0].hypot(fpx[1]);
                if !(f >= prior.fp_range[0] && f <= prior.fp_range[1]) || fpx[0] <= 0.0 {
                    continue;
                }
                for a2 in -r..=r {
                    for b2 in -r..=r {
                        if !shift_ok(a1, b1, a2, b2) {
                            continue;
                        }
                        let g2 = [a2 as f64 * step, b2 as f64 * step];
                        let fpy = [s * h.fpy[0] + g2[0], s * h.fpy[1] + g2[1]];
                        if !plausible(fpx, fpy, prior) {
                            continue;
                        }
                        let features = h
                            .features
                            .iter()
                            .map(|f| {
                                let (n, m) = (f.n as f64, f.m as f64);
                                let shift = [n * g1[0] + m * g2[0], n * g1[1] + m * g2[1]];
                                Feature {
                                    g: [s * f.g[0] + shift[0], s * f.g[1] + shift[1]],
                                    k: [s * f.k[0], s * f.k[1]],
                                    ..*f
                                }
                            })
                            .collect();
                        out.push(Hypothesis {
                            fpx,
                            fpy,
                            features,
                            cluster: h.cluster.clone(),
                            score: h.score,
                        });
                    }
                }
            }
        }
    }
    out
}

/// Prior on the hypotheses.
#[derive(Debug, Clone, Copy)]
pub struct Prior {
    /// CFA lattice frequency `f_c = 1/P`.
    pub fc: f64,
    /// Smallest and largest `|f_p|`, cycles/px.
    pub fp_range: [f64; 2],
    /// Largest |roll|, rad.
    pub max_roll: f64,
    /// Smallest ratio of the singular values of `M` (cosine of the largest tilt).
    pub min_sv_ratio: f64,
    /// Matching tolerance, cycles/px (a few FFT bins).
    pub tol: f64,
    /// Band in which an absent X fundamental is penalised, cycles/px.
    pub penalty_band: [f64; 2],
    /// The lattice points the analysis channel aliases against: aliases, seeds and
    /// equivalent readings use only these.
    pub lattice: CfaLattice,
    /// The harmonics the screen's chroma raster carries: labels, seeds and equivalent readings
    /// use only these.
    pub harmonics: Harmonics,
}

/// A spectral peak of the centre part (canonical member of `±k`) and its SNR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// Frequency, cycles/px.
    pub k: [f64; 2],
    /// Peak-to-background ratio.
    pub snr: f64,
}

/// Largest number of [`labels`] (those of [`Harmonics::All`]).
const N_LABELS: usize = 24;

/// Highest order ([`Harmonics::order`]) of the [`labels`].
const MAX_LABEL_ORDER: i32 = 6;

/// Labels used to predict aliases: the carried `(n, m)` with `|n|, |m| ≤ 3`, one of each `±`
/// pair (at most [`N_LABELS`] of them), lowest order first.
fn labels(harmonics: Harmonics) -> Vec<(i32, i32)> {
    let mut v = Vec::with_capacity(N_LABELS);
    for n in 0..=3i32 {
        for m in -3..=3i32 {
            if (n == 0 && m <= 0) || !harmonics.carries(n, m) {
                continue;
            }
            v.push((n, m));
        }
    }
    // Stable: equal orders keep the loop's order.
    v.sort_by_key(|&(n, m)| harmonics.order(n, m));
    v
}

/// The signed alias of harmonic `(n, m)` and its lattice point: the point of `lattice`
/// (frequency `fc`) nearest to the harmonic.
pub fn alias(
    fpx: [f64; 2],
    fpy: [f64; 2],
    n: i32,
    m: i32,
    fc: f64,
    lattice: CfaLattice,
) -> ([f64; 2], [f64; 2]) {
    let (nf, mf) = (n as f64, m as f64);
    let p = [nf * fpx[0] + mf * fpy[0], nf * fpx[1] + mf * fpy[1]];
    let g = lattice.nearest(p, fc);
    (g, [g[0] - p[0], g[1] - p[1]])
}

/// The blend test of one Hann-windowed region (`side_px` on its short side) under the rasters
/// `(fpx, fpy)` ([`BlendTest::blends`]).
#[derive(Debug, Clone, Copy)]
pub struct BlendTest {
    /// Projected X-raster fundamental, cycles/px.
    pub fpx: [f64; 2],
    /// Projected Y-raster fundamental, cycles/px.
    pub fpy: [f64; 2],
    /// Lattice frequency, cycles/px.
    pub fc: f64,
    /// The lattice the region's planes alias against.
    pub lattice: CfaLattice,
    /// The region's short side, px.
    pub side_px: f64,
    /// Peak-to-background ratios of the region's X and Y fundamentals (0 where not measured;
    /// [`fundamental_snrs`]).
    pub strengths: [f64; 2],
    /// Least separation in bins (`EstimateOptions::blend_bins`).
    pub blend_bins: f64,
    /// Least strength ratio of a blending raster (`EstimateOptions::blend_source_ratio`).
    pub source_ratio: f64,
}

impl BlendTest {
    /// Whether feature `f`'s peak is blended with another raster harmonic's: the alias (either
    /// sign, modulo the lattice) of a carried harmonic of order ≤ 2 lies within `blend_bins`
    /// bins of `f`'s own alias, and that harmonic's raster is at least `source_ratio` times
    /// stronger than `f` (a cross term counts as its weaker raster). Two peaks that close share
    /// the window's main lobe (half-width 2 bins), so the measured frequency and colour phase
    /// are a mixture. On RGB stripes at `|k| = f_c/√5` (0.913 of the band edge), rolled so that
    /// `2·f_pX − f_pY` is a lattice point, the strong X raster's second harmonic lands on the
    /// weak Y fundamental (S1 × C1 at 204 mm, roll 18°: 1.5 bins apart in the centre part, its
    /// CFA-only phase 145° off).
    pub fn blends(&self, f: &Feature) -> bool {
        let BlendTest {
            fpx,
            fpy,
            fc,
            lattice,
            ..
        } = *self;
        let [snr_x, snr_y] = self.strengths;
        let (_, k) = alias(fpx, fpy, f.n, f.m, fc, lattice);
        let radius = self.blend_bins / self.side_px.max(1.0);
        let h = f.harmonics;
        for p in -2..=2i32 {
            for q in -2..=2i32 {
                let own = (p == f.n && q == f.m) || (p == -f.n && q == -f.m);
                if (p == 0 && q == 0) || own || !h.carries(p, q) || h.order(p, q) > 2 {
                    continue;
                }
                let (a, b) = h.in_fundamentals(p, q);
                let source = match (a != 0, b != 0) {
                    (true, true) => snr_x.min(snr_y),
                    (true, false) => snr_x,
                    _ => snr_y,
                };
                // A NaN strength never blends.
                let need = self.source_ratio * f.snr;
                if source.is_nan() || need.is_nan() || source < need {
                    continue;
                }
                // Harmonic (p, q) peaks at ±(G − r) for every lattice point G, r its raster.
                let r = [
                    p as f64 * fpx[0] + q as f64 * fpy[0],
                    p as f64 * fpx[1] + q as f64 * fpy[1],
                ];
                for s in [1.0, -1.0] {
                    let d = [k[0] + s * r[0], k[1] + s * r[1]];
                    let g = lattice.nearest(d, fc);
                    if (d[0] - g[0]).hypot(d[1] - g[1]) < radius {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// The strongest peak-to-background ratio of each fundamental (`[X, Y]`, either sign) among
/// `features`, 0 where it is absent.
pub fn fundamental_snrs<'a>(features: impl IntoIterator<Item = &'a Feature> + Clone) -> [f64; 2] {
    [0, 1].map(|i| {
        features
            .clone()
            .into_iter()
            .filter(|f| {
                let (n, m) = f.harmonics.fundamentals()[i];
                (f.n, f.m) == (n, m) || (f.n, f.m) == (-n, -m)
            })
            .map(|f| f.snr)
            .fold(0.0, f64::max)
    })
}

/// One label's prediction: `(n, m, order, lattice point, signed alias)`.
type Prediction = (i32, i32, i32, [f64; 2], [f64; 2]);

/// Matches the peaks to the aliases of `(fpx, fpy)`: each peak takes the lowest-order label
/// within `tol_of(order)`. Returns (features, cluster indices).
fn explain(
    fpx: [f64; 2],
    fpy: [f64; 2],
    peaks: &[Peak],
    prior: &Prior,
    tol_of: &dyn Fn(i32) -> f64,
) -> (Vec<Feature>, Vec<usize>) {
    let (fc, lattice, harmonics) = (prior.fc, prior.lattice, prior.harmonics);
    // The search calls this for thousands of hypotheses: the labels are built once per thread,
    // each order's tolerance once per call.
    thread_local! {
        static LABELS: [Vec<(i32, i32)>; 2] = [labels(Harmonics::All), labels(Harmonics::EvenSum)];
    }
    LABELS.with(|all| {
        let labs = &all[usize::from(harmonics == Harmonics::EvenSum)];
        let mut preds: [Prediction; N_LABELS] = [(0, 0, 0, [0.0; 2], [0.0; 2]); N_LABELS];
        for (p, &(n, m)) in preds.iter_mut().zip(labs) {
            let (g, k) = alias(fpx, fpy, n, m, fc, lattice);
            *p = (n, m, harmonics.order(n, m), g, k);
        }
        let preds = &preds[..labs.len()];
        let mut tols = [0.0; MAX_LABEL_ORDER as usize + 1];
        for (o, t) in tols.iter_mut().enumerate() {
            *t = tol_of(o as i32);
        }
        let mut feats = Vec::new();
        let mut idx = Vec::new();
        for (ci, p) in peaks.iter().enumerate() {
            let mut best: Option<(i32, f64, Feature)> = None;
            for &(n, m, ord, g, k) in preds {
                // The labels come lowest order first, and a match of lower order always wins.
                if best.is_some_and(|b| ord > b.0) {
                    break;
                }
                let tol = tols[ord as usize];
                for s in [1.0, -1.0] {
                    let kk = [s * p.k[0], s * p.k[1]];
                    let (dx, dy) = (kk[0] - k[0], kk[1] - k[1]);
                    // Squared test first (with a margin for its rounding), the exact distance
                    // only for the few labels that can match.
                    if dx * dx + dy * dy > tol * tol * (1.0 + 1e-9) {
                        continue;
                    }
                    let d = dx.hypot(dy);
                    if d < tol && best.is_none_or(|b| (ord, d) < (b.0, b.1)) {
                        best = Some((
                            ord,
                            d,
                            Feature {
                                n,
                                m,
                                harmonics,
                                g,
                                k: kk,
                                snr: p.snr,
                            },
                        ));
                    }
                }
            }
            if let Some((_, _, f)) = best {
                feats.push(f);
                idx.push(ci);
            }
        }
        (feats, idx)
    })
}

/// Relative variance floor of a peak's position (in units of the variance at SNR 1): peaks
/// stronger than its inverse are not trusted more.
const PEAK_VARIANCE_FLOOR: f64 = 1e-6;

/// Normal equations `A u = b` of the weighted least-squares problem for the raster frequencies
/// `u = (fpx0, fpx1, fpy0, fpy1)`.
struct NormalEquations {
    a: Matrix4<f64>,
    b: Vector4<f64>,
}

impl NormalEquations {
    /// Each labelled feature `(n, m)` observes `n·f_pX + m·f_pY` (both components), weighted by
    /// the inverse variance of its peak position: a peak's centroid scatters as `1/SNR`
    /// (white noise), down to a floor ([`PEAK_VARIANCE_FLOOR`]) set by neighbouring aliases'
    /// leakage. The order's leverage (`n`, `m` in the row) is the rest of the statistics: a
    /// harmonic's peak pins the raster `n` times finer, but a weak one under a wrong label must
    /// not drag the fundamentals (a weight growing only as `ln SNR` let a third harmonic at SNR
    /// 116 move a fundamental at SNR 1.5·10⁵ by two bins).
    fn from_features(features: &[Feature]) -> NormalEquations {
        let mut ne = NormalEquations {
            a: Matrix4::zeros(),
            b: Vector4::zeros(),
        };
        for f in features {
            let w = 1.0 / (1.0 / f.snr.max(1.0) + PEAK_VARIANCE_FLOOR);
            let r = f.raster();
            let (n, m) = (f.n as f64, f.m as f64);
            ne.add([n, 0.0, m, 0.0], r[0], w);
            ne.add([0.0, n, 0.0, m], r[1], w);
        }
        ne
    }

    /// Adds the equation `row · u = rhs` with weight `w`.
    fn add(&mut self, row: [f64; 4], rhs: f64, w: f64) {
        for i in 0..4 {
            for j in 0..4 {
                self.a[(i, j)] += w * row[i] * row[j];
            }
            self.b[i] += w * row[i] * rhs;
        }
    }

    /// `(f_pX, f_pY)`, or `None` when singular or non-finite.
    fn solve(&self) -> Option<([f64; 2], [f64; 2])> {
        let u = self.a.lu().solve(&self.b)?;
        u.iter()
            .all(|v| v.is_finite())
            .then(|| ([u[0], u[1]], [u[2], u[3]]))
    }
}

/// Weighted least squares for `M` from labelled features (inverse-variance weights), with a weak prior `f_pY ≈ J·f_pX`
/// (the fronto-parallel quarter turn) so that X-only feature sets stay determined.
pub fn solve_features(features: &[Feature], prior_weight: f64) -> Option<([f64; 2], [f64; 2])> {
    // Unknowns u = (fpx0, fpx1, fpy0, fpy1).
    let mut ne = NormalEquations::from_features(features);
    // f_pY = (f_pX1, −f_pX0): fpy0 − fpx1 = 0, fpy1 + fpx0 = 0.
    ne.add([0.0, -1.0, 1.0, 0.0], 0.0, prior_weight);
    ne.add([1.0, 0.0, 0.0, 1.0], 0.0, prior_weight);
    ne.solve()
}

/// Weighted least squares for a local `M` from labelled features with a weak prior toward
/// `(fpx0, fpy0)` (keeps components that no feature constrains).
pub fn solve_local(
    features: &[Feature],
    fpx0: [f64; 2],
    fpy0: [f64; 2],
    prior_weight: f64,
) -> Option<([f64; 2], [f64; 2])> {
    let mut ne = NormalEquations::from_features(features);
    let p = [fpx0[0], fpx0[1], fpy0[0], fpy0[1]];
    for (i, v) in p.iter().enumerate() {
        let mut row = [0.0; 4];
        row[i] = 1.0;
        ne.add(row, *v, prior_weight);
    }
    ne.solve()
}

/// Smallest pixel-aperture MTF (a box of one pixel, `sinc(π f_col)·sinc(π f_row)`) at which a
/// centred raster's fundamental is taken to reach the photo ([`plausible`]). On S5 × C1 the
/// readings of the pixel raster's aliases as diagonals against `(1, 2)/P`, beyond the band,
/// put a fundamental at 1.1 cycles/px where it is 0.01 (both modes returned such readings,
/// 29–79 mm off); true in-band readings reach 0.08 at the band's far edge and a 30° roll.
/// Only the centred lattice is held to it: it is not measured on stripes.
const MIN_FUNDAMENTAL_PIXEL_MTF: f64 = 0.03;

/// The pixel aperture's MTF at frequency `f`, cycles/px: a box of one pixel
/// ([`moire_model::system_mtf`] along each axis, no blur).
fn pixel_mtf(f: [f64; 2]) -> f64 {
    (moire_model::system_mtf(0.0, 1.0, f[0]) * moire_model::system_mtf(0.0, 1.0, f[1])).abs()
}

fn plausible(fpx: [f64; 2], fpy: [f64; 2], prior: &Prior) -> bool {
    if prior.harmonics == Harmonics::EvenSum
        && prior.harmonics.fundamentals().iter().any(|&(n, m)| {
            let (n, m) = (n as f64, m as f64);
            pixel_mtf([n * fpx[0] + m * fpy[0], n * fpx[1] + m * fpy[1]])
                < MIN_FUNDAMENTAL_PIXEL_MTF
        })
    {
        return false;
    }
    let f = fpx[0].hypot(fpx[1]);
    let fy = fpy[0].hypot(fpy[1]);
    if !(f >= prior.fp_range[0] && f <= prior.fp_range[1]) || fpx[0] <= 0.0 {
        return false;
    }
    if !(fy >= prior.fp_range[0] * 0.8 && fy <= prior.fp_range[1] * 1.25) {
        return false;
    }
    let roll = fpx[1].atan2(fpx[0]);
    if roll.abs() > prior.max_roll {
        return false;
    }
    let (smin, smax) = crate::geometry::centre_singular_values(fpx, fpy);
    // The Y raster must be the X raster turned by about −90° (image row down).
    let cross = fpx[0] * fpy[1] - fpx[1] * fpy[0];
    smin / smax >= prior.min_sv_ratio && cross < 0.0
}

fn score(fpx: [f64; 2], fpy: [f64; 2], feats: &[Feature], peaks: &[Peak], prior: &Prior) -> f64 {
    // High orders explain peaks by chance more easily (more predicted aliases per area):
    // a feature of order o counts ln SNR / o.
    let mut s: f64 = feats
        .iter()
        .map(|f| f.snr.max(1.0).ln() / f.order().max(1) as f64)
        .sum();
    // An in-band X fundamental that nothing explains: the hypothesis predicts a strong peak
    // that is not there.
    let (n1, m1) = prior.harmonics.fundamentals()[0];
    let (_, k1) = alias(fpx, fpy, n1, m1, prior.fc, prior.lattice);
    let f1 = k1[0].hypot(k1[1]);
    let edge = 0.4 * prior.fc;
    if f1 >= prior.penalty_band[0]
        && f1 <= prior.penalty_band[1]
        && k1[0].abs() < edge
        && k1[1].abs() < edge
        && !feats.iter().any(|f| f.n == n1 && f.m == m1)
    {
        s -= peaks.first().map_or(0.0, |p| p.snr.max(1.0).ln());
    }
    s
}

/// The labels an explanation gives its clusters, `(cluster, n, m)`, sorted.
type ExplanationKey = Vec<(usize, i32, i32)>;

/// A seed of [`search`]: score, `f_pX`, `f_pY` and its explanation's key.
type Seed = (f64, [f64; 2], [f64; 2], Option<ExplanationKey>);

/// The labels an explanation gives its clusters ([`ExplanationKey`]), when two of them are
/// independent (they then fix `M` up to the alias set's equivalences); `None` otherwise.
fn explanation_key(features: &[Feature], clusters: &[usize]) -> Option<ExplanationKey> {
    let independent = features
        .iter()
        .enumerate()
        .any(|(i, a)| features[i + 1..].iter().any(|b| a.n * b.m - a.m * b.n != 0));
    independent.then(|| {
        let mut key: ExplanationKey = clusters
            .iter()
            .zip(features)
            .map(|(&c, f)| (c, f.n, f.m))
            .collect();
        key.sort_unstable();
        key
    })
}

/// A projected raster `(f_pX, f_pY)`, cycles/px.
type RasterPair = ([f64; 2], [f64; 2]);

/// The raster pairs `(f_pX, f_pY)` a search has kept, for its test "is one already within `r`"
/// ([`nearer_than`]): bucketed by `f_pX` on a grid of cells `2r` wide, so that a test reads
/// the nine cells around its point (any point within `r` lies there) instead of every kept
/// pair, with the answer of the scan over all of them.
struct NearSet {
    r: f64,
    cells: std::collections::HashMap<(i64, i64), Vec<RasterPair>>,
}

impl NearSet {
    fn new(r: f64) -> NearSet {
        NearSet {
            r,
            cells: Default::default(),
        }
    }

    fn key(&self, a: [f64; 2]) -> (i64, i64) {
        let cell = 2.0 * self.r;
        // `as` saturates (and maps NaN to 0); such points match nothing anyway.
        ((a[0] / cell).floor() as i64, (a[1] / cell).floor() as i64)
    }

    /// Whether a kept pair has `f_pX` within `r` of `fpx` and, if `fpy` is given, `f_pY`
    /// within `r` of it.
    fn any_near(&self, fpx: [f64; 2], fpy: Option<[f64; 2]>) -> bool {
        let (kx, ky) = self.key(fpx);
        (-1i64..=1).any(|dy| {
            (-1i64..=1).any(|dx| {
                self.cells
                    .get(&(kx.saturating_add(dx), ky.saturating_add(dy)))
                    .is_some_and(|v| {
                        v.iter().any(|&(a, b)| {
                            nearer_than(a, fpx, self.r)
                                && fpy.is_none_or(|y| nearer_than(b, y, self.r))
                        })
                    })
            })
        })
    }

    fn insert(&mut self, fpx: [f64; 2], fpy: [f64; 2]) {
        self.cells
            .entry(self.key(fpx))
            .or_default()
            .push((fpx, fpy));
    }
}

/// Searches the raster hypothesis that best explains `peaks` (strongest first). Returns the
/// hypotheses found, best first (mirror pairs both included, with equal scores).
pub fn search(peaks: &[Peak], prior: &Prior) -> Vec<Hypothesis> {
    let fc = prior.fc;
    // The fundamentals, their second and third harmonics, and the first cross terms.
    let seeds_labels = match prior.harmonics {
        Harmonics::All => [
            (1, 0),
            (2, 0),
            (3, 0),
            (0, 1),
            (0, 2),
            (0, 3),
            (1, 1),
            (1, -1),
        ],
        Harmonics::EvenSum => [
            (1, 1),
            (2, 2),
            (3, 3),
            (1, -1),
            (2, -2),
            (3, -3),
            (2, 0),
            (0, 2),
        ],
    };
    let n_seed = peaks.len().min(6);
    let mut seeds: Vec<Seed> = Vec::new();
    let near = 0.3 * prior.tol;
    let mut seen_seeds = NearSet::new(near);
    let loose = |ord: i32| prior.tol + 0.04 * prior.fp_range[1].min(1.0) * ord as f64 * 0.5;
    for p in &peaks[..n_seed] {
        for &(n, m) in &seeds_labels {
            let (nf, mf) = (n as f64, m as f64);
            let det = nf * nf + mf * mf;
            let reach = det.sqrt() * prior.fp_range[1] + 0.5 * fc;
            let amax = (reach / fc).ceil() as i32;
            for a in -amax..=amax {
                for bb in -amax..=amax {
                    if !prior.lattice.carries(a as i64, bb as i64) {
                        continue;
                    }
                    let g = [a as f64 * fc, bb as f64 * fc];
                    for s in [1.0, -1.0] {
                        let r = [g[0] - s * p.k[0], g[1] - s * p.k[1]];
                        // (nI + mJ) f = r with J f = (f1, −f0): [[n, m], [−m, n]] f = r.
                        let fpx = [(nf * r[0] - mf * r[1]) / det, (mf * r[0] + nf * r[1]) / det];
                        let fpy = [fpx[1], -fpx[0]];
                        if !plausible(fpx, fpy, prior) {
                            continue;
                        }
                        if seen_seeds.any_near(fpx, None) {
                            continue;
                        }
                        seen_seeds.insert(fpx, fpy);
                        let (feats, idx) = explain(fpx, fpy, peaks, prior, &loose);
                        let sc = score(fpx, fpy, &feats, peaks, prior);
                        seeds.push((sc, fpx, fpy, explanation_key(&feats, &idx)));
                    }
                }
            }
        }
    }
    seeds.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Seeds that give the same labels to the same clusters, two of them independent, are
    // equivalent readings (a lattice shift or the mirror, [`equivalents`]), which the branch
    // resolution recovers from any one of them: the best-scoring one stands for all, so that
    // equal-scoring equivalents (many on a centred raster, whose half-lattice shifts are
    // equivalences too) do not fill the kept seeds and push a distinct reading out (S5 × C1 at
    // 212 mm: the natural reading of both diagonal fundamentals was cut, by rounding-level
    // score differences among its 1240 equivalents).
    let mut seen_keys = std::collections::HashSet::new();
    seeds.retain(|(_, _, _, key)| key.as_ref().is_none_or(|k| seen_keys.insert(k.clone())));
    let tight = |ord: i32| prior.tol * (1.0 + 0.25 * (ord - 1) as f64);
    // Starting points: each seed (fronto-parallel Y), and the exact solutions of every pair
    // of independent features it explains loosely (no fronto assumption: tilt-proof).
    let mut starts: Vec<([f64; 2], [f64; 2], bool)> = Vec::new();
    let mut seen_starts = NearSet::new(near);
    for &(_, fpx0, fpy0, _) in seeds.iter().take(40) {
        starts.push((fpx0, fpy0, true));
        seen_starts.insert(fpx0, fpy0);
        let (feats, _) = explain(fpx0, fpy0, peaks, prior, &loose);
        for a in 0..feats.len() {
            for b in a + 1..feats.len() {
                let (fa, fb) = (feats[a], feats[b]);
                let det = (fa.n * fb.m - fa.m * fb.n) as f64;
                if det == 0.0 {
                    continue;
                }
                let (ra, rb) = (fa.raster(), fb.raster());
                let (na, ma, nb, mb) = (fa.n as f64, fa.m as f64, fb.n as f64, fb.m as f64);
                let fpx = [
                    (mb * ra[0] - ma * rb[0]) / det,
                    (mb * ra[1] - ma * rb[1]) / det,
                ];
                let fpy = [
                    (na * rb[0] - nb * ra[0]) / det,
                    (na * rb[1] - nb * ra[1]) / det,
                ];
                if !plausible(fpx, fpy, prior) {
                    continue;
                }
                if seen_starts.any_near(fpx, Some(fpy)) {
                    continue;
                }
                starts.push((fpx, fpy, false));
                seen_starts.insert(fpx, fpy);
            }
        }
    }
    let mut out: Vec<Hypothesis> = Vec::new();
    // A fronto seed is refined twice: loosely matched first (a tilt moves the high orders past
    // the tight tolerance of a fronto-parallel prediction), and tightly only (loosely matched
    // weak peaks under wrong high-order labels can drag a right seed off its own fundamentals).
    let runs = starts.iter().flat_map(|&(fpx0, fpy0, fronto)| {
        let both: &[bool] = if fronto { &[true, false] } else { &[false] };
        both.iter()
            .map(move |&loose_first| (fpx0, fpy0, loose_first))
    });
    let mut seen_out = NearSet::new(near);
    for (fpx0, fpy0, loose_first) in runs {
        let (mut fpx, mut fpy) = (fpx0, fpy0);
        let mut feats = Vec::new();
        let mut idx = Vec::new();
        // Whether `feats` is the tight explanation of the current `(fpx, fpy)`.
        let mut current = false;
        let mut last_loose = None;
        for it in 0..4 {
            let use_loose = loose_first && it < 2;
            let (f, i) = if use_loose {
                explain(fpx, fpy, peaks, prior, &loose)
            } else {
                explain(fpx, fpy, peaks, prior, &tight)
            };
            // The same explanation under the same tolerance as the last pass: the solve would
            // return the `(fpx, fpy)` it returned then, so the passes under this tolerance
            // repeat from here on.
            let repeat = last_loose == Some(use_loose) && f == feats && i == idx;
            feats = f;
            idx = i;
            if feats.is_empty() {
                break;
            }
            last_loose = Some(use_loose);
            if repeat {
                if use_loose {
                    continue;
                }
                current = true;
                break;
            }
            let Some((x, y)) = solve_features(&feats, 1e-3) else {
                break;
            };
            fpx = x;
            fpy = y;
        }
        if !current {
            let (f, i) = explain(fpx, fpy, peaks, prior, &tight);
            if !f.is_empty() {
                feats = f;
                idx = i;
            }
        }
        if feats.is_empty() || !plausible(fpx, fpy, prior) {
            continue;
        }
        let sc = score(fpx, fpy, &feats, peaks, prior);
        if seen_out.any_near(fpx, Some(fpy)) {
            continue;
        }
        seen_out.insert(fpx, fpy);
        out.push(Hypothesis {
            fpx,
            fpy,
            features: feats,
            cluster: idx,
            score: sc,
        });
    }
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prior() -> Prior {
        Prior {
            fc: 0.5,
            fp_range: [0.2, 0.9],
            max_roll: 45f64.to_radians(),
            min_sv_ratio: 0.85,
            tol: 0.006,
            penalty_band: [0.02, 0.2],
            lattice: CfaLattice::Square,
            harmonics: Harmonics::All,
        }
    }

    fn fronto(fp: f64, roll_deg: f64) -> ([f64; 2], [f64; 2]) {
        let (s, c) = roll_deg.to_radians().sin_cos();
        ([fp * c, fp * s], [fp * s, -fp * c])
    }

    /// RGB stripes at roll atan(1/3), |f_p| = √0.1 cycles/px: `2·f_pX − f_pY` is a lattice point,
    /// so the X raster's second harmonic aliases exactly onto the Y fundamental's moiré
    /// (`|k| = f_c/√5`). The weak Y fundamental is blended there, the X one (whose only
    /// contaminant is the weak raster's harmonic) is not, nor are rasters of equal strength;
    /// 1° of roll away the two peaks are more than two bins of a 1000 px region apart.
    #[test]
    fn a_strong_rasters_second_harmonic_blends_the_weak_fundamental() {
        let roll = (1.0f64 / 3.0).atan().to_degrees();
        let feature = |fpx, fpy, n, m, snr| {
            let (g, k) = alias(fpx, fpy, n, m, 0.5, CfaLattice::Square);
            Feature {
                n,
                m,
                harmonics: Harmonics::All,
                g,
                k,
                snr,
            }
        };
        let is_blended = |fpx, fpy, f: &Feature, strengths| {
            BlendTest {
                fpx,
                fpy,
                fc: 0.5,
                lattice: CfaLattice::Square,
                side_px: 1000.0,
                strengths,
                blend_bins: 2.0,
                source_ratio: 10.0,
            }
            .blends(f)
        };
        let (fpx, fpy) = fronto(0.1f64.sqrt(), roll);
        let (x, y) = (feature(fpx, fpy, 1, 0, 5e7), feature(fpx, fpy, 0, 1, 7e5));
        assert!((y.k[0].hypot(y.k[1]) - 0.5 / 5f64.sqrt()).abs() < 1e-12);
        assert!(is_blended(fpx, fpy, &y, [5e7, 7e5]));
        assert!(!is_blended(fpx, fpy, &x, [5e7, 7e5]));
        let y_equal = Feature { snr: 5e7, ..y };
        assert!(!is_blended(fpx, fpy, &y_equal, [5e7, 5e7]));
        let (fpx, fpy) = fronto(0.1f64.sqrt(), roll + 1.0);
        let y = feature(fpx, fpy, 0, 1, 7e5);
        let (_, k2) = alias(fpx, fpy, 2, 0, 0.5, CfaLattice::Square);
        let apart = (y.k[0] + k2[0])
            .hypot(y.k[1] + k2[1])
            .min((y.k[0] - k2[0]).hypot(y.k[1] - k2[1]));
        assert!(apart > 2.0 / 1000.0, "{apart}");
        assert!(!is_blended(fpx, fpy, &y, [5e7, 7e5]));
    }

    #[test]
    fn second_harmonic_is_recognised() {
        // 365 mm, roll 25°: the fundamentals sit near the colour Nyquist; the strongest
        // low-frequency peaks are the (2, 0), (0, 2) aliases, not fundamentals.
        let (fpx, fpy) = fronto(0.5707, 25.3);
        let mut peaks = Vec::new();
        for (n, m, snr) in [(1, 0, 6e6), (0, 1, 2e5), (2, 0, 600.0), (0, 2, 70.0)] {
            let (_, k) = alias(fpx, fpy, n, m, 0.5, CfaLattice::Square);
            let k = if k[0] < 0.0 { [-k[0], -k[1]] } else { k };
            peaks.push(Peak { k, snr });
        }
        let hs = search(&peaks, &prior());
        let best = &hs[0];
        let ok = |h: &Hypothesis| {
            (h.fpx[0] - fpx[0]).hypot(h.fpx[1] - fpx[1]) < 1e-6
                && (h.fpy[0] - fpy[0]).hypot(h.fpy[1] - fpy[1]) < 1e-6
        };
        // The truth is one of the hypotheses that predict the same peaks.
        let eq = equivalents(best, &prior());
        let t = eq
            .iter()
            .find(|h| ok(h))
            .expect("truth among the equivalents");
        assert_eq!(best.features.len(), 4);
        let x2 = t.features.iter().find(|f| f.snr == 600.0).expect("feature");
        assert_eq!((x2.n, x2.m), (2, 0), "{t:?}");
    }

    /// The prior of a 1008 px centre part of C1 (12 MP) with the thumbnail band.
    fn prior_c1(lattice: CfaLattice) -> Prior {
        let bin = 1.0 / 1008.0;
        Prior {
            fc: 0.5,
            fp_range: [0.35 * 0.5, 1.9 * 0.5],
            max_roll: 40f64.to_radians(),
            min_sv_ratio: 30f64.to_radians().cos(),
            tol: 3.0 * bin,
            penalty_band: [6.0 * bin, 0.9 * 0.245],
            lattice,
            harmonics: Harmonics::All,
        }
    }

    #[test]
    fn quincunx_nearest_point_has_even_index_sum() {
        let q = CfaLattice::Quincunx;
        // (0.27, 0.02)·(1/0.5): nearest square point (0.5, 0) is not green's; (0.5, 0.5) and
        // (0, 0) are, and (0, 0) is nearer.
        assert_eq!(q.nearest([0.27, 0.02], 0.5), [0.0, 0.0]);
        assert_eq!(CfaLattice::Square.nearest([0.27, 0.02], 0.5), [0.5, 0.0]);
        assert_eq!(q.nearest([0.4, 0.3], 0.5), [0.5, 0.5]);
        assert_eq!(q.nearest([0.9, -0.1], 0.5), [1.0, 0.0]);
        for i in 0..400 {
            let p = [
                (i % 20) as f64 * 0.071 - 0.7,
                (i / 20) as f64 * 0.067 - 0.66,
            ];
            let g = q.nearest(p, 0.5);
            let (a, b) = ((g[0] / 0.5).round() as i64, (g[1] / 0.5).round() as i64);
            assert!(q.carries(a, b), "{p:?} → {g:?}");
            // No carried point is nearer.
            for da in -2..=2i64 {
                for db in -2..=2i64 {
                    if q.carries(a + da, b + db) {
                        let h = [(a + da) as f64 * 0.5, (b + db) as f64 * 0.5];
                        let d = |x: [f64; 2]| (x[0] - p[0]).hypot(x[1] - p[1]);
                        assert!(d(h) >= d(g) - 1e-12, "{p:?}: {h:?} nearer than {g:?}");
                    }
                }
            }
        }
    }

    /// The centre clusters of a bench photo of checkerboard content (S1 × C1, 370.9 mm, tilt
    /// 13.3°, roll −16.1°, true moiré 0.18 cycles/px; bench factor sweep seed 99, job 10) in
    /// the green channel, which the channel selection chose: the checkerboard's own spectrum
    /// (the strongest peaks, 0.0066 cycles/px) and its harmonics.
    const CHECKERBOARD_GREEN: [([f64; 2], f64); 12] = [
        ([0.005782, 0.003067], 10236826.0),
        ([0.003153, -0.005616], 9056021.0),
        ([0.012061, -0.008214], 999274.0),
        ([0.008450, 0.011760], 828501.0),
        ([0.014717, 0.000489], 793920.0),
        ([0.000487, -0.014330], 668983.0),
        ([0.002171, 0.023021], 349837.0),
        ([0.023656, -0.002096], 345816.0),
        ([0.021009, -0.010752], 345172.0),
        ([0.011146, 0.020418], 295355.0),
        ([0.004817, 0.031712], 169304.0),
        ([0.013681, 0.029160], 142357.0),
    ];

    #[test]
    fn green_peaks_are_not_read_against_points_green_lacks() {
        let peaks: Vec<Peak> = CHECKERBOARD_GREEN
            .iter()
            .map(|&(k, snr)| Peak { k, snr })
            .collect();
        // On the square lattice the content's peaks read as the two fundamentals aliased
        // against g_X and g_Y just off d_c: the wrong pose (317 mm, roll −0.4°) returned before.
        let square = search(&peaks, &prior_c1(CfaLattice::Square));
        assert!(
            square[0]
                .features
                .iter()
                .any(|f| f.order() == 1 && f.g[0].abs() + f.g[1].abs() == 0.5 && f.snr > 1e6),
            "{:?}",
            square[0]
        );
        // Green's samples alias only against the quincunx points: no reading uses another, and
        // none takes the checkerboard's peaks for a fundamental (a fundamental that near a green
        // point would need |f_p| = 2·f_c or a 45° roll, outside the prior).
        let green = search(&peaks, &prior_c1(CfaLattice::Quincunx));
        for h in &green {
            for f in &h.features {
                let (a, b) = ((f.g[0] / 0.5).round() as i64, (f.g[1] / 0.5).round() as i64);
                assert!(CfaLattice::Quincunx.carries(a, b), "{f:?}");
                assert!(f.order() > 1 || f.snr < 1e6, "{f:?} in {h:?}");
            }
        }
        for h in equivalents(&green[0], &prior_c1(CfaLattice::Quincunx)) {
            for f in &h.features {
                let (a, b) = ((f.g[0] / 0.5).round() as i64, (f.g[1] / 0.5).round() as i64);
                assert!(CfaLattice::Quincunx.carries(a, b), "{f:?}");
            }
        }
    }

    /// A hypothesis with no features.
    fn bare(fpx: [f64; 2], fpy: [f64; 2]) -> Hypothesis {
        Hypothesis {
            fpx,
            fpy,
            features: vec![],
            cluster: vec![],
            score: 0.0,
        }
    }

    #[test]
    fn mirror_predicts_negated_aliases() {
        let (fpx, fpy) = fronto(0.47, 8.0);
        let h = bare(fpx, fpy);
        let mh = h.mirror(0.5);
        for (n, m) in labels(Harmonics::All) {
            let (_, a) = alias(h.fpx, h.fpy, n, m, 0.5, CfaLattice::Square);
            let (_, b) = alias(mh.fpx, mh.fpy, n, m, 0.5, CfaLattice::Square);
            // Equal up to sign modulo the lattice.
            let d = [(a[0] + b[0]) / 0.5, (a[1] + b[1]) / 0.5];
            assert!((d[0] - d[0].round()).abs() < 1e-9 && (d[1] - d[1].round()).abs() < 1e-9);
        }
    }

    #[test]
    fn a_centred_raster_carries_the_even_sum_harmonics_with_the_diagonals_as_fundamentals() {
        let h = Harmonics::EvenSum;
        assert!(h.carries(1, 1) && h.carries(2, 0) && h.carries(3, -1));
        assert!(!h.carries(1, 0) && !h.carries(0, 1) && !h.carries(2, 1));
        assert_eq!(h.fundamentals(), [(1, 1), (1, -1)]);
        // (2, 0) = (1, 1) + (1, −1): order 2, of neither raster alone.
        assert_eq!(
            (h.order(1, 1), h.order(2, 0), h.order(2, 2), h.order(3, 1)),
            (1, 2, 2, 3)
        );
        assert!(h.pure(2, 2, true) && h.pure(1, -1, false) && !h.pure(2, 0, true));
        let labs = labels(h);
        assert!(labs.iter().all(|&(n, m)| h.carries(n, m)));
        assert_eq!(labs[..2], [(1, -1), (1, 1)]);
        // On a plain lattice nothing changes.
        assert_eq!(labels(Harmonics::All).len(), N_LABELS);
        assert_eq!(Harmonics::All.order(2, -1), 3);
    }

    #[test]
    fn the_half_lattice_shifts_of_a_centred_raster_predict_the_same_aliases() {
        // fpx + g1, fpy + g2 with g1 = g2 = (f_c/2, f_c/2): every n + m even harmonic moves by
        // a lattice point; an odd one (not carried) would not.
        let (fpx, fpy) = fronto(0.6, 3.0);
        let h = bare(fpx, fpy);
        let prior = Prior {
            harmonics: Harmonics::EvenSum,
            fp_range: [0.1, 1.5],
            min_sv_ratio: 0.0,
            max_roll: std::f64::consts::PI,
            ..prior_c1(CfaLattice::Square)
        };
        let eq = equivalents(&h, &prior);
        let half = eq.iter().find(|e| {
            let d = [e.fpx[0] - fpx[0], e.fpx[1] - fpx[1]];
            (d[0] - 0.25).abs() < 1e-12 && (d[1] - 0.25).abs() < 1e-12
        });
        let half = half.expect("the half-lattice shift among the equivalents");
        for (n, m) in labels(Harmonics::EvenSum) {
            let (_, a) = alias(fpx, fpy, n, m, 0.5, CfaLattice::Square);
            let (_, b) = alias(half.fpx, half.fpy, n, m, 0.5, CfaLattice::Square);
            let same = |u: [f64; 2], v: [f64; 2]| (u[0] - v[0]).hypot(u[1] - v[1]) < 1e-9;
            assert!(
                same(a, b) || same(a, [-b[0], -b[1]]),
                "({n}, {m}): {a:?} {b:?}"
            );
        }
    }

    #[test]
    fn the_search_reads_both_diagonal_fundamentals_of_a_centred_raster() {
        // S5 × C1 at 212 mm, nearly fronto-parallel, roll 0.9°: the two diagonal fundamentals'
        // aliases (0.157 cycles/px), the pixel raster's (2, 0) and (0, 2), and the junk peaks
        // of a bright, flat centre part. The natural reading is one of 1240 equal-scoring
        // equivalents of the best seed's explanation; before the search kept one seed per
        // explanation, they filled its 40 seeds and the reading found used one fundamental
        // (as a (3, −1) harmonic) and two junk peaks, 53 mm off.
        // The centre part's peaks of that photo (k cycles/px, SNR), as measured.
        let peaks: Vec<Peak> = [
            (
                [0.12044192787898106, -0.09997082478320574],
                233383.40045781955,
            ),
            (
                [0.09998657242587802, 0.1197541155446806],
                113713.75867789614,
            ),
            (
                [0.22174908638879517, 0.018963909837822902],
                1038.4890425459816,
            ),
            ([0.0213932647683231, 0.0326995386982798], 39.24499304909091),
            (
                [0.04469800261742953, -0.009244805625391398],
                35.74832805718563,
            ),
            (
                [0.012254485811791923, -0.030780749377759275],
                35.65472339750922,
            ),
            (
                [0.08740429439369356, 0.006364052635192857],
                32.484354542370355,
            ),
            (
                [0.08025465614303066, 0.01324737853983128],
                31.801837990609823,
            ),
            (
                [0.05940443620834626, 0.005784344978460534],
                31.379807410561856,
            ),
            (
                [0.033093029350043435, 0.03602658295583297],
                30.728991949335274,
            ),
            (
                [0.00793038360176228, 0.058394858874224916],
                30.266028625217363,
            ),
            (
                [0.08455470055324019, 0.008880991787757711],
                29.438989058001628,
            ),
        ]
        .into_iter()
        .map(|(k, snr)| Peak { k, snr })
        .collect();
        let (fpx, fpy) = fronto(0.5 * 212.13 / 174.6, 0.9);
        let prior = Prior {
            fc: 0.5,
            fp_range: [0.255, 0.95],
            max_roll: 40f64.to_radians(),
            min_sv_ratio: 30f64.to_radians().cos(),
            tol: 0.002976190476190476,
            penalty_band: [0.005952380952380952, 0.2205],
            lattice: CfaLattice::Square,
            harmonics: Harmonics::EvenSum,
        };
        let hs = search(&peaks, &prior);
        let best = &hs[0];
        // Both fundamentals' peaks, the two strongest, read as the diagonals.
        for c in [0, 1] {
            let i = best.cluster.iter().position(|&j| j == c);
            let f = i.map(|i| best.features[i]);
            assert!(f.is_some_and(|f| f.order() == 1), "peak {c}: {best:?}");
        }
        // And the natural reading (fronto-parallel at 212 mm, roll 0.9°) is among its
        // equivalents, to the photo's 3° tilt.
        let truth = equivalents(best, &prior)
            .into_iter()
            .find(|h| geometry_near(h.fpx, fpx) && geometry_near(h.fpy, fpy));
        assert!(
            truth.is_some(),
            "the natural reading is not equivalent to {best:?}"
        );
    }

    fn geometry_near(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).hypot(a[1] - b[1]) < 2e-2
    }

    #[test]
    fn a_centred_fundamental_the_pixel_aperture_removes_is_implausible() {
        // S5 × C1 at 194.5 mm, roll 26°, beyond the band: the pixel raster's aliases read as
        // the diagonals against (1, 2)/P and (2, −1)/P, a fundamental at 1.1 cycles/px (pixel
        // MTF 0.01), returned 273.6 mm by both modes; the true reading's diagonals are at 0.79
        // cycles/px (MTF 0.27).
        let prior = Prior {
            harmonics: Harmonics::EvenSum,
            ..prior_c1(CfaLattice::Square)
        };
        let (wx, wy) = ([0.746, 0.260], [0.260, -0.746]);
        assert!(pixel_mtf([wx[0] - wy[0], wx[1] - wy[1]]) < MIN_FUNDAMENTAL_PIXEL_MTF);
        assert!(!plausible(wx, wy, &prior));
        let (tx, ty) = fronto(0.5 * 194.5 / 174.6, 26.0);
        assert!(plausible(tx, ty, &prior));
        // Stripes are not held to it.
        assert!(plausible(wx, wy, &prior_c1(CfaLattice::Square)));
    }
}
