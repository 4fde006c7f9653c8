//! Python with `eclipse-zenoh` 1.10 from PyPI, for the interoperability tests and the foreign
//! peers (`messages/python/`): a venv in `target/py-venv`, made on first use and reused.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crate::{target_dir, try_run};

/// The PyPI requirement the interoperability issue names.
pub const ZENOH_REQUIREMENT: &str = "eclipse-zenoh==1.10.*";
const SHORT: Duration = Duration::from_secs(30);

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

/// The venv's python, with eclipse-zenoh 1.10 importable; or why it cannot be had here.
pub fn python_with_zenoh() -> Result<PathBuf, String> {
    let venv = target_dir().join("py-venv");
    let py = venv.join("bin/python");
    let check = "import importlib.metadata as m, zenoh; v = m.version('eclipse-zenoh'); \
                 assert v.startswith('1.10.'), v; print(v)";
    if py.exists() && run(Command::new(&py).args(["-c", check]), SHORT).is_ok() {
        return Ok(py);
    }
    run(Command::new("python3").arg("--version"), SHORT)
        .map_err(|e| format!("python3 is not available ({e})"))?;
    run(
        Command::new("python3").args(["-m", "venv"]).arg(&venv),
        Duration::from_secs(180),
    )
    .map_err(|e| format!("`python3 -m venv` failed (python3-venv missing?): {e}"))?;
    run(Command::new(&py).args(["-m", "pip", "--version"]), SHORT)
        .map_err(|e| format!("pip is not available in the venv: {e}"))?;
    run(
        Command::new(&py).args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "--quiet",
            ZENOH_REQUIREMENT,
        ]),
        Duration::from_secs(600),
    )
    .map_err(|e| format!("`pip install {ZENOH_REQUIREMENT}` failed (PyPI unreachable?): {e}"))?;
    run(Command::new(&py).args(["-c", check]), SHORT)
        .map_err(|e| format!("eclipse-zenoh 1.10 not importable after install: {e}"))?;
    Ok(py)
}
