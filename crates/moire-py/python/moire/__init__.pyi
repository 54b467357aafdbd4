from . import dataset as dataset
from ._native import (
    DatasetError as DatasetError,
    EstimateError as EstimateError,
    Estimator as Estimator,
    MoireError as MoireError,
    Photo as Photo,
    RenderError as RenderError,
    Renderer as Renderer,
    SceneError as SceneError,
    __version__ as __version__,
    catalog as catalog,
    estimate as estimate,
    render as render,
)
