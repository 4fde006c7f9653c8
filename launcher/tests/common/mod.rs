//! What the launcher's tests share: a shell script that plays the stages, in place of
//! `poserefer stage NAME`, and a launch file for it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use poserefer_launcher::Program;

/// A directory with a script that plays every stage: `--print-settings` prints nothing and
/// succeeds, unless `refuse` names the stage (it then says what a stage says of a key it does
/// not have, and exits 78); a stage that runs appends `started NAME` to `starts.log`, exits 78
/// at once if `refuse_at_run` names it, and otherwise runs until SIGTERM.
pub struct Stages {
    pub dir: tempfile::TempDir,
}

impl Stages {
    pub fn new(refuse: &str, refuse_at_run: &str) -> Self {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let script = format!(
            r#"name=$1; shift
for a in "$@"; do
  if [ "$a" = "--print-settings" ]; then
    if [ "$name" = "{refuse}" ]; then
      echo "error: $name: setting \"report_period_s\": no such setting (settings: a, b)" >&2
      exit 78
    fi
    exit 0
  fi
done
echo "started $name" >> "{log}"
if [ "$name" = "{refuse_at_run}" ]; then exit 78; fi
trap 'exit 0' TERM
while :; do sleep 0.05; done
"#,
            log = dir.path().join("starts.log").display()
        );
        std::fs::write(dir.path().join("stage.sh"), script).unwrap_or_else(|e| panic!("{e}"));
        Self { dir }
    }

    /// The script as the stages' program: `sh stage.sh NAME ...`.
    pub fn program(&self) -> Program {
        Program::with_stages("/bin/sh", [self.dir.path().join("stage.sh")])
    }

    /// What started, a line per start.
    pub fn starts(&self) -> Vec<String> {
        std::fs::read_to_string(self.dir.path().join("starts.log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_string)
            .collect()
    }

    /// A launch file in the directory.
    pub fn launch_file(&self, text: &str) -> PathBuf {
        let p = self.dir.path().join("launch.toml");
        std::fs::write(&p, text).unwrap_or_else(|e| panic!("{e}"));
        p
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}
