//! `poserefer data ...`: read, validate and summarise a dataset.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::dataset::Dataset;
use poserefer_method::dataset::check::CheckReport;
use poserefer_method::gesture;

#[derive(Debug, clap::Subcommand)]
pub enum DataCommand {
    /// Validate a dataset and print one JSON summary (exits non-zero on malformed data).
    Check(CheckArgs),
    /// One recording as the live sources of a lab would send it, as JSON lines: its scene,
    /// every frame and every cue (with its ground truth), exactly as the replays build them.
    /// `examples/live_source.py` streams such a file in real time.
    Session(super::session::SessionArgs),
}

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The dataset directory (with its metadata.json).
    pub dir: PathBuf,
}

pub fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Check(args) => {
            let data = Dataset::load(&args.dir)
                .with_context(|| format!("reading the dataset at {}", args.dir.display()))?;
            let report = check_loaded(&args.dir, &data)?;
            let mut v = serde_json::to_value(&report)?;
            // What bundles and reproductions record of the data they were made from.
            v["dataset_hash"] = super::common::data_info(&args.dir, &data)?.hash.into();
            println!("{}", serde_json::to_string(&v)?);
            Ok(ExitCode::SUCCESS)
        }
        DataCommand::Session(args) => super::session::run(&args).map(|()| ExitCode::SUCCESS),
    }
}

/// Validates and summarises a dataset loaded from `dir`, computing (or reading the cached)
/// gesture tiers.
pub fn check_loaded(dir: &Path, data: &Dataset) -> anyhow::Result<CheckReport> {
    let filtered = data.filter();
    let tiers = gesture::tiers_cached(data, &filtered, &gesture::TierConfig::shipped()?)
        .with_context(|| format!("computing the gesture tiers of {}", dir.display()))?;
    Ok(CheckReport::new(data, &filtered, tiers.as_ref()))
}
