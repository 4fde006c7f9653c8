//! What the commands that launch the pipeline as a child process share (`poserefer faults`,
//! `poserefer bench`): their inputs, the launcher process's guard, and the decisions file.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::program::Program;

/// What a command that launches the pipeline on the default data runs: the dataset, the
/// bundle, the configuration served and the launch file (the defaults are what `poserefer run`
/// makes and uses).
#[derive(Debug, Clone, clap::Args)]
pub struct PipelineInputs {
    /// The dataset (generate it with `poserefer run --check-only` or `poserefer synth`).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// The bundle (as `poserefer run` trains it).
    #[arg(long, default_value = "bundles/standin-seed0")]
    pub bundle: PathBuf,
    #[arg(long, default_value = "PT_minilm")]
    pub config: String,
    #[arg(long, default_value = "launch/local.toml")]
    pub launch: PathBuf,
}

impl PipelineInputs {
    /// `poserefer launch LAUNCH` of these inputs as pipeline `pipeline` at `speed`, writing
    /// the decisions to `decisions` and the stages' logs under `logs` (callers add the rest:
    /// `--until-done`, `--set`s, where its output goes).
    pub fn launch_command(
        &self,
        program: &Program,
        launch: &Path,
        pipeline: &str,
        speed: &str,
        decisions: &Path,
        logs: &Path,
    ) -> std::process::Command {
        let mut cmd = program.subcommand("launch");
        cmd.arg(launch)
            .args([
                "--pipeline",
                pipeline,
                "--speed",
                speed,
                "--config",
                &self.config,
            ])
            .arg("--data")
            .arg(&self.data)
            .arg("--bundle")
            .arg(&self.bundle)
            .arg("--decisions-out")
            .arg(decisions)
            .arg("--log-dir")
            .arg(logs)
            .stdin(std::process::Stdio::null());
        cmd
    }
}

/// A launcher process, stopped and reaped when dropped whatever happens: SIGTERM (it stops
/// its stages), then SIGKILL after `grace`.
#[derive(Debug)]
pub struct LaunchGuard {
    child: Option<std::process::Child>,
    grace: Duration,
}

impl LaunchGuard {
    pub fn new(child: std::process::Child, grace: Duration) -> Self {
        Self {
            child: Some(child),
            grace,
        }
    }

    /// The running launcher (none once stopped or taken).
    pub fn child(&mut self) -> Option<&mut std::process::Child> {
        self.child.as_mut()
    }

    /// Takes the launcher out of the guard (the caller waits for it and reaps it).
    pub fn take(&mut self) -> Option<std::process::Child> {
        self.child.take()
    }

    /// SIGTERM, then SIGKILL after the grace; reaped. Nothing once stopped.
    pub fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if let Ok(None) = child.try_wait() {
            let pid = nix::unistd::Pid::from_raw(child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
            let t = Instant::now();
            while t.elapsed() < self.grace {
                if let Ok(Some(_)) = child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
        }
        let _ = child.wait();
    }
}

impl Drop for LaunchGuard {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The non-empty lines of a file (0 when it does not exist): the decisions a scorer wrote.
pub fn count_lines(path: &Path) -> anyhow::Result<usize> {
    match std::fs::read_to_string(path) {
        Ok(t) => Ok(t.lines().filter(|l| !l.trim().is_empty()).count()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(0),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}
