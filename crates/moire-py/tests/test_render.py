"""moire.render / Renderer / Photo: arrays, truth and files against the CLI, errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import moire
from conftest import centred_window, run_cli


def test_arrays_have_the_documented_dtypes_shapes_and_ranges(default_scene):
    win = [2000, 1500, 48, 32]
    p = moire.render(default_scene, {"render.window_px": win}, backend="simd")
    assert p.photo.shape == (32, 48, 3) and p.photo.dtype == np.uint8
    assert p.raw.shape == (32, 48) and p.raw.dtype == np.uint16
    assert p.electrons.shape == (32, 48) and p.electrons.dtype == np.float32
    assert p.photo.flags["C_CONTIGUOUS"] and p.raw.flags["C_CONTIGUOUS"]
    t = p.truth
    assert t["image_size"] == [48, 32] and t["window_px"] == win
    assert np.asarray(t["K"]).shape == (3, 3) and np.asarray(t["R_w2c"]).shape == (3, 3)
    # The mosaic lies between black and white level; a lit white screen is well above black.
    assert p.raw.max() <= t["white_level_dn"]
    assert np.median(p.raw) > t["black_level_dn"] + 50
    # The moiré modulates the photo: not a flat image.
    assert p.photo.astype(float).std() > 1.0
    assert p.jpeg is None
    assert any(name.startswith("integral") for name, _ in p.timings)


def test_photo_and_truth_equal_the_cli_for_the_same_scene_and_seed(default_scene, tmp_path):
    win = centred_window("C1", 64, 48)
    sets = {"render.window_px": win, "sensor.noise": True, "seed": 11}
    cli_dir = tmp_path / "cli"
    args = ["render", default_scene, "--out", cli_dir, "--backend", "simd"]
    for k, v in sets.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    run_cli(*args)
    p = moire.render(str(default_scene), sets, backend="simd")
    assert p.truth == json.loads((cli_dir / "truth.json").read_text())
    written = p.save(tmp_path / "py")
    for name in ("photo.png", "raw.png", "raw.dng", "truth.json", "scene_camera.json", "scene_gt.json"):
        assert (tmp_path / "py" / name).read_bytes() == (cli_dir / name).read_bytes(), name
    assert written["photo"].endswith("photo.png") and set(written) >= {"photo", "raw", "truth"}
    # Another seed draws other noise: the comparison can tell photos apart.
    q = moire.render(str(default_scene), {**sets, "seed": 12}, backend="simd")
    assert not np.array_equal(q.raw, p.raw)


def test_dict_scene_renders_like_the_same_scene_file(tmp_path):
    win = [2000, 1500, 40, 40]
    scene = {
        "seed": 3,
        "screen": {"id": "S2", "content": "checkerboard:8"},
        "camera": {"id": "C3"},
        "pose": {"distance_mm": 300.0, "yaw_deg": 5.0, "roll_deg": -2.0},
        "render": {"window_px": win},
    }
    text = """seed = 3
