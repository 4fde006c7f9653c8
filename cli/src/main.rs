//! `poserefer`: the umbrella command-line program of the PoseRefer pipeline.
//!
//! `main` only parses flags and sets up logging; each subcommand lives in `cmd/` and returns
//! `anyhow::Result`, so a failure is one clear line on stderr and a non-zero exit.

mod cmd;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "poserefer",
    version,
    about = "Gesture-and-language reference resolution (PoseRefer)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job: generate the stand-in data if missing, check it and summarise it.
    Run(cmd::run::Args),
    /// Generate the stand-in MM-Conv dataset.
    Synth(cmd::synth::Args),
    /// Read, validate and summarise a dataset.
    #[command(subcommand)]
    Data(cmd::data::DataCommand),
    /// Embed texts with the frozen all-MiniLM-L6-v2 sentence encoder.
    Embed(cmd::embed::Args),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => cmd::run::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Data(args) => cmd::data::run(args),
        Command::Embed(args) => cmd::embed::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
