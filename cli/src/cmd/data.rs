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
}

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The dataset directory (with its metadata.json).
    pub dir: PathBuf,
}

pub fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Check(args) => {
            let report = check(&args.dir)?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Loads, validates and summarises a dataset, computing (or reading the cached) gesture tiers.
pub fn check(dir: &Path) -> anyhow::Result<CheckReport> {
    let data =
        Dataset::load(dir).with_context(|| format!("reading the dataset at {}", dir.display()))?;
    check_loaded(dir, &data)
}

/// [`check`] of a dataset already loaded from `dir`.
pub fn check_loaded(dir: &Path, data: &Dataset) -> anyhow::Result<CheckReport> {
    let filtered = data.filter();
    let tiers = gesture::tiers_cached(data, &filtered, &gesture::TierConfig::shipped()?)
        .with_context(|| format!("computing the gesture tiers of {}", dir.display()))?;
    Ok(CheckReport::new(data, &filtered, tiers.as_ref()))
}
