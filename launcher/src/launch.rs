//! `poserefer launch FILE`: starts the stages a launch file puts on this host, reaps and
//! respawns them by their restart policy, waits for and shows the external ones, prints their
//! status, obeys `poserefer ctl`, and stops them all cleanly on Ctrl-C (SIGTERM to each,
//! SIGKILL after a grace period).
//!
//! [`Plan::new`] decides everything that can be decided before a process starts (the file,
//! the host, each stage's arguments) and [`run`] checks every stage's settings
//! ([`crate::preflight`]) before it starts any. What to do when a stage exits is
//! [`crate::supervise`]'s to say; this module runs the processes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_runtime::erased;
use poserefer_runtime::inbox::{Inbox, Queue};
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{self as msg, command, reply};
use poserefer_runtime::stage::{local_host, name as stage};
use poserefer_runtime::{Namespace, Publish, shutdown, topics};

use crate::clocks;
use crate::file::{LaunchFile, StageEntry};
use crate::pinning::Pinning;
use crate::preflight::{self, ToCheck};
use crate::program::Program;
use crate::router::{self, RemoteWatch, Router};
use crate::state::StateDir;
use crate::supervise::{Change, End, Exit, Next, Policy, Presence, Role, State, Supervision};

/// `poserefer launch`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The launch file (launch/local.toml, launch/two-hosts.toml).
    pub file: PathBuf,
    /// This host's name in the file (default: the machine's host name).
    #[arg(long)]
    pub host: Option<String>,
    /// The pipeline's namespace (default: the file's `pipeline`).
    #[arg(long)]
    pub pipeline: Option<String>,
    /// The dataset the replays read.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The model bundle the pathways and fusion serve.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// The configuration to run (the text-encoder's; fusion follows it).
    #[arg(long)]
    pub config: Option<String>,
    /// Replay speed: 1 = real time, 0 = as fast as the stages take it.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Stop everything once every reference has its decision.
    #[arg(long)]
    pub until_done: bool,
    /// Where the scorer writes every decision (JSON lines).
    #[arg(long)]
    pub decisions_out: Option<PathBuf>,
    /// Write each stage's log (stderr) to DIR/<stage>.log instead of this terminal.
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 2.0)]
    pub status_period: f64,
    /// A stage's setting, `STAGE.KEY=VALUE` (e.g. `pose-replay.recordings=1`), repeatable.
    /// speech-replay's `recordings`, `start_recording`, `start_reference` and `motion` go to
    /// the scorer too: it decides what "every reference" means by what speech-replay sends.
    #[arg(long = "set", value_name = "STAGE.KEY=VALUE")]
    pub set: Vec<String>,
    /// Where the stages keep what a respawned one resumes from (the replays' positions,
    /// fusion's decided references). Default: a new directory under the system's temporary
    /// directory, removed when the launch ends; a named one is kept, and a later launch on it
    /// resumes where this one stopped.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Record every topic to this MCAP file (Foxglove opens it; `poserefer replay` replays
    /// it): the recorder stage, added on this host when the file places none.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve the live view (Foxglove's WebSocket) on HOST:PORT, from the recorder stage
    /// (added as for `--record`).
    #[arg(long, value_name = "HOST:PORT")]
    pub live: Option<String>,
}

impl Args {
    /// The flags of a launch of `file` with everything else left to the file and the stages.
    pub fn of(file: impl Into<PathBuf>) -> Self {
        Self {
            file: file.into(),
            host: None,
            pipeline: None,
            data: None,
            bundle: None,
            config: None,
            speed: None,
            until_done: false,
            decisions_out: None,
            log_dir: None,
            status_period: 2.0,
            set: Vec::new(),
            state_dir: None,
            record: None,
            live: None,
        }
    }

    fn realtime(&self) -> bool {
        self.speed.is_some_and(|s| s > 0.0)
    }

    /// A batch run: the replays as fast as the stages take them (`--speed 0`).
    fn batch(&self) -> bool {
        self.speed == Some(0.0)
    }
}

/// The file-creation mask of a pipeline: everything its processes create (iceoryx2's shared
/// memory and its directories, the state and log files) is the launching user's only.
pub const PIPELINE_UMASK: libc::mode_t = 0o077;

/// speech-replay's settings that say which references it sends: the scorer takes them too.
const SELECTION_KEYS: [&str; 4] = ["recordings", "start_recording", "start_reference", "motion"];

/// How long a running stage may go without a heartbeat before the launcher says it is
/// unresponsive (in real time only; a stage held back at full speed is not hung). The same
/// as fusion's `absent_after_ms`.
const UNRESPONSIVE_AFTER: Duration = Duration::from_millis(200);

/// How long a stage the launcher stops has to exit before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// How often the launcher looks for its external stages' nodes.
const LOOK_EVERY: Duration = Duration::from_millis(250);

/// How a planned stage runs.
#[derive(Debug, Clone)]
pub enum How {
    /// Started and supervised by this launcher, with these arguments (after `stage NAME`).
    Started { args: Vec<String>, pinning: Pinning },
    /// External, on this host: seen on iceoryx2.
    Watched,
    /// External, on a host reached through this host's router: seen on Zenoh.
    WatchedRemote,
}

/// One stage of the launch, as planned.
#[derive(Debug, Clone)]
pub struct Planned {
    pub entry: StageEntry,
    pub how: How,
}

/// What a launch does, decided before it does anything.
#[derive(Debug)]
pub struct Plan {
    pub file: LaunchFile,
    pub host: String,
    pub pipeline: String,
    pub ns: Namespace,
    /// Where the stages keep their state (not made yet).
    pub state: StateDir,
    /// The stages this host's launcher starts or waits for, in the file's order.
    pub stages: Vec<Planned>,
}

