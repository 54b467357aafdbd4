//! The built-in device catalog (`scenes/catalog.toml`, embedded at build time) and the merging
//! of per-scene overrides onto its entries.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use serde::de::DeserializeOwned;

use crate::device::{Camera, Screen};
use crate::errors::{ModelError, Origin};

/// Text of the built-in catalog.
pub const CATALOG_TOML: &str = include_str!("../../../scenes/catalog.toml");

/// Path shown in errors about the built-in catalog.
pub const CATALOG_PATH: &str = "scenes/catalog.toml";

/// The screens and cameras of the paper's Tables 1 and 2, as raw TOML tables.
#[derive(Debug, Clone)]
pub struct Catalog {
    screens: BTreeMap<String, toml::Table>,
    cameras: BTreeMap<String, toml::Table>,
}

/// Which kind of device a table describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceKind {
    /// A [`Screen`].
    Screen,
    /// A [`Camera`].
    Camera,
}

impl DeviceKind {
    /// Scene-file section name: `screen` or `camera`.
    pub fn section(self) -> &'static str {
        match self {
            DeviceKind::Screen => "screen",
            DeviceKind::Camera => "camera",
        }
    }
}

impl Catalog {
    /// The catalog compiled into the program.
    ///
    /// # Panics
    /// Never at run time: the embedded text is checked by this crate's tests.
    pub fn builtin() -> &'static Catalog {
        static CAT: OnceLock<Catalog> = OnceLock::new();
        CAT.get_or_init(|| {
            #[allow(clippy::expect_used)]
            Catalog::parse(CATALOG_TOML).expect("the embedded catalog is valid (tested)")
        })
    }

    /// Parses a catalog text with `[screens.ID]` and `[cameras.ID]` tables.
    ///
    /// # Errors
    /// [`ModelError::Syntax`] for invalid TOML, [`ModelError::Field`] for a malformed section.
    pub fn parse(text: &str) -> Result<Catalog, ModelError> {
        let root: toml::Table = toml::from_str(text).map_err(|e| syntax(CATALOG_PATH, text, &e))?;
        let mut cat = Catalog {
            screens: BTreeMap::new(),
            cameras: BTreeMap::new(),
        };
        for (section, map) in [("screens", &mut cat.screens), ("cameras", &mut cat.cameras)] {
            let Some(toml::Value::Table(t)) = root.get(section) else {
                return Err(field_err(
                    CATALOG_PATH,
                    text,
                    &[section.to_string()],
                    "missing table",
                ));
            };
            for (id, v) in t {
                let toml::Value::Table(entry) = v else {
                    return Err(field_err(
                        CATALOG_PATH,
                        text,
                        &[section.into(), id.clone()],
                        "must be a table",
                    ));
                };
                let mut entry = entry.clone();
                entry.insert("id".into(), toml::Value::String(id.clone()));
                map.insert(id.clone(), entry);
            }
        }
        Ok(cat)
    }

    /// Ids of all screens, sorted.
    pub fn screen_ids(&self) -> Vec<String> {
        self.screens.keys().cloned().collect()
    }

    /// Ids of all cameras, sorted.
    pub fn camera_ids(&self) -> Vec<String> {
        self.cameras.keys().cloned().collect()
    }

    /// The raw table of a device, if the id exists.
    pub fn table(&self, kind: DeviceKind, id: &str) -> Option<&toml::Table> {
        match kind {
            DeviceKind::Screen => self.screens.get(id),
            DeviceKind::Camera => self.cameras.get(id),
        }
    }

    /// The screen with catalog id `id`, validated.
    ///
    /// # Errors
    /// [`ModelError::Field`] when the id is unknown.
    pub fn screen(&self, id: &str) -> Result<Screen, ModelError> {
        let src = DeviceSource::catalog(DeviceKind::Screen, id);
        resolve_device(self, DeviceKind::Screen, &toml::Table::new(), &src)
    }

    /// The camera with catalog id `id`, validated.
    ///
    /// # Errors
    /// [`ModelError::Field`] when the id is unknown.
    pub fn camera(&self, id: &str) -> Result<Camera, ModelError> {
        let src = DeviceSource::catalog(DeviceKind::Camera, id);
        resolve_device(self, DeviceKind::Camera, &toml::Table::new(), &src)
    }
}

