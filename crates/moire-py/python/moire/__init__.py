"""Phone photos of screens, simulated with exact pose truth; moiré pose estimation; datasets.

The renderer and the estimator are the Rust crates of this workspace (``moire-render``,
``moire-pose``); this package hands their results over as NumPy arrays and dicts:

* :func:`render` / :class:`Renderer` → :class:`Photo` (``photo`` H×W×3 uint8, ``raw`` H×W
  uint16 CFA mosaic, ``truth`` dict = ``truth.json``, :meth:`Photo.save`).
* :func:`estimate` / :class:`Estimator` → the dict of ``moire estimate --json``.
* :func:`catalog` → the built-in screens and cameras.
* :mod:`moire.dataset` → reading datasets written by ``moire dataset`` (and a PyTorch adapter).

Errors are :class:`MoireError` subclasses carrying the library's message (file, key, line and
column where known). See ``docs/python.md``.
"""

from ._native import (
    DatasetError,
    EstimateError,
    Estimator,
    MoireError,
    Photo,
    RenderError,
    Renderer,
    SceneError,
    __version__,
    catalog,
    estimate,
    render,
)
from . import dataset

__all__ = [
    "DatasetError",
    "EstimateError",
    "Estimator",
    "MoireError",
    "Photo",
    "RenderError",
    "Renderer",
    "SceneError",
    "__version__",
    "catalog",
    "dataset",
    "estimate",
    "render",
]
