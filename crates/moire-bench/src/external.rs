//! External estimators: any program, in any language, scored on the bench's photos like the
//! built-in estimators.
//!
//! Protocol. For each photo the bench writes a folder holding `photo.png` (the delivered photo,
//! full camera size), `camera.toml` and `screen.toml` (the devices as `moire estimate --camera
//! FILE --screen FILE` reads them), and runs the estimator's command with these placeholders
//! replaced: `{photo}`, `{camera}`, `{screen}` (the three paths), `{content}` (what the screen
//! shows, scene syntax, e.g. `white` or `aruco:0:48`) and `{dir}` (the folder). The command is
//! split into words like a shell does (single and double quotes group; no expansion), and run
//! without a shell, with no standard input. It prints one JSON object on stdout:
//!
//! - a pose in the `moire estimate --json` convention: `position_mm` (camera optical centre
//!   relative to the virtual origin — where the optical axis meets the screen plane —, screen
//!   axes X right, Y up, Z out of the screen, mm), `axes` (`u` camera right, `v` camera up, `w`
//!   from the screen toward the camera, unit vectors in screen axes), `distance_mm` (optical
//!   centre → virtual origin) and optionally `sigma_distance_mm`;
//! - or a refusal, `{"error": "reason"}` (a failed row with that reason);
//! - or `{"skipped": "reason"}` when the photo is not for it (e.g. no marker on the screen).
//!
//! A non-zero exit, a signal, no JSON on stdout or a run past `timeout_s` (the program is
//! killed) are failed rows with the reason, never an error of the run. The time of a row is the
//! program's wall time, interpreter start included.

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use moire_model::{Axes, Camera, Screen};
use serde::{Deserialize, Serialize};

use crate::BenchError;

/// An external estimator: a name for the results and a command template.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct External {
    /// Name in `results.csv` (must not be a built-in estimator's).
    pub name: String,
    /// Command template with `{photo}`, `{camera}`, `{screen}`, `{content}`, `{dir}`.
    pub command: String,
    /// Wall-time limit per photo, s.
    #[serde(default = "default_timeout_s")]
    pub timeout_s: f64,
}

/// Default wall-time limit of an external estimator per photo, s.
pub const DEFAULT_TIMEOUT_S: f64 = 60.0;

fn default_timeout_s() -> f64 {
    DEFAULT_TIMEOUT_S
}

impl External {
    /// Parses `NAME=COMMAND` (the `--external` option).
    ///
    /// # Errors
    /// [`BenchError::Spec`] naming what is wrong.
    pub fn parse(arg: &str, timeout_s: f64) -> Result<External, BenchError> {
        let (name, command) = arg.split_once('=').ok_or_else(|| {
            BenchError::Spec(format!(
                "--external `{arg}`: want NAME='COMMAND {{photo}} …'"
            ))
        })?;
        let e = External {
            name: name.trim().to_string(),
            command: command.trim().to_string(),
            timeout_s,
        };
        e.check().map(|_| e)
    }

    /// Checks the name, the command and the timeout.
    ///
    /// # Errors
    /// [`BenchError::Spec`].
    pub fn check(&self) -> Result<(), BenchError> {
        let bad = |m: String| Err(BenchError::Spec(format!("external `{}`: {m}", self.name)));
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return bad("the name must be non-empty letters, digits, `-`, `_` or `.`".into());
        }
        if crate::runner::estimators()
            .iter()
            .any(|e| e.name == self.name)
        {
            return bad("the name is a built-in estimator's".into());
        }
        match split_words(&self.command) {
            Ok(w) if !w.is_empty() => {}
            Ok(_) => return bad("empty command".into()),
            Err(m) => return bad(m),
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            return bad(format!(
                "timeout_s {} is not a positive number",
                self.timeout_s
            ));
        }
        Ok(())
    }
}

/// A file of external estimators: `[[estimator]]` tables with `name`, `command` and
/// optionally `timeout_s`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExternalsFile {
    estimator: Vec<External>,
}

/// Loads a TOML file of external estimators.
///
/// # Errors
/// [`BenchError::Io`], [`BenchError::Toml`] (file, line and column), [`BenchError::Spec`] for a
/// bad entry.
pub fn load(path: &Path) -> Result<Vec<External>, BenchError> {
    let text = std::fs::read_to_string(path).map_err(crate::io(path))?;
    let f: ExternalsFile = toml::from_str(&text).map_err(|source| {
        let (line, column) = source
            .span()
            .map(|s| {
                let before = &text[..s.start.min(text.len())];
                (
                    before.matches('\n').count() + 1,
                    before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1,
                )
            })
            .unwrap_or((0, 0));
        BenchError::Toml {
            path: path.to_path_buf(),
            line,
            column,
            source: Box::new(source),
        }
    })?;
    for e in &f.estimator {
        e.check()
            .map_err(|err| BenchError::Spec(format!("{}: {err}", path.display())))?;
    }
    Ok(f.estimator)
}

