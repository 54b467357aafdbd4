"""moire.estimate / Estimator: round trip from a render, identity with the CLI, array layouts,
errors."""

import json

import numpy as np
import pytest

import moire
from conftest import DEFAULT_SCENE, centred_window, run_cli


@pytest.fixture(scope="module")
def photo(default_scene):
    """The default scene (C1 at 350 mm, yaw 4°, pitch −3°, roll 5°), a centred 384×384 crop."""
    return moire.render(default_scene, {"render.window_px": centred_window("C1", 384, 384)}, backend="simd")


@pytest.mark.parametrize("mode", ["full", "paper"])
def test_round_trip_recovers_the_rendered_pose(photo, mode):
    e = moire.estimate(photo.photo, "C1", "S1", mode=mode)
    t = photo.truth
    scene_pose = t["scene"]["pose"]
    assert e["mode"] == mode
    assert abs(e["distance_mm"] - t["distance_mm"]) < 1.0
    assert abs(e["roll_deg"] - scene_pose["roll_deg"]) < 0.1
    assert abs(e["yaw_deg"] - scene_pose["yaw_deg"]) < 0.1
    assert abs(e["pitch_deg"] - scene_pose["pitch_deg"]) < 0.1
    assert np.allclose(e["position_mm"], t["camera_position_mm"], atol=2.0)


def test_estimate_equals_the_cli_json(photo, tmp_path):
    photo.save(tmp_path, outputs="photo")
    cli = run_cli("estimate", tmp_path / "photo.png", "--camera", "C1", "--screen", "S1", "--mode", "full", "--json")
    assert moire.estimate(photo.photo, "C1", "S1", mode="full") == json.loads(cli.stdout)


def test_estimator_reads_strided_and_copied_layouts_alike(photo):
    est = moire.Estimator("C1", "S1", mode="paper")
    ref = est.estimate(photo.photo)
    assert est.estimate(photo.photo) == ref  # reused
    h, w, _ = photo.photo.shape
    padded = np.zeros((h, w + 7, 3), np.uint8)
    padded[:, :w] = photo.photo
    view = padded[:, :w]  # rows of (w + 7)·3 bytes: read in place
    assert not view.flags["C_CONTIGUOUS"]
    assert est.estimate(view) == ref
    fortran = np.asfortranarray(photo.photo)  # not packed RGB rows: copied
    assert est.estimate(fortran) == ref
    # Another photo gives another answer (the comparisons can fail).
    nearer = moire.render(DEFAULT_SCENE, {
        "render.window_px": photo.truth["window_px"], "pose.distance_mm": 330.0}, backend="simd")
    assert abs(est.estimate(nearer.photo)["distance_mm"] - 330.0) < 1.0


def test_device_dicts_and_files(photo, tmp_path):
    cam = moire.catalog()["cameras"]["C1"]
    ref = moire.estimate(photo.photo, "C1", "S1")
    assert moire.estimate(photo.photo, {"id": "C1"}, {"id": "S1"}) == ref
    (tmp_path / "cam.toml").write_text('id = "C1"\n')
    assert moire.estimate(photo.photo, str(tmp_path / "cam.toml"), "S1") == ref
    # A wrong focal length moves the distance (the camera description is used).
    other = moire.estimate(photo.photo, {"id": "C1", "focal_length_mm": cam["focal_length_mm"] * 1.05}, "S1")
    assert abs(other["distance_mm"] - ref["distance_mm"]) > 1.0


def test_bad_images_and_arguments_raise(photo, tmp_path):
    with pytest.raises(moire.EstimateError, match="uint8"):
        moire.estimate(photo.photo.astype(np.float32), "C1", "S1")
    with pytest.raises(moire.EstimateError, match="H×W×3"):
        moire.estimate(photo.photo[:, :, 0], "C1", "S1")
    with pytest.raises(moire.EstimateError, match="3 channels"):
        moire.estimate(np.zeros((256, 256, 4), np.uint8), "C1", "S1")
    with pytest.raises(moire.EstimateError, match="at least 192 px"):
        moire.estimate(np.ascontiguousarray(photo.photo[:100, :100]), "C1", "S1")
    with pytest.raises(moire.EstimateError, match="no moiré"):
        moire.estimate(np.full((256, 256, 3), 128, np.uint8), "C1", "S1")
    with pytest.raises(moire.EstimateError, match="got a list"):
        moire.estimate([[1, 2, 3]], "C1", "S1")
    with pytest.raises(moire.EstimateError, match="mode"):
        moire.estimate(photo.photo, "C1", "S1", mode="quick")
    with pytest.raises(moire.SceneError, match="camera C99: neither a file nor a catalog id"):
        moire.estimate(photo.photo, "C99", "S1")
    with pytest.raises(moire.SceneError, match="<camera dict>: key `pixel_pitch_um`"):
        moire.estimate(photo.photo, {"id": "C1", "pixel_pitch_um": "small"}, "S1")
    bad = tmp_path / "screen.toml"
    bad.write_text('id = "S1"\npitch_um = [1\n')
    with pytest.raises(moire.SceneError, match=r"screen.toml:2:\d+: TOML syntax error"):
        moire.estimate(photo.photo, "C1", str(bad))


def test_linear_uint16_images_are_read_as_linear(photo):
    c = photo.photo / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    lin16 = np.round(linear * 65535).astype(np.uint16)
    a = moire.estimate(photo.photo, "C1", "S1")
    b = moire.estimate(lin16, "C1", "S1")
    assert abs(a["distance_mm"] - b["distance_mm"]) < 0.05
    assert abs(a["roll_deg"] - b["roll_deg"]) < 0.01
    # Read as sRGB code values instead, the same numbers are another (darker, distorted) image:
    # another estimate, or a refusal (its colour phases no longer fit a reading).
    try:
        other = moire.estimate(photo.photo.astype(np.uint16) * 257, "C1", "S1")
    except moire.EstimateError:
        other = None
    assert other != b
