"""Reading datasets written by ``moire dataset`` (docs/datasets.md).

``open(dir)`` returns a :class:`Reader`: a sequence of :class:`Sample` tuples
``(photo, raw, K, R, t, meta)`` in photo-index order, optionally one split only:

* ``photo``: H×W×3 ``uint8`` sRGB (``rgb/NNNNNN.png``, else the ``.jpg``);
* ``raw``: H×W ``uint16`` CFA mosaic in DN (``raw/NNNNNN.png``), ``None`` when the dataset
  stored none;
* ``K``: 3×3 ``float64`` intrinsics of the photo, px; ``R``: 3×3 ``float64`` rotation screen →
  camera (OpenCV axes); ``t``: (3,) ``float64`` translation screen → camera, mm (BOP
  ``cam_K``, ``cam_R_m2c``, ``cam_t_m2c``);
* ``meta``: the photo's manifest entry (``index``, ``split``, ``files``, ``gt``, ``params``)
  with its full ``truth`` added.

With ``verify=True`` every file read is checked against the manifest's size and SHA-256 (a
mismatch raises :class:`moire.DatasetError`); :meth:`Reader.verify` re-checks the whole folder
like ``moire dataset verify``. :class:`TorchDataset` (``torch.utils.data.Dataset``) imports
PyTorch only when it is first used.
"""

from __future__ import annotations

import os
from typing import Any, Iterator, NamedTuple, Optional

import numpy as np

from ._native import NativeReader

__all__ = ["Reader", "Sample", "TorchDataset", "open"]


class Sample(NamedTuple):
    """One photo of a dataset (see the module docstring for units and frames)."""

    photo: np.ndarray
    raw: Optional[np.ndarray]
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    meta: dict


class Reader:
    """The photos of a dataset folder, in photo-index order (``split`` keeps one split)."""

    def __init__(
        self, dir: "str | os.PathLike[str]", split: Optional[str] = None, verify: bool = False
    ) -> None:
        self.dir = os.fspath(dir)
        self.split = split
        self.verify_files = verify
        self._native = NativeReader(self.dir)
        self._pos = [
            pos for pos, (_, s) in enumerate(self._native.index()) if split is None or s == split
        ]

    @property
    def info(self) -> dict:
        """The folder's ``dataset.json``."""
        return self._native.info

    @property
    def torn(self) -> bool:
        """Whether the manifest had a torn line (an interrupted run; those photos are absent)."""
        return self._native.torn

    @property
    def indices(self) -> list:
        """The photo indices (BOP image ids) of this reader's photos, in order."""
        index = self._native.index()
        return [index[p][0] for p in self._pos]

    def __len__(self) -> int:
        return len(self._pos)

    def __getitem__(self, i: int) -> Sample:
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"dataset index must be an integer, got {type(i).__name__}")
        n = len(self._pos)
        j = int(i) + n if i < 0 else int(i)
        if not 0 <= j < n:
            raise IndexError(f"photo {i} of {n}: out of range")
        return Sample(*self._native.sample(self._pos[j], self.verify_files))

    def __iter__(self) -> Iterator[Sample]:
        for j in range(len(self)):
            yield self[j]

    def entry(self, i: int) -> dict:
        """The manifest entry of photo number ``i`` of this reader, without reading its files."""
        return self._native.entry(self._pos[i])

    def verify(self) -> list:
        """Re-checks the whole folder (as ``moire dataset verify``): the problems, one line each;
        empty when the dataset is intact."""
        return self._native.verify()

    def __getstate__(self) -> dict:
        return {"dir": self.dir, "split": self.split, "verify": self.verify_files}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["dir"], state["split"], state["verify"])

    def __repr__(self) -> str:
        split = f", split={self.split!r}" if self.split else ""
        return f"moire.dataset.Reader({self.dir!r}{split}: {len(self)} photos)"


def open(
    dir: "str | os.PathLike[str]", split: Optional[str] = None, verify: bool = False
) -> Reader:
    """Opens a dataset folder written by ``moire dataset`` (``split``: ``train``, ``val`` or
    ``test`` to keep one; ``verify``: check each file read against the manifest)."""
    return Reader(dir, split=split, verify=verify)


_torch_dataset_class: Any = None


def _make_torch_dataset() -> Any:
    import torch
    import torch.utils.data

    class TorchDataset(torch.utils.data.Dataset):
        """A dataset folder as a ``torch.utils.data.Dataset``: item ``i`` is a dict of tensors
        ``photo`` (3×H×W ``float32`` in [0, 1]), ``raw`` (H×W ``int32`` DN, when stored),
        ``K``, ``R`` (3×3 ``float64``), ``t`` (3 ``float64``, mm) and ``index`` (photo id),
        passed through ``transform`` when given. Picklable for ``DataLoader`` workers."""

        def __init__(
            self,
            dir: "str | os.PathLike[str] | Reader",
            split: Optional[str] = None,
            verify: bool = False,
            transform: Any = None,
        ) -> None:
            self.reader = dir if isinstance(dir, Reader) else Reader(dir, split, verify)
            self.transform = transform

        def __len__(self) -> int:
            return len(self.reader)

        def __getitem__(self, i: int) -> Any:
            s = self.reader[i]
            item = {
                "photo": torch.from_numpy(s.photo).permute(2, 0, 1).float().div_(255.0),
                "K": torch.from_numpy(s.K),
                "R": torch.from_numpy(s.R),
                "t": torch.from_numpy(s.t),
                "index": s.meta["index"],
            }
            if s.raw is not None:
                item["raw"] = torch.from_numpy(s.raw.astype(np.int32))
            return self.transform(item) if self.transform is not None else item

    TorchDataset.__module__ = __name__
    return TorchDataset


def __getattr__(name: str) -> Any:
    global _torch_dataset_class
    if name == "TorchDataset":
        if _torch_dataset_class is None:
            _torch_dataset_class = _make_torch_dataset()
        return _torch_dataset_class
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