/// Splits a command into words: whitespace separates, single quotes group literally, double
/// quotes group with `\"` and `\\` escapes.
///
/// # Errors
/// An unclosed quote.
pub fn split_words(s: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(x) => cur.push(x),
                        None => return Err("unclosed single quote".into()),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(x @ ('"' | '\\')) => cur.push(x),
                            Some(x) => {
                                cur.push('\\');
                                cur.push(x);
                            }
                            None => return Err("unclosed double quote".into()),
                        },
                        Some(x) => cur.push(x),
                        None => return Err("unclosed double quote".into()),
                    }
                }
            }
            c if c.is_whitespace() => {
                if in_word {
                    out.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            c => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        out.push(cur);
    }
    Ok(out)
}

/// What an external estimator answered for one photo.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// A pose.
    Pose {
        /// Camera relative to the virtual origin, screen axes, mm.
        position_mm: [f64; 3],
        /// Camera axes in screen axes.
        axes: Axes,
        /// Optical centre → virtual origin, mm.
        distance_mm: f64,
        /// The estimator's standard error of the distance, mm (`NaN` when not given).
        sigma_distance_mm: f64,
    },
    /// Not for this photo.
    Skipped(String),
}

#[derive(Deserialize)]
struct PoseJson {
    position_mm: [f64; 3],
    axes: Axes,
    distance_mm: f64,
    #[serde(default)]
    sigma_distance_mm: Option<f64>,
}

/// Reads the program's stdout: a pose, a refusal (`Err` with its reason) or a skip.
fn answer(stdout: &str) -> Result<Answer, String> {
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).map_err(|e| {
        let first = stdout.trim().lines().next().unwrap_or("");
        format!(
            "stdout is not one JSON object ({e}); it starts `{}`",
            first.chars().take(120).collect::<String>()
        )
    })?;
    if let Some(r) = v.get("error") {
        return Err(format!(
            "refused: {}",
            r.as_str().map_or_else(|| r.to_string(), str::to_string)
        ));
    }
    if let Some(r) = v.get("skipped") {
        return Ok(Answer::Skipped(
            r.as_str().map_or_else(|| r.to_string(), str::to_string),
        ));
    }
    let p: PoseJson =
        serde_json::from_value(v).map_err(|e| format!("stdout JSON is not a pose: {e}"))?;
    let finite = p.position_mm.iter().all(|x| x.is_finite())
        && [p.axes.u, p.axes.v, p.axes.w]
            .iter()
            .flatten()
            .all(|x| x.is_finite())
        && p.distance_mm.is_finite();
    if !finite {
        return Err("stdout pose has a non-finite number".into());
    }
    Ok(Answer::Pose {
        position_mm: p.position_mm,
        axes: p.axes,
        distance_mm: p.distance_mm,
        sigma_distance_mm: p.sigma_distance_mm.unwrap_or(f64::NAN),
    })
}

/// Runs an external estimator on one photo in a fresh folder under `work`; the folder is
/// removed afterwards. `Err` is the row's failure reason.
pub fn run(
    ext: &External,
    work: &Path,
    image: &image::RgbImage,
    camera: &Camera,
    screen: &Screen,
    content: &str,
) -> Result<Answer, String> {
    let r = run_in(ext, work, image, camera, screen, content);
    let _ = std::fs::remove_dir_all(work);
    r
}

