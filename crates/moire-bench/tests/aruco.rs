//! The ArUco + PnP baseline on small rendered photos (a centred 384 px window of S1 × C1, so the
//! principal point stays at the photo's centre): corner accuracy against the truth's marker
//! corners, decoding under rotation, pose error, and a photo without a marker.

use moire_bench::aruco::{Detection, aruco_pnp, detect};
use moire_bench::plan::{ARUCO_CONTENT, PlanSpec, jobs};
use moire_bench::runner::{Render, aruco_marker, estimators, run_job};
use moire_bench::score::score;
use moire_bench::{Job, Sweep};
use moire_model::{Scene, Truth};

/// Window side, px: centred on C1's 4032 × 3024 delivered frame.
const WIN: u32 = 384;

fn render(
    content: &str,
    distance_mm: f64,
    yaw: f64,
    pitch: f64,
    roll: f64,
) -> (Scene, image::RgbImage, Truth) {
    let (x0, y0) = ((4032 - WIN) / 2, (3024 - WIN) / 2);
    let text = format!(
        "seed = 3\n[screen]\nid = \"S1\"\ncontent = \"{content}\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = {distance_mm}\nyaw_deg = {yaw}\npitch_deg = {pitch}\nroll_deg = {roll}\n[sensor]\nnoise = true\n[render]\nwindow_px = [{x0}, {y0}, {WIN}, {WIN}]\n"
    );
    let sc = Scene::from_toml(&text, "aruco test", std::path::Path::new("."), &[]).expect("scene");
    let photo = moire_render::render(&sc, moire_render::Backend::Cpu).expect("render");
    let img = image::RgbImage::from_raw(WIN, WIN, photo.rgb().expect("photo pixels").to_vec())
        .expect("image");
    (sc, img, photo.truth)
}

/// The truth's marker corners projected into the photo (OpenCV order), px.
fn true_corners(t: &Truth) -> [[f64; 2]; 4] {
    let a = t.aruco.as_ref().expect("aruco truth");
    a.corners_mm.map(|q| {
        t.project_px(q)
            .expect("marker corner in front of the camera")
    })
}