[screen]
id = "S2"
content = "checkerboard:8"
[camera]
id = "C3"
[pose]
distance_mm = 300.0
yaw_deg = 5.0
roll_deg = -2.0
[render]
window_px = [2000, 1500, 40, 40]
"""
    (tmp_path / "s.toml").write_text(text)
    a = moire.render(scene, backend="simd")
    b = moire.render(tmp_path / "s.toml", backend="simd")
    assert np.array_equal(a.photo, b.photo) and np.array_equal(a.raw, b.raw)
    assert a.truth == b.truth
    # The overrides apply to a dict scene as to a file (a nearer camera: a larger K scale).
    c = moire.render(scene, ["pose.distance_mm=250"], backend="simd")
    assert c.truth["distance_mm"] == 250.0 and not np.array_equal(c.raw, a.raw)


def test_bad_scenes_raise_the_cli_messages(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[screen]\nid = "S1"\n[camera]\nid = "C1"\n[pose]\ndistance_mm = 350.0\nyawdeg = 3.0\n')
    with pytest.raises(moire.SceneError) as e:
        moire.render(bad)
    msg = str(e.value)
    assert "bad.toml:7:1" in msg and "pose.yawdeg" in msg
    cli = run_cli("render", bad, "--out", tmp_path / "o", check=False)
    assert cli.returncode != 0 and f"error: {msg}" in cli.stderr
    assert not (tmp_path / "o").exists()

    with pytest.raises(moire.SceneError, match=r"--set pose.distance_mm=\"far\""):
        moire.render(bad, {"pose.distance_mm": "far"})
    with pytest.raises(moire.SceneError, match="cannot read"):
        moire.render(tmp_path / "missing.toml")
    with pytest.raises(moire.SceneError, match=r"<scene dict>: key `camera.id`"):
        moire.render({"screen": {"id": "S1"}, "camera": {"id": "C99"}, "pose": {"distance_mm": 350}})
    with pytest.raises(TypeError, match="scene"):
        moire.render(42)
    with pytest.raises(TypeError, match="overrides"):
        moire.render(bad, {"pose.distance_mm": None})
    with pytest.raises(ValueError, match="backend"):
        moire.render(bad, backend="quantum")
    assert issubclass(moire.SceneError, moire.MoireError)


def test_renderer_keeps_the_gpu_device_and_pipelines(default_scene):
    try:
        r = moire.Renderer("gpu")
    except moire.RenderError as e:
        pytest.skip(f"no Vulkan adapter: {e}")
    assert r.backend == "gpu" and r.adapter
    sets = {"render.window_px": [2000, 1500, 32, 32]}
    first = r.render(default_scene, sets)
    second = r.render(default_scene, sets)
    assert np.array_equal(first.raw, second.raw)
    t1, t2 = dict(first.timings), dict(second.timings)
    assert not any(k.startswith("gpu: instance") for k in t1)  # the device was opened once
    assert t1["gpu: pipeline builds"] > 0 and t2["gpu: pipeline builds"] == 0
    # The one-shot function opens a device per call.
    once = moire.render(default_scene, sets, backend="gpu")
    assert any(k.startswith("gpu: instance") for k, _ in once.timings)
    assert np.array_equal(once.raw, first.raw)


def test_renderer_on_the_cpu_matches_the_function(default_scene):
    r = moire.Renderer("simd")
    assert r.backend == "simd" and r.adapter is None
    sets = {"render.window_px": [2000, 1500, 24, 24]}
    assert np.array_equal(r.render(default_scene, sets).raw, moire.render(default_scene, sets, backend="simd").raw)


def test_catalog_matches_the_cli():
    cat = moire.catalog()
    lines = run_cli("catalog").stdout.splitlines()
    ids = [line.split()[0] for line in lines]
    assert ids == sorted(cat["screens"]) + sorted(cat["cameras"])
    for line in lines:
        fields = line.split()
        if fields[1] == "screen":
            s = cat["screens"][fields[0]]
            assert f"pitch {s['pitch_um']:>7.1f} um".split() == line[line.index("pitch"):].split()[:3]
        else:
            c = cat["cameras"][fields[0]]
            w, h = c["output_size_px"]
            assert f"{w}x{h}" in fields and f"{c['cfa_period_px']}" == fields[-2]


GIL_SCRIPT = r'''
import os, sys, threading
import moire
d = sys.argv[1]
src = moire.render({"screen": {"id": "S1"}, "camera": {"id": "C1"}, "pose": {"distance_mm": 350},
                    "render": {"window_px": [0, 0, 8, 8]}}, backend="simd")
png = open(src.save(d, outputs="photo")["photo"], "rb").read()
fifo = os.path.join(d, "content.png")
os.mkfifo(fifo)
scene = {"screen": {"id": "S1", "content": fifo}, "camera": {"id": "C1"},
         "pose": {"distance_mm": 350}, "render": {"window_px": [2000, 1500, 8, 8]}}
out = {}
t = threading.Thread(target=lambda: out.setdefault("photo", moire.render(scene, backend="simd")))
t.start()
# The render thread blocks reading the content image from the pipe. This thread can write the
# image only if that thread waits without the GIL; otherwise both wait forever.
with open(fifo, "wb") as f:
    f.write(png)
t.join()
print("rendered", out["photo"].photo.shape)
'''


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_the_gil_is_released_while_rendering(tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", GIL_SCRIPT, str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "rendered (8, 8, 3)"
