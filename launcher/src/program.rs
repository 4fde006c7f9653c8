//! The program the library starts. By default it is `poserefer` itself (this process's own
//! executable, `std::env::current_exe()`): one program holds every stage (`poserefer stage
//! NAME`) and every subcommand the orchestrations run (`launch`, `eval`), so what `cargo run
//! -p poserefer-cli` built is all a host needs. A test can put another program in its place
//! (a script that plays a stage, say), and drive the launcher without the pipeline.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The program that runs the stages and the subcommands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Program {
    exe: PathBuf,
    /// What comes before a stage's name: `stage` for `poserefer`.
    stage_prefix: Vec<OsString>,
}

impl Program {
    /// This process's own executable, `poserefer`.
    pub fn this() -> std::io::Result<Self> {
        Ok(Self::poserefer(std::env::current_exe()?))
    }

    /// The `poserefer` program at `exe`: stage `NAME` is `exe stage NAME ...`.
    pub fn poserefer(exe: impl Into<PathBuf>) -> Self {
        Self {
            exe: exe.into(),
            stage_prefix: vec!["stage".into()],
        }
    }

    /// Another program in its place: stage `NAME` is `exe PREFIX... NAME ...` (for example
    /// `sh -c SCRIPT sh NAME ...`, a script that plays the stages).
    pub fn with_stages(
        exe: impl Into<PathBuf>,
        prefix: impl IntoIterator<Item = impl Into<OsString>>,
    ) -> Self {
        Self {
            exe: exe.into(),
            stage_prefix: prefix.into_iter().map(Into::into).collect(),
        }
    }

    /// The executable.
    pub fn exe(&self) -> &Path {
        &self.exe
    }

    /// The command that runs stage `name` (its flags follow).
    pub fn stage(&self, name: &str) -> Command {
        let mut cmd = Command::new(&self.exe);
        cmd.args(&self.stage_prefix).arg(name);
        cmd
    }

    /// The command that runs the subcommand `sub` (`launch`, `eval`, `observe`).
    pub fn subcommand(&self, sub: &str) -> Command {
        let mut cmd = Command::new(&self.exe);
        cmd.arg(sub);
        cmd
    }
}
