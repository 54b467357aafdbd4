//! `moire estimate`: the pose of one photo, like a phone app would compute it.

use std::path::Path;

use anyhow::Context;
use moire_model::{Camera, Screen, device_from_spec};
use moire_pose::EstimateOptions;

/// Runs the estimator on `photo` and prints the pose (JSON with `--json`). A refusal is an
/// error (exit status 1); with `--json` it is also printed as `{"status": "refused", "check":
/// …, "error": …}` on stdout, `check` naming the estimator's check that refused
/// ([`moire_pose::Check`]). `full_extent_frac` replaces the full mode's ROI extent
/// ([`EstimateOptions::full_extent_frac`]).
#[allow(clippy::too_many_arguments)]
pub fn run(
    photo: &Path,
    camera: &str,
    screen: &str,
    mode: &str,
    branch: &str,
    literal: bool,
    full_extent_frac: Option<f64>,
    json: bool,
) -> anyhow::Result<()> {
    let camera = device_from_spec::<Camera>(camera).context("--camera")?;
    let screen = device_from_spec::<Screen>(screen).context("--screen")?;
    let bytes =
        std::fs::read(photo).with_context(|| format!("{}: cannot read", photo.display()))?;
    let image = moire_pose::decode_photo(&bytes).with_context(|| format!("{}", photo.display()))?;
    let mut options = EstimateOptions::from_names(mode, branch, literal)?;
    if let Some(f) = full_extent_frac {
        options.full_extent_frac = f;
    }
    let est = match moire_pose::estimate(&image, &camera, &screen, &options) {
        Ok(est) => est,
        Err(err) => {
            if json {
                let refusal = serde_json::json!({
                    "status": "refused",
                    "check": err.check(),
                    "error": err.to_string(),
                });
                println!("{}", serde_json::to_string_pretty(&refusal)?);
            }
            return Err(anyhow::Error::new(err).context(format!("{}", photo.display())));
        }
    };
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