/// Where the keys of a device table came from, for error messages.
pub(crate) struct DeviceSource<'a> {
    /// File path as given.
    pub path: &'a str,
    /// File text (for locating keys).
    pub text: &'a str,
    /// Key path prefix of the device table inside the file (`["screen"]`, or `[]` for a
    /// stand-alone device file).
    pub prefix: Vec<String>,
    /// Overridden keys (full dotted path) → the `--set` argument that set them.
    pub overrides: &'a BTreeMap<String, String>,
    /// The id when no table was given (catalog lookups).
    pub id: Option<String>,
}

impl DeviceSource<'_> {
    fn catalog(kind: DeviceKind, id: &str) -> DeviceSource<'static> {
        static NONE: OnceLock<BTreeMap<String, String>> = OnceLock::new();
        DeviceSource {
            path: CATALOG_PATH,
            text: CATALOG_TOML,
            prefix: vec![format!("{}s", kind.section()), id.to_string()],
            overrides: NONE.get_or_init(BTreeMap::new),
            id: Some(id.to_string()),
        }
    }

    /// The error origin of a key path relative to the device table.
    pub(crate) fn origin(&self, rel: &[String]) -> (Origin, String) {
        let mut full = self.prefix.clone();
        full.extend(rel.iter().cloned());
        let key = full.join(".");
        if let Some(arg) = self
            .overrides
            .iter()
            .find(|(k, _)| key == **k || key.starts_with(&format!("{k}.")))
            .map(|(_, a)| a)
        {
            return (Origin::Override(arg.clone()), key);
        }
        (file_origin(self.path, self.text, &full), key)
    }
}

/// Resolves a device table: catalog entry named by its `id` (if any) with the table's other keys
/// laid over it, deserialised and validated.
pub(crate) fn resolve_device<T: DeserializeOwned + Validate>(
    cat: &Catalog,
    kind: DeviceKind,
    table: &toml::Table,
    src: &DeviceSource<'_>,
) -> Result<T, ModelError> {
    let id = match (table.get("id"), &src.id) {
        (Some(toml::Value::String(s)), _) => Some(s.clone()),
        (Some(_), _) => {
            let (origin, key) = src.origin(&["id".into()]);
            return Err(ModelError::Field {
                origin,
                key,
                message: "must be a string".into(),
            });
        }
        (None, id) => id.clone(),
    };
    let mut merged = match id.as_deref().and_then(|i| cat.table(kind, i)) {
        Some(base) => base.clone(),
        None => {
            let ids = match kind {
                DeviceKind::Screen => cat.screen_ids(),
                DeviceKind::Camera => cat.camera_ids(),
            };
            // A device that is not in the catalog must be described completely.
            let needs_catalog = table.len() <= 1;
            if needs_catalog || src.id.is_some() {
                let (origin, key) = src.origin(&["id".into()]);
                let what = match &id {
                    Some(i) => format!("unknown {} id `{i}`", kind.section()),
                    None => format!("missing {} id", kind.section()),
                };
                return Err(ModelError::Field {
                    origin,
                    key,
                    message: format!(
                        "{what}; the catalog has {} (or give every field of a custom device)",
                        ids.join(", ")
                    ),
                });
            }
            toml::Table::new()
        }
    };
    for (k, v) in table {
        merged.insert(k.clone(), v.clone());
    }
    let value = toml::Value::Table(merged);
    let device: T = serde_path_to_error::deserialize(value).map_err(|e| {
        let rel = path_segments(e.path());
        let (origin, key) = src.origin(&rel);
        ModelError::Field {
            origin,
            key,
            message: clean_serde_message(&e.inner().to_string()),
        }
    })?;
    device.check().map_err(|(field, message)| {
        let (origin, key) = src.origin(&[field.to_string()]);
        ModelError::Field {
            origin,
            key,
            message,
        }
    })?;
    Ok(device)
}

