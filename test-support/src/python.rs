//! Python for the interoperability tests and the foreign peers: a venv under `target/` with
//! `iceoryx2` 0.10 and `eclipse-zenoh` 1.10 from PyPI and the repository's own package
//! (`python/`, `pip install ./python`), made on first use and reused. The package is
//! reinstalled whenever its sources change (a stamp in the venv holds their hash), from a copy
//! under `target/` so that the checkout gets no build directories. The MCAP reader has a venv
//! of its own.
//!
//! Tests in several threads or processes may ask at once: the venv is made under a file lock.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::{repo, target_dir, try_run};

/// The PyPI requirement of iceoryx2's official Python binding, on the Rust crate's line.
pub const ICEORYX2_REQUIREMENT: &str = "iceoryx2==0.10.*";
/// The PyPI requirement of Zenoh's Python API, on the Rust crate's line.
pub const ZENOH_REQUIREMENT: &str = "eclipse-zenoh==1.10.*";
const SHORT: Duration = Duration::from_secs(60);

/// Runs `cmd` to completion, killed after `timeout`. `Ok(stdout)` on success, `Err(text)`
/// with its stderr otherwise (or why it could not run).
fn run(cmd: &mut Command, timeout: Duration) -> Result<String, String> {
    let cmd = std::mem::replace(cmd, Command::new("true"));
    let out = try_run(cmd, timeout)?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "exit {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Holds a lock file under `target/` while it lives (an advisory `flock`).
struct Lock(std::fs::File);

impl Lock {
    fn take(name: &str) -> Result<Self, String> {
        let path = target_dir().join(format!("{name}.lock"));
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        f.lock()
            .map_err(|e| format!("lock {}: {e}", path.display()))?;
        Ok(Self(f))
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = self.0.unlock();
    }
}

/// The package's sources, as installed: `pyproject.toml`, `README.md` and the package's
/// modules and data (not the build directories a local `pip install` may leave).
fn package_files(root: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = ["pyproject.toml", "README.md"]
        .iter()
        .map(|f| root.join(f))
        .filter(|p| p.is_file())
        .collect();
    files.extend(
        poserefer_build_support::files_under(&root.join("poserefer"))
            .into_iter()
            .filter(|p| !p.components().any(|c| c.as_os_str() == "__pycache__"))
            .filter(|p| {
                matches!(
                    p.extension().and_then(|e| e.to_str()),
                    Some("py" | "toml" | "typed")
                )
            }),
    );
    files
}

/// The venv's python with `iceoryx2` 0.10, `eclipse-zenoh` 1.10 and the repository's
/// `poserefer` package importable (the package as the checkout has it now); or why it cannot
/// be had here.
pub fn python_with_poserefer() -> Result<PathBuf, String> {
    let _lock = Lock::take("py-venv")?;
    let venv = target_dir().join("py-venv");
    let py = venv.join("bin/python");
    let check = "import importlib.metadata as m, iceoryx2, zenoh; \
                 z, i = m.version('eclipse-zenoh'), m.version('iceoryx2'); \
                 assert z.startswith('1.10.') and i.startswith('0.10.'), (z, i); print(z, i)";
    if !(py.exists() && run(Command::new(&py).args(["-c", check]), SHORT).is_ok()) {
        make_venv(&venv, &[ICEORYX2_REQUIREMENT, ZENOH_REQUIREMENT])?;
        run(Command::new(&py).args(["-c", check]), SHORT).map_err(|e| {
            format!(
                "{ICEORYX2_REQUIREMENT} and {ZENOH_REQUIREMENT} not importable after install: {e}"
            )
        })?;
    }
    // The package: reinstalled when its sources changed since the last install.
    let src = repo().join("python");
    let files = package_files(&src);
    if files.is_empty() {
        return Err(format!("{}: no package sources", src.display()));
    }
    let hash = poserefer_build_support::hash_files(&src, files.clone());
    let stamp = venv.join("poserefer-package.sha256");
    let installed = std::fs::read_to_string(&stamp).unwrap_or_default();
    let importable = run(
        Command::new(&py).args([
            "-c",
            "import poserefer.pipeline, poserefer.iox, poserefer.zen",
        ]),
        SHORT,
    )
    .is_ok();
    if installed.trim() != hash || !importable {
        // A copy of exactly the sources, so the build leaves nothing in the checkout.
        let copy = target_dir().join("py-venv-src");
        let _ = std::fs::remove_dir_all(&copy);
        for f in &files {
            let rel = f.strip_prefix(&src).unwrap_or(f);
            let to = copy.join(rel);
            if let Some(d) = to.parent() {
                std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
            }
            std::fs::copy(f, &to).map_err(|e| format!("copy {}: {e}", f.display()))?;
        }
        run(
            Command::new(&py)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--disable-pip-version-check",
                    "--quiet",
                    "--no-deps",
                    "--force-reinstall",
                ])
                .arg(&copy),
            Duration::from_secs(600),
        )
        .map_err(|e| format!("`pip install ./python` failed: {e}"))?;
        run(
            Command::new(&py).args([
                "-c",
                "import poserefer, poserefer.pipeline, poserefer.iox, poserefer.zen",
            ]),
            SHORT,
        )
        .map_err(|e| format!("the poserefer package is not importable after install: {e}"))?;
        std::fs::write(&stamp, &hash).map_err(|e| format!("{}: {e}", stamp.display()))?;
    }
    Ok(py)
}

/// The PyPI requirement of the recordings' interoperability check: the MCAP project's own
/// Python reader.
pub const MCAP_REQUIREMENT: &str = "mcap==1.*";

/// A venv's python with the `mcap` reader importable (a venv of its own).
pub fn python_with_mcap() -> Result<PathBuf, String> {
    let _lock = Lock::take("py-venv-mcap")?;
    let venv = target_dir().join("py-venv-mcap");
    let py = venv.join("bin/python");
    let check = "import importlib.metadata as m, mcap.reader; print(m.version('mcap'))";
    if py.exists() && run(Command::new(&py).args(["-c", check]), SHORT).is_ok() {
        return Ok(py);
    }
    make_venv(&venv, &[MCAP_REQUIREMENT])?;
    run(Command::new(&py).args(["-c", check]), SHORT)
        .map_err(|e| format!("{MCAP_REQUIREMENT} not importable after install: {e}"))?;
    Ok(py)
}

/// Makes (or remakes) the venv `venv` and installs `requirements` from PyPI into it.
fn make_venv(venv: &Path, requirements: &[&str]) -> Result<(), String> {
    let py = venv.join("bin/python");
    run(Command::new("python3").arg("--version"), SHORT)
        .map_err(|e| format!("python3 is not available ({e})"))?;
    run(
        Command::new("python3").args(["-m", "venv"]).arg(venv),
        Duration::from_secs(180),
    )
    .map_err(|e| format!("`python3 -m venv` failed (python3-venv missing?): {e}"))?;
    run(Command::new(&py).args(["-m", "pip", "--version"]), SHORT)
        .map_err(|e| format!("pip is not available in the venv: {e}"))?;
    run(
        Command::new(&py)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "--quiet",
            ])
            .args(requirements),
        Duration::from_secs(600),
    )
    .map_err(|e| {
        format!(
            "`pip install {}` failed (PyPI unreachable?): {e}",
            requirements.join(" ")
        )
    })?;
    Ok(())
}
