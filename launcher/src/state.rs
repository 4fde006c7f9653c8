//! The run's state directory, where the stages keep what a respawned one resumes from (the
//! replays' positions, fusion's decided references).

use std::path::PathBuf;

use anyhow::Context;

/// The run's state directory: by default a fresh one per launch (a respawned stage reads what
/// its predecessor left there; a new launch starts clean), removed at the end. A named one
/// (`--state-dir`) is the user's: never cleared or removed, so a launch on it resumes what
/// the last one left.
#[derive(Debug)]
pub struct StateDir {
    path: PathBuf,
    remove: bool,
}

impl StateDir {
    /// Where it is (nothing is created yet): `named`, or a new one for this launch.
    pub fn plan(named: Option<PathBuf>, pipeline: &str) -> Self {
        match named {
            Some(path) => Self {
                path,
                remove: false,
            },
            None => Self {
                path: std::env::temp_dir()
                    .join(format!("poserefer-state-{pipeline}-{}", std::process::id())),
                remove: true,
            },
        }
    }

    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Makes it (a launch's own is cleared first: left by a killed launcher with this pid).
    pub fn create(&self) -> anyhow::Result<()> {
        if self.remove && self.path.exists() {
            std::fs::remove_dir_all(&self.path)
                .with_context(|| format!("clearing the state directory {}", self.path.display()))?;
        }
        std::fs::create_dir_all(&self.path)
            .with_context(|| format!("creating the state directory {}", self.path.display()))
    }
}

impl Drop for StateDir {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