impl Plan {
    /// Reads and checks the file and the flags; each stage's arguments. Nothing is started,
    /// nothing is made.
    pub fn new(a: &Args) -> anyhow::Result<Self> {
        let mut file = LaunchFile::read(&a.file)?;
        if (a.record.is_some() || a.live.is_some())
            && !file.stages.iter().any(|s| s.name == stage::RECORDER)
        {
            // First, as consumers go: the replays then wait for it too.
            file.stages.insert(0, StageEntry::named(stage::RECORDER));
        }
        let host = a.host.clone().unwrap_or_else(local_host);
        if !file.hosts.is_empty() && !file.hosts.contains_key(&host) {
            anyhow::bail!(
                "host {host:?} is not in the launch file's [hosts] ({}); say which with --host",
                file.hosts.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        }
        if let Some(via) = file.via(&host) {
            anyhow::bail!(
                "host {host:?} runs no launcher: its stages are external, and connect to the \
                 router of {via:?}, whose launcher waits for them"
            );
        }
        let external = |name: &str| file.stages.iter().any(|s| s.name == name && s.external);
        for kv in &a.set {
            let st = kv
                .split_once('.')
                .filter(|(st, rest)| stage::ALL.contains(st) && rest.contains('='))
                .map(|(st, _)| st);
            let Some(st) = st else {
                anyhow::bail!(
                    "--set {kv:?}: expected STAGE.KEY=VALUE with STAGE one of {}",
                    stage::ALL.join(", ")
                );
            };
            if external(st) {
                anyhow::bail!(
                    "--set {kv:?}: {st} is external: the launcher does not start it, so its \
                     settings are its own (the scorer's selection keys, `scorer.recordings` \
                     and the like, say what it waits for)"
                );
            }
        }
        let pipeline = a.pipeline.clone().unwrap_or_else(|| file.pipeline.clone());
        let ns = Namespace::new(&pipeline).with_context(|| format!("pipeline {pipeline:?}"))?;
        let state = StateDir::plan(a.state_dir.clone(), &pipeline);
        let stages = planned(&file, a, &host, &pipeline, state.path())?;
        Ok(Self {
            file,
            host,
            pipeline,
            ns,
            state,
            stages,
        })
    }

    /// Checks the settings of every stage it starts, before starting any.
    pub fn check_settings(&self, program: &Program) -> Result<(), preflight::PreflightError> {
        let started: Vec<ToCheck<'_>> = self
            .stages
            .iter()
            .filter_map(|p| match &p.how {
                How::Started { args, .. } => Some(ToCheck {
                    stage: &p.entry.name,
                    args,
                }),
                _ => None,
            })
            .collect();
        preflight::check(program, &started)
    }

    /// This host's router, when the file spans hosts.
    fn open_router(&self) -> anyhow::Result<Option<Router>> {
        match (self.file.endpoint(&self.host), self.file.hosts.len() > 1) {
            (Some(listen), true) => Ok(Some(router::open(
                &self.ns, &self.host, listen, &self.file,
            )?)),
            _ => Ok(None),
        }
    }
}

/// The launch's own flags, as each stage's flags.
fn stage_flags(name: &str, a: &Args, state_dir: &Path) -> Vec<String> {
    let mut v = Vec::new();
    let mut put = |flag: &str, val: String| {
        v.push(flag.to_string());
        v.push(val);
    };
    match name {
        stage::POSE_REPLAY | stage::SPEECH_REPLAY => {
            if let Some(d) = &a.data {
                put("--data", d.display().to_string());
            }
            if let Some(s) = a.speed {
                put("--speed", s.to_string());
            }
            put("--state-dir", state_dir.display().to_string());
        }
        stage::AFFORDANCE | stage::TEXT_ENCODER | stage::FUSION => {
            if let Some(b) = &a.bundle {
                put("--bundle", b.display().to_string());
            }
            if name != stage::AFFORDANCE
                && let Some(c) = &a.config
            {
                put("--config", c.clone());
            }
            if name == stage::FUSION {
                put("--state-dir", state_dir.display().to_string());
                if a.realtime() {
                    v.push("--realtime".into());
                }
            }
        }
        stage::RECORDER => {
            if let Some(p) = &a.record {
                put("--out", p.display().to_string());
            }
            if let Some(l) = &a.live {
                put("--live", l.clone());
            }
        }
        stage::SCORER => {
            if let Some(p) = &a.decisions_out {
                put("--decisions-out", p.display().to_string());
            }
            if let Some(d) = &a.data {
                put("--data", d.display().to_string());
            }
            for kv in &a.set {
                if let Some(rest) = kv.strip_prefix("speech-replay.")
                    && SELECTION_KEYS
                        .iter()
                        .any(|k| rest.starts_with(&format!("{k}=")))
                {
                    v.push("--set".into());
                    v.push(rest.to_string());
                }
            }
            if a.until_done {
                v.push("--exit-when-done".into());
            }
        }
        _ => {}
    }
    v
}

/// The stages the launch file puts on this host (or reaches through its router), each with
/// its arguments.
fn planned(
    file: &LaunchFile,
    a: &Args,
    host: &str,
    pipeline: &str,
    state_dir: &Path,
) -> anyhow::Result<Vec<Planned>> {
    // Where every stage runs, for the stages' transport choices.
    let place: Vec<String> = file
        .stages
        .iter()
        .map(|s| format!("{}={}", s.name, s.host.as_deref().unwrap_or(host)))
        .collect();
    let mine: Vec<&StageEntry> = file.served_by(host).collect();
    if mine.is_empty() {
        anyhow::bail!("the launch file puts no stage on host {host:?}");
    }
    if a.until_done
        && !mine
            .iter()
            .any(|s| s.name == stage::SCORER && !s.external && s.is_on(host))
    {
        anyhow::bail!(
            "--until-done needs the scorer on this host, started by this launcher (it says when \
             every reference is decided), and the launch file puts it elsewhere, nowhere, or \
             makes it external"
        );
    }
    let zenoh = file.endpoint(host).map(String::from);
    mine.iter()
        .map(|e| {
            if e.external {
                let how = if e.is_on(host) {
                    How::Watched
                } else {
                    How::WatchedRemote
                };
                return Ok(Planned {
                    entry: (*e).clone(),
                    how,
                });
            }
            let pinning =
                Pinning::of(e).with_context(|| format!("launch file {}", a.file.display()))?;
            let mut args = vec![
                "--pipeline".to_string(),
                pipeline.to_string(),
                "--host".into(),
                host.to_string(),
            ];
            for p in &place {
                args.push("--place".into());
                args.push(p.clone());
            }
            if let Some(z) = &zenoh {
                args.push("--zenoh-connect".into());
                args.push(z.replacen("0.0.0.0", "127.0.0.1", 1));
            }
            if let (Some(t), Some(_)) = (&file.tls_dir, &zenoh) {
                args.push("--tls-dir".into());
                args.push(t.display().to_string());
            }
            args.extend(stage_flags(&e.name, a, state_dir));
            args.extend(e.args.iter().cloned());
            for kv in &a.set {
                if let Some(rest) = kv.strip_prefix(&format!("{}.", e.name)) {
                    args.push("--set".into());
                    args.push(rest.to_string());
                }
            }
            Ok(Planned {
                entry: (*e).clone(),
                how: How::Started { args, pinning },
            })
        })
        .collect()
}

/// Runs the launch: `program` runs the stages. The launch's exit code: success when it was
/// stopped (Ctrl-C) or the run completed, failure when a stage ended it.
pub fn run(a: Args, program: &Program) -> anyhow::Result<ExitCode> {
    shutdown::install().context("installing the signal handlers")?;
    // SAFETY: umask only sets this process's file-creation mask (inherited by the stages); it
    // cannot fail and touches no memory.
    unsafe { libc::umask(PIPELINE_UMASK) };
    let plan = Plan::new(&a)?;
    plan.check_settings(program)?;
    plan.state.create()?;
    if let Some(dir) = &a.log_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let router = plan.open_router()?;
    let remote: Vec<String> = plan
        .stages
        .iter()
        .filter(|p| matches!(p.how, How::WatchedRemote))
        .map(|p| p.entry.name.clone())
        .collect();
    // Every stage of another host, by its host: their heartbeats give that host's clock.
    let elsewhere: BTreeMap<String, String> = plan
        .file
        .stages
        .iter()
        .filter_map(|s| {
            let h = s.host.as_deref().filter(|h| *h != plan.host)?;
            Some((s.name.clone(), h.to_string()))
        })
        .collect();
    let remote = match &router {
        Some(r) if !remote.is_empty() || !elsewhere.is_empty() => {
            Some(r.watch(&plan.ns, &remote, elsewhere)?)
        }
        _ => None,
    };
    let bus = IoxBus::new(&plan.ns, "launcher", IoxOptions::default())?;
    let mut inbox = Inbox::new();
    let now = Instant::now();
    let mut l = Launcher {
        metrics_in: inbox.add_erased(
            "metrics",
            erased::iox_subscriber_of(&bus, topics::METRICS)?,
            256,
        )?,
        health_in: inbox.add_erased(
            "health",
            erased::iox_subscriber_of(&bus, topics::HEALTH)?,
            256,
        )?,
        control_in: inbox.add_erased(
            "control",
            erased::iox_subscriber_of(&bus, topics::CONTROL)?,
            16,
        )?,
        replies: erased::iox_publisher_of(&bus, topics::CONTROL_REPLY)?,
        events: erased::iox_publisher_of(&bus, topics::HEALTH)?,
        traffic: BTreeMap::new(),
        realtime: a.realtime(),
        batch: a.batch(),
        state_dir: plan.state.path().to_path_buf(),
        stages: members(&plan, &a, now),
        program,
        log_dir: a.log_dir.clone(),
        bus: &bus,
        remote,
        clocks_said: BTreeMap::new(),
        next_look: now,
    };
    eprintln!(
        "launch: pipeline {} on host {}: {}",
        plan.pipeline,
        plan.host,
        l.stages
            .iter()
            .map(|s| match s.run {
                Run::Started(_) => s.entry.name.clone(),
                Run::Watched { .. } => format!("{} (external)", s.entry.name),
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    let period = Duration::from_secs_f64(a.status_period.max(0.2));
    let outcome = l.supervise(&mut inbox, period);
    l.stop_everything();
    l.tell_clocks(Instant::now());
    l.remote = None;
    drop(router);
    eprintln!("launch: {}", status_line(&l.stages, &l.traffic));
    // Every stage is down; what is left is this process's own teardown (its ports, its
    // reader threads, its node, the state directory). Once (in CI) a launch did not exit
    // after this point; should it hang, the launch still ends, and says in which step.
    let step = Arc::new(AtomicUsize::new(0));
    teardown_watchdog(Arc::clone(&step), outcome == ExitCode::SUCCESS);
    drop(l);
    step.store(1, Ordering::SeqCst);
    drop(inbox);
    step.store(2, Ordering::SeqCst);
    drop(bus);
    step.store(3, Ordering::SeqCst);
    drop(plan);
    step.store(4, Ordering::SeqCst);
    Ok(outcome)
}

/// The plan's stages as the launcher keeps them, each started ones due at `now`.
fn members(plan: &Plan, a: &Args, now: Instant) -> Vec<Member> {
    plan.stages
        .iter()
        .map(|p| {
            let run = match &p.how {
                How::Started { args, pinning } => {
                    let role = Role {
                        until_done: a.until_done,
                        says_done: p.entry.name == stage::SCORER,
                    };
                    Run::Started(Box::new(Started {
                        args: args.clone(),
                        pinning: *pinning,
                        overrides: Vec::new(),
                        child: None,
                        sup: Supervision::new(Policy::of(&plan.file.defaults, &p.entry), role, now),
                        last_exit: None,
                        heard: None,
                        unresponsive: false,
                    }))
                }
                How::Watched => Run::Watched {
                    presence: Presence::new(),
                    remote: false,
                },
                How::WatchedRemote => Run::Watched {
                    presence: Presence::new(),
                    remote: true,
                },
            };
            Member {
                entry: p.entry.clone(),
                run,
            }
        })
        .collect()
}

/// How long the launcher's own teardown may take before [`teardown_watchdog`] ends it.
const TEARDOWN_LIMIT: Duration = Duration::from_secs(20);

/// Ends the process if its teardown (step `step` of [`TEARDOWN_STEPS`]) takes longer than
/// [`TEARDOWN_LIMIT`], naming the step: every stage is already down, so nothing is lost, and a
/// lab's script waiting on the launch is not held for ever.
fn teardown_watchdog(step: Arc<AtomicUsize>, success: bool) {
    let spawned = std::thread::Builder::new()
        .name("teardown-watchdog".into())
        .spawn(move || {
            std::thread::sleep(TEARDOWN_LIMIT);
            let at = TEARDOWN_STEPS
                .get(step.load(Ordering::SeqCst))
                .copied()
                .unwrap_or("exiting");
            eprintln!(
                "launch: the launcher's own teardown hung for {} s while {at}; exiting (every stage was already down)",
                TEARDOWN_LIMIT.as_secs()
            );
            std::process::exit(if success { 0 } else { 1 });
        });
    if let Err(e) = spawned {
        eprintln!("launch: no teardown watchdog ({e})");
    }
}

const TEARDOWN_STEPS: [&str; 5] = [
    "dropping its ports",
    "joining its reader threads",
    "dropping its iceoryx2 node",
    "removing the state directory",
    "exiting",
];

/// One stage under the launcher.
#[derive(Debug)]
struct Member {
    entry: StageEntry,
    run: Run,
}

#[derive(Debug)]
enum Run {
    Started(Box<Started>),
    /// External: not started, watched.
    Watched {
        presence: Presence,
        remote: bool,
    },
}

/// A stage the launcher starts: its process and its supervision.
#[derive(Debug)]
struct Started {
    args: Vec<String>,
    pinning: Pinning,
    /// `--set` overrides from `ctl start`, kept for its respawns.
    overrides: Vec<String>,
    child: Option<Child>,
    sup: Supervision,
    last_exit: Option<String>,
    /// Its last heartbeat (from its current process).
    heard: Option<Instant>,
    /// Said to be unresponsive (no heartbeat for [`UNRESPONSIVE_AFTER`]).
    unresponsive: bool,
}

impl Started {
    fn spawn(
        &mut self,
        entry: &StageEntry,
        program: &Program,
        log_dir: Option<&Path>,
    ) -> anyhow::Result<()> {
        let mut cmd = program.stage(&entry.name);
        cmd.args(&self.args);
        for kv in &self.overrides {
            cmd.arg("--set").arg(kv);
        }
        cmd.stdin(Stdio::null());
        let pinning = self.pinning;
        // A stage dies with its launcher, even a killed one: no orphan keeps the namespace.
        // SAFETY: prctl, sched_setaffinity and setpriority are async-signal-safe; nothing
        // else runs between fork and exec.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || {
                nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
                    .map_err(std::io::Error::from)?;
                pinning.apply()
            });
        }
        if let Some(dir) = log_dir {
            let path = dir.join(format!("{}.log", entry.name));
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .with_context(|| format!("opening {}", path.display()))?;
            cmd.stderr(f);
        }
        let child = cmd.spawn().with_context(|| {
            let placed = Pinning::describe(entry);
            if placed.is_empty() {
                format!("starting {}", entry.name)
            } else {
                format!("starting {} ({placed})", entry.name)
            }
        })?;
        tracing::info!(stage = %entry.name, pid = child.id(), "started");
        self.child = Some(child);
        self.sup.started();
        Ok(())
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Sends SIGTERM to the running process, if any (reaped by [`stop_all`]).
    fn terminate(&self) {
        if let Some(child) = &self.child {
            let pid = nix::unistd::Pid::from_raw(child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        }
    }

    /// "up", "stopped" or "down".
    fn state(&self) -> &'static str {
        if self.child.is_some() {
            "up"
        } else if self.sup.state() == State::Held {
            "stopped"
        } else {
            "down"
        }
    }
}

/// Stops every started stage of `stages` at once: SIGTERM to all, then each reaped as it
/// exits, SIGKILL to what is left after `grace`. All together, so the launch ends after its
/// slowest stage, not after the sum of their exits.
fn stop_all<'a>(stages: impl IntoIterator<Item = &'a mut Started>, grace: Duration) {
    let mut stages: Vec<&mut Started> = stages.into_iter().collect();
    for s in &stages {
        s.terminate();
    }
    let start = Instant::now();
    loop {
        let mut running = false;
        for s in stages.iter_mut() {
            let Some(child) = s.child.as_mut() else {
                continue;
            };
            match child.try_wait() {
                Ok(Some(st)) => {
                    s.last_exit = Some(st.to_string());
                    s.child = None;
                }
                Ok(None) if start.elapsed() < grace => running = true,
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    s.last_exit = Some("killed".into());
                    s.child = None;
                }
            }
        }
        if !running {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// What each stage reported last on the metrics topic.
#[derive(Debug, Default, Clone)]
struct Traffic {
    out: u64,
    at: Option<Instant>,
    rate: f64,
}

/// The launcher's loop state: its stages and what it hears on the bus.
struct Launcher<'a> {
    stages: Vec<Member>,
    program: &'a Program,
    log_dir: Option<PathBuf>,
    realtime: bool,
    /// A batch run (speed 0): a failed stage restarts the run with it
    /// ([`crate::supervise::restarts_the_run`]).
    batch: bool,
    /// The run's state directory (fusion's logs, the replays' positions).
    state_dir: PathBuf,
    metrics_in: Queue<msg::StageMetrics>,
    health_in: Queue<msg::StageHealth>,
    control_in: Queue<msg::Control>,
    replies: erased::Publisher<msg::ControlReply>,
    /// What the launcher does and notices (a stage started, exited, unresponsive, an
    /// external one came or went), as health messages of the stage `launcher`: `poserefer
    /// faults` times recovery by them.
    events: erased::Publisher<msg::StageHealth>,
    traffic: BTreeMap<String, Traffic>,
    /// The launcher's node: it lists the nodes of the namespace (external stages' presence).
    bus: &'a IoxBus,
    /// The router's view of the external stages of the hosts reached through it, and of the
    /// other hosts' clocks.
    remote: Option<RemoteWatch>,
    /// What was last said of each other host's clock: whether it was past the bound.
    clocks_said: BTreeMap<String, bool>,
    next_look: Instant,
}

impl Launcher<'_> {
    /// Runs the stages until the launch ends: its exit code.
    fn supervise(&mut self, inbox: &mut Inbox, period: Duration) -> ExitCode {
        let mut last_status = Instant::now();
        loop {
            if shutdown::requested() {
                return ExitCode::SUCCESS;
            }
            if let Err(e) = self.start_due(Instant::now()) {
                eprintln!("launch: {e:#}");
                return ExitCode::FAILURE;
            }
            if let Some(end) = self.reap(Instant::now()) {
                // A last look, whenever the previous one was: an external stage that came
                // since is said before the run ends (a short batch run can end within one
                // look's period, and it then ended with its source still "waiting").
                self.next_look = Instant::now();
                self.look_for_externals(Instant::now());
                return end;
            }
            self.take_metrics();
            self.watch(Instant::now());
            self.look_for_externals(Instant::now());
            self.answer_control();
            if last_status.elapsed() >= period {
                last_status = Instant::now();
                eprintln!("launch: {}", status_line(&self.stages, &self.traffic));
                self.tell_clocks(Instant::now());
            }
            inbox.wait(Duration::from_millis(50));
        }
    }

    /// Says a host's clock when it is first measured, and again when it crosses
    /// [`clocks::SKEW_WARN`] either way.
    fn tell_clocks(&mut self, now: Instant) {
        let Some(w) = &self.remote else { return };
        for line in clocks::news(&w.clock_offsets(now), &mut self.clocks_said) {
            eprintln!("launch: {line}");
        }
    }

    fn say(&mut self, text: &str) {
        let _ = self.events.publish_with(|h| {
            h.header.event_time_ns = crate::clocks::wall_clock_ns();
            h.stage = poserefer_runtime::stage::short("launcher");
            h.state = msg::health::RUNNING;
            h.pid = std::process::id();
            h.status.set_truncated(text);
        });
    }

    fn started_mut(&mut self) -> impl Iterator<Item = (&StageEntry, &mut Started)> {
        self.stages.iter_mut().filter_map(|m| match &mut m.run {
            Run::Started(s) => Some((&m.entry, &mut **s)),
            Run::Watched { .. } => None,
        })
    }

    /// Starts what is due.
    fn start_due(&mut self, now: Instant) -> anyhow::Result<()> {
        let (program, log_dir) = (self.program, self.log_dir.clone());
        let mut said = Vec::new();
        for (entry, s) in self.started_mut() {
            if s.child.is_none() && s.sup.is_due(now) {
                s.spawn(entry, program, log_dir.as_deref())?;
                said.push(format!("started {} pid {}", entry.name, s.pid()));
            }
        }
        for t in said {
            self.say(&t);
        }
        Ok(())
    }

    /// Reaps what exited and does what the supervision says; the launch's end, if it ends.
    fn reap(&mut self, now: Instant) -> Option<ExitCode> {
        let mut said = Vec::new();
        let mut end = None;
        let mut whole_run = None;
        let batch = self.batch;
        for (entry, s) in self.started_mut() {
            let Some(child) = s.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            s.child = None;
            s.heard = None;
            s.unresponsive = false;
            s.last_exit = Some(status.to_string());
            let name = &entry.name;
            said.push(format!("{name} exited ({status})"));
            let next = s.sup.exited(Exit::of(&status), now);
            if next != Next::End(End::Done) {
                eprintln!("launch: {name} exited ({status})");
            }
            match next {
                Next::Restart { backoff, at } => {
                    eprintln!(
                        "launch: restarting {name} in {:.1} s",
                        backoff.as_secs_f64()
                    );
                    if crate::supervise::restarts_the_run(batch, name) {
                        whole_run = Some((name.clone(), at));
                    }
                }
                Next::Hold => {}
                Next::Refuse => eprintln!(
                    "launch: {name} refused its settings (exit code {}): not restarted; \
                     `poserefer ctl start {name} --set KEY=VALUE` starts it with others",
                    crate::supervise::EXIT_CONFIG
                ),
                Next::End(e) => {
                    eprintln!("launch: {}", end_line(name, e));
                    end = Some(if e.success() {
                        ExitCode::SUCCESS
                    } else {
                        ExitCode::FAILURE
                    });
                    break;
                }
            }
        }
        for t in said {
            self.say(&t);
        }
        if end.is_none()
            && let Some((failed, at)) = whole_run
        {
            self.restart_with(&failed, at);
        }
        end
    }

    /// A batch run's restart after `failed` failed: every other running stage of the run (not
    /// the scorer or the recorder) stopped now and due again with it at `at`. The replays then
    /// go back to the first recording fusion has not decided whole; after a failed scorer,
    /// fusion's logs are removed first, and the run starts over.
    fn restart_with(&mut self, failed: &str, at: Instant) {
        let mut names = Vec::new();
        let mut others = Vec::new();
        for (entry, s) in self.started_mut() {
            if entry.name != failed
                && crate::supervise::restarted_with_the_run(&entry.name)
                && s.child.is_some()
            {
                names.push(entry.name.clone());
                others.push(s);
            }
        }
        stop_all(others.iter_mut().map(|s| &mut **s), STOP_GRACE);
        for s in others {
            s.heard = None;
            s.unresponsive = false;
            s.sup.restart_with(at);
        }
        let mut over = "";
        if crate::supervise::forgets_what_fusion_decided(failed) {
            use poserefer_runtime::resume::{FUSION_DECIDED_FILE, RecordingsDone};
            for f in [FUSION_DECIDED_FILE, RecordingsDone::FILE] {
                let path = self.state_dir.join(f);
                if let Err(e) = std::fs::remove_file(&path)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    eprintln!("launch: could not remove {}: {e}", path.display());
                }
            }
            over = " from the first recording";
        }
        let text = format!(
            "batch run: {failed} failed; restarting {} with it{over}",
            names.join(", ")
        );
        eprintln!("launch: {text}");
        self.say(&text);
    }