fn corner_error_px(d: &Detection, t: &Truth) -> f64 {
    d.corners_px
        .iter()
        .zip(true_corners(t))
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

fn only(found: &[Detection]) -> Detection {
    assert_eq!(found.len(), 1, "exactly one marker: {found:?}");
    found[0]
}

#[test]
fn corners_are_sub_pixel_and_ids_decode_in_every_rotation() {
    // (content, roll °, expected id, expected rotation): positive roll turns the screen
    // clockwise in the photo, so the marker's top-left corner moves to the photo's top-right.
    for (content, roll, id, rot) in [
        ("aruco:0:20", 0.0, 0, 0),
        ("aruco:5:20", 85.0, 5, 1),
        ("aruco:3:20", -85.0, 3, 3),
        ("aruco:6:20", 175.0, 6, 2),
    ] {
        let (_, img, truth) = render(content, 350.0, 6.0, -4.0, roll);
        let t0 = std::time::Instant::now();
        let d = only(&detect(&img));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let err = corner_error_px(&d, &truth);
        eprintln!(
            "{content} roll {roll}°: id {} rotation {} hamming {}, worst corner error {err:.3} px, {ms:.1} ms",
            d.id, d.rotation, d.hamming
        );
        assert_eq!((d.id, d.rotation), (id, rot), "{content} at roll {roll}°");
        // Measured 0.08–0.18 px (worst of the four corners): the moiré on the white surround
        // shifts the edges a little.
        assert!(err < 0.25, "{content}: corner error {err} px");
    }
}

#[test]
fn pose_error_fronto_parallel_and_tilted() {
    // Measured 0.22 mm / 0.026° fronto-parallel, 0.20 mm / 0.026° tilted and rolled (a 220 px
    // marker at 350 mm; the bench's 48 px modules give a marker of ~500–680 px).
    for (yaw, pitch, roll) in [(0.0, 0.0, 0.0), (10.0, -8.0, 25.0)] {
        let (sc, img, truth) = render("aruco:2:20", 350.0, yaw, pitch, roll);
        let p = aruco_pnp(&img, &sc.camera, &sc.screen, 2, 20).expect("pose");
        let e = score(p.position_mm, &p.axes, p.distance_mm, &truth);
        eprintln!(
            "yaw {yaw} pitch {pitch} roll {roll}: position error {:.3} mm (xyz {:?}), MAE {:.3}°, distance error {:.3} mm, rms {:.3} px",
            e.position_mm, e.position_xyz_mm, e.mae_deg, e.distance_mm, p.rms_px
        );
        assert_eq!(p.corners, 4);
        assert!(e.position_mm < 0.4, "position error {} mm", e.position_mm);
        assert!(e.mae_deg < 0.05, "MAE {}°", e.mae_deg);
        assert!(
            e.distance_mm.abs() < 0.2,
            "distance error {} mm",
            e.distance_mm
        );
        assert!(p.rms_px < 0.1, "reprojection rms {} px", p.rms_px);
    }
}

#[test]
fn no_marker_is_an_error_and_a_wrong_id_is_not_found() {
    let (sc, img, _) = render("checkerboard:16", 350.0, 3.0, 2.0, 10.0);
    assert!(detect(&img).is_empty());
    let err = aruco_pnp(&img, &sc.camera, &sc.screen, 0, 20).expect_err("no marker");
    assert!(err.contains("not found"), "{err}");
    let (sc, img, _) = render("aruco:4:20", 350.0, 0.0, 0.0, 0.0);
    assert!(aruco_pnp(&img, &sc.camera, &sc.screen, 1, 20).is_err());
    assert!(aruco_pnp(&img, &sc.camera, &sc.screen, 4, 20).is_ok());
    // A black and a tiny photo.
    let black = image::RgbImage::new(64, 48);
    assert!(aruco_pnp(&black, &sc.camera, &sc.screen, 0, 20).is_err());
    assert!(detect(&image::RgbImage::new(3, 2)).is_empty());
}

#[test]
fn the_bench_runs_aruco_pnp_on_marker_photos_at_the_checkerboard_poses() {
    assert_eq!(aruco_marker("aruco"), Some((0, 48)));
    assert_eq!(aruco_marker("aruco:3:12"), Some((3, 12)));
    assert_eq!(aruco_marker("checkerboard:64"), None);
    assert_eq!(aruco_marker("white"), None);
    // The baseline sweep: every checkerboard photo has an ArUco twin at the same pose.
    let all = jobs(&PlanSpec::full()).expect("plan");
    let base: Vec<&Job> = all.iter().filter(|j| j.sweep == Sweep::Baseline).collect();
    let (boards, markers): (Vec<&Job>, Vec<&Job>) = base
        .iter()
        .partition(|j| j.content.starts_with("checkerboard"));
    assert!(!boards.is_empty() && boards.len() == markers.len());
    for (b, m) in boards.iter().zip(&markers) {
        assert_eq!(m.content, ARUCO_CONTENT);
        let pose = |j: &Job| {
            (
                j.distance_mm,
                j.yaw_deg,
                j.pitch_deg,
                j.roll_deg,
                j.screen.clone(),
            )
        };
        assert_eq!(pose(b), pose(m));
    }
    // One bench job end to end (the bench's window pasted into the black full frame).
    let est: Vec<_> = estimators()
        .into_iter()
        .filter(|e| e.name.ends_with("-pnp"))
        .collect();
    assert_eq!(est.len(), 2);
    let job = Job {
        content: "aruco:1:48".into(),
        ..markers[0].clone()
    };
    let rows = run_job(&job, Render::Reference, &est).expect("job");
    let row = |n: &str| rows.iter().find(|r| r.estimator == n).expect("row");
    assert!(row("checkerboard-pnp").skipped);
    let a = row("aruco-pnp");
    assert!(a.failure.is_none() && !a.skipped, "{:?}", a.failure);
    let e = a.errors.expect("scored");
    eprintln!(
        "bench job at {:.0} mm: position error {:.3} mm, MAE {:.4}°, {:.0} ms",
        job.distance_mm, e.position_mm, e.mae_deg, a.time_ms
    );
    assert!(e.position_mm < 1.0 && e.mae_deg < 0.1, "{e:?}");
    // Its checkerboard twin: the board baseline shares the planar pose solver.
    let rows = run_job(boards[0], Render::Reference, &est).expect("job");
    let row = |n: &str| rows.iter().find(|r| r.estimator == n).expect("row");
    assert!(row("aruco-pnp").skipped);
    let c = row("checkerboard-pnp");
    assert!(c.failure.is_none(), "{:?}", c.failure);
    let e = c.errors.expect("scored");
    eprintln!(
        "checkerboard twin: position error {:.3} mm, MAE {:.4}°, {:.0} ms",
        e.position_mm, e.mae_deg, c.time_ms
    );
    assert!(e.position_mm < 1.0 && e.mae_deg < 0.15, "{e:?}");
}
