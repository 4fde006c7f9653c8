//! `poserefer bench`: the transports, each stage alone, and the pipeline as processes
//! ([`poserefer_bench::sections`]).

use std::process::ExitCode;

use anyhow::Context;
use poserefer_launcher::Program;

pub use poserefer_bench::sections::Args;

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let program = Program::this().context("finding the poserefer binary")?;
    poserefer_bench::sections::run(&a, &program)
}
