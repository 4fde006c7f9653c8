//! A directory for a test binary's shared fixture (a dataset, a bundle), which lives in a
//! `static` for the whole run.
//!
//! A `static` is never dropped, so a `tempfile::TempDir` held by one is never removed: every run
//! of a suite used to leave its stand-in (about 600 MB) in `/tmp`, and a hundred runs filled the
//! disk. Here the directory is `target/test-fixtures/NAME-PID`, and making one first removes the
//! same suite's directories whose process has ended. So at most one is left behind per suite,
//! inside the target directory, and `cargo clean` takes it.

use std::path::{Path, PathBuf};

/// A fresh directory for the fixture `name` of this process, after removing the directories
/// that earlier, ended runs of the same `name` left behind.
pub fn shared_fixture_dir(name: &str) -> PathBuf {
    let parent = crate::target_dir().join("test-fixtures");
    sweep_ended(&parent, name);
    let dir = parent.join(format!("{name}-{}", std::process::id()));
    // A directory of this pid can only be a leftover of an ended process with the same pid.
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)
        .unwrap_or_else(|e| panic!("cannot make the fixture directory {}: {e}", dir.display()));
    dir
}

/// Removes `parent/NAME-PID` for every PID that is not a running process.
fn sweep_ended(parent: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = ended_run_pid(&file_name.to_string_lossy(), name) else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// The pid in `NAME-PID`, when `dir_name` is a fixture directory of `name`.
fn ended_run_pid(dir_name: &str, name: &str) -> Option<u32> {
    dir_name.strip_prefix(name)?.strip_prefix('-')?.parse().ok()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn only_the_same_suites_directories_are_read_as_runs() {
        assert_eq!(ended_run_pid("pipeline-1234", "pipeline"), Some(1234));
        assert_eq!(ended_run_pid("pipeline-x", "pipeline"), None);
        assert_eq!(ended_run_pid("pipeline2-1234", "pipeline"), None);
        assert_eq!(ended_run_pid("live-1234", "pipeline"), None);
    }

    #[test]
    fn an_ended_runs_directory_is_swept_and_a_running_ones_kept() {
        let parent = tempfile_free_dir();
        // No process has pid 4194304 + 1: Linux's pid_max is at most 2^22.
        let ended = parent.join("suite-4194305");
        let running = parent.join(format!("suite-{}", std::process::id()));
        let other = parent.join("other-4194305");
        for d in [&ended, &running, &other] {
            std::fs::create_dir_all(d.join("inside")).unwrap();
        }
        sweep_ended(&parent, "suite");
        assert!(!ended.exists(), "an ended run's directory must go");
        assert!(running.exists(), "a running process's directory must stay");
        assert!(
            other.exists(),
            "another suite's directory is not this one's to sweep"
        );
        std::fs::remove_dir_all(&parent).unwrap();
    }

    fn tempfile_free_dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!("fixture-dir-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
