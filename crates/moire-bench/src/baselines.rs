//! Classical baseline: checkerboard + PnP (paper Fig. 18's comparison), given only the photo, the
//! board geometry shown on the screen and the camera's published parameters.
//!
//! 1. Saddle points of the smoothed grey image (`Ixy² − Ixx·Iyy`, non-maximum suppression), refined
//!    to sub-pixel by one Newton step on the intensity gradient.
//! 2. Grid indices: from the corner nearest the image centre and its two nearest independent
//!    neighbours, then re-assigned through a fitted homography (three rounds). The grid axis
//!    closer to the image's x axis is taken as screen X (a prior: |roll| < 45°); board corners are
//!    known only up to a whole square, which does not change the pose relative to the virtual
//!    origin.
//! 3. Homography by normalised DLT, pose by its decomposition with `K` (principal point at the
//!    image centre, the thin-lens image distance for the estimated distance, two rounds), refined by
//!    Gauss–Newton on the reprojection error ([`planar_pose`], shared with the ArUco baseline,
//!    [`crate::aruco`]).

use image::RgbImage;
use moire_model::{Axes, Camera, Screen};
use nalgebra::{DMatrix, Matrix3, Rotation3, Vector3};

/// A baseline pose, in the same convention as the moiré estimators.
#[derive(Debug, Clone, Copy)]
pub struct BaselinePose {
    /// Camera relative to the virtual origin, screen axes, mm.
    pub position_mm: [f64; 3],
    /// Camera axes.
    pub axes: Axes,
    /// Distance optical centre → virtual origin, mm.
    pub distance_mm: f64,
    /// Corners used.
    pub corners: usize,
    /// RMS reprojection error, px.
    pub rms_px: f64,
}

fn grey(img: &RgbImage) -> (Vec<f64>, usize, usize) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    (
        img.pixels()
            .map(|p| (p.0[0] as f64 + p.0[1] as f64 + p.0[2] as f64) / 765.0)
            .collect(),
        w,
        h,
    )
}

