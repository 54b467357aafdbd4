//! `moire.render`, `moire.Renderer` and `moire.Photo`.

use std::path::{Path, PathBuf};

use moire_model::Scene;
use moire_render::{Backend, GpuContext, Timings};
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{convert, errors};

/// A scene argument before it is resolved: a file, or a table from a dict.
enum SceneSource {
    /// A scene file (TOML), relative content paths from its folder.
    File(PathBuf),
    /// A dict's table, relative content paths from the working directory.
    Table(toml::Table),
}

impl SceneSource {
    /// Reads `scene` (a `str` / `os.PathLike` path or a dict) while the GIL is held.
    fn from_py(scene: &Bound<'_, PyAny>) -> PyResult<SceneSource> {
        if scene.is_instance_of::<PyDict>() {
            return Ok(SceneSource::Table(convert::dict_to_table(scene, "scene")?));
        }
        scene
            .extract::<PathBuf>()
            .map(SceneSource::File)
            .map_err(|_| {
                PyTypeError::new_err("scene: expected a path (str or os.PathLike) or a dict")
            })
    }

    /// Resolves the scene (catalog, overrides, content), without the GIL.
    fn load(self, overrides: &[String]) -> Result<Scene, moire_model::ModelError> {
        match self {
            SceneSource::File(p) => Scene::load(&p, overrides),
            SceneSource::Table(t) => {
                Scene::from_table(t, "<scene dict>", Path::new("."), overrides)
            }
        }
    }
}

/// A backend name as the CLI's `--backend` takes it.
fn backend(name: &str) -> PyResult<Backend> {
    match name {
        "cpu" => Ok(Backend::Cpu),
        "simd" => Ok(Backend::Simd),
        "gpu" => Ok(Backend::Gpu),
        "auto" => Ok(Backend::Auto),
        b => Err(PyValueError::new_err(format!(
            "backend `{b}`: expected cpu, simd, gpu or auto"
        ))),
    }
}

fn backend_name(b: Backend) -> &'static str {
    match b {
        Backend::Cpu => "cpu",
        Backend::Simd => "simd",
        Backend::Gpu => "gpu",
        Backend::Auto => "auto",
    }
}

/// Why a render failed before or during the render: the scene or the renderer.
enum Failure {
    Scene(moire_model::ModelError),
    Render(moire_render::RenderError),
}

impl From<Failure> for PyErr {
    fn from(f: Failure) -> PyErr {
        match f {
            Failure::Scene(e) => errors::scene(e),
            Failure::Render(e) => errors::render(e),
        }
    }
}

/// Loads and renders without the GIL, on `ctx` when given (else on `backend`).
fn render_detached(
    py: Python<'_>,
    scene: &Bound<'_, PyAny>,
    overrides: Option<&Bound<'_, PyAny>>,
    backend: Backend,
    ctx: Option<&GpuContext>,
) -> PyResult<Photo> {
    let source = SceneSource::from_py(scene)?;
    let overrides = convert::overrides(overrides)?;
    let (photo, tm) = py.detach(|| {
        let mut tm = Timings::default();
        let scene = tm
            .time("scene: parse, catalog, content", || source.load(&overrides))
            .map_err(Failure::Scene)?;
        let photo = match ctx {
            Some(ctx) => moire_render::render_with_timed(&scene, ctx, &mut tm),
            None => moire_render::render_timed(&scene, backend, &mut tm),
        }
        .map_err(Failure::Render)?;
        Ok::<_, Failure>((photo, tm))
    })?;
    Photo::new(py, photo, tm)
}

