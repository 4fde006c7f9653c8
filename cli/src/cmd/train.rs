//! `poserefer train`: train a bundle (one seed; every configuration's fold models).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::model::runner::{TrainRequest, train_bundle};
use poserefer_method::model::{ModelConfig, TrainingConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Folds {
    /// The five leave-one-room-out fold models.
    Loro,
    /// The fold models and a model trained on every room.
    All,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model configuration files (configs/models/*.toml) or shipped names (PT_minilm).
    #[arg(long = "config", required = true, num_args = 1..)]
    pub configs: Vec<String>,
    /// The dataset to train on.
    #[arg(long)]
    pub data: PathBuf,
    /// Where to write the bundle.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = Folds::Loro)]
    pub folds: Folds,
    /// Override the recipe's number of epochs (50).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// The MiniLM model directory (else provisioned as `poserefer embed` does).
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
}

/// A configuration from a file path or a shipped name.
pub fn read_config(arg: &str) -> anyhow::Result<ModelConfig> {
    if let Some(c) = ModelConfig::shipped(arg) {
        return Ok(c?);
    }
    let text = std::fs::read_to_string(arg).with_context(|| {
        format!("reading model configuration {arg} (not a shipped name either)")
    })?;
    let stem = std::path::Path::new(arg)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(ModelConfig::from_toml(&stem, &text)?)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let configs = args
        .configs
        .iter()
        .map(|c| read_config(c))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut tc = TrainingConfig::shipped()?;
    if let Some(e) = args.epochs {
        tc.epochs = e;
    }
    let loaded = super::common::load(&args.data, args.model_dir.clone())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let bar = super::common::bar(0, "training");
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let manifest = train_bundle(&TrainRequest {
        prep: &loaded.prep,
        configs: &configs,
        training: &tc,
        seed: args.seed,
        all_rooms: args.folds == Folds::All,
        all_rooms_for: &[],
        data: loaded.info.clone(),
        minilm_sha256: &loaded.minilm_sha256,
        out: &args.out,
        progress: Some(&progress),
    })
    .context("training")?;
    bar.finish_and_clear();
    eprintln!(
        "wrote bundle {} ({} configurations) to {}",
        manifest.bundle_id,
        manifest.configs.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