/// Separable Gaussian blur restricted to the rectangle `[x0, x1) × [y0, y1)`.
pub(crate) fn blur(v: &[f64], w: usize, h: usize, sigma: f64, r: [usize; 4]) -> Vec<f64> {
    let rad = (3.0 * sigma).ceil() as isize;
    let k: Vec<f64> = (-rad..=rad)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ks: f64 = k.iter().sum();
    let [x0, y0, x1, y1] = r;
    let mut tmp = vec![0.0; w * h];
    let clampi = |v: isize, lo: usize, hi: usize| v.clamp(lo as isize, hi as isize - 1) as usize;
    for y in y0..y1 {
        for x in x0..x1 {
            let mut s = 0.0;
            for (i, kk) in k.iter().enumerate() {
                s += kk * v[y * w + clampi(x as isize + i as isize - rad, x0, x1)];
            }
            tmp[y * w + x] = s / ks;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in y0..y1 {
        for x in x0..x1 {
            let mut s = 0.0;
            for (i, kk) in k.iter().enumerate() {
                s += kk * tmp[clampi(y as isize + i as isize - rad, y0, y1) * w + x];
            }
            out[y * w + x] = s / ks;
        }
    }
    let _ = h;
    out
}

/// Sub-pixel saddle points inside the central square of side `frac` × the short side.
pub fn saddle_points(img: &RgbImage, frac: f64, sigma_px: f64) -> Vec<[f64; 2]> {
    let (g, w, h) = grey(img);
    let side = (frac * w.min(h) as f64) as usize;
    let (x0, y0) = ((w - side) / 2, (h - side) / 2);
    let r = [x0, y0, x0 + side, y0 + side];
    let b = blur(&g, w, h, sigma_px, r);
    let at = |x: usize, y: usize| b[y * w + x];
    let m = (3.0 * sigma_px).ceil() as usize + 2;
    let mut resp = vec![0.0; w * h];
    let mut max_r: f64 = 0.0;
    for y in y0 + m..y0 + side - m {
        for x in x0 + m..x0 + side - m {
            let ixx = at(x + 1, y) - 2.0 * at(x, y) + at(x - 1, y);
            let iyy = at(x, y + 1) - 2.0 * at(x, y) + at(x, y - 1);
            let ixy =
                (at(x + 1, y + 1) - at(x - 1, y + 1) - at(x + 1, y - 1) + at(x - 1, y - 1)) / 4.0;
            let s = ixy * ixy - ixx * iyy;
            resp[y * w + x] = s;
            max_r = max_r.max(s);
        }
    }
    let nms = (2.0 * sigma_px).ceil() as isize + 1;
    let mut pts = Vec::new();
    for y in y0 + m + 1..y0 + side - m - 1 {
        'px: for x in x0 + m + 1..x0 + side - m - 1 {
            let s = resp[y * w + x];
            if s < 0.2 * max_r || max_r <= 0.0 {
                continue;
            }
            for dy in -nms..=nms {
                for dx in -nms..=nms {
                    let (xx, yy) = ((x as isize + dx) as usize, (y as isize + dy) as usize);
                    if (dx, dy) != (0, 0) && resp[yy * w + xx] > s
                        || (resp[yy * w + xx] == s && (dy, dx) < (0, 0))
                    {
                        continue 'px;
                    }
                }
            }
            // Newton step to the stationary point of the smoothed intensity.
            let gx = (at(x + 1, y) - at(x - 1, y)) / 2.0;
            let gy = (at(x, y + 1) - at(x, y - 1)) / 2.0;
            let ixx = at(x + 1, y) - 2.0 * at(x, y) + at(x - 1, y);
            let iyy = at(x, y + 1) - 2.0 * at(x, y) + at(x, y - 1);
            let ixy =
                (at(x + 1, y + 1) - at(x - 1, y + 1) - at(x + 1, y - 1) + at(x - 1, y - 1)) / 4.0;
            let det = ixx * iyy - ixy * ixy;
            if det.abs() < 1e-12 {
                continue;
            }
            let (dx, dy) = (-(iyy * gx - ixy * gy) / det, -(ixx * gy - ixy * gx) / det);
            if dx.abs() <= 1.0 && dy.abs() <= 1.0 {
                pts.push([x as f64 + dx, y as f64 + dy]);
            }
        }
    }
    pts
}

/// Normalised DLT homography mapping `src` to `dst`.
pub(crate) fn homography(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let norm = |p: &[[f64; 2]]| {
        let n = p.len() as f64;
        let (mx, my) = (
            p.iter().map(|q| q[0]).sum::<f64>() / n,
            p.iter().map(|q| q[1]).sum::<f64>() / n,
        );
        let d = p
            .iter()
            .map(|q| ((q[0] - mx).powi(2) + (q[1] - my).powi(2)).sqrt())
            .sum::<f64>()
            / n;
        let s = std::f64::consts::SQRT_2 / d.max(1e-12);
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let (ts, td) = (norm(src), norm(dst));
    let mut a = DMatrix::<f64>::zeros(2 * src.len(), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let p = ts * Vector3::new(s[0], s[1], 1.0);
        let q = td * Vector3::new(d[0], d[1], 1.0);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for k in 0..9 {
            a[(2 * i, k)] = r1[k];
            a[(2 * i + 1, k)] = r2[k];
        }
    }
    let svd = (a.transpose() * &a).symmetric_eigen();
    let (imin, _) = svd
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let hv = svd.eigenvectors.column(imin);
    let hn = Matrix3::new(
        hv[0], hv[1], hv[2], hv[3], hv[4], hv[5], hv[6], hv[7], hv[8],
    );
    Some(td.try_inverse()? * hn * ts)
}

pub(crate) fn apply(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    [q.x / q.z, q.y / q.z]
}

/// Checkerboard + PnP pose from a photo of `checkerboard:square_px` content.
///
/// # Errors
/// A reason when too few corners are found or the pose is degenerate.
pub fn checkerboard_pnp(
    img: &RgbImage,
    camera: &Camera,
    screen: &Screen,
    square_px: u32,
) -> Result<BaselinePose, String> {
    let pts = saddle_points(img, 0.4, 2.5);
    if pts.len() < 9 {
        return Err(format!(
            "checkerboard: {} corners found, need ≥ 9",
            pts.len()
        ));
    }
    let (w, h) = (img.width() as f64, img.height() as f64);
    let c = [(w - 1.0) / 2.0, (h - 1.0) / 2.0];
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let c0 = *pts
        .iter()
        .min_by(|a, b| d2(**a, c).total_cmp(&d2(**b, c)))
        .ok_or("no corners")?;
    let mut near: Vec<[f64; 2]> = pts.iter().copied().filter(|p| d2(*p, c0) > 1.0).collect();
    near.sort_by(|a, b| d2(*a, c0).total_cmp(&d2(*b, c0)));
    let g1 = near
        .first()
        .map(|p| [p[0] - c0[0], p[1] - c0[1]])
        .ok_or("no neighbour")?;
    let l1 = d2(g1, [0.0, 0.0]).sqrt();
    let g2 = near
        .iter()
        .map(|p| [p[0] - c0[0], p[1] - c0[1]])
        .find(|g| ((g[0] * g1[0] + g[1] * g1[1]) / (l1 * d2(*g, [0.0, 0.0]).sqrt())).abs() < 0.5)
        .ok_or("no second grid direction")?;
    // Grid axes: the one closer to image x is screen +X (oriented toward +x); the other is screen
    // −Y on the image (rows grow downward), oriented toward +y.
    let (mut ax, mut ay) = if g1[0].abs() >= g2[0].abs() {
        (g1, g2)
    } else {
        (g2, g1)
    };
    if ax[0] < 0.0 {
        ax = [-ax[0], -ax[1]];
    }
    if ay[1] < 0.0 {
        ay = [-ay[0], -ay[1]];
    }
    // Image → grid coordinates, first affine from the two vectors, then by homographies.
    let det = ax[0] * ay[1] - ax[1] * ay[0];
    let affine = Matrix3::new(
        ay[1] / det,
        -ay[0] / det,
        0.0,
        -ax[1] / det,
        ax[0] / det,
        0.0,
        0.0,
        0.0,
        1.0,
    ) * Matrix3::new(1.0, 0.0, -c0[0], 0.0, 1.0, -c0[1], 0.0, 0.0, 1.0);
    let mut to_grid = affine;
    let mut pairs: Vec<([f64; 2], [f64; 2])> = Vec::new();
    for round in 0..4 {
        let reach = if round == 0 { 2.6 } else { 1e9 };
        pairs.clear();
        for p in &pts {
            let g = apply(&to_grid, *p);
            let r = [g[0].round(), g[1].round()];
            if (g[0] - r[0]).abs() < 0.2
                && (g[1] - r[1]).abs() < 0.2
                && r[0].abs().max(r[1].abs()) <= reach
            {
                pairs.push((*p, r));
            }
        }
        if pairs.len() < 6 {
            return Err(format!(
                "checkerboard: only {} corners fit a grid",
                pairs.len()
            ));
        }
        let (img_pts, grid_pts): (Vec<[f64; 2]>, Vec<[f64; 2]>) = pairs.iter().copied().unzip();
        to_grid = homography(&img_pts, &grid_pts).ok_or("degenerate homography")?;
    }
    // Board frame (screen axes, mm): grid (a, b) → X = a·s, Y = −b·s.
    let s_mm = square_px as f64 * screen.pitch_um * 1e-3;
    let board: Vec<[f64; 2]> = pairs
        .iter()
        .map(|(_, g)| [g[0] * s_mm, -g[1] * s_mm])
        .collect();
    let img_pts: Vec<[f64; 2]> = pairs.iter().map(|(p, _)| *p).collect();
    planar_pose(&board, &img_pts, camera, [img.width(), img.height()])
}

/// Pose from screen-plane points and their images: homography by normalised DLT, decomposed with
/// `K` (principal point at the centre of an image of `image_size_px`, the thin-lens image
/// distance for the estimated distance, three rounds) and refined by Gauss–Newton on the
/// reprojection error.
///
/// `board` holds the points in screen axes (X right, Y up; mm, Z = 0; any origin: the result is
/// relative to the virtual origin), `img_pts` their images (px, OpenCV convention). At least
/// four points, no three collinear.
///
/// # Errors
/// A reason when the homography or the pose is degenerate.
pub(crate) fn planar_pose(
    board: &[[f64; 2]],
    img_pts: &[[f64; 2]],
    camera: &Camera,
    image_size_px: [u32; 2],
) -> Result<BaselinePose, String> {
    let c = [
        (image_size_px[0] as f64 - 1.0) / 2.0,
        (image_size_px[1] as f64 - 1.0) / 2.0,
    ];
    let hmat = homography(board, img_pts).ok_or("degenerate homography")?;
    let pitch_mm = camera.output_pitch_um() * 1e-3;
    let mut f_px = camera.focal_length_mm / pitch_mm;
    let mut pose = None;
    for _ in 0..3 {
        let k = Matrix3::new(f_px, 0.0, c[0], 0.0, f_px, c[1], 0.0, 0.0, 1.0);
        let ki = k.try_inverse().ok_or("singular K")?;
        let (r, t) = refine(
            &decompose(&ki, &hmat).ok_or("degenerate pose")?,
            &k,
            board,
            img_pts,
        );
        let centre = -(r.transpose() * t);
        let dir = r.transpose() * Vector3::z();
        if dir.z.abs() < 1e-9 {
            return Err("optical axis parallel to the screen".into());
        }
        let o = centre - dir * (centre.z / dir.z);
        let d = (centre - o).norm();
        // A phone focused on the screen: image distance f·d/(d − f).
        f_px = camera.image_distance_mm(d) / pitch_mm;
        pose = Some((r, t, centre - o, d, k));
    }
    let (r, t, rel, d, k) = pose.ok_or("no pose")?;
    if !(d.is_finite() && d > camera.focal_length_mm) {
        return Err(format!("degenerate pose: distance {d} mm"));
    }
    let rt = r.transpose();
    let col = |v: Vector3<f64>| [v.x, v.y, v.z];
    Ok(BaselinePose {
        position_mm: col(rel),
        axes: Axes {
            u: col(rt * Vector3::x()),
            v: col(-(rt * Vector3::y())),
            w: col(-(rt * Vector3::z())),
        },
        distance_mm: d,
        corners: board.len(),
        rms_px: reprojection_rms(&r, &t, &k, board, img_pts),
    })
}

/// Pose (R, t) of the plane z = 0 from a homography board → image.
fn decompose(ki: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let m = ki * h;
    let (h1, h2, h3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (h1.norm() + h2.norm());
    if (lambda * h3).z < 0.0 {
        lambda = -lambda;
    }
    let (r1, r2) = (h1 * lambda, h2 * lambda);
    let r3 = r1.cross(&r2);
    let svd = Matrix3::from_columns(&[r1, r2, r3]).svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    Some((r, h3 * lambda))
}

fn reprojection_rms(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    k: &Matrix3<f64>,
    board: &[[f64; 2]],
    img: &[[f64; 2]],
) -> f64 {
    let mut s = 0.0;
    for (b, p) in board.iter().zip(img) {
        let q = k * (r * Vector3::new(b[0], b[1], 0.0) + t);
        s += (q.x / q.z - p[0]).powi(2) + (q.y / q.z - p[1]).powi(2);
    }
    (s / board.len() as f64).sqrt()
}

/// Gauss–Newton on the reprojection error over rotation (axis-angle increment) and translation.
fn refine(
    init: &(Matrix3<f64>, Vector3<f64>),
    k: &Matrix3<f64>,
    board: &[[f64; 2]],
    img: &[[f64; 2]],
) -> (Matrix3<f64>, Vector3<f64>) {
    let (mut r, mut t) = *init;
    let residuals = |r: &Matrix3<f64>, t: &Vector3<f64>| -> Vec<f64> {
        board
            .iter()
            .zip(img)
            .flat_map(|(b, p)| {
                let q = k * (r * Vector3::new(b[0], b[1], 0.0) + t);
                [q.x / q.z - p[0], q.y / q.z - p[1]]
            })
            .collect()
    };
    for _ in 0..10 {
        let r0 = residuals(&r, &t);
        let n = r0.len();
        let mut jac = DMatrix::<f64>::zeros(n, 6);
        for k6 in 0..6 {
            let eps = if k6 < 3 { 1e-7 } else { 1e-5 };
            let mut dr = Vector3::zeros();
            let mut dt = Vector3::zeros();
            if k6 < 3 {
                dr[k6] = eps
            } else {
                dt[k6 - 3] = eps
            }
            let r1 = Rotation3::new(dr).into_inner() * r;
            let ri = residuals(&r1, &(t + dt));
            for i in 0..n {
                jac[(i, k6)] = (ri[i] - r0[i]) / eps;
            }
        }
        let e = DMatrix::from_column_slice(n, 1, &r0);
        let Some(step) = (jac.transpose() * &jac)
            .try_inverse()
            .map(|m| m * jac.transpose() * e)
        else {
            break;
        };
        r = Rotation3::new(Vector3::new(-step[0], -step[1], -step[2])).into_inner() * r;
        t -= Vector3::new(step[3], step[4], step[5]);
        if step.norm() < 1e-10 {
            break;
        }
    }
    (r, t)
}
