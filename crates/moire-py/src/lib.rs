//! # moire-py
//!
//! The native part (`moire._native`) of the `moire` Python package: rendering
//! ([`render::render`], [`render::Renderer`], [`render::Photo`]), estimation
//! ([`estimate::estimate`], [`estimate::Estimator`]), the device
//! catalog ([`catalog`]) and the dataset reader ([`dataset::NativeReader`]). The pure-Python
//! part (`python/moire`) re-exports these, adds the dataset module's iteration and PyTorch
//! adapter, and carries the type stubs. Built with maturin (`pip install ./crates/moire-py`);
//! the package is documented in `docs/python.md`.
//!
//! Conventions: arrays are NumPy arrays handed over without copies (a rendered photo's buffers
//! become the arrays; an estimate reads the caller's array in place when its rows are packed
//! RGB, any row stride); dictionaries are the JSON of the Rust types (the same content as
//! `truth.json` and `moire estimate --json`); every library error becomes a Python exception
//! of the [`errors`] hierarchy with the library's message; the GIL is released while a scene is
//! loaded and rendered, a photo encoded and written, a pose estimated or a dataset photo
//! decoded.
#![deny(missing_docs)]

pub mod convert;
pub mod dataset;
pub mod errors;
pub mod estimate;
pub mod render;

use pyo3::prelude::*;

/// The device catalog: `{"screens": {id: screen}, "cameras": {id: camera}}`, each device the
/// JSON of its description (units in the key names), cameras with the derived
/// `output_size_px`, `output_pitch_um` and `cfa_period_px` of the delivered image.
///
/// # Errors
/// Never for the embedded catalog (tested); a [`errors::SceneError`] otherwise.
#[pyfunction]
pub fn catalog(py: Python<'_>) -> PyResult<Py<PyAny>> {
    let cat = moire_model::Catalog::builtin();
    let mut screens = serde_json::Map::new();
    for id in cat.screen_ids() {
        let s = cat.screen(&id).map_err(errors::scene)?;
        screens.insert(id, convert::to_json(&s)?);
    }
    let mut cameras = serde_json::Map::new();
    for id in cat.camera_ids() {
        let c = cat.camera(&id).map_err(errors::scene)?;
        let mut v = convert::to_json(&c)?;
        if let Some(m) = v.as_object_mut() {
            m.insert("output_size_px".into(), c.output_size_px().to_vec().into());
            m.insert("output_pitch_um".into(), c.output_pitch_um().into());
            m.insert("cfa_period_px".into(), c.cfa_period_px().into());
        }
        cameras.insert(id, v);
    }
    let all = serde_json::json!({ "screens": screens, "cameras": cameras });
    convert::json_to_py(py, &all)
}

/// The extension module `moire._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_function(wrap_pyfunction!(render::render, m)?)?;
    m.add_function(wrap_pyfunction!(estimate::estimate, m)?)?;
    m.add_function(wrap_pyfunction!(catalog, m)?)?;
    m.add_class::<render::Photo>()?;
    m.add_class::<render::Renderer>()?;
    m.add_class::<estimate::Estimator>()?;
    m.add_class::<dataset::NativeReader>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
