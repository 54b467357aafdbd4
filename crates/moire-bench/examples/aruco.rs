//! Development probe for the ArUco + PnP baseline: renders S1 × C1 photos of a marker at a
//! range of poses and prints the worst corner error against the truth, the pose error and the
//! detection time.
//!
//! `cargo run --release -p moire-bench --example aruco -- [N] [MODULE_PX] [WINDOW_PX|full]`:
//! `N` poses (tilt ≤ 15°, roll ±30° as in the bench, distances 270–370 mm), window `WINDOW_PX`
//! centred (or the bench's window pasted into a black 4032 × 3024 frame with `full`).
use moire_bench::aruco::{aruco_pnp, detect};
use moire_model::{Scene, Truth};

fn corners(t: &Truth) -> [[f64; 2]; 4] {
    let a = t.aruco.as_ref().expect("aruco truth");
    a.corners_mm.map(|q| {
        t.project_px(q)
            .expect("marker corner in front of the camera")
    })
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(12);
    let module: u32 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(12);
    let full = args.get(2).is_some_and(|a| a == "full");
    let win: u32 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(256);
    let (mut errs, mut pos, mut mae, mut ms) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut failed = 0;
    let first: usize = std::env::var("FIRST")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for k in first..n {
        let u = |d: u64| moire_model::rng::uniform(7, k as u64, d);
        let (tilt, az) = (15.0 * u(1), std::f64::consts::TAU * u(2));
        let roll = 30.0 * (2.0 * u(3) - 1.0);
        let dist = 270.0 + 100.0 * u(4);
        let (yaw, pitch) = (tilt * az.cos(), tilt * az.sin());
        let window = if full {
            // The bench's window for this pair (≈ 1.5k px), as runner::window_px gives it.
            let cat = moire_model::Catalog::builtin();
            let (s, c) = (cat.screen("S1").expect("S1"), cat.camera("C1").expect("C1"));
            let f_p = c.output_pitch_um() * 1e-3 * (dist - c.focal_length_mm)
                / (s.pitch_um * 1e-3 * c.focal_length_mm);
            let f_m = (f_p - 0.5).abs();
            moire_bench::runner::window_px(c.output_size_px(), 2, f_m)
        } else {
            [(4032 - win) / 2, (3024 - win) / 2, win, win]
        };
        let [x0, y0, w, h] = window;
        let text = format!(
            "seed = {k}\n[screen]\nid = \"S1\"\ncontent = \"aruco:{}:{module}\"\n[camera]\nid = \"C1\"\n[pose]\ndistance_mm = {dist}\nyaw_deg = {yaw}\npitch_deg = {pitch}\nroll_deg = {roll}\n[sensor]\nnoise = true\n[render]\nwindow_px = [{x0}, {y0}, {w}, {h}]\n",
            k % 8
        );
        let sc = Scene::from_toml(&text, "probe", std::path::Path::new("."), &[]).expect("scene");
        let photo = moire_render::render(&sc, moire_render::Backend::Cpu).expect("render");
        let mut truth = photo.truth.clone();
        let mut img = image::RgbImage::from_raw(w, h, photo.rgb().expect("photo pixels").to_vec())
            .expect("image");
        let mut off = [0.0, 0.0];
        if full {
            let mut frame = image::RgbImage::new(4032, 3024);
            image::imageops::replace(&mut frame, &img, x0 as i64, y0 as i64);
            img = frame;
            truth.image_size = [4032, 3024];
            off = [x0 as f64, y0 as f64];
        }
        let t0 = std::time::Instant::now();
        let found = detect(&img);
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        let Some(d) = found.iter().find(|d| d.id == (k % 8) as u32) else {
            println!("{k}: not found (d {dist:.0} yaw {yaw:.1} pitch {pitch:.1} roll {roll:.1})");
            failed += 1;
            continue;
        };
        let e = d
            .corners_px
            .iter()
            .zip(corners(&photo.truth))
            .map(|(a, b)| ((a[0] - off[0] - b[0]).powi(2) + (a[1] - off[1] - b[1]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        errs.push(e);
        match aruco_pnp(&img, &sc.camera, &sc.screen, (k % 8) as u32, module) {
            Ok(p) => {
                let s = moire_bench::score::score(p.position_mm, &p.axes, p.distance_mm, &truth);
                println!(
                    "{k}: d {dist:.0} yaw {yaw:5.1} pitch {pitch:5.1} roll {roll:5.1}: corner {e:.3} px, pos {:.2} mm, MAE {:.3}°, dist err {:.2} mm, {:.1} ms",
                    s.position_mm,
                    s.mae_deg,
                    s.distance_mm,
                    ms[ms.len() - 1]
                );
                pos.push(s.position_mm);
                mae.push(s.mae_deg);
            }
            Err(e) => println!("{k}: pose failed: {e}"),
        }
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let q = |f: f64| {
            v.get(((v.len() as f64 - 1.0) * f).round() as usize)
                .copied()
        };
        (
            q(0.5).unwrap_or(f64::NAN),
            q(0.9).unwrap_or(f64::NAN),
            v.last().copied().unwrap_or(f64::NAN),
        )
    };
    println!(
        "{n} photos, {failed} not found; worst-corner error median/p90/max {:?} px; position error {:?} mm; MAE {:?}°; detection {:?} ms",
        med(&mut errs),
        med(&mut pos),
        med(&mut mae),
        med(&mut ms)
    );
}