/// Renders a scene: `scene` is a scene file's path or a dict of the scene-file tables
/// (docs/scene-format.md); `overrides` a dict of dotted keys (`{"pose.distance_mm": 350}`) or a
/// list of `"key=value"` strings (the CLI's `--set`); `backend` one of `auto`, `simd`, `cpu`,
/// `gpu`. Each call with `gpu` (or `auto` on a GPU) sets up the device again; a
/// [`Renderer`] keeps it.
///
/// # Errors
/// `SceneError` (file, key, line, column), `RenderError`, `TypeError`/`ValueError` for
/// arguments of the wrong kind.
#[pyfunction]
#[pyo3(signature = (scene, overrides = None, backend = "auto"))]
pub fn render(
    py: Python<'_>,
    scene: &Bound<'_, PyAny>,
    overrides: Option<&Bound<'_, PyAny>>,
    backend: &str,
) -> PyResult<Photo> {
    let b = self::backend(backend)?;
    render_detached(py, scene, overrides, b, None)
}

/// A renderer bound to one backend; on the GPU backend it keeps the device, the shader module
/// and the compiled pipelines across calls.
#[pyclass(module = "moire", frozen)]
pub struct Renderer {
    backend: Backend,
    gpu: Option<GpuContext>,
}

#[pymethods]
impl Renderer {
    /// Chooses the backend (`auto` resolves here, once) and on the GPU opens the device.
    #[new]
    #[pyo3(signature = (backend = "auto"))]
    fn new(py: Python<'_>, backend: &str) -> PyResult<Renderer> {
        let backend = self::backend(backend)?;
        let backend = py.detach(|| backend.resolve());
        let gpu = match backend {
            Backend::Gpu => Some(py.detach(GpuContext::new).map_err(errors::render)?),
            _ => None,
        };
        Ok(Renderer { backend, gpu })
    }

    /// Renders a scene (arguments as `moire.render`).
    #[pyo3(signature = (scene, overrides = None))]
    fn render(
        &self,
        py: Python<'_>,
        scene: &Bound<'_, PyAny>,
        overrides: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Photo> {
        render_detached(py, scene, overrides, self.backend, self.gpu.as_ref())
    }

    /// The backend this renderer uses: `cpu`, `simd` or `gpu` (`auto` resolved).
    #[getter]
    fn backend(&self) -> &'static str {
        backend_name(self.backend)
    }

    /// The GPU adapter's name and driver, or `None` off the GPU.
    #[getter]
    fn adapter(&self) -> Option<String> {
        self.gpu.as_ref().map(|g| g.adapter.clone())
    }

    fn __repr__(&self) -> String {
        match &self.gpu {
            Some(g) => format!("Renderer(backend='gpu', adapter={:?})", g.adapter),
            None => format!("Renderer(backend={:?})", backend_name(self.backend)),
        }
    }
}

/// A rendered photo: NumPy arrays of the photo, the raw mosaic and the expected electrons, the
/// ground truth as a dict (the content of `truth.json`) and the stage timings.
#[pyclass(module = "moire", frozen)]
pub struct Photo {
    photo: Py<PyArray3<u8>>,
    raw: Py<PyArray2<u16>>,
    electrons: Py<PyArray2<f32>>,
    truth: Py<PyAny>,
    truth_rs: moire_model::Truth,
    jpeg: Option<Vec<u8>>,
    timings: Vec<(String, f64)>,
}

impl Photo {
    /// Moves a rendered photo's buffers into NumPy arrays (no copies).
    fn new(py: Python<'_>, mut p: moire_render::Photo, tm: Timings) -> PyResult<Photo> {
        let [w, h] = p.truth.image_size;
        let (w, h) = (w as usize, h as usize);
        let shape = |e: numpy::ndarray::ShapeError| {
            errors::RenderError::new_err(format!("photo buffers do not match {w}×{h} px: {e}"))
        };
        let rgb = p.take_rgb().map_err(errors::render)?;
        let rgb = Array3::from_shape_vec((h, w, 3), rgb).map_err(shape)?;
        let raw = Array2::from_shape_vec((h, w), p.raw_dn).map_err(shape)?;
        let electrons = Array2::from_shape_vec((h, w), p.electrons).map_err(shape)?;
        let truth = convert::json_to_py(py, &convert::to_json(&p.truth)?)?;
        Ok(Photo {
            photo: rgb.into_pyarray(py).unbind(),
            raw: raw.into_pyarray(py).unbind(),
            electrons: electrons.into_pyarray(py).unbind(),
            truth,
            truth_rs: p.truth,
            jpeg: p.jpeg,
            timings: tm.stages,
        })
    }
}

