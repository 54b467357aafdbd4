"""Type stubs of the native module ``moire._native`` (re-exported by ``moire``)."""

import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

PathLike = Union[str, "os.PathLike[str]"]
SceneArg = Union[PathLike, Mapping[str, Any]]
DeviceArg = Union[PathLike, Mapping[str, Any]]
Overrides = Union[Mapping[str, Any], Sequence[str], None]

class MoireError(Exception):
    """Base class of every error raised by the moire package."""

class SceneError(MoireError):
    """A scene, device description or override is wrong (file or override, dotted key, line
    and column when known)."""

class RenderError(MoireError):
    """A render failed: content image, pose out of view, GPU, encoding or writing."""

class EstimateError(MoireError):
    """No pose could be estimated: bad image array or options, no moiré, out of band, …"""

class DatasetError(MoireError):
    """A dataset folder cannot be read or a file differs from its manifest entry."""

class Photo:
    """A rendered photo with its ground truth."""

    @property
    def photo(self) -> npt.NDArray[np.uint8]:
        """H×W×3 ``uint8`` sRGB photo (with ``isp.jpeg``: the decoded JPEG)."""
    @property
    def raw(self) -> npt.NDArray[np.uint16]:
        """H×W ``uint16`` CFA mosaic in DN (black level included)."""
    @property
    def electrons(self) -> npt.NDArray[np.float32]:
        """H×W ``float32`` expected photo-electrons before temporal gain, ambient, noise."""
    @property
    def truth(self) -> Dict[str, Any]:
        """The ground truth: the content of ``truth.json`` (docs/conventions.md)."""
    @property
    def jpeg(self) -> Optional[bytes]:
        """The JPEG file's bytes when the scene has ``isp.jpeg``, else ``None``."""
    @property
    def timings(self) -> List[Tuple[str, float]]:
        """Wall time of every stage of the render, ``[(stage, seconds)]``."""
    def save(self, dir: PathLike, outputs: str = "all") -> Dict[str, str]:
        """Writes the files of ``moire render --out DIR`` (``outputs``: ``photo,raw,dng,truth``
        or ``all``); returns ``{name: path}`` of those written."""

class Renderer:
    """A renderer bound to one backend; on the GPU it keeps the device and pipelines."""

    def __init__(self, backend: str = "auto") -> None: ...
    @property
    def backend(self) -> str:
        """``cpu``, ``simd`` or ``gpu`` (``auto`` resolved)."""
    @property
    def adapter(self) -> Optional[str]:
        """The GPU adapter's name and driver, or ``None`` off the GPU."""
    def render(self, scene: SceneArg, overrides: Overrides = None) -> Photo:
        """Renders a scene (arguments as :func:`render`)."""

def render(scene: SceneArg, overrides: Overrides = None, backend: str = "auto") -> Photo:
    """Renders a scene file (path) or a dict of scene tables, with ``--set``-style overrides
    (``{"pose.distance_mm": 350}`` or ``["pose.distance_mm=350"]``); ``backend``: ``auto``,
    ``simd``, ``cpu`` or ``gpu``."""

class Estimator:
    """The estimator for one camera and screen, reused across photos."""

    def __init__(
        self,
        camera: DeviceArg,
        screen: DeviceArg,
        mode: str = "full",
        branch: str = "colour",
        literal: bool = False,
    ) -> None: ...
    def estimate(self, image: npt.NDArray[Union[np.uint8, np.uint16]]) -> Dict[str, Any]:
        """The pose of an H×W×3 ``uint8`` (sRGB) or ``uint16`` (linear) image, as the JSON of
        ``moire estimate --json``."""

def estimate(
    image: npt.NDArray[Union[np.uint8, np.uint16]],
    camera: DeviceArg,
    screen: DeviceArg,
    mode: str = "full",
    branch: str = "colour",
    literal: bool = False,
) -> Dict[str, Any]:
    """The pose of one photo as the JSON of ``moire estimate --json``."""

def catalog() -> Dict[str, Dict[str, Dict[str, Any]]]:
    """``{"screens": {id: screen}, "cameras": {id: camera}}`` of the built-in catalog."""

class NativeReader:
    """The native dataset reader (use :func:`moire.dataset.open`)."""

    def __init__(self, dir: PathLike) -> None: ...
    def __len__(self) -> int: ...
    @property
    def info(self) -> Dict[str, Any]: ...
    @property
    def torn(self) -> bool: ...
    def index(self) -> List[Tuple[int, str]]: ...
    def entry(self, pos: int) -> Dict[str, Any]: ...
    def sample(
        self, pos: int, verify: bool = False
    ) -> Tuple[
        npt.NDArray[np.uint8],
        Optional[npt.NDArray[np.uint16]],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        Dict[str, Any],
    ]: ...
    def verify(self) -> List[str]: ...
