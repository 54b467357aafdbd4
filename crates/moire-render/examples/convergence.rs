//! Convergence of the aperture quadrature: RMS change of the expected-electrons mosaic against a
//! 16-node reference, in units of full well. `cargo run --release -p moire-render --example convergence`
use moire_model::Scene;
fn main() {
    let text = std::fs::read_to_string("scenes/default.toml").expect("run from the repo root");
    let mk = |n: u32| {
        let ov = vec![
            format!("render.aperture_nodes={n}"),
            "render.window_px=[1900, 1400, 96, 96]".to_string(),
        ];
        let s = Scene::from_toml(
            &text,
            "scenes/default.toml",
            std::path::Path::new("scenes"),
            &ov,
        )
        .expect("scene");
        let fw = s.camera.full_well_e;
        let t = std::time::Instant::now();
        let e = moire_render::Setup::new(&s)
            .expect("setup")
            .expected_electrons_cpu()
            .expect("render");
        (e, fw, t.elapsed().as_secs_f64())
    };
    let (r, fw, _) = mk(16);
    for n in [1, 2, 3, 4, 5, 6, 8, 10, 12] {
        let (e, _, t) = mk(n);
        let rms = (e
            .iter()
            .zip(&r)
            .map(|(a, b)| ((a - b) as f64 / fw).powi(2))
            .sum::<f64>()
            / e.len() as f64)
            .sqrt();
        println!("nodes {n:>2}: RMS vs 16 nodes {rms:.2e} of full well   ({t:.3} s)");
    }
}
