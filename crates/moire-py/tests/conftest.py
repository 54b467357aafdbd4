"""Shared set-up of the package's tests: the workspace, the `moire` CLI to compare with, and
small centred windows (the estimator assumes the principal point at the image centre)."""

import os
import pathlib
import subprocess

import pytest

import moire

ROOT = pathlib.Path(__file__).resolve().parents[3]
DEFAULT_SCENE = ROOT / "scenes" / "default.toml"


def moire_bin() -> pathlib.Path:
    """The CLI binary: $MOIRE_BIN (set by `cargo xtask test`) or target/release/moire."""
    path = pathlib.Path(os.environ.get("MOIRE_BIN", ROOT / "target" / "release" / "moire"))
    if not path.is_file():
        pytest.fail(f"{path}: no moire binary (cargo build --release -p moire-cli)")
    return path


def run_cli(*args, check=True):
    """Runs the CLI; returns the completed process (stdout, stderr as text)."""
    return subprocess.run(
        [str(moire_bin()), *map(str, args)], capture_output=True, text=True, check=check
    )


def centred_window(camera: str, w: int, h: int) -> list:
    """`render.window_px` of a w×h window centred on the camera's frame (origin on the CFA
    period)."""
    cam = moire.catalog()["cameras"][camera]
    full_w, full_h = cam["output_size_px"]
    p = cam["cfa_period_px"]
    return [(full_w - w) // 2 // p * p, (full_h - h) // 2 // p * p, w, h]


@pytest.fixture(scope="session")
def default_scene() -> pathlib.Path:
    return DEFAULT_SCENE
