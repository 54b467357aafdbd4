//! `moire.estimate` and `moire.Estimator`: the pose of a photo given as a NumPy array.

use std::sync::Mutex;

use moire_model::{Camera, Screen};
use moire_pose::{EstimateOptions, ImageView};
use numpy::ndarray::ArrayView3;
use numpy::{PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{convert, errors};

/// A device argument: a catalog id or device file path, or a dict of the device table.
fn device<T>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<T>
where
    T: serde::de::DeserializeOwned + moire_model::catalog::DeviceTable,
{
    if obj.is_instance_of::<PyDict>() {
        let table = convert::dict_to_table(obj, what)?;
        return moire_model::device_from_table(&table, &format!("<{what} dict>"))
            .map_err(errors::scene);
    }
    let spec: std::path::PathBuf = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected a catalog id, a device file path or a dict"
        ))
    })?;
    moire_model::device_from_spec(&spec.to_string_lossy()).map_err(errors::scene)
}

/// `(samples, row stride in samples)` of an H×W×3 view whose pixels are packed RGB triples
/// (element strides `(s, 3, 1)` with `s ≥ 3·W`), borrowing the array's memory; `None` for any
/// other layout (negative, broadcast or planar strides).
#[allow(unsafe_code)]
fn packed_rows<'a, T>(a: &ArrayView3<'a, T>) -> Option<(&'a [T], usize)> {
    let (h, w, c) = a.dim();
    let s = a.strides();
    if c != 3 || h == 0 || w == 0 || s[2] != 1 || (w > 1 && s[1] != 3) {
        return None;
    }
    let stride = if h > 1 {
        usize::try_from(s[0]).ok().filter(|&r| r >= 3 * w)?
    } else {
        3 * w
    };
    let len = (h - 1) * stride + 3 * w;
    // SAFETY: the view's elements (y, x, k) lie at offsets y·stride + 3x + k ≥ 0 from its first
    // element, the largest being len − 1; so the `len` elements from the first one all belong to
    // the array's allocation, which the view borrows for 'a (rows' gaps included: they lie
    // between elements of the view). The elements are plain integers, valid at any bit pattern.
    let data = unsafe { std::slice::from_raw_parts(a.as_ptr(), len) };
    Some((data, stride))
}

/// The pixels of an image argument: borrowed in place when the layout allows, else a packed
/// copy.
enum Pixels<'py> {
    U8(PyReadonlyArray3<'py, u8>, Option<Vec<u8>>),
    U16(PyReadonlyArray3<'py, u16>, Option<Vec<u16>>),
}

impl<'py> Pixels<'py> {
    fn from_py(image: &Bound<'py, PyAny>) -> PyResult<Pixels<'py>> {
        if let Ok(a) = image.extract::<PyReadonlyArray3<'py, u8>>() {
            let copy = packed_rows(&a.as_array())
                .is_none()
                .then(|| a.as_array().iter().copied().collect());
            return Ok(Pixels::U8(a, copy));
        }
        if let Ok(a) = image.extract::<PyReadonlyArray3<'py, u16>>() {
            let copy = packed_rows(&a.as_array())
                .is_none()
                .then(|| a.as_array().iter().copied().collect());
            return Ok(Pixels::U16(a, copy));
        }
        let got = match (image.getattr("dtype"), image.getattr("shape")) {
            (Ok(d), Ok(s)) => format!("dtype {d}, shape {s}"),
            _ => format!("a {}", image.get_type().name()?),
        };
        Err(errors::EstimateError::new_err(format!(
            "image: expected an H×W×3 NumPy array of uint8 (sRGB) or uint16 (linear, 65535 = \
             full scale), got {got}"
        )))
    }

    /// Checks the shape and makes the estimator's view.
    fn view(&self) -> PyResult<ImageView<'_>> {
        fn dims(shape: &[usize]) -> PyResult<(u32, u32)> {
            let (h, w) = (shape[0], shape[1]);
            if shape[2] != 3 {
                return Err(errors::EstimateError::new_err(format!(
                    "image: expected 3 channels (H×W×3 RGB), got shape {shape:?}"
                )));
            }
            let side = |v: usize| {
                u32::try_from(v).map_err(|_| {
                    errors::EstimateError::new_err(format!("image: shape {shape:?} is too large"))
                })
            };
            Ok((side(w)?, side(h)?))
        }
        let view = match self {
            Pixels::U8(a, copy) => {
                let (w, h) = dims(a.shape())?;
                match copy {
                    Some(v) => ImageView::srgb8(v, w, h, 3 * w as usize),
                    None => {
                        let (data, stride) = packed_rows(&a.as_array()).ok_or_else(|| {
                            errors::EstimateError::new_err("image: layout changed")
                        })?;
                        ImageView::srgb8(data, w, h, stride)
                    }
                }
            }
            Pixels::U16(a, copy) => {
                let (w, h) = dims(a.shape())?;
                match copy {
                    Some(v) => ImageView::linear16(v, w, h, 3 * w as usize),
                    None => {
                        let (data, stride) = packed_rows(&a.as_array()).ok_or_else(|| {
                            errors::EstimateError::new_err("image: layout changed")
                        })?;
                        ImageView::linear16(data, w, h, stride)
                    }
                }
            }
        };
        view.map_err(errors::estimate)
    }
}

