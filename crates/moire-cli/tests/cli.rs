//! Behaviour of the `moire` command: bad input yields one clear error naming file, key, line
//! and column, a non-zero exit, no panic and no file; good input renders.

use std::path::{Path, PathBuf};
use std::process::Command;

fn moire() -> Command {
    Command::new(env!("CARGO_BIN_EXE_moire"))
}

fn bad(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/bad_scenes")
        .join(name)
}

fn fresh_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("moire-cli-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs `moire render` and checks the failure contract; returns stderr.
fn expect_failure(scene: &Path, extra: &[&str], tag: &str) -> String {
    let out = fresh_dir(tag);
    let o = moire()
        .arg("render")
        .arg(scene)
        .arg("--out")
        .arg(&out)
        .args(extra)
        .output()
        .expect("run moire");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "{tag}: expected failure, got success");
    assert!(!err.contains("panicked"), "{tag}: panicked: {err}");
    assert_eq!(
        err.trim().lines().count(),
        1,
        "{tag}: want a one-line error, got: {err}"
    );
    let files: Vec<_> = std::fs::read_dir(&out)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    assert!(files.is_empty(), "{tag}: files left behind: {files:?}");
    err
}

#[test]
fn broken_scene_files_give_located_errors() {
    // (file, substrings the one-line error must contain)
    let cases: &[(&str, &[&str])] = &[
        ("syntax.toml", &["syntax.toml:1:", "TOML syntax error"]),
        (
            "wrong_type.toml",
            &["wrong_type.toml:6:1", "pose.distance_mm", "invalid type"],
        ),
        (
            "unknown_key.toml",
            &["unknown_key.toml:7:1", "distanse_mm", "unknown field"],
        ),
        (
            "missing_field.toml",
            &[
                "missing_field.toml:5:",
                "pose",
                "missing field `distance_mm`",
            ],
        ),
        (
            "negative_pitch.toml",
            &["negative_pitch.toml:3:1", "screen.pitch_um", "positive"],
        ),
        (
            "behind_camera.toml",
            &[
                "behind_camera.toml:6:1",
                "pose.distance_mm",
                "behind the camera",
            ],
        ),
        (
            "not_in_view.toml",
            &["not_in_view.toml:7:1", "pose.target_mm", "not in view"],
        ),
        (
            "unknown_camera.toml",
            &[
                "unknown_camera.toml:4:1",
                "camera.id",
                "unknown camera id `C9`",
                "C1",
            ],
        ),
        (
            "bad_content.toml",
            &["bad_content.toml:3:1", "screen.content", "purple-ish"],
        ),
        (
            "missing_image.toml",
            &["does_not_exist.png", "screen.content"],
        ),
        ("too_tilted.toml", &["too_tilted.toml:7:1", "pose.yaw_deg"]),
        (
            "odd_window.toml",
            &["odd_window.toml:8:1", "render.window_px", "multiples"],
        ),
        (
            "unknown_section.toml",
            &["unknown_section.toml:7:", "lens", "unknown field"],
        ),
        (
            "bad_enum.toml",
            &["bad_enum.toml:5:1", "camera.cfa", "rgbw"],
        ),
        (
            "brightness.toml",
            &["brightness.toml:3:1", "screen.brightness"],
        ),
        (
            "pwm_duty.toml",
            &["pwm_duty.toml:3:1", "screen.pwm_duty", "duty cycle"],
        ),
        (
            "negative_noise.toml",
            &[
                "negative_noise.toml:8:1",
                "sensor.read_noise_e",
                "non-negative",
            ],
        ),
        (
            "exposure_zero.toml",
            &["exposure_zero.toml:8:1", "sensor.exposure_ms", "(0, 60000]"],
        ),
        (
            "jpeg_quality.toml",
            &["jpeg_quality.toml:9:1", "isp.jpeg_quality", "1–100"],
        ),
        (
            "negative_prnu.toml",
            &["negative_prnu.toml:5:1", "camera.prnu_frac"],
        ),
    ];
    for (file, needles) in cases {
        let err = expect_failure(&bad(file), &[], file);
        for n in *needles {
            assert!(err.contains(n), "{file}: error lacks `{n}`: {err}");
        }
    }
}

#[test]
fn bad_overrides_name_the_override() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/default.toml");
    let err = expect_failure(&scene, &["--set", "pose.distance_mm=far"], "set-type");
    assert!(
        err.contains("--set pose.distance_mm=far") && err.contains("pose.distance_mm"),
        "{err}"
    );
    let err = expect_failure(&scene, &["--set", "camera.f_number=-2"], "set-range");
    assert!(
        err.contains("--set camera.f_number=-2") && err.contains("camera.f_number"),
        "{err}"
    );
    let err = expect_failure(&scene, &["--set", "nonsense"], "set-form");
    assert!(err.contains("key=value"), "{err}");
    let err = expect_failure(&scene, &["--set", "pose.zoom=2"], "set-unknown");
    assert!(
        err.contains("zoom") && err.contains("unknown field"),
        "{err}"
    );
    let err = expect_failure(Path::new("/nonexistent/scene.toml"), &[], "no-file");
    assert!(
        err.contains("/nonexistent/scene.toml") && err.contains("cannot read"),
        "{err}"
    );
}

