//! `poserefer replay FILE.mcap ...`: a recording fed back into the stages in place of the two
//! replays ([`poserefer_launcher::replay`]).

use std::process::ExitCode;

use anyhow::Context;
use poserefer_launcher::Program;

pub use poserefer_launcher::replay::Args;

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let program = Program::this().context("finding the poserefer binary")?;
    poserefer_launcher::replay::run(a, &program)
}
