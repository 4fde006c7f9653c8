//! `poserefer bench`: its sections, in turn: the transports and paced hops
//! ([`crate::transport`]), each stage alone on recorded inputs ([`crate::stages`]), then the
//! whole pipeline as processes ([`crate::pipeline`]), and on demand what the recorder and the
//! live view cost it ([`crate::observers`]). Writes `bench.json` and its report `bench.md`.

use std::process::ExitCode;

use anyhow::Context;
use poserefer_launcher::Program;
use poserefer_launcher::inputs::PipelineInputs;

/// `poserefer bench`'s flags.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub transport: crate::transport::Args,
    /// Measure only the pipeline section (the transports and paced hops are skipped).
    #[arg(long)]
    pub pipeline: bool,
    /// Measure only each stage alone, on recorded inputs (with `--pipeline`: both sections).
    #[arg(long)]
    pub stages: bool,
    /// Measure only what the recorder and the live view cost the pipeline (with `--pipeline`
    /// or `--stages`: those too). Not part of the default run.
    #[arg(long)]
    pub observers: bool,
    #[command(flatten)]
    pub inputs: PipelineInputs,
}

/// Measures the sections the flags ask for (all but the observers by default) into
/// `bench.json` and `bench.md`, or prints the report of one written before. `program` is
/// `poserefer`: the launcher, the stages and `observe`, which the pipeline sections run.
pub fn run(a: &Args, program: &Program) -> anyhow::Result<ExitCode> {
    if let Some(path) = &a.transport.markdown_of {
        crate::transport::print_markdown_of(path)?;
        return Ok(ExitCode::SUCCESS);
    }
    let everything = !a.pipeline && !a.stages && !a.observers;
    let mut doc = if everything {
        crate::transport::measure_transport(&a.transport)?
    } else {
        serde_json::json!({})
    };
    // `--only` names transport rows: the other sections are not among them.
    let everything = everything && a.transport.only.is_empty();
    if everything || a.stages {
        let alone = crate::stages::measure(&a.inputs, a.transport.quick, program)
            .context("the stages section")?;
        doc["stages"] = alone["stages"].clone();
        doc["stages_inputs"] = serde_json::json!({
            "data": alone["data"],
            "recordings": alone["recordings"],
            "references": alone["references"],
        });
    }
    if everything || a.pipeline {
        doc["pipeline"] = crate::pipeline::measure(a, program).context("the pipeline section")?;
    }
    if a.observers {
        doc["observers"] =
            crate::observers::measure(a, program).context("the observers section")?;
    }
    crate::transport::write(&a.transport.out, &doc)?;
    Ok(ExitCode::SUCCESS)
}