    fn take_metrics(&mut self) {
        while let Some(m) = self.metrics_in.pop() {
            let e = self
                .traffic
                .entry(m.stage.as_str().to_string())
                .or_default();
            let now = Instant::now();
            if let Some(t) = e.at {
                let dt = now.duration_since(t).as_secs_f64();
                if dt > 0.0 {
                    e.rate = m.messages_out.saturating_sub(e.out) as f64 / dt;
                }
            }
            e.out = m.messages_out;
            e.at = Some(now);
        }
    }

    /// Heartbeats: an external stage's count as its presence; in real time, says when a
    /// running stage stops sending them (hung: SIGSTOP, a deadlock) and when it starts again.
    /// It does not kill it.
    fn watch(&mut self, now: Instant) {
        while let Some(h) = self.health_in.pop() {
            let pid = h.pid;
            for m in self.stages.iter_mut() {
                if m.entry.name != h.stage.as_str() {
                    continue;
                }
                match &mut m.run {
                    Run::Started(s) if s.child.as_ref().map(Child::id) == Some(pid) => {
                        s.heard = Some(now);
                    }
                    Run::Watched {
                        presence,
                        remote: false,
                    } => presence.heard(pid, now),
                    _ => {}
                }
            }
        }
        if !self.realtime {
            return;
        }
        let mut said = Vec::new();
        for (entry, s) in self.started_mut() {
            if s.child.is_none() {
                continue;
            }
            let Some(t) = s.heard else { continue };
            let silent = now.duration_since(t) > UNRESPONSIVE_AFTER;
            if silent != s.unresponsive {
                s.unresponsive = silent;
                let what = if silent {
                    "unresponsive"
                } else {
                    "responsive again"
                };
                eprintln!("launch: {} {what}", entry.name);
                said.push(format!("{} {what}", entry.name));
            }
        }
        for t in said {
            self.say(&t);
        }
    }

