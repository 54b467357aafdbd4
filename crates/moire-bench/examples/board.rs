//! Renders a checkerboard scene and runs the checkerboard + PnP baseline (development probe).
use moire_model::Scene;
fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    args.push("screen.content=\"checkerboard:64\"".into());
    let text = std::fs::read_to_string("scenes/default.toml").expect("repo root");
    let sc =
        Scene::from_toml(&text, "default", std::path::Path::new("scenes"), &args).expect("scene");
    let photo = moire_render::render(&sc, moire_render::Backend::Auto).expect("render");
    let [w, h] = photo.truth.image_size;
    let img =
        image::RgbImage::from_raw(w, h, photo.rgb().expect("photo pixels").to_vec()).expect("img");
    img.save("/tmp/board.png").ok();
    match moire_bench::baselines::checkerboard_pnp(&img, &sc.camera, &sc.screen, 64) {
        Ok(p) => {
            let e = moire_bench::score::score(p.position_mm, &p.axes, p.distance_mm, &photo.truth);
            println!(
                "corners {} rms {:.3} px: d {:.3} (true {:.3}) pos err {:.3} mm MAE {:.4}°",
                p.corners,
                p.rms_px,
                p.distance_mm,
                photo.truth.distance_mm,
                e.position_mm,
                e.mae_deg
            );
        }
        Err(e) => println!("error: {e}"),
    }
}
