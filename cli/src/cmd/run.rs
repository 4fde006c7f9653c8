//! `poserefer run`: the main job on the built-in default data. Generates the stand-in dataset
//! if it is missing and checks it, provisions the MiniLM model, trains the bundle if none
//! exists, then launches the pipeline on this host (`launch/local.toml`), replays the whole
//! stand-in through the processes and prints the online results and each stage's figures.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::model::bundle::Manifest;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the stand-in dataset lives (generated there if missing).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// Seed for generating the stand-in and for training the bundle.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The model bundle (trained there if missing).
    #[arg(long, default_value = "bundles/standin-seed0")]
    pub bundle: PathBuf,
    /// Configurations the bundle is trained with if it is missing.
    #[arg(long, value_delimiter = ',', default_value = "PT_minilm,PT")]
    pub train_configs: Vec<String>,
    /// Epochs for a missing bundle (default: the recipe's 50).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// The configuration the pipeline runs.
    #[arg(long, default_value = "PT_minilm")]
    pub config: String,
    /// The launch file.
    #[arg(long, default_value = "launch/local.toml")]
    pub launch: PathBuf,
    /// Replay speed: 0 = as fast as the stages take it, 1 = real time.
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Where the online decisions are written.
    #[arg(long, default_value = "runs/standin/decisions.jsonl")]
    pub decisions_out: PathBuf,
    /// Only generate, check and provision (the pipeline is not launched).
    #[arg(long)]
    pub check_only: bool,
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
    if args.check_only {
        return Ok(ExitCode::SUCCESS);
    }
    match Manifest::read(&args.bundle) {
        Ok(m) => eprintln!(
            "bundle {} at {} ({})",
            m.bundle_id,
            args.bundle.display(),
            m.configs.keys().cloned().collect::<Vec<_>>().join(", ")
        ),
        Err(_) => {
            eprintln!(
                "training the bundle {} ({}) on {}: a few minutes on two cores ...",
                args.bundle.display(),
                args.train_configs.join(", "),
                args.data.display()
            );
            let code = super::train::run(super::train::Args {
                configs: args.train_configs.clone(),
                data: args.data.clone(),
                out: args.bundle.clone(),
                seed: args.seed,
                folds: super::train::Folds::Loro,
                epochs: args.epochs,
                model_dir: None,
            })?;
            if code != ExitCode::SUCCESS {
                return Ok(code);
            }
        }
    }
    eprintln!(
        "launching the pipeline ({}) on this host: the whole stand-in at speed {} ...",
        args.launch.display(),
        args.speed
    );
    let started = std::time::Instant::now();
    let code = super::launch::run(super::launch::Args {
        file: args.launch.clone(),
        host: None,
        pipeline: Some(format!("run-{}", std::process::id())),
        data: Some(args.data.clone()),
        bundle: Some(args.bundle.clone()),
        config: Some(args.config.clone()),
        speed: Some(args.speed),
        until_done: true,
        decisions_out: Some(args.decisions_out.clone()),
        log_dir: args.decisions_out.parent().map(|p| p.join("logs")),
        status_period: 2.0,
        set: Vec::new(),
    })?;
    eprintln!(
        "pipeline done in {:.1} s; decisions in {} (stage logs beside it); the scorer's table \
         and each stage's figures (one JSON line each) are above",
        started.elapsed().as_secs_f64(),
        args.decisions_out.display()
    );
    Ok(code)
}