    /// The external stages' presence: their nodes (on this host) or liveliness tokens and
    /// heartbeats over Zenoh (on a host reached through this host's router); says when one
    /// comes or goes.
    fn look_for_externals(&mut self, now: Instant) {
        if now < self.next_look {
            return;
        }
        self.next_look = now + LOOK_EVERY;
        let local = self
            .stages
            .iter()
            .any(|m| matches!(m.run, Run::Watched { remote: false, .. }));
        let nodes: Vec<String> = if local {
            match self.bus.stages() {
                Ok(all) => all
                    .into_iter()
                    .filter_map(|(s, alive)| alive.then_some(s))
                    .collect(),
                Err(e) => {
                    tracing::warn!(%e, "listing the namespace's nodes");
                    return;
                }
            }
        } else {
            Vec::new()
        };
        let mut said = Vec::new();
        for m in self.stages.iter_mut() {
            let Run::Watched { presence, remote } = &mut m.run else {
                continue;
            };
            let name = &m.entry.name;
            if *remote {
                let Some(w) = &self.remote else { continue };
                presence.set_alive(w.is_alive(name));
                if let Some((pid, at)) = w.last_heard(name) {
                    presence.heard(pid, at);
                }
            } else {
                presence.set_alive(nodes.iter().any(|n| n == name));
            }
            if let Some(change) = presence.update(now) {
                let what = match change {
                    Change::Came => "came".to_string(),
                    Change::Went => "went".to_string(),
                    Change::CameAgain => {
                        format!("came again (process {}: a new one)", presence.pid())
                    }
                };
                eprintln!("launch: {name} (external) {what}");
                said.push(format!("{name} (external) {what}"));
            }
        }
        for t in said {
            self.say(&t);
        }
    }

