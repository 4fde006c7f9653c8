//! `poserefer launch FILE`: the launcher ([`poserefer_launcher::launch`]), running the stages
//! as this program (`poserefer stage NAME`).

use std::process::ExitCode;

use anyhow::Context;
use poserefer_launcher::Program;

pub use poserefer_launcher::launch::Args;

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let program = Program::this().context("finding the poserefer binary")?;
    poserefer_launcher::launch::run(a, &program)
}