#[test]
fn render_writes_photo_raw_and_truth_and_is_deterministic() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/default.toml");
    let mut bytes = Vec::new();
    for tag in ["a", "b"] {
        let out = fresh_dir(&format!("ok-{tag}"));
        let o = moire()
            .arg("render")
            .arg(&scene)
            .arg("--out")
            .arg(&out)
            .args([
                "--set",
                "render.window_px=[2000, 1500, 40, 30]",
                "--set",
                "sensor.noise=true",
                "--set",
                "screen.content=\"green\"",
            ])
            .output()
            .expect("run moire");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut names: Vec<String> = std::fs::read_dir(&out)
            .expect("out")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "photo.png",
                "raw.dng",
                "raw.png",
                "scene_camera.json",
                "scene_gt.json",
                "truth.json"
            ]
        );
        let truth: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("truth.json")).expect("truth"))
                .expect("json");
        assert_eq!(truth["image_size"], serde_json::json!([40, 30]));
        assert_eq!(truth["scene"]["screen"]["content"], "green");
        bytes.push(
            names
                .iter()
                .map(|n| std::fs::read(out.join(n)).expect("read"))
                .collect::<Vec<_>>(),
        );
        let _ = std::fs::remove_dir_all(&out);
    }
    assert_eq!(
        bytes[0], bytes[1],
        "same scene and seed must give the same bytes"
    );
}

#[test]
fn estimate_reads_a_rendered_photo_and_rejects_bad_input() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/default.toml");
    let out = fresh_dir("estimate");
    // A small sensor keeps the render quick; the estimator sees a complete photo.
    let o = moire()
        .arg("render")
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .args([
            "--set",
            "camera.resolution_px=[1344, 1008]",
            "--backend",
            "cpu",
        ])
        .output()
        .expect("run moire");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cam = out.join("camera.toml");
    std::fs::write(&cam, "id = \"C1\"\nresolution_px = [1344, 1008]\n").expect("camera file");
    let o = moire()
        .arg("estimate")
        .arg(out.join("photo.png"))
        .arg("--camera")
        .arg(&cam)
        .args(["--screen", "S1", "--mode", "full", "--json"])
        .output()
        .expect("run moire");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let d = v["distance_mm"].as_f64().expect("distance");
    assert!(
        (d - 350.0).abs() < 3.5,
        "full-mode distance {d} mm for a 350 mm scene"
    );
    assert!(
        v["position_mm"].as_array().is_some_and(|a| a.len() == 3)
            && v["axes"]["w"].is_array()
            && v["diagnostics"].is_object()
    );

    // Bad input: garbage bytes, a missing file, an unknown device.
    let junk = out.join("junk.png");
    std::fs::write(&junk, b"\x89PNG\r\n\x1a\nthis is not a png").expect("junk");
    for (args, needle) in [
        (
            vec![
                junk.display().to_string(),
                "--camera".into(),
                "C1".into(),
                "--screen".into(),
                "S1".into(),
            ],
            "junk.png",
        ),
        (
            vec![
                "/nonexistent.png".into(),
                "--camera".into(),
                "C1".into(),
                "--screen".into(),
                "S1".into(),
            ],
            "/nonexistent.png",
        ),
        (
            vec![
                out.join("photo.png").display().to_string(),
                "--camera".into(),
                "C9".into(),
                "--screen".into(),
                "S1".into(),
            ],
            "C9",
        ),
        (
            vec![
                out.join("photo.png").display().to_string(),
                "--camera".into(),
                cam.display().to_string(),
                "--screen".into(),
                "S1".into(),
                "--mode".into(),
                "full".into(),
                "--full-extent-frac".into(),
                "1.5".into(),
            ],
            "full_extent_frac",
        ),
    ] {
        let o = moire()
            .arg("estimate")
            .args(&args)
            .output()
            .expect("run moire");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && !err.contains("panicked") && err.contains(needle),
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// A reader that has gone away (`moire catalog | head -0`) ends the command by SIGPIPE, as it
/// ends `cat`, not by a panic of `println!`.
#[cfg(unix)]
#[test]
fn closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt as _;
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    let o = moire()
        .arg("catalog")
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .expect("run moire");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert_eq!(o.status.signal(), Some(13), "status {:?}: {err}", o.status);
}