    fn answer_control(&mut self) {
        while let Some(c) = self.control_in.pop() {
            let (status, text) = self.control(&c);
            let id = c.request_id;
            if let Err(e) = self.replies.publish_with(|r| {
                r.request_id = id;
                r.status = status;
                r.text.set_truncated(&text);
            }) {
                eprintln!("launch: replying to ctl: {e}");
            }
        }
    }

    /// Applies one `ctl` command; the reply's status and text.
    fn control(&mut self, c: &msg::Control) -> (u32, String) {
        if c.command == command::STATUS {
            let clocks = self
                .remote
                .as_ref()
                .map(|w| w.clock_offsets(Instant::now()))
                .unwrap_or_default();
            return (reply::OK, ctl_status(&self.stages, &clocks));
        }
        let name = c.stage.as_str();
        let names = self
            .stages
            .iter()
            .map(|s| s.entry.name.as_str())
            .collect::<Vec<_>>()
            .join(", ");
        let (program, log_dir) = (self.program, self.log_dir.clone());
        let Some(m) = self.stages.iter_mut().find(|s| s.entry.name == name) else {
            return (
                reply::ERROR,
                format!("no stage {name:?} under this launcher (it runs: {names})"),
            );
        };
        let Run::Started(s) = &mut m.run else {
            return (
                reply::ERROR,
                format!(
                    "{name} is external: this launcher does not start, stop or configure it \
                     (it only waits for it)"
                ),
            );
        };
        let sets: Vec<String> = c
            .args
            .as_str()
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect();
        let settings = |s: &Started, sets: &[String]| {
            let mut all = s.overrides.clone();
            all.extend(sets.iter().cloned());
            preflight::print_settings(program, name, &s.args, &all)
        };
        match c.command {
            command::STOP => {
                s.sup.hold();
                stop_all([&mut **s], STOP_GRACE);
                (reply::OK, format!("stopped {name}"))
            }
            command::RESTART | command::START => {
                if c.command == command::START && s.child.is_some() {
                    return (
                        reply::ERROR,
                        format!("{name} is running: stop it first, or restart it"),
                    );
                }
                if c.command == command::START {
                    // Check the settings before stopping anything: a bad key is an error here.
                    if let Err(e) = settings(s, &sets) {
                        return (reply::ERROR, e);
                    }
                    s.overrides = sets;
                }
                stop_all([&mut **s], STOP_GRACE);
                s.sup.start_now(Instant::now());
                match s.spawn(&m.entry, program, log_dir.as_deref()) {
                    Ok(()) => (
                        reply::OK,
                        format!(
                            "started {name} (pid {}){}",
                            s.pid(),
                            if s.overrides.is_empty() {
                                String::new()
                            } else {
                                format!(" with {}", s.overrides.join(", "))
                            }
                        ),
                    ),
                    Err(e) => (reply::ERROR, format!("{e:#}")),
                }
            }
            command::SETTINGS => match settings(s, &sets) {
                Ok(t) => (reply::OK, t),
                Err(e) => (reply::ERROR, e),
            },
            other => (reply::ERROR, format!("unknown command {other}")),
        }
    }