/// Physical validation with the offending field's name.
pub(crate) trait Validate {
    fn check(&self) -> Result<(), (&'static str, String)>;
}

impl Validate for Screen {
    fn check(&self) -> Result<(), (&'static str, String)> {
        self.validate()
    }
}

impl Validate for Camera {
    fn check(&self) -> Result<(), (&'static str, String)> {
        self.validate()
    }
}

/// The text of the file at `path`.
///
/// # Errors
/// [`ModelError::Io`] naming the file.
pub fn read_text(path: &std::path::Path) -> Result<String, ModelError> {
    std::fs::read_to_string(path).map_err(|source| ModelError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Loads a stand-alone device file (`--camera my_phone.toml`): either `id = "C1"` plus overrides,
/// or a complete custom description.
///
/// # Errors
/// Syntax and field errors naming the file, line and column.
pub fn load_device_file<T: DeserializeOwned + DeviceTable>(path: &str) -> Result<T, ModelError> {
    let text = read_text(std::path::Path::new(path))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| syntax(path, &text, &e))?;
    let none = BTreeMap::new();
    let src = DeviceSource {
        path,
        text: &text,
        prefix: vec![],
        overrides: &none,
        id: None,
    };
    T::resolve(Catalog::builtin(), &table, &src)
}

/// A device from an already parsed table (e.g. a Python dict), with the checks and messages of
/// [`load_device_file`]; `label` names the table in messages (which carry no line and column).
///
/// # Errors
/// Field errors naming `label` and the key.
pub fn device_from_table<T: DeserializeOwned + DeviceTable>(
    table: &toml::Table,
    label: &str,
) -> Result<T, ModelError> {
    let none = BTreeMap::new();
    let src = DeviceSource {
        path: label,
        text: "",
        prefix: vec![],
        overrides: &none,
        id: None,
    };
    T::resolve(Catalog::builtin(), table, &src)
}

/// A device given as a TOML device file (when `spec` names an existing file, see
/// [`load_device_file`]) or else as a catalog id (`C1`, `S2`, …).
///
/// # Errors
/// The file's errors, or [`ModelError::UnknownDevice`] listing the catalog's ids.
pub fn device_from_spec<T: DeserializeOwned + DeviceTable>(spec: &str) -> Result<T, ModelError> {
    if std::path::Path::new(spec).is_file() {
        return load_device_file::<T>(spec);
    }
    let cat = Catalog::builtin();
    let src = DeviceSource::catalog(T::KIND, spec);
    match cat.table(T::KIND, spec) {
        Some(_) => T::resolve(cat, &toml::Table::new(), &src),
        None => Err(ModelError::UnknownDevice {
            kind: T::KIND.section(),
            spec: spec.to_string(),
            ids: match T::KIND {
                DeviceKind::Screen => cat.screen_ids(),
                DeviceKind::Camera => cat.camera_ids(),
            }
            .join(", "),
        }),
    }
}

/// A device type that can be resolved from a table (implemented for [`Screen`] and [`Camera`]).
pub trait DeviceTable: Sized {
    /// Which kind of device this is.
    const KIND: DeviceKind;
    #[doc(hidden)]
    #[allow(private_interfaces)]
    fn resolve(
        cat: &Catalog,
        table: &toml::Table,
        src: &DeviceSource<'_>,
    ) -> Result<Self, ModelError>;
}

impl DeviceTable for Screen {
    const KIND: DeviceKind = DeviceKind::Screen;
    #[allow(private_interfaces)]
    fn resolve(
        cat: &Catalog,
        table: &toml::Table,
        src: &DeviceSource<'_>,
    ) -> Result<Self, ModelError> {
        resolve_device(cat, DeviceKind::Screen, table, src)
    }
}

impl DeviceTable for Camera {
    const KIND: DeviceKind = DeviceKind::Camera;
    #[allow(private_interfaces)]
    fn resolve(
        cat: &Catalog,
        table: &toml::Table,
        src: &DeviceSource<'_>,
    ) -> Result<Self, ModelError> {
        resolve_device(cat, DeviceKind::Camera, table, src)
    }
}

/// The key path of a serde error as strings.
pub(crate) fn path_segments(path: &serde_path_to_error::Path) -> Vec<String> {
    use serde_path_to_error::Segment;
    path.iter()
        .filter_map(|s| match s {
            Segment::Map { key } => Some(key.clone()),
            Segment::Seq { index } => Some(index.to_string()),
            Segment::Enum { variant } => Some(variant.clone()),
            Segment::Unknown => None,
        })
        .collect()
}

/// One-line form of a serde message: toml appends an `in `key`` line, which the error's own
/// key field already says.
pub(crate) fn clean_serde_message(m: &str) -> String {
    let lines: Vec<&str> = m
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("in `"))
        .collect();
    lines.join("; ").trim_end_matches('.').to_string()
}

/// The origin of a dotted key in a TOML text: the file with the key's line and column when found.
pub fn file_origin(path: &str, text: &str, key_path: &[String]) -> Origin {
    match crate::span::locate(text, key_path) {
        Some(off) => {
            let (line, column) = crate::span::line_col(text, off);
            Origin::File {
                path: path.into(),
                line: Some(line),
                column: Some(column),
            }
        }
        None => Origin::File {
            path: path.into(),
            line: None,
            column: None,
        },
    }
}

/// A TOML syntax error of `text` (read from `path`) with its line and column.
pub fn syntax(path: &str, text: &str, e: &toml::de::Error) -> ModelError {
    let (line, column) = match e.span() {
        Some(s) => {
            let (l, c) = crate::span::line_col(text, s.start);
            (Some(l), Some(c))
        }
        None => (None, None),
    };
    ModelError::Syntax {
        origin: Origin::File {
            path: path.into(),
            line,
            column,
        },
        message: e.message().trim().to_string(),
    }
}

pub(crate) fn field_err(path: &str, text: &str, key: &[String], message: &str) -> ModelError {
    ModelError::Field {
        origin: file_origin(path, text, key),
        key: key.join("."),
        message: message.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_catalog_device_resolves_and_validates() {
        let cat = Catalog::builtin();
        assert_eq!(cat.screen_ids(), ["S1", "S2", "S3", "S4", "S5"]);
        assert_eq!(cat.camera_ids(), ["C1", "C2", "C3", "C4", "C5", "C6", "C7"]);
        for id in cat.screen_ids() {
            let s = cat.screen(&id).expect("screen");
            assert!(!s.assumptions.is_empty(), "{id} must list its assumptions");
        }
        // Table 2 values, and the delivered pitch of the 4-cell sensors.
        let pitch: Vec<f64> = cat
            .camera_ids()
            .iter()
            .map(|id| cat.camera(id).expect("camera").output_pitch_um())
            .collect();
        assert_eq!(pitch, [1.4, 1.8, 1.22, 1.4, 1.6, 0.8, 1.22]);
        let c6 = cat.camera("C6").expect("C6");
        assert_eq!((c6.cfa_period_px(), c6.output_size_px()), (4, [8000, 6000]));
        let c5 = cat.camera("C5").expect("C5");
        assert_eq!((c5.cfa_period_px(), c5.output_size_px()), (2, [6016, 4512]));
        assert!(matches!(cat.camera("C9"), Err(ModelError::Field { .. })));
    }

    #[test]
    fn devices_from_specs_and_tables() {
        let c1 = Catalog::builtin().camera("C1").expect("C1");
        assert_eq!(device_from_spec::<Camera>("C1").expect("id"), c1);
        let err = device_from_spec::<Screen>("S9").expect_err("unknown id");
        assert_eq!(
            err.to_string(),
            "screen S9: neither a file nor a catalog id (S1, S2, S3, S4, S5)"
        );
        // A table is a device file's content: an id plus overrides, checked field by field.
        let table: toml::Table = toml::from_str("id = \"C1\"\nf_number = 2.2").expect("toml");
        let cam: Camera = device_from_table(&table, "<camera dict>").expect("table");
        assert_eq!(cam.f_number, 2.2);
        assert_eq!(cam.focal_length_mm, c1.focal_length_mm);
        let table: toml::Table = toml::from_str("id = \"C1\"\nf_number = \"wide\"").expect("toml");
        let err = device_from_table::<Camera>(&table, "<camera dict>").expect_err("bad type");
        assert!(
            err.to_string().starts_with("<camera dict>: key `f_number`"),
            "{err}"
        );
    }
}