fn run_in(
    ext: &External,
    dir: &Path,
    image: &image::RgbImage,
    camera: &Camera,
    screen: &Screen,
    content: &str,
) -> Result<Answer, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let photo = dir.join("photo.png");
    image
        .save_with_format(&photo, image::ImageFormat::Png)
        .map_err(|e| format!("{}: {e}", photo.display()))?;
    let cam = dir.join("camera.toml");
    let scr = dir.join("screen.toml");
    for (path, text) in [
        (&cam, toml::to_string(camera).map_err(|e| e.to_string())?),
        (&scr, toml::to_string(screen).map_err(|e| e.to_string())?),
    ] {
        std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let words: Vec<String> = split_words(&ext.command)?
        .into_iter()
        .map(|w| {
            w.replace("{photo}", &photo.display().to_string())
                .replace("{camera}", &cam.display().to_string())
                .replace("{screen}", &scr.display().to_string())
                .replace("{content}", content)
                .replace("{dir}", &dir.display().to_string())
        })
        .collect();
    let (prog, args) = words.split_first().ok_or("empty command")?;
    let mut child = Command::new(prog)
        .args(args)
        .current_dir(std::env::current_dir().unwrap_or_else(|_| dir.to_path_buf()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start `{prog}`: {e}"))?;
    // Drain both pipes on threads so a chatty program cannot block on a full pipe.
    let drain = |p: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut s = Vec::new();
            if let Some(mut p) = p {
                let _ = p.read_to_end(&mut s);
            }
            String::from_utf8_lossy(&s).into_owned()
        })
    };
    let out = drain(child.stdout.take().map(|p| Box::new(p) as _));
    let err = drain(child.stderr.take().map(|p| Box::new(p) as _));
    let t0 = Instant::now();
    let limit = Duration::from_secs_f64(ext.timeout_s);
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if t0.elapsed() > limit => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("timeout: killed after {} s", ext.timeout_s));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => return Err(format!("waiting for `{prog}`: {e}")),
        }
    };
    let stdout = out.join().unwrap_or_default();
    let stderr = err.join().unwrap_or_default();
    if !status.success() {
        let tail = stderr.trim().lines().last().unwrap_or("").trim();
        return Err(format!("crashed: {status}; stderr: {tail}"));
    }
    answer(&stdout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_split_like_a_shell_without_expansion() {
        assert_eq!(
            split_words(r#"python3 'my script.py' "{photo}" a\b "x \"y\" z"  "#).unwrap(),
            vec!["python3", "my script.py", "{photo}", r"a\b", r#"x "y" z"#]
        );
        assert_eq!(split_words("a '' b").unwrap(), vec!["a", "", "b"]);
        assert!(split_words("a 'b").is_err());
        assert!(split_words("a \"b").is_err());
    }

    #[test]
    fn answers_are_poses_refusals_or_skips() {
        let pose = r#"{"position_mm": [1, 2, 300], "axes": {"u": [1,0,0], "v": [0,1,0], "w": [0,0,1]}, "distance_mm": 300.5, "extra": 1}"#;
        match answer(pose).unwrap() {
            Answer::Pose {
                position_mm,
                distance_mm,
                sigma_distance_mm,
                ..
            } => {
                assert_eq!(position_mm, [1.0, 2.0, 300.0]);
                assert_eq!(distance_mm, 300.5);
                assert!(sigma_distance_mm.is_nan());
            }
            a => panic!("{a:?}"),
        }
        assert_eq!(
            answer(r#"{"error": "no marker"}"#).unwrap_err(),
            "refused: no marker"
        );
        assert_eq!(
            answer(r#"{"skipped": "white screen"}"#).unwrap(),
            Answer::Skipped("white screen".into())
        );
        assert!(answer("Traceback (most recent call last):").is_err());
        assert!(answer(r#"{"distance_mm": 3}"#).is_err());
    }

    #[test]
    fn a_bad_externals_file_names_its_line_and_column_and_keeps_the_source() {
        let dir = std::env::temp_dir().join(format!("moire-externals-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("ext.toml");
        std::fs::write(
            &p,
            "[[estimator]]\nname = \"a\"\ncommand = \"x {photo}\"\ntimeout_s = \"soon\"\n",
        )
        .unwrap();
        let e = load(&p).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("ext.toml line 4 column 13"), "{text}");
        assert_eq!(text.lines().count(), 1, "{text}");
        assert!(std::error::Error::source(&e).is_some());
        std::fs::write(
            &p,
            "[[estimator]]\nname = \"ok\"\ncommand = \"x {photo}\"\n\n[[estimator]]\nname = \"paper\"\ncommand = \"y\"\n",
        )
        .unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("built-in"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn names_and_commands_are_checked() {
        assert!(External::parse("mine=python3 x.py {photo}", 5.0).is_ok());
        assert!(External::parse("full=python3 x.py", 5.0).is_err());
        assert!(External::parse("a b=python3 x.py", 5.0).is_err());
        assert!(External::parse("mine=", 5.0).is_err());
        assert!(External::parse("mine=x 'y", 5.0).is_err());
        assert!(External::parse("mine=x", 0.0).is_err());
        assert!(External::parse("no-equals-sign", 5.0).is_err());
    }
}
