import os
from typing import Any, Callable, Dict, Iterator, List, NamedTuple, Optional, Union

import numpy as np
import numpy.typing as npt

class Sample(NamedTuple):
    photo: npt.NDArray[np.uint8]
    raw: Optional[npt.NDArray[np.uint16]]
    K: npt.NDArray[np.float64]
    R: npt.NDArray[np.float64]
    t: npt.NDArray[np.float64]
    meta: Dict[str, Any]

class Reader:
    dir: str
    split: Optional[str]
    verify_files: bool
    def __init__(
        self, dir: Union[str, "os.PathLike[str]"], split: Optional[str] = None, verify: bool = False
    ) -> None: ...
    @property
    def info(self) -> Dict[str, Any]: ...
    @property
    def torn(self) -> bool: ...
    @property
    def indices(self) -> List[int]: ...
    def __len__(self) -> int: ...
    def __getitem__(self, i: int) -> Sample: ...
    def __iter__(self) -> Iterator[Sample]: ...
    def entry(self, i: int) -> Dict[str, Any]: ...
    def verify(self) -> List[str]: ...

def open(
    dir: Union[str, "os.PathLike[str]"], split: Optional[str] = None, verify: bool = False
) -> Reader: ...

class TorchDataset:
    """``torch.utils.data.Dataset`` over a dataset folder (created on first use; imports
    torch)."""

    reader: Reader
    transform: Optional[Callable[[Dict[str, Any]], Any]]
    def __init__(
        self,
        dir: Union[str, "os.PathLike[str]", Reader],
        split: Optional[str] = None,
        verify: bool = False,
        transform: Optional[Callable[[Dict[str, Any]], Any]] = None,
    ) -> None: ...
    def __len__(self) -> int: ...
    def __getitem__(self, i: int) -> Any: ...
