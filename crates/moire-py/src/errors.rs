//! The Python exceptions: `moire.MoireError` and one subclass per library error type, each
//! carrying the library's message (file, key, line and column where the input has them).

use pyo3::exceptions::PyException;
use pyo3::prelude::*;

pyo3::create_exception!(
    moire,
    MoireError,
    PyException,
    "Base class of every error raised by the moire package."
);
pyo3::create_exception!(
    moire,
    SceneError,
    MoireError,
    "A scene, device description or override is wrong (the message names the file or \
     override, the dotted key, and the line and column when known)."
);
pyo3::create_exception!(
    moire,
    RenderError,
    MoireError,
    "A render failed: content image, pose out of view, GPU, encoding or writing."
);
pyo3::create_exception!(
    moire,
    EstimateError,
    MoireError,
    "No pose could be estimated: bad image array or options, no moiré, out of band, …"
);
pyo3::create_exception!(
    moire,
    DatasetError,
    MoireError,
    "A dataset folder cannot be read or a file differs from its manifest entry."
);

/// Adds the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("MoireError", py.get_type::<MoireError>())?;
    m.add("SceneError", py.get_type::<SceneError>())?;
    m.add("RenderError", py.get_type::<RenderError>())?;
    m.add("EstimateError", py.get_type::<EstimateError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    Ok(())
}

/// A model error (scene, device, override) as a `SceneError`.
pub fn scene(e: moire_model::ModelError) -> PyErr {
    SceneError::new_err(e.to_string())
}

/// A render error as a `RenderError`.
pub fn render(e: moire_render::RenderError) -> PyErr {
    RenderError::new_err(e.to_string())
}

/// An estimator error as an `EstimateError`.
pub fn estimate(e: moire_pose::EstimateError) -> PyErr {
    EstimateError::new_err(e.to_string())
}

/// A dataset error as a `DatasetError` (a spec error inside it stays a `SceneError`).
pub fn dataset(e: moire_dataset::DatasetError) -> PyErr {
    match e {
        moire_dataset::DatasetError::Spec(m) => scene(m),
        e => DatasetError::new_err(e.to_string()),
    }
}
