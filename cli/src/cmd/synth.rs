//! `poserefer synth`: generate the stand-in MM-Conv dataset.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use poserefer_standin::{self as synth, SynthConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory to write the dataset into (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the generator: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Generator configuration (default: the shipped configs/synth.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Object catalogue (default: the shipped configs/objects.toml).
    #[arg(long)]
    pub objects: Option<PathBuf>,
}

/// Reads the generator configuration named by the flags, or the shipped one.
pub fn load_config(
    config: Option<&PathBuf>,
    objects: Option<&PathBuf>,
) -> anyhow::Result<SynthConfig> {
    let read = |p: Option<&PathBuf>, default: &str| -> anyhow::Result<String> {
        match p {
            Some(p) => {
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))
            }
            None => Ok(default.to_string()),
        }
    };
    let synth_text = read(config, synth::config::DEFAULT_SYNTH_TOML)?;
    let objects_text = read(objects, synth::config::DEFAULT_OBJECTS_TOML)?;
    Ok(SynthConfig::from_toml(&synth_text, &objects_text)?)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = load_config(args.config.as_ref(), args.objects.as_ref())?;
    let started = Instant::now();
    let summary = synth::generate(&cfg, args.seed, &args.out).with_context(|| {
        format!(
            "generating the stand-in dataset into {}",
            args.out.display()
        )
    })?;
    eprintln!(
        "wrote {} rooms, {} recordings ({} frames), {} records to {} in {:.1} s",
        summary.rooms,
        summary.recordings,
        summary.frames,
        summary.records,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
