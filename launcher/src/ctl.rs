//! `poserefer ctl`'s end: a command to a running pipeline's launcher, over the pipeline's bus
//! (a `Control` message on the namespace's control topic, answered on its reply topic), never
//! by signalling processes from outside. The launcher's end is [`crate::launch`]'s.

use std::time::{Duration, Instant};

use poserefer_runtime::erased;
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{ArgsText, command, reply};
use poserefer_runtime::{Bus, Namespace, Publish, topics};

/// A command to a launcher.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// Stop a stage and start it again with its settings.
    Restart(String),
    /// Stop a stage; the launcher does not respawn it.
    Stop(String),
    /// Start a stopped stage, with `KEY=VALUE` settings over its own.
    Start(String, Vec<String>),
    /// A stage's resolved settings.
    Settings(String),
    /// Every stage of the launcher: up, stopped, down, or an external one's presence.
    Status,
}

/// Why a command got no answer.
#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    #[error("--set {0:?}: expected key=value")]
    BadSet(String),
    #[error("the --set values are longer than a control message carries (1 KiB)")]
    TooLong,
    #[error("no launcher runs pipeline {0:?} on this host")]
    NoLauncher(String),
    #[error("the launcher did not answer within {0} s")]
    NoAnswer(f64),
    #[error(transparent)]
    Bus(#[from] poserefer_runtime::BusError),
}

/// The launcher's answer: whether it did it, and what it says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    pub ok: bool,
    pub text: String,
}

impl Request {
    fn parts(&self) -> (u32, &str, &[String]) {
        match self {
            Request::Restart(s) => (command::RESTART, s, &[]),
            Request::Stop(s) => (command::STOP, s, &[]),
            Request::Start(s, sets) => (command::START, s, sets),
            Request::Settings(s) => (command::SETTINGS, s, &[]),
            Request::Status => (command::STATUS, "", &[]),
        }
    }
}

/// Sends `request` to the launcher of pipeline `pipeline` on this host and waits up to
/// `timeout` for its answer.
pub fn send(pipeline: &str, request: &Request, timeout: Duration) -> Result<Answer, CtlError> {
    let (cmd, stage, sets) = request.parts();
    if let Some(kv) = sets.iter().find(|kv| !kv.contains('=')) {
        return Err(CtlError::BadSet(kv.clone()));
    }
    let args = sets.join("\n");
    if args.len() > ArgsText::CAPACITY {
        return Err(CtlError::TooLong);
    }
    let ns = Namespace::new(pipeline).map_err(poserefer_runtime::BusError::from)?;
    let bus = IoxBus::new(&ns, "ctl", IoxOptions::default())?;
    if !bus.alive_stages()?.iter().any(|s| s == "launcher") {
        return Err(CtlError::NoLauncher(pipeline.to_string()));
    }
    let mut inbox = Inbox::new();
    let mut replies = inbox.add_erased(
        "control-reply",
        erased::iox_subscriber_of(&bus, topics::CONTROL_REPLY)?,
        16,
    )?;
    let mut out = erased::iox_publisher_of(&bus, topics::CONTROL)?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let request_id = (u64::from(std::process::id()) << 32) | u64::from(nanos);
    out.publish_with(|c| {
        c.request_id = request_id;
        c.command = cmd;
        c.stage.set_truncated(stage);
        c.args.set_truncated(&args);
    })?;
    let deadline = Instant::now() + timeout.max(Duration::from_millis(100));
    while Instant::now() < deadline {
        while let Some(r) = replies.pop() {
            if r.request_id == request_id {
                return Ok(Answer {
                    ok: r.status == reply::OK,
                    text: r.text.as_str().to_string(),
                });
            }
        }
        inbox.wait(Duration::from_millis(100));
    }
    Err(CtlError::NoAnswer(timeout.as_secs_f64()))
}
