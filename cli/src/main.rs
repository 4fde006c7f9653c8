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
    /// Normalise object ids or labels to categories, as datasets are read (JSON lines).
    Vocab(cmd::vocab::Args),
    /// Benchmark the transports (ping-pong, streaming, paced hops over iceoryx2, Zenoh and raw
    /// TCP) and the whole pipeline as processes (at --speed 0 and in real time).
    Bench(cmd::bench::Args),
    /// Make a lab's CA and mutual-TLS certificates for Zenoh between hosts.
    Certs(cmd::certs::Args),
    /// Train a model bundle (one seed; every configuration's fold models).
    Train(cmd::train::Args),
    /// Evaluate a bundle on a dataset; optionally write every decision.
    Eval(cmd::eval::Args),
    /// Train and evaluate every configuration over seeds; write the paper's tables and plots.
    Reproduce(cmd::reproduce::Args),
    /// Draw the paper's Figure 1 for one reference: the room, the speaker, the rays, the target
    /// and (with a bundle) the five best candidates with each pathway's scores.
    Show(cmd::show::Args),
    /// Feed a recording (MCAP) back into the stages in place of the two replays; with
    /// --launch, start the rest of the pipeline too.
    Replay(cmd::replay::Args),
    /// Start the stages a launch file puts on this host, keep them up, stop them on Ctrl-C.
    Launch(cmd::launch::Args),
    /// Control a running pipeline through its launcher (restart, stop, start a stage).
    Ctl(cmd::ctl::Args),
    /// Measure a running pipeline's decision latency after the last frame each one needs.
    Observe(cmd::observe::Args),
    /// What flows on a running pipeline: its topics, each message as JSON, their rates.
    Topic(cmd::topic::Args),
    /// Kill and hang every stage of a local pipeline; report what was lost and how fast it
    /// recovered.
    Faults(cmd::faults::Args),
    /// Run one stage of the pipeline as this process (what the launcher starts).
    #[command(subcommand)]
    Stage(cmd::stage::Stage),
    /// One end of an edge for the benchmark and the cross-process tests (an echo).
    #[command(hide = true)]
    BusPeer {
        /// `echo|ping --transport ...` (see `poserefer_bench::peer`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // SAFETY: nothing else runs yet (parsing flags starts no thread), so writing the
    // environment cannot race a reader. Stages and the bench's echo also get Zenoh's
    // one-runtime layout; every command gets one candle thread unless CANDLE_NUM_THREADS says
    // otherwise (see `stage::prepare_process`).
    unsafe {
        match cli.command {
            Command::Stage(_) | Command::BusPeer { .. } | Command::Replay(_) => {
                poserefer_runtime::stage::prepare_process()
            }
            _ => one_candle_thread(),
        }
    }
    // Logs to stderr, quiet by default (RUST_LOG opens them up); iceoryx2's own to errors.
    poserefer_runtime::init_logging();
    let result = match cli.command {
        Command::Run(args) => cmd::run::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Data(args) => cmd::data::run(args),
        Command::Embed(args) => cmd::embed::run(args),
        Command::Vocab(args) => cmd::vocab::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Certs(args) => cmd::certs::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Reproduce(args) => cmd::reproduce::run(args),
        Command::Show(args) => cmd::show::run(args),
        Command::Replay(args) => cmd::replay::run(args),
        Command::Launch(args) => cmd::launch::run(args),
        Command::Ctl(args) => cmd::ctl::run(args),
        Command::Observe(args) => cmd::observe::run(args),
        Command::Faults(args) => cmd::faults::run(args),
        Command::Topic(args) => cmd::topic::run(args),
        Command::Stage(stage) => return cmd::stage::run(stage),
        Command::BusPeer { args } => return poserefer_bench::peer::main(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// candle's CPU backend splits even small elementwise ops over a spinning thread pool; at this
/// model's sizes that costs more than it saves (a text-pathway epoch: 2.4 s with it, 0.65 s
/// without), and training already runs one model per core.
///
/// # Safety
///
/// It writes the environment: only while the process has one thread.
unsafe fn one_candle_thread() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: the caller guarantees a single thread.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
}
