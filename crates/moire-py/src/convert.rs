//! Python objects ↔ JSON ↔ TOML: dictionaries go through the `json` module, so a dict argument
//! accepts exactly what `json.dumps` accepts, and a returned dict is what `json.loads` makes of
//! the Rust type's JSON.

use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

/// A serialisable value as JSON.
///
/// # Errors
/// `TypeError` when the value cannot be represented (non-finite numbers are `null`).
pub fn to_json<T: serde::Serialize>(v: &T) -> PyResult<serde_json::Value> {
    serde_json::to_value(v).map_err(|e| PyTypeError::new_err(e.to_string()))
}

/// A JSON value as the Python object `json.loads` would make of it.
///
/// # Errors
/// Errors of the `json` module (none for values made by `serde_json`).
pub fn json_to_py(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyTypeError::new_err(e.to_string()))?;
    json_text_to_py(py, &text)
}

/// JSON text as a Python object (`json.loads`).
///
/// # Errors
/// `json.JSONDecodeError` for invalid text.
pub fn json_text_to_py(py: Python<'_>, text: &str) -> PyResult<Py<PyAny>> {
    Ok(py.import("json")?.call_method1("loads", (text,))?.unbind())
}

/// A Python object as JSON (`json.dumps`, so NumPy scalars and arrays must be converted first).
///
/// # Errors
/// `TypeError` naming `what` when `json.dumps` refuses the object.
pub fn py_to_json(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<serde_json::Value> {
    let text: String = obj
        .py()
        .import("json")?
        .call_method1("dumps", (obj,))
        .map_err(|e| PyTypeError::new_err(format!("{what}: {e}")))?
        .extract()?;
    serde_json::from_str(&text).map_err(|e| PyTypeError::new_err(format!("{what}: {e}")))
}

/// A JSON value as a TOML value (`null`, and integers beyond i64, have no TOML form).
///
/// # Errors
/// `TypeError` naming `what`.
pub fn json_to_toml(v: serde_json::Value, what: &str) -> PyResult<toml::Value> {
    if contains_null(&v) {
        return Err(PyTypeError::new_err(format!(
            "{what}: None has no TOML form"
        )));
    }
    serde::Deserialize::deserialize(v).map_err(|e: serde_json::Error| {
        PyTypeError::new_err(format!("{what}: not representable in TOML: {e}"))
    })
}

fn contains_null(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Null => true,
        serde_json::Value::Array(a) => a.iter().any(contains_null),
        serde_json::Value::Object(m) => m.values().any(contains_null),
        _ => false,
    }
}

/// Removes the `null` members of every object (a key set to `None` in a dict means "the
/// default", as a key left out of a TOML file); `null` inside arrays stays.
fn drop_null_members(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|_, v| !v.is_null());
            m.values_mut().for_each(drop_null_members);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(drop_null_members),
        _ => {}
    }
}

/// A Python dict as a TOML table; keys set to `None` are left out (their defaults apply), so
/// the `scene` of a truth dict renders again.
///
/// # Errors
/// `TypeError` naming `what` when the dict has no TOML form.
pub fn dict_to_table(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<toml::Table> {
    let mut v = py_to_json(obj, what)?;
    drop_null_members(&mut v);
    match json_to_toml(v, what)? {
        toml::Value::Table(t) => Ok(t),
        _ => Err(PyTypeError::new_err(format!("{what}: expected a dict"))),
    }
}

/// Scene overrides as `key=value` strings (the CLI's `--set` syntax): a dict of dotted keys to
/// values (`{"pose.distance_mm": 350}`), a list of `"key=value"` strings, or `None`.
///
/// # Errors
/// `TypeError` for another type or a value without a TOML form.
pub fn overrides(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<String>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Vec::new());
    };
    if obj.is_instance_of::<PyDict>() {
        let dict = obj.cast::<PyDict>()?;
        let mut out = Vec::with_capacity(dict.len());
        for (k, v) in dict.iter() {
            let key: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err("overrides: keys must be dotted strings"))?;
            let what = format!("overrides[{key:?}]");
            let value = json_to_toml(py_to_json(&v, &what)?, &what)?;
            out.push(format!("{key}={value}"));
        }
        return Ok(out);
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        return obj.extract::<Vec<String>>().map_err(|_| {
            PyTypeError::new_err("overrides: a list must hold \"key=value\" strings")
        });
    }
    Err(PyTypeError::new_err(
        "overrides: expected a dict {\"pose.distance_mm\": 350}, a list of \"key=value\" \
         strings, or None",
    ))
}
