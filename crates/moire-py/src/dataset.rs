//! `moire.dataset`'s native reader over a dataset folder (`moire_dataset::Reader`); the Python
//! module `moire.dataset` wraps it.

use std::path::PathBuf;

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;

use crate::{convert, errors};

/// A dataset folder opened for reading (`moire.dataset.open` wraps it).
#[pyclass(module = "moire.dataset", name = "NativeReader", frozen)]
pub struct NativeReader {
    inner: moire_dataset::Reader,
}

/// A photo of a dataset as arrays: `(photo, raw, K, R, t, meta)`.
type SampleArrays<'py> = (
    Bound<'py, PyArray3<u8>>,
    Option<Bound<'py, PyArray2<u16>>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Py<PyAny>,
);

#[pymethods]
impl NativeReader {
    /// Opens a dataset folder (its `dataset.json` and manifest).
    #[new]
    fn new(py: Python<'_>, dir: PathBuf) -> PyResult<NativeReader> {
        let inner = py
            .detach(|| moire_dataset::Reader::open(&dir))
            .map_err(errors::dataset)?;
        Ok(NativeReader { inner })
    }

    /// Photos listed in the manifest.
    fn __len__(&self) -> usize {
        self.inner.entries().len()
    }

    /// The folder's `dataset.json` as a dict.
    #[getter]
    fn info(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        convert::json_to_py(py, &convert::to_json(self.inner.info())?)
    }

    /// Whether the manifest had a torn or unparseable line (an interrupted run).
    #[getter]
    fn torn(&self) -> bool {
        self.inner.torn()
    }

    /// The photo index and split of every listed photo, in index order.
    fn index(&self) -> Vec<(u64, String)> {
        self.inner
            .entries()
            .iter()
            .map(|e| (e.index, e.split.clone()))
            .collect()
    }

    /// The manifest entry of photo number `pos` (not the photo index) as a dict.
    fn entry(&self, py: Python<'_>, pos: usize) -> PyResult<Py<PyAny>> {
        let e = self.inner.entries().get(pos).ok_or_else(|| {
            errors::DatasetError::new_err(format!(
                "photo {pos} of {}: out of range",
                self.inner.entries().len()
            ))
        })?;
        convert::json_to_py(py, &convert::to_json(e)?)
    }

    /// Photo number `pos` decoded: `(photo H×W×3 uint8, raw H×W uint16 or None, K 3×3, R 3×3,
    /// t (3,) mm, meta)`, `meta` = the manifest entry with the photo's `truth` added; with
    /// `verify`, every file's size and SHA-256 are checked against the manifest first.
    #[pyo3(signature = (pos, verify = false))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        pos: usize,
        verify: bool,
    ) -> PyResult<SampleArrays<'py>> {
        let inner = &self.inner;
        let s = py
            .detach(|| inner.sample(pos, verify))
            .map_err(errors::dataset)?;
        let e = &inner.entries()[pos];
        let [w, h] = s.size_px;
        let (w, h) = (w as usize, h as usize);
        let shape = |err: numpy::ndarray::ShapeError| {
            errors::DatasetError::new_err(format!("photo {}: {err}", e.index))
        };
        let photo = Array3::from_shape_vec((h, w, 3), s.rgb).map_err(shape)?;
        let raw = s
            .raw_dn
            .map(|r| Array2::from_shape_vec((h, w), r))
            .transpose()
            .map_err(shape)?;
        let m3 = |v: &[f64; 9]| Array2::from_shape_vec((3, 3), v.to_vec());
        let k = m3(&e.gt.cam_K).map_err(shape)?;
        let r = m3(&e.gt.cam_R_m2c).map_err(shape)?;
        let t = Array1::from_vec(e.gt.cam_t_m2c.to_vec());
        let truth: serde_json::Value = serde_json::from_str(&s.truth_json).map_err(|err| {
            errors::DatasetError::new_err(format!("photo {}: truth file: {err}", e.index))
        })?;
        let mut meta = convert::to_json(e)?;
        if let Some(m) = meta.as_object_mut() {
            m.insert("truth".into(), truth);
        }
        Ok((
            photo.into_pyarray(py),
            raw.map(|r| r.into_pyarray(py)),
            k.into_pyarray(py),
            r.into_pyarray(py),
            t.into_pyarray(py),
            convert::json_to_py(py, &meta)?,
        ))
    }

    /// Re-checks the whole folder as `moire dataset verify` does; the problems, one line each
    /// (empty: intact).
    fn verify(&self, py: Python<'_>) -> PyResult<Vec<String>> {
        let dir = self.inner.dir().to_path_buf();
        let report = py
            .detach(|| moire_dataset::verify(&dir))
            .map_err(errors::dataset)?;
        Ok(report.problems)
    }
}