    /// Stops every stage it started: the recorder last, so that it records the others' last
    /// words (their final metrics and "stopping" health) and then finishes its file.
    fn stop_everything(&mut self) {
        let (recorders, others): (Vec<_>, Vec<_>) = self
            .started_mut()
            .partition(|(e, _)| e.name == stage::RECORDER);
        stop_all(others.into_iter().map(|(_, s)| s), STOP_GRACE);
        stop_all(
            recorders.into_iter().map(|(_, s)| s),
            Duration::from_secs(10),
        );
    }
}

/// The line that says why a stage ended the launch.
fn end_line(name: &str, end: End) -> String {
    match end {
        End::Done => "every reference has its decision; stopping".into(),
        End::GaveUp { failures } => {
            format!("{name} failed {failures} times in a row; stopping the pipeline")
        }
        End::Refused => format!(
            "{name} refused its settings (exit code {}); stopping the pipeline",
            crate::supervise::EXIT_CONFIG
        ),
        End::Stranded { policy } => format!(
            "{name} failed and its restart policy ({policy:?}) does not restart it; stopping \
             the pipeline"
        ),
    }
}

/// A stage's state word(s) in the status line and `ctl status`.
fn state_of(m: &Member) -> String {
    match &m.run {
        Run::Started(s) => s.state().to_string(),
        Run::Watched { presence, .. } => format!("external {}", presence.seen().as_str()),
    }
}

