"""moire.dataset: the reader on a 2-photo dataset written by `moire dataset`, checksums, the
PyTorch adapter."""

import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest

import moire
from conftest import run_cli

SPEC = """count = 2
seed = 5
[split]
train = 0.5
val = 0.5
[devices]
screens = ["S1"]
cameras = ["C1"]
[pose]
distance_rel = [0.8, 1.25]
yaw_deg = [-5, 5]
pitch_deg = [-5, 5]
roll_deg = [-5, 5]
[render]
window_center_px = [40, 24]
[output]
photo = ["png"]
raw = ["png"]
"""


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    (d / "spec.toml").write_text(SPEC)
    run_cli("dataset", d / "spec.toml", "--out", d / "out", "--backend", "simd", "--quiet")
    return d / "out"


def scene_of(truth):
    """The scene dict that renders a truth again (its `scene`, the screen device flattened)."""
    scene = dict(truth["scene"])
    screen = dict(scene["screen"])
    scene["screen"] = {**screen.pop("device"), **screen}
    return scene


def test_reader_yields_the_documented_arrays(dataset_dir):
    r = moire.dataset.open(dataset_dir, verify=True)
    assert len(r) == 2 and r.indices == [0, 1] and not r.torn
    assert r.info["count"] == 2 and r.info["backend"] == "simd"
    for i, s in enumerate(r):
        photo, raw, K, R, t, meta = s
        assert photo.shape == (24, 40, 3) and photo.dtype == np.uint8
        assert raw.shape == (24, 40) and raw.dtype == np.uint16
        assert K.shape == (3, 3) and R.shape == (3, 3) and t.shape == (3,)
        assert K.dtype == R.dtype == t.dtype == np.float64
        truth = meta["truth"]
        assert meta["index"] == i and meta["split"] == ["train", "val"][i]
        assert np.array_equal(K, truth["K"]) and np.array_equal(R, truth["R_w2c"])
        assert np.array_equal(t, truth["t_w2c_mm"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        # The decoded files are the photo and mosaic the renderer makes of that truth's scene.
        p = moire.render(scene_of(truth), backend="simd")
        assert np.array_equal(p.photo, photo) and np.array_equal(p.raw, raw)
        assert p.truth == truth
    assert r[-1].meta["index"] == 1
    with pytest.raises(IndexError):
        r[2]


def test_split_filter_and_pickling(dataset_dir):
    val = moire.dataset.open(dataset_dir, split="val")
    assert len(val) == 1 and val.indices == [1] and val[0].meta["split"] == "val"
    again = pickle.loads(pickle.dumps(val))
    assert again.indices == [1] and np.array_equal(again[0].photo, val[0].photo)


def test_checksums_are_verified_on_request(dataset_dir, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(dataset_dir, d)
    assert moire.dataset.open(d).verify() == []
    truth = d / "val" / "truth" / "000001.json"
    text = truth.read_text()
    pos = text.index('"distance_mm": ') + len('"distance_mm": ')
    digit = text[pos]
    truth.write_text(text[:pos] + ("1" if digit != "1" else "2") + text[pos + 1:])  # same size
    lax = moire.dataset.open(d)
    assert lax[1].meta["truth"]["distance_mm"] != moire.dataset.open(dataset_dir)[1].meta["truth"]["distance_mm"]
    strict = moire.dataset.open(d, verify=True)
    strict[0]  # intact photo
    with pytest.raises(moire.DatasetError, match=r"corrupt: val/truth/000001.json \(SHA-256 mismatch\)"):
        strict[1]
    assert any("val/truth/000001.json" in p for p in lax.verify())
    (d / "train" / "rgb" / "000000.png").unlink()
    with pytest.raises(moire.DatasetError, match="000000.png"):
        lax[0]


def test_not_a_dataset_folder(tmp_path):
    with pytest.raises(moire.DatasetError, match="no dataset.json"):
        moire.dataset.open(tmp_path)


def test_torch_is_imported_only_by_the_adapter():
    code = "import sys, moire, moire.dataset; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_torch_adapter(dataset_dir):
    torch = pytest.importorskip("torch")
    ds = moire.dataset.TorchDataset(dataset_dir)
    assert isinstance(ds, torch.utils.data.Dataset) and len(ds) == 2
    item = ds[1]
    assert item["photo"].shape == (3, 24, 40) and item["photo"].dtype == torch.float32
    assert item["raw"].shape == (24, 40) and item["K"].shape == (3, 3) and item["index"] == 1
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["photo"].shape == (2, 3, 24, 40)