/// The estimator for one camera and screen, reused across photos (it keeps its FFT plans).
#[pyclass(module = "moire", frozen)]
pub struct Estimator {
    inner: Mutex<moire_pose::Estimator>,
}

#[pymethods]
impl Estimator {
    /// `camera` and `screen`: a catalog id (`C1`, `S1`), a TOML device file's path, or a dict
    /// of the device table; `mode` `full` or `paper`; `branch` `colour`, `near` or `far`;
    /// `literal` the paper as printed (as `moire estimate`).
    #[new]
    #[pyo3(signature = (camera, screen, mode = "full", branch = "colour", literal = false))]
    fn new(
        camera: &Bound<'_, PyAny>,
        screen: &Bound<'_, PyAny>,
        mode: &str,
        branch: &str,
        literal: bool,
    ) -> PyResult<Estimator> {
        let camera: Camera = device(camera, "camera")?;
        let screen: Screen = device(screen, "screen")?;
        let options =
            EstimateOptions::from_names(mode, branch, literal).map_err(errors::estimate)?;
        let inner =
            moire_pose::Estimator::new(&camera, &screen, &options).map_err(errors::estimate)?;
        Ok(Estimator {
            inner: Mutex::new(inner),
        })
    }

    /// The pose of `image` (H×W×3 `uint8` sRGB or `uint16` linear, the full frame or a centred
    /// crop) as the dict of `moire estimate --json`.
    fn estimate(&self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
        let pixels = Pixels::from_py(image)?;
        let view = pixels.view()?;
        let inner = &self.inner;
        let est = py
            .detach(|| {
                let est = match inner.lock() {
                    Ok(e) => e.estimate(&view),
                    Err(poisoned) => poisoned.into_inner().estimate(&view),
                };
                est.map(|e| serde_json::to_string(&e))
            })
            .map_err(errors::estimate)?
            .map_err(|e| PyTypeError::new_err(e.to_string()))?;
        convert::json_text_to_py(py, &est)
    }
}

/// The pose of one photo (arguments as [`Estimator`]'s constructor and
/// [`Estimator::estimate`]), as the dict of `moire estimate --json`.
///
/// # Errors
/// `SceneError` for an unknown or invalid device, `EstimateError` for a bad image or option
/// and whenever no pose can be estimated.
#[pyfunction]
#[pyo3(signature = (image, camera, screen, mode = "full", branch = "colour", literal = false))]
pub fn estimate(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    camera: &Bound<'_, PyAny>,
    screen: &Bound<'_, PyAny>,
    mode: &str,
    branch: &str,
    literal: bool,
) -> PyResult<Py<PyAny>> {
    Estimator::new(camera, screen, mode, branch, literal)?.estimate(py, image)
}