#[pymethods]
impl Photo {
    /// The photo, H×W×3 `uint8` sRGB (with `isp.jpeg`, the decoded JPEG).
    #[getter]
    fn photo<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<u8>> {
        self.photo.bind(py).clone()
    }

    /// The raw CFA mosaic, H×W `uint16`, DN (black level included; colour of pixel (x, y)
    /// from `truth["cfa_pattern"]` and `truth["cfa_period_px"]`).
    #[getter]
    fn raw<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<u16>> {
        self.raw.bind(py).clone()
    }

    /// Expected photo-electrons per pixel, H×W `float32`, before the temporal gain, ambient
    /// light, noise and quantisation (the integral's output).
    #[getter]
    fn electrons<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.electrons.bind(py).clone()
    }

    /// The ground truth, the content of `truth.json` (docs/conventions.md).
    #[getter]
    fn truth(&self, py: Python<'_>) -> Py<PyAny> {
        self.truth.clone_ref(py)
    }

    /// The JPEG file's bytes when the scene has `isp.jpeg`, else `None`.
    #[getter]
    fn jpeg(&self) -> Option<&[u8]> {
        self.jpeg.as_deref()
    }

    /// Wall time of every stage of this render, `[(stage, seconds)]`.
    #[getter]
    fn timings(&self) -> Vec<(String, f64)> {
        self.timings.clone()
    }

    /// Writes the photo into `dir` (created if missing) as `moire render --out DIR` does:
    /// `photo.png` (or `photo.jpg`), `raw.png`, `raw.dng`, `truth.json`, `scene_camera.json`,
    /// `scene_gt.json`; `outputs` is the CLI's `--outputs` list (`photo,raw,dng,truth` or
    /// `all`). The arrays are written as they are now. Returns `{name: path}` of the files
    /// written. Either all of them are new or none is.
    #[pyo3(signature = (dir, outputs = "all"))]
    fn save(&self, py: Python<'_>, dir: PathBuf, outputs: &str) -> PyResult<Py<PyAny>> {
        let outputs =
            moire_render::output::Outputs::parse(outputs).map_err(PyValueError::new_err)?;
        let rgb = self
            .photo
            .bind(py)
            .readonly()
            .as_array()
            .iter()
            .copied()
            .collect();
        let raw_dn = self
            .raw
            .bind(py)
            .readonly()
            .as_array()
            .iter()
            .copied()
            .collect();
        let photo = moire_render::Photo::new(
            Some(rgb),
            self.jpeg.clone(),
            raw_dn,
            Vec::new(),
            Vec::new(),
            self.truth_rs.clone(),
        );
        let written = py
            .detach(|| {
                moire_render::output::write_photo_with(
                    &photo,
                    &dir,
                    outputs,
                    &mut Timings::default(),
                )
            })
            .map_err(errors::render)?;
        let out = PyDict::new(py);
        let path = |p: &Path| p.display().to_string();
        if outputs.photo {
            out.set_item("photo", path(&written.photo))?;
        }
        if outputs.raw {
            out.set_item("raw", path(&written.raw))?;
        }
        if outputs.dng {
            out.set_item("dng", path(&written.dng))?;
        }
        if outputs.truth {
            out.set_item("truth", path(&written.truth))?;
            out.set_item("bop_camera", path(&written.bop_camera))?;
            out.set_item("bop_gt", path(&written.bop_gt))?;
        }
        Ok(out.into_any().unbind())
    }

    fn __repr__(&self) -> String {
        let t = &self.truth_rs;
        format!(
            "Photo({}×{} px, {} on {}, {:.1} mm)",
            t.image_size[0], t.image_size[1], t.camera_id, t.screen_id, t.distance_mm
        )
    }
}
