//! `poserefer run`: the main job on the built-in default data. For now: generate the stand-in
//! dataset if it is missing, check it, summarise it, and provision the MiniLM model.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the stand-in dataset lives (generated there if missing).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// Seed for generating the stand-in.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !args
        .data
        .join(poserefer_method::dataset::METADATA_FILE)
        .exists()
    {
        eprintln!(
            "generating the stand-in dataset into {} ...",
            args.data.display()
        );
        super::synth::run(super::synth::Args {
            out: args.data.clone(),
            seed: args.seed,
            config: None,
            objects: None,
        })?;
    }
    let report = super::data::check(&args.data)
        .with_context(|| format!("checking {}", args.data.display()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    let files =
        poserefer_minilm::ModelFiles::provision(&poserefer_minilm::ProvisionOptions::from_env())
            .context("provisioning all-MiniLM-L6-v2")?;
    eprintln!(
        "all-MiniLM-L6-v2 ready in {} ({:?}, sha256 verified)",
        files.dir.display(),
        files.source
    );
    Ok(ExitCode::SUCCESS)
}
