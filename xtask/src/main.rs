//! Project tasks, run as `cargo xtask <task>`:
//! - `demo`: render the built-in default scene (full 12 MP) and print where photo and truth are;
//! - `test`: install what the tests need (Mesa lavapipe, when run as root on Debian) and run the
//!   whole test suite in release mode (one shared build);
//! - `bench`: the renderer's convergence and speed figures and the estimator's time per photo
//!   and mode (`docs/performance.md`).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

fn main() -> Result<()> {
    let task = std::env::args().nth(1).unwrap_or_default();
    let root = repo_root();
    std::env::set_current_dir(&root).with_context(|| format!("cannot enter {}", root.display()))?;
    match task.as_str() {
        "demo" => demo(),
        "test" => test(),
        "bench" => bench(),
        _ => {
            eprintln!("usage: cargo xtask <demo|test|bench>");
            bail!("unknown task `{task}`")
        }
    }
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn run(cmd: &mut Command) -> Result<()> {
    eprintln!("+ {cmd:?}");
    let status = cmd
        .status()
        .with_context(|| format!("cannot start {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

/// Installs Mesa's lavapipe Vulkan driver when it is missing and we may (root on Debian/Ubuntu).
fn ensure_lavapipe() -> Result<()> {
    let icd = Path::new("/usr/share/vulkan/icd.d/lvp_icd.json").exists()
        || std::fs::read_dir("/usr/share/vulkan/icd.d")
            .map(|d| {
                d.flatten()
                    .any(|e| e.file_name().to_string_lossy().starts_with("lvp"))
            })
            .unwrap_or(false);
    if icd {
        return Ok(());
    }
    let is_root = Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false);
    if is_root && Path::new("/usr/bin/apt-get").exists() {
        eprintln!("lavapipe (mesa-vulkan-drivers) is missing: installing it");
        run(Command::new("apt-get").arg("update").arg("-qq"))?;
        run(Command::new("apt-get")
            .args(["install", "-y", "-qq", "mesa-vulkan-drivers"])
            .env("DEBIAN_FRONTEND", "noninteractive"))?;
    } else {
        eprintln!(
            "note: no lavapipe Vulkan driver found; GPU tests will skip. Install it with `sudo apt-get install mesa-vulkan-drivers`."
        );
    }
    Ok(())
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn demo() -> Result<()> {
    ensure_lavapipe()?;
    run(cargo().args(["build", "--release", "-p", "moire-cli"]))?;
    let out = Path::new("out/demo");
    let mut render = Command::new("target/release/moire");
    render
        .args(["render", "scenes/default.toml", "--out"])
        .arg(out);
    run(with_runtime_dir(&mut render)?)?;
    // The estimator on the photo just made, in the full-model mode (JSON beside the photo).
    let photo = out.join("photo.png");
    let mut estimate = Command::new("target/release/moire");
    estimate
        .args(["estimate"])
        .arg(&photo)
        .args(["--camera", "C1", "--screen", "S1", "--mode", "full"]);
    run(with_runtime_dir(&mut estimate)?)?;
    println!(
        "\ndemo done: the photo, raw mosaic and ground truth of scenes/default.toml are in {}/ (compare the estimate above with truth.json)",
        out.display()
    );
    Ok(())
}

/// Gives `cmd` a private runtime dir when the environment has none: Mesa's Vulkan loader
/// complains on stderr without one (CI, containers).
fn with_runtime_dir(cmd: &mut Command) -> Result<&mut Command> {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // One folder per user, reused by every run (a folder per process would pile up).
        let dir = std::env::temp_dir().join(format!("moire-xdg-{}", user_id()));
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        // The runtime dir must be private (the XDG spec; Mesa warns otherwise).
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))
                .with_context(|| format!("cannot restrict {}", dir.display()))?;
        }
        cmd.env("XDG_RUNTIME_DIR", &dir);
    }
    Ok(cmd)
}

/// The user's numeric id (`id -u`), or `user` where it cannot be read.
fn user_id() -> String {
    Command::new("id")
        .arg("-u")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "user".into())
}

fn test() -> Result<()> {
    ensure_lavapipe()?;
    let mut cmd = cargo();
    cmd.args(["test", "--workspace", "--release"]);
    run(with_runtime_dir(&mut cmd)?)?;
    Ok(())
}

fn bench() -> Result<()> {
    ensure_lavapipe()?;
    run(cargo().args([
        "run",
        "--release",
        "-p",
        "moire-render",
        "--example",
        "convergence",
    ]))?;
    run(cargo().args([
        "run",
        "--release",
        "-p",
        "moire-bench",
        "--example",
        "bench_estimate",
    ]))?;
    run(cargo().args(["build", "--release", "-p", "moire-cli"]))?;
    let t = std::time::Instant::now();
    run(Command::new("target/release/moire").args([
        "render",
        "scenes/default.toml",
        "--out",
        "out/bench",
        "--backend",
        "cpu",
    ]))?;
    println!(
        "default 12 MP scene, CPU reference, wall time incl. start-up and PNG writing: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
