//! `moire estimate`: the pose of one photo, like a phone app would compute it.

use std::path::Path;

use anyhow::Context;
use moire_model::{Camera, Catalog, Screen};
use moire_pose::{BranchRule, EstimateOptions, Mode};

/// A camera given as a catalog id or a TOML device file.
fn camera(spec: &str) -> anyhow::Result<Camera> {
    if Path::new(spec).is_file() {
        return Ok(moire_model::load_device_file::<Camera>(spec)?);
    }
    Catalog::builtin().camera(spec).map_err(|_| {
        anyhow::anyhow!(
            "--camera {spec}: neither a file nor a catalog id ({})",
            Catalog::builtin().camera_ids().join(", ")
        )
    })
}

/// A screen given as a catalog id or a TOML device file.
fn screen(spec: &str) -> anyhow::Result<Screen> {
    if Path::new(spec).is_file() {
        return Ok(moire_model::load_device_file::<Screen>(spec)?);
    }
    Catalog::builtin().screen(spec).map_err(|_| {
        anyhow::anyhow!(
            "--screen {spec}: neither a file nor a catalog id ({})",
            Catalog::builtin().screen_ids().join(", ")
        )
    })
}

/// Runs the estimator on `photo` and prints the pose (JSON with `--json`).
pub fn run(
    photo: &Path,
    camera: &str,
    screen: &str,
    mode: &str,
    branch: &str,
    literal: bool,
    json: bool,
) -> anyhow::Result<()> {
    let camera = self::camera(camera)?;
    let screen = self::screen(screen)?;
    let bytes =
        std::fs::read(photo).with_context(|| format!("{}: cannot read", photo.display()))?;
    let image = moire_pose::decode_photo(&bytes).with_context(|| format!("{}", photo.display()))?;
    let mut options = if literal {
        EstimateOptions::paper_literal()
    } else {
        EstimateOptions::default()
    };
    options.mode = match mode {
        "paper" => Mode::Paper,
        "full" => Mode::Full,
        m => anyhow::bail!("--mode {m}: expected paper or full"),
    };
    options.branch = match branch {
        "near" => BranchRule::Near,
        "far" => BranchRule::Far,
        "colour" | "color" => BranchRule::ColourPhase,
        b => anyhow::bail!("--branch {b}: expected near, far or colour"),
    };
    let est = moire_pose::estimate(&image, &camera, &screen, &options)
        .with_context(|| format!("{}", photo.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&est)?);
    } else {
        let p = est.position_mm;
        println!(
            "distance {:.3} mm, position [{:.3}, {:.3}, {:.3}] mm, roll {:.3}°, yaw {:.3}°, pitch {:.3}° ({} side of d_c = {:.1} mm, confidence {:.2})",
            est.distance_mm,
            p[0],
            p[1],
            p[2],
            est.roll_deg,
            est.yaw_deg,
            est.pitch_deg,
            format!("{:?}", est.diagnostics.branch.side).to_lowercase(),
            est.diagnostics.critical_distance_mm,
            est.diagnostics.confidence
        );
    }
    Ok(())
}
