//! `poserefer faults`: kills and hangs every stage of a local pipeline
//! ([`poserefer_launcher::faults`]).

use std::process::ExitCode;

use anyhow::Context;
use poserefer_launcher::Program;

pub use poserefer_launcher::faults::Args;

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let program = Program::this().context("finding the poserefer binary")?;
    poserefer_launcher::faults::run(a, &program)
}
