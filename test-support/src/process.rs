//! Child processes with hard timeouts, always reaped (a killed child that is never reaped
//! keeps its PID, and iceoryx2 then does not see its node as dead).

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use wait_timeout::ChildExt;

pub use std::process::Output;

/// A child that is killed and reaped when dropped, so a failing test leaves no process.
#[derive(Debug)]
pub struct Reaped(pub Child);

impl Reaped {
    pub fn kill_and_reap(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        self.kill_and_reap();
    }
}

/// Drains a pipe on a thread, so a chatty child cannot block on a full pipe.
fn drain(pipe: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut v = Vec::new();
        if let Some(mut p) = pipe {
            let _ = p.read_to_end(&mut v);
        }
        v
    })
}

/// Runs a command to completion with a hard timeout: its output, or why it could not start or
/// did not finish (on timeout the child is killed and reaped, and the text holds its stderr).
pub fn try_run(mut cmd: Command, timeout: Duration) -> Result<Output, String> {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = cmd
        .spawn()
        .map_err(|e| format!("cannot start {cmd:?}: {e}"))?;
    let mut child = Reaped(child);
    let out = drain(child.0.stdout.take());
    let err = drain(child.0.stderr.take());
    let status = match child.0.wait_timeout(timeout) {
        Ok(Some(s)) => s,
        Ok(None) => {
            child.kill_and_reap();
            let stderr = err.join().unwrap_or_default();
            return Err(format!(
                "{cmd:?} timed out after {timeout:?}; stderr:\n{}",
                String::from_utf8_lossy(&stderr)
            ));
        }
        Err(e) => return Err(format!("waiting for {cmd:?}: {e}")),
    };
    Ok(Output {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    })
}

/// [`try_run`], failing the test if the command could not start or did not finish in time.
pub fn run(cmd: Command, timeout: Duration) -> Output {
    try_run(cmd, timeout).unwrap_or_else(|e| panic!("{e}"))
}

/// Starts `cmd` and waits (at most `timeout`) for it to print `ready` on stdout; fails the test
/// with its stderr otherwise.
pub fn spawn_ready(mut cmd: Command, timeout: Duration) -> Reaped {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = Reaped(
        cmd.spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}")),
    );
    let out = child.0.stdout.take();
    let err = drain(child.0.stderr.take());
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let Some(out) = out else { return };
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if line.trim() == "ready" {
                let _ = tx.send(());
            }
        }
    });
    if rx.recv_timeout(timeout).is_err() {
        child.kill_and_reap();
        let e = err.join().unwrap_or_default();
        panic!(
            "{cmd:?} not ready after {timeout:?}; stderr:\n{}",
            String::from_utf8_lossy(&e)
        );
    }
    child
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
    pub fn spawn(mut cmd: Command, dir: &Path, name: &str) -> Self {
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

    /// Waits up to `timeout` for the child to exit by itself; its status, or a failure with its
    /// stderr.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        match self.child.wait_timeout(timeout) {
            Ok(Some(s)) => s,
            Ok(None) => {
                self.stop();
                panic!(
                    "timed out after {timeout:?}; stderr:\n{}",
                    self.stderr_text()
                );
            }
            Err(e) => panic!("waiting: {e}"),
        }
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGTERM, up to 20 s to exit, then SIGKILL; reaped.
    pub fn stop(&mut self) {
        if self.running() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(self.child.id().to_string())
                .status();
            if let Ok(Some(_)) = self.child.wait_timeout(Duration::from_secs(20)) {
                return;
            }
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }

    pub fn stdout_text(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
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

/// Where a running process is placed, from /proc: its CPU list (`Cpus_allowed_list`, e.g.
/// "0" or "0-1") and its nice value.
pub fn placement_of(pid: u32) -> std::io::Result<(String, i32)> {
    let bad = |what: &str| std::io::Error::other(format!("/proc/{pid}: {what}"));
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let cpus = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .ok_or_else(|| bad("no Cpus_allowed_list"))?
        .trim()
        .to_string();
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // After "(comm) " come fields 3 onwards; nice is field 19.
    let after = stat
        .rfind(") ")
        .map(|i| &stat[i + 2..])
        .ok_or_else(|| bad("stat has no command"))?;
    let nice = after
        .split(' ')
        .nth(19 - 3)
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| bad("stat has no nice value"))?;
    Ok((cpus, nice))
}

/// The parent of a process and whether it has ended (a zombie not yet reaped counts as
/// ended), from `/proc/PID/stat`; `None` once it is gone.
fn stat_of(pid: u32) -> Option<(u32, bool)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `PID (COMM) STATE PPID ...`: COMM may hold spaces and parentheses, so read after the
    // last ')'.
    let mut rest = stat.get(stat.rfind(')')? + 1..)?.split_whitespace();
    let ended = matches!(rest.next()?, "Z" | "X");
    Some((rest.next()?.parse().ok()?, ended))
}

/// Whether process `pid` is running (not gone, not a zombie).
pub fn alive(pid: u32) -> bool {
    stat_of(pid).is_some_and(|(_, ended)| !ended)
}

/// The running descendants of `pid` (children, their children, ...), from `/proc`.
pub fn descendants(pid: u32) -> Vec<u32> {
    let mut parent_of = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        if let Some(p) = entry
            .file_name()
            .to_str()
            .and_then(|n| n.parse::<u32>().ok())
            && let Some((parent, false)) = stat_of(p)
        {
            parent_of.push((p, parent));
        }
    }
    let mut found = vec![pid];
    let mut i = 0;
    while i < found.len() {
        let of = found[i];
        found.extend(
            parent_of
                .iter()
                .filter(|(_, pp)| *pp == of)
                .map(|(p, _)| *p),
        );
        i += 1;
    }
    found.remove(0);
    found
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_grandchild_is_a_descendant_and_a_reaped_child_is_not_alive() {
        // sh starts sleep and waits for it: sleep is this process's grandchild.
        let mut sh = Command::new("sh")
            .args(["-c", "sleep 30 & wait"])
            .spawn()
            .unwrap();
        let me = std::process::id();
        let mut below_sh = Vec::new();
        for _ in 0..250 {
            below_sh = descendants(sh.id());
            if !below_sh.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let &[sleep] = below_sh.as_slice() else {
            panic!("sh's one child, sleep: {below_sh:?}");
        };
        let mine = descendants(me);
        assert!(mine.contains(&sh.id()) && mine.contains(&sleep), "{mine:?}");
        assert!(alive(sleep));
        let _ = Command::new("kill").arg(sleep.to_string()).status();
        sh.wait().unwrap();
        assert!(!alive(sh.id()), "a reaped child is gone");
        assert!(!descendants(me).contains(&sh.id()));
    }
}
