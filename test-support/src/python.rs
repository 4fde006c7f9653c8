//! Python with packages from PyPI (`eclipse-zenoh` 1.10, `mcap`), for the interoperability
//! tests and the foreign peers (`messages/python/`): a venv per package under `target/`, made
//! on first use and reused.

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
    let check = "import importlib.metadata as m, zenoh; v = m.version('eclipse-zenoh'); \
                 assert v.startswith('1.10.'), v; print(v)";
    python_with("py-venv", ZENOH_REQUIREMENT, check)
}

/// The PyPI requirement of the recordings' interoperability check: the MCAP project's own
/// Python reader.
pub const MCAP_REQUIREMENT: &str = "mcap==1.*";

/// A venv's python with the `mcap` reader importable (a venv of its own, so that it is made
/// beside the Zenoh one without a race).
pub fn python_with_mcap() -> Result<PathBuf, String> {
    let check = "import importlib.metadata as m, mcap.reader; print(m.version('mcap'))";
    python_with("py-venv-mcap", MCAP_REQUIREMENT, check)
}

/// `target/<venv>/bin/python` with `requirement` installed from PyPI, made on first use and
/// reused while `check` passes.
fn python_with(venv: &str, requirement: &str, check: &str) -> Result<PathBuf, String> {
    let venv = target_dir().join(venv);
    let py = venv.join("bin/python");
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
            requirement,
        ]),
        Duration::from_secs(600),
    )
    .map_err(|e| format!("`pip install {requirement}` failed (PyPI unreachable?): {e}"))?;
    run(Command::new(&py).args(["-c", check]), SHORT)
        .map_err(|e| format!("{requirement} not importable after install: {e}"))?;
    Ok(py)
}