/// The status line: each stage's state, messages out and rate; the decisions so far.
fn status_line(stages: &[Member], traffic: &BTreeMap<String, Traffic>) -> String {
    let mut parts: Vec<String> = stages
        .iter()
        .map(|m| {
            let t = traffic.get(&m.entry.name).cloned().unwrap_or_default();
            format!(
                "{} {} ({} out, {:.0}/s)",
                m.entry.name,
                state_of(m),
                t.out,
                t.rate
            )
        })
        .collect();
    if let Some(f) = traffic.get(stage::FUSION) {
        parts.push(format!("decisions {}", f.out));
    }
    parts.join(" | ")
}

/// `ctl status`: a line per stage, then one per other host whose clock was measured.
fn ctl_status(stages: &[Member], clocks: &BTreeMap<String, clocks::Offset>) -> String {
    let hosts = clocks.iter().map(|(host, o)| o.describe(host));
    stages
        .iter()
        .map(|m| match &m.run {
            Run::Started(s) => format!(
                "{} {} (pid {}, started {} times{})",
                m.entry.name,
                state_of(m),
                s.pid(),
                s.sup.starts(),
                s.last_exit
                    .as_ref()
                    .map(|e| format!(", last exit: {e}"))
                    .unwrap_or_default()
            ),
            Run::Watched { presence, .. } => format!(
                "{} {} (pid {}, came {} times)",
                m.entry.name,
                state_of(m),
                presence.pid(),
                presence.came()
            ),
        })
        .chain(hosts)
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A launch file of `text`, in a directory removed when the guard drops.
    fn file(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("launch.toml");
        std::fs::write(&p, text).unwrap();
        (dir, p)
    }

    const LOCAL: &str = r#"
        pipeline = "lab"
        [[stages]]
        name = "scorer"
        [[stages]]
        name = "fusion"
        [[stages]]
        name = "pose-replay"
        external = true
    "#;

    #[test]
    fn an_external_stage_is_planned_without_arguments_and_placed_for_the_others() {
        let (_dir, path) = file(LOCAL);
        let mut a = Args::of(path);
        a.host = Some("here".into());
        a.until_done = true;
        let plan = Plan::new(&a).unwrap();
        assert_eq!(plan.stages.len(), 3);
        assert!(matches!(plan.stages[2].how, How::Watched));
        let How::Started { args, .. } = &plan.stages[1].how else {
            panic!("fusion is started");
        };
        let joined = args.join(" ");
        assert!(
            joined.contains("--place pose-replay=here") && joined.contains("--pipeline lab"),
            "{joined}"
        );
        // What the launcher shows of it before it comes.
        let now = Instant::now();
        let stages = members(&plan, &a, now);
        let line = status_line(&stages, &BTreeMap::new());
        assert!(
            line.contains("pose-replay external waiting (0 out, 0/s)")
                && line.contains("fusion down"),
            "{line}"
        );
        let status = ctl_status(&stages, &BTreeMap::new());
        assert!(
            status.contains("pose-replay external waiting (pid 0, came 0 times)"),
            "{status}"
        );
        assert!(!status.contains("clock"), "{status}");
        // With another host's clock measured (issue 28): a line of its own, warned past 10 ms.
        let ahead = |ms| clocks::Offset {
            ahead_ms: ms,
            samples: 40,
        };
        let two: BTreeMap<String, clocks::Offset> = [
            ("sensors".to_string(), ahead(0.4)),
            ("workstation".to_string(), ahead(-52.0)),
        ]
        .into_iter()
        .collect();
        let status = ctl_status(&stages, &two);
        let lines: Vec<&str> = status.lines().collect();
        assert_eq!(lines.len(), 3 + 2, "{status}");
        assert!(
            lines[3].starts_with("clock of host sensors: +0.40 ms") && !lines[3].contains("WARN"),
            "{status}"
        );
        assert!(
            lines[4].starts_with("clock of host workstation: -52.00 ms")
                && lines[4].contains("WARNING"),
            "{status}"
        );
    }

    #[test]
    fn a_set_for_an_external_stage_and_until_done_without_a_started_scorer_are_refused() {
        let (_dir, path) = file(LOCAL);
        let mut a = Args::of(path);
        a.set = vec!["pose-replay.recordings=1".into()];
        let e = format!("{:#}", Plan::new(&a).unwrap_err());
        assert!(e.contains("pose-replay is external"), "{e}");
        let (_dir2, path) =
            file(&LOCAL.replace("name = \"scorer\"", "name = \"scorer\"\nexternal = true"));
        let mut a = Args::of(path);
        a.until_done = true;
        let e = format!("{:#}", Plan::new(&a).unwrap_err());
        assert!(e.contains("--until-done needs the scorer"), "{e}");
    }

    #[test]
    fn a_host_reached_via_a_router_runs_no_launcher_and_its_router_waits_for_its_stages() {
        let text = r#"
            pipeline = "lab"
            [hosts.robot]
            zenoh = "tls/10.0.0.1:7447"
            [hosts.sensors]
            via = "robot"
            [[stages]]
            name = "fusion"
            host = "robot"
            [[stages]]
            name = "pose-replay"
            host = "sensors"
            external = true
        "#;
        let (_dir, path) = file(text);
        let mut a = Args::of(&path);
        a.host = Some("sensors".into());
        let e = format!("{:#}", Plan::new(&a).unwrap_err());
        assert!(e.contains("runs no launcher") && e.contains("robot"), "{e}");
        a.host = Some("robot".into());
        let plan = Plan::new(&a).unwrap();
        assert!(matches!(plan.stages[1].how, How::WatchedRemote));
        let How::Started { args, .. } = &plan.stages[0].how else {
            panic!("fusion is started");
        };
        let joined = args.join(" ");
        // Fusion's inputs from pose-replay come over Zenoh, through the robot's router.
        assert!(
            joined.contains("--place pose-replay=sensors")
                && joined.contains("--zenoh-connect tls/10.0.0.1:7447"),
            "{joined}"
        );
    }
}
