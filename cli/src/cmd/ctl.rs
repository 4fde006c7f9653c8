//! `poserefer ctl`: commands to a running pipeline's launcher, over the pipeline's bus
//! ([`poserefer_launcher::ctl`]).

use std::process::ExitCode;
use std::time::Duration;

use poserefer_launcher::ctl::{self, Request};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline's namespace (the launch file's `pipeline`).
    #[arg(long, env = "POSEREFER_PIPELINE", default_value = "lab")]
    pub pipeline: String,
    /// How long to wait for the launcher's answer, in seconds.
    #[arg(long, default_value_t = 20.0)]
    pub timeout: f64,
    #[command(subcommand)]
    pub command: Ctl,
}

#[derive(Debug, clap::Subcommand)]
pub enum Ctl {
    /// Stop a stage and start it again with its settings.
    Restart { stage: String },
    /// Stop a stage; the launcher does not respawn it.
    Stop { stage: String },
    /// Start a stopped stage, optionally with settings over its own (`--set config=PT`).
    Start {
        stage: String,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// A stage's settings (the keys `start --set` takes) and their values.
    Settings { stage: String },
    /// Every stage of the launcher: up, stopped or down (an external one: waiting, up or
    /// gone).
    Status,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let request = match a.command {
        Ctl::Restart { stage } => Request::Restart(stage),
        Ctl::Stop { stage } => Request::Stop(stage),
        Ctl::Start { stage, set } => Request::Start(stage, set),
        Ctl::Settings { stage } => Request::Settings(stage),
        Ctl::Status => Request::Status,
    };
    let timeout = Duration::from_secs_f64(a.timeout.clamp(0.1, 86_400.0));
    let answer = ctl::send(&a.pipeline, &request, timeout)?;
    println!("{}", answer.text);
    Ok(if answer.ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
