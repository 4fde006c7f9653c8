//! Helpers for the end-to-end tests: find the built binaries, run them with a hard timeout,
//! and always reap them.

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The directory of the built binaries: `POSEREFER_BIN_DIR`, else the profile directory this
/// test executable was built into (`target/<profile>/deps/..`).
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("POSEREFER_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    exe.parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .unwrap_or_default()
}

/// A command for one of the project's binaries.
pub fn bin(name: &str) -> Command {
    Command::new(bin_dir().join(name))
}

/// A child that is killed and reaped when dropped, so a failing test leaves no process.
#[derive(Debug)]
pub struct Reaped(pub Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// Runs a command to completion with a hard timeout; on timeout the child is killed, reaped,
/// and the test fails with what it printed so far.
pub fn run(mut cmd: Command, timeout: Duration) -> Output {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => {
            panic!("cannot start {cmd:?}: {e} (is the binary built? `cargo build --release`)")
        }
    };
    let mut child = Reaped(child);
    // Drain the pipes on threads so a chatty child cannot block on a full pipe.
    let mut out = child.0.stdout.take();
    let mut err = child.0.stderr.take();
    let t_out = std::thread::spawn(move || {
        let mut v = Vec::new();
        if let Some(o) = out.as_mut() {
            let _ = std::io::Read::read_to_end(o, &mut v);
        }
        v
    });
    let t_err = std::thread::spawn(move || {
        let mut v = Vec::new();
        if let Some(e) = err.as_mut() {
            let _ = std::io::Read::read_to_end(e, &mut v);
        }
        v
    });
    let start = Instant::now();
    let status = loop {
        match child.0.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if start.elapsed() > timeout => {
                let _ = child.0.kill();
                let _ = child.0.wait();
                let stderr = t_err.join().unwrap_or_default();
                panic!(
                    "{cmd:?} timed out after {timeout:?}; stderr:\n{}",
                    String::from_utf8_lossy(&stderr)
                );
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("waiting for {cmd:?}: {e}"),
        }
    };
    Output {
        status,
        stdout: t_out.join().unwrap_or_default(),
        stderr: t_err.join().unwrap_or_default(),
    }
}

/// The sha256 of every file under `dir`, by relative path, in sorted order.
pub fn tree_hash(dir: &std::path::Path) -> String {
    use sha2::{Digest, Sha256};
    fn walk(base: &std::path::Path, dir: &std::path::Path, out: &mut Vec<(String, PathBuf)>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p
                    .strip_prefix(base)
                    .unwrap_or(&p)
                    .to_string_lossy()
                    .into_owned();
                out.push((rel, p));
            }
        }
    }
    let mut files = Vec::new();
    walk(dir, dir, &mut files);
    files.sort();
    let mut h = Sha256::new();
    for (rel, p) in files {
        h.update(rel.as_bytes());
        h.update([0]);
        h.update(std::fs::read(&p).unwrap_or_default());
    }
    hex::encode(h.finalize())
}

/// The repository's root.
pub fn repo() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Writes a small generator configuration into `dir`: the shipped one with one session and one
/// take per room (5 recordings) and `records` references, rooms renamed `FloorPlan3xx` when
/// `rename_rooms` (a dataset whose rooms a bundle never saw). Returns its path.
pub fn small_synth_config(
    dir: &std::path::Path,
    name: &str,
    records: usize,
    rename_rooms: bool,
) -> PathBuf {
    let shipped = repo().join("configs/synth.toml");
    let mut text =
        std::fs::read_to_string(&shipped).unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
    text = text
        .replace("records = 4200", &format!("records = {records}"))
        .replace("sessions = 8", "sessions = 1")
        .replace("takes_per_room = 2", "takes_per_room = 1");
    if rename_rooms {
        text = text.replace("FloorPlan2", "FloorPlan3");
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

/// A long-running child (a launcher) whose output goes to files, stopped on drop with SIGTERM
/// (so it stops its own children cleanly), then SIGKILL after a grace period; always reaped.
#[derive(Debug)]
pub struct Stoppable {
    pub child: Child,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
}

impl Stoppable {
    pub fn spawn(mut cmd: Command, dir: &std::path::Path, name: &str) -> Self {
        let stdout = dir.join(format!("{name}.out"));
        let stderr = dir.join(format!("{name}.err"));
        let file = |p: &PathBuf| {
            std::fs::File::create(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        };
        cmd.stdin(Stdio::null())
            .stdout(file(&stdout))
            .stderr(file(&stderr));
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        Self {
            child,
            stdout,
            stderr,
        }
    }

    /// Waits up to `timeout` for the child to exit by itself; its status, or a panic with its
    /// stderr.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            match self.child.try_wait() {
                Ok(Some(s)) => return s,
                Ok(None) if start.elapsed() > timeout => {
                    self.stop();
                    panic!(
                        "timed out after {timeout:?}; stderr:\n{}",
                        std::fs::read_to_string(&self.stderr).unwrap_or_default()
                    );
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(50)),
                Err(e) => panic!("waiting: {e}"),
            }
        }
    }

    /// SIGTERM, up to 20 s to exit, then SIGKILL; reaped.
    pub fn stop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(self.child.id().to_string())
                .status();
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(20) {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }

    pub fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

impl Drop for Stoppable {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A namespace for one test's pipeline: unique on this host.
pub fn unique_pipeline(prefix: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("{prefix}-{}-{nanos:x}", std::process::id())
}
