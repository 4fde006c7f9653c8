//! `poserefer ctl`: commands to a running pipeline's launcher, over the pipeline's bus (a
//! `Control` message on the namespace's control topic, answered on its reply topic), never
//! by signalling processes from outside.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{command, reply};
use poserefer_runtime::{Bus, Namespace, Publish, topics};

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
    /// Every stage of the launcher: up, stopped or down.
    Status,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let ns = Namespace::new(&a.pipeline).with_context(|| format!("pipeline {:?}", a.pipeline))?;
    let (cmd, stage, sets) = match &a.command {
        Ctl::Restart { stage } => (command::RESTART, stage.clone(), Vec::new()),
        Ctl::Stop { stage } => (command::STOP, stage.clone(), Vec::new()),
        Ctl::Start { stage, set } => (command::START, stage.clone(), set.clone()),
        Ctl::Settings { stage } => (command::SETTINGS, stage.clone(), Vec::new()),
        Ctl::Status => (command::STATUS, String::new(), Vec::new()),
    };
    for kv in &sets {
        if !kv.contains('=') {
            anyhow::bail!("--set {kv:?}: expected key=value");
        }
    }
    let args = sets.join("\n");
    if args.len() > poserefer_runtime::messages::ArgsText::CAPACITY {
        anyhow::bail!("the --set values are longer than a control message carries (1 KiB)");
    }
    let bus = IoxBus::new(&ns, "ctl", IoxOptions::default())?;
    if !bus.alive_stages()?.iter().any(|s| s == "launcher") {
        anyhow::bail!("no launcher runs pipeline {:?} on this host", a.pipeline);
    }
    let mut inbox = Inbox::new();
    let mut replies = inbox.add("control-reply", bus.subscriber(topics::CONTROL_REPLY)?, 16)?;
    let mut out = bus.publisher(topics::CONTROL)?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let request_id = (u64::from(std::process::id()) << 32) | u64::from(nanos);
    out.publish_with(|c| {
        c.request_id = request_id;
        c.command = cmd;
        c.stage.set_truncated(&stage);
        c.args.set_truncated(&args);
    })?;
    let deadline = Instant::now() + Duration::from_secs_f64(a.timeout.max(0.1));
    while Instant::now() < deadline {
        while let Some(r) = replies.pop() {
            if r.request_id != request_id {
                continue;
            }
            println!("{}", r.text.as_str());
            return Ok(if r.status == reply::OK {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
        inbox.wait(Duration::from_millis(100));
    }
    anyhow::bail!("the launcher did not answer within {} s", a.timeout)
}
