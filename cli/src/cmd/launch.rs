//! `poserefer launch FILE`: starts the stages a launch file puts on this host, reaps and
//! respawns them by their restart policy, shows their status, obeys `poserefer ctl`, and
//! stops them all cleanly on Ctrl-C (SIGTERM to each, SIGKILL after a grace period).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{self as msg, command, reply};
use poserefer_runtime::stage::{local_host, name as stage};
use poserefer_runtime::{Bus, Namespace, Publish, shutdown, topics};
use serde::Deserialize;

#[derive(Debug, clap::Args)]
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    Never,
    OnFailure,
    Always,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Defaults {
    #[serde(default = "default_restart")]
    pub restart: Restart,
    #[serde(default = "default_backoff")]
    pub backoff_s: f64,
    #[serde(default = "default_backoff_max")]
    pub backoff_max_s: f64,
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
}

fn default_restart() -> Restart {
    Restart::OnFailure
}
/// The first restart after 0.1 s (systemd's `RestartSec` default): a killed stage is back
/// before its readers decide without it; a crash loop still backs off, doubling.
fn default_backoff() -> f64 {
    0.1
}
fn default_backoff_max() -> f64 {
    8.0
}
fn default_max_restarts() -> u32 {
    5
}

impl Default for Defaults {
    fn default() -> Self {
        Self {
            restart: default_restart(),
            backoff_s: default_backoff(),
            backoff_max_s: default_backoff_max(),
            max_restarts: default_max_restarts(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageEntry {
    pub name: String,
    /// The host it runs on (default: the launching host).
    pub host: Option<String>,
    #[serde(default)]
    pub args: Vec<String>,
    pub restart: Option<Restart>,
    /// The CPUs it may run on (`sched_setaffinity`), e.g. `[1]`: a real-time stage kept away
    /// from a competing load. Default: every CPU the launcher may use.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Its scheduling priority, as `nice` (-20, the highest, to 19); below 0 needs root or
    /// `CAP_SYS_NICE`. Default: the launcher's.
    pub nice: Option<i32>,
}

/// A stage's CPU set and priority, checked against this host, applied to its process
/// between fork and exec.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Pinning {
    cpus: Option<nix::sched::CpuSet>,
    nice: Option<i32>,
}

impl Pinning {
    /// `entry`'s placement on this host: every CPU it names must be one this launcher may run
    /// on, and its nice value in -20..=19.
    fn of(entry: &StageEntry) -> anyhow::Result<Self> {
        Self::new(&format!("stage {:?}", entry.name), &entry.cpus, entry.nice)
    }

    /// `cpus` (none: any) and `nice` (none: the launcher's) for what `name` says, checked as
    /// for a stage.
    pub(crate) fn new(name: &str, cpus: &[usize], nice: Option<i32>) -> anyhow::Result<Self> {
        if let Some(n) = nice
            && !(-20..=19).contains(&n)
        {
            anyhow::bail!("{name}: nice = {n}: must be in -20..=19");
        }
        if cpus.is_empty() {
            return Ok(Self { cpus: None, nice });
        }
        let usable = Self::usable_cpus()?;
        let mut set = nix::sched::CpuSet::new();
        for &c in cpus {
            if !usable.contains(&c) {
                anyhow::bail!(
                    "{name}: cpus: CPU {c} is not one this host lets the launcher use \
                     (it may use {usable:?})"
                );
            }
            set.set(c)
                .with_context(|| format!("{name}: cpus: CPU {c}"))?;
        }
        Ok(Self {
            cpus: Some(set),
            nice,
        })
    }

    /// The CPUs this process may run on.
    pub(crate) fn usable_cpus() -> anyhow::Result<Vec<usize>> {
        let mine = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
            .context("reading this process's CPU set")?;
        Ok((0..nix::sched::CpuSet::count())
            .filter(|&c| mine.is_set(c).unwrap_or(false))
            .collect())
    }

    /// Makes `cmd`'s process start placed.
    pub(crate) fn apply_to(self, cmd: &mut Command) {
        // SAFETY: `apply` makes async-signal-safe calls only, as `pre_exec` requires.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || self.apply());
        }
    }

    /// Applies it to the calling process. Only async-signal-safe calls: it runs in the child
    /// between fork and exec.
    fn apply(&self) -> std::io::Result<()> {
        if let Some(set) = &self.cpus {
            nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), set)
                .map_err(std::io::Error::from)?;
        }
        if let Some(n) = self.nice {
            // SAFETY: setpriority only reads its arguments; `who` = 0 is the calling process.
            if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, n) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        Ok(())
    }

    /// "cpus [1], nice 5", for messages.
    fn describe(entry: &StageEntry) -> String {
        let mut parts = Vec::new();
        if !entry.cpus.is_empty() {
            parts.push(format!("cpus {:?}", entry.cpus));
        }
        if let Some(n) = entry.nice {
            parts.push(format!("nice {n}"));
        }
        parts.join(", ")
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// The Zenoh endpoint of this host's router (its launcher).
    pub zenoh: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    pub pipeline: String,
    #[serde(default)]
    pub tls_dir: Option<PathBuf>,
    #[serde(default)]
    pub hosts: BTreeMap<String, HostEntry>,
    #[serde(default)]
    pub defaults: Defaults,
    pub stages: Vec<StageEntry>,
}

impl LaunchFile {
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the launch file {}", path.display()))?;
        let f: LaunchFile =
            toml::from_str(&text).with_context(|| format!("launch file {}", path.display()))?;
        for (i, s) in f.stages.iter().enumerate() {
            if !stage::ALL.contains(&s.name.as_str()) {
                anyhow::bail!(
                    "launch file {}: stages[{i}]: no stage {:?} (stages: {})",
                    path.display(),
                    s.name,
                    stage::ALL.join(", ")
                );
            }
            if f.stages[..i].iter().any(|o| o.name == s.name) {
                anyhow::bail!(
                    "launch file {}: stage {:?} listed twice",
                    path.display(),
                    s.name
                );
            }
            if let Some(h) = &s.host
                && !f.hosts.is_empty()
                && !f.hosts.contains_key(h)
            {
                anyhow::bail!(
                    "launch file {}: stage {:?} is on host {h:?}, which [hosts] does not list",
                    path.display(),
                    s.name
                );
            }
        }
        if f.defaults.backoff_s <= 0.0 || f.defaults.backoff_max_s < f.defaults.backoff_s {
            anyhow::bail!(
                "launch file {}: backoff_s must be > 0 and at most backoff_max_s",
                path.display()
            );
        }
        Ok(f)
    }
}

/// The run's state directory: by default a fresh one per launch (a respawned stage reads what
/// its predecessor left there; a new launch starts clean), removed at the end. A named one
/// (`--state-dir`) is the user's: never cleared or removed, so a launch on it resumes what
/// the last one left.
struct StateDir {
    path: PathBuf,
    remove: bool,
}

impl StateDir {
    fn new(named: Option<PathBuf>, pipeline: &str) -> anyhow::Result<Self> {
        let (path, remove) = match named {
            Some(p) => (p, false),
            None => (
                std::env::temp_dir()
                    .join(format!("poserefer-state-{pipeline}-{}", std::process::id())),
                true,
            ),
        };
        if remove && path.exists() {
            // Ours by its name: left by a killed launcher with the same pid.
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("clearing the state directory {}", path.display()))?;
        }
        std::fs::create_dir_all(&path)
            .with_context(|| format!("creating the state directory {}", path.display()))?;
        Ok(Self { path, remove })
    }
}

impl Drop for StateDir {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// One stage under the launcher.
struct Supervised {
    entry: StageEntry,
    pinning: Pinning,
    args: Vec<String>,
    /// `--set` overrides from `ctl start`, kept for its respawns.
    overrides: Vec<String>,
    child: Option<Child>,
    /// Stopped by `ctl stop` (or done): not respawned.
    held: bool,
    failures: u32,
    next_start: Option<Instant>,
    starts: u32,
    last_exit: Option<String>,
    /// Its last heartbeat (from its current process).
    heard: Option<Instant>,
    /// Said to be unresponsive (no heartbeat for [`UNRESPONSIVE_AFTER`]).
    unresponsive: bool,
}

/// The command that runs stage `name`: this program, `stage NAME` (one program holds every
/// stage, so what `cargo run -p poserefer-cli` built is all the launcher needs).
fn stage_command(name: &str) -> anyhow::Result<Command> {
    let exe = std::env::current_exe().context("finding the poserefer binary")?;
    let mut cmd = Command::new(exe);
    cmd.arg("stage").arg(name);
    Ok(cmd)
}

impl Supervised {
    fn spawn(&mut self, log_dir: Option<&Path>) -> anyhow::Result<()> {
        let mut cmd = stage_command(&self.entry.name)?;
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
            let path = dir.join(format!("{}.log", self.entry.name));
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .with_context(|| format!("opening {}", path.display()))?;
            cmd.stderr(f);
        }
        let child = cmd.spawn().with_context(|| {
            let placed = Pinning::describe(&self.entry);
            if placed.is_empty() {
                format!("starting {}", self.entry.name)
            } else {
                format!("starting {} ({placed})", self.entry.name)
            }
        })?;
        tracing::info!(stage = %self.entry.name, pid = child.id(), "started");
        self.child = Some(child);
        self.starts += 1;
        self.next_start = None;
        Ok(())
    }

    /// SIGTERM, then SIGKILL after `grace`; always reaped.
    fn stop(&mut self, grace: Duration) {
        stop_all(std::slice::from_mut(self), grace);
    }

    /// Sends SIGTERM to the running process, if any (reaped by [`stop_all`]).
    fn terminate(&self) {
        if let Some(child) = &self.child {
            let pid = nix::unistd::Pid::from_raw(child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        }
    }
}

/// Stops every stage at once: SIGTERM to all, then each reaped as it exits, SIGKILL to what is
/// left after `grace`. All together, so the launch ends after its slowest stage, not after the
/// sum of their exits.
fn stop_all(stages: &mut [Supervised], grace: Duration) {
    for s in stages.iter() {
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
#[derive(Default, Clone)]
struct Seen {
    out: u64,
    at: Option<Instant>,
    rate: f64,
}

/// The file-creation mask of a pipeline: everything its processes create (iceoryx2's shared
/// memory and its directories, the state and log files) is the launching user's only.
pub const PIPELINE_UMASK: libc::mode_t = 0o077;

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    shutdown::install().context("installing the signal handlers")?;
    // SAFETY: umask only sets this process's file-creation mask (inherited by the stages); it
    // cannot fail and touches no memory.
    unsafe { libc::umask(PIPELINE_UMASK) };
    let mut file = LaunchFile::read(&a.file)?;
    if (a.record.is_some() || a.live.is_some())
        && !file.stages.iter().any(|s| s.name == stage::RECORDER)
    {
        // First, as consumers go: the replays then wait for it too.
        file.stages.insert(
            0,
            StageEntry {
                name: stage::RECORDER.into(),
                host: None,
                args: Vec::new(),
                restart: None,
                cpus: Vec::new(),
                nice: None,
            },
        );
    }
    let host = a.host.clone().unwrap_or_else(local_host);
    if !file.hosts.is_empty() && !file.hosts.contains_key(&host) {
        anyhow::bail!(
            "host {host:?} is not in the launch file's [hosts] ({}); say which with --host",
            file.hosts.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    for kv in &a.set {
        let ok = kv
            .split_once('.')
            .is_some_and(|(st, rest)| stage::ALL.contains(&st) && rest.contains('='));
        if !ok {
            anyhow::bail!(
                "--set {kv:?}: expected STAGE.KEY=VALUE with STAGE one of {}",
                stage::ALL.join(", ")
            );
        }
    }
    let pipeline = a.pipeline.clone().unwrap_or_else(|| file.pipeline.clone());
    let ns = Namespace::new(&pipeline).with_context(|| format!("pipeline {pipeline:?}"))?;
    let state = StateDir::new(a.state_dir.clone(), &pipeline)?;
    if let Some(dir) = &a.log_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let stages = supervised(&file, &a, &host, &pipeline, &state.path)?;
    let zenoh = file.hosts.get(&host).map(|h| h.zenoh.clone());
    let router = match (&zenoh, file.hosts.len() > 1) {
        (Some(listen), true) => Some(super::router::open(&ns, &host, listen, &file)?),
        _ => None,
    };
    let bus = IoxBus::new(&ns, "launcher", IoxOptions::default())?;
    let mut inbox = Inbox::new();
    let mut l = Launcher {
        metrics_in: inbox.add("metrics", bus.subscriber(topics::METRICS)?, 256)?,
        health_in: inbox.add("health", bus.subscriber(topics::HEALTH)?, 256)?,
        control_in: inbox.add("control", bus.subscriber(topics::CONTROL)?, 16)?,
        replies: bus.publisher(topics::CONTROL_REPLY)?,
        events: bus.publisher(topics::HEALTH)?,
        seen: BTreeMap::new(),
        defaults: file.defaults.clone(),
        realtime: a.speed.is_some_and(|s| s > 0.0),
        stages,
        a: &a,
    };
    eprintln!(
        "launch: pipeline {pipeline} on host {host}: {}",
        l.stages
            .iter()
            .map(|s| s.entry.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let period = Duration::from_secs_f64(a.status_period.max(0.2));
    let mut last_status = Instant::now();
    let outcome = loop {
        if shutdown::requested() {
            break ExitCode::SUCCESS;
        }
        if let Err(e) = l.start_due() {
            eprintln!("launch: {e:#}");
            break ExitCode::FAILURE;
        }
        if let Some(end) = l.reap() {
            break end;
        }
        l.take_metrics();
        l.watch();
        l.answer_control();
        if last_status.elapsed() >= period {
            last_status = Instant::now();
            eprintln!("launch: {}", status_line(&l.stages, &l.seen));
        }
        inbox.wait(Duration::from_millis(50));
    };
    // The recorder last, so that it records the others' last words (their final metrics and
    // "stopping" health) and then finishes its file.
    l.stages.sort_by_key(|s| s.entry.name == stage::RECORDER);
    let observers = l
        .stages
        .iter()
        .filter(|s| s.entry.name == stage::RECORDER)
        .count();
    let split = l.stages.len() - observers;
    let (stages, recorders) = l.stages.split_at_mut(split);
    stop_all(stages, Duration::from_secs(5));
    stop_all(recorders, Duration::from_secs(10));
    drop(router);
    eprintln!("launch: {}", status_line(&l.stages, &l.seen));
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
    drop(state);
    step.store(4, Ordering::SeqCst);
    Ok(outcome)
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

/// The stages the launch file puts on this host, each with its arguments.
fn supervised(
    file: &LaunchFile,
    a: &Args,
    host: &str,
    pipeline: &str,
    state_dir: &Path,
) -> anyhow::Result<Vec<Supervised>> {
    // Where every stage runs, for the stages' transport choices.
    let place: Vec<String> = file
        .stages
        .iter()
        .map(|s| format!("{}={}", s.name, s.host.as_deref().unwrap_or(host)))
        .collect();
    let mine: Vec<&StageEntry> = file
        .stages
        .iter()
        .filter(|s| s.host.as_deref().is_none_or(|h| h == host))
        .collect();
    if mine.is_empty() {
        anyhow::bail!("the launch file puts no stage on host {host:?}");
    }
    if a.until_done && !mine.iter().any(|s| s.name == stage::SCORER) {
        anyhow::bail!(
            "--until-done needs the scorer on this host (it says when every reference is \
             decided), and the launch file puts it elsewhere or nowhere"
        );
    }
    let zenoh = file.hosts.get(host).map(|h| h.zenoh.clone());
    mine.iter()
        .map(|e| {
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
            Ok(Supervised {
                entry: (*e).clone(),
                pinning,
                args,
                overrides: Vec::new(),
                child: None,
                held: false,
                failures: 0,
                next_start: Some(Instant::now()),
                starts: 0,
                last_exit: None,
                heard: None,
                unresponsive: false,
            })
        })
        .collect()
}

/// How long a running stage may go without a heartbeat before the launcher says it is
/// unresponsive (in real time only; a stage held back at full speed is not hung). The same
/// as fusion's `absent_after_ms`.
const UNRESPONSIVE_AFTER: Duration = Duration::from_millis(200);

/// The launcher's loop state: its stages and what it hears on the bus.
struct Launcher<'a> {
    stages: Vec<Supervised>,
    a: &'a Args,
    defaults: Defaults,
    realtime: bool,
    metrics_in: poserefer_runtime::inbox::Queue<msg::StageMetrics>,
    health_in: poserefer_runtime::inbox::Queue<msg::StageHealth>,
    control_in: poserefer_runtime::inbox::Queue<msg::Control>,
    replies: poserefer_runtime::iox::IoxPublisher<msg::ControlReply>,
    /// What the launcher does and notices (a stage started, exited, unresponsive), as health
    /// messages of the stage `launcher`: `poserefer faults` times recovery by them.
    events: poserefer_runtime::iox::IoxPublisher<msg::StageHealth>,
    seen: BTreeMap<String, Seen>,
}

impl Launcher<'_> {
    fn say(&mut self, text: &str) {
        let _ = self.events.publish_with(|h| {
            h.stage = poserefer_runtime::stage::short("launcher");
            h.state = msg::health::RUNNING;
            h.pid = std::process::id();
            h.status.set_truncated(text);
        });
    }

    /// Starts what is due.
    fn start_due(&mut self) -> anyhow::Result<()> {
        let log_dir = self.a.log_dir.clone();
        let mut started = Vec::new();
        for s in self.stages.iter_mut() {
            if s.child.is_none() && !s.held && s.next_start.is_some_and(|t| Instant::now() >= t) {
                s.spawn(log_dir.as_deref())?;
                started.push(format!(
                    "started {} pid {}",
                    s.entry.name,
                    s.child.as_ref().map_or(0, Child::id)
                ));
            }
        }
        for t in started {
            self.say(&t);
        }
        Ok(())
    }

    /// Reaps what exited and applies the restart policy; the launch's end, if it ends.
    fn reap(&mut self) -> Option<ExitCode> {
        let until_done = self.a.until_done;
        let defaults = self.defaults.clone();
        let mut said = Vec::new();
        let mut end = None;
        for s in self.stages.iter_mut() {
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
            let ok = status.success();
            let name = s.entry.name.clone();
            said.push(format!("{name} exited ({status})"));
            if ok && until_done && name == stage::SCORER {
                eprintln!("launch: every reference has its decision; stopping");
                end = Some(ExitCode::SUCCESS);
                break;
            }
            let policy = s.entry.restart.unwrap_or(defaults.restart);
            let again = match policy {
                Restart::Never => false,
                Restart::OnFailure => !ok,
                Restart::Always => true,
            };
            s.failures = if ok { 0 } else { s.failures + 1 };
            eprintln!("launch: {name} exited ({status})");
            if again {
                if s.failures > defaults.max_restarts {
                    eprintln!(
                        "launch: {name} failed {} times in a row; stopping the pipeline",
                        s.failures
                    );
                    end = Some(ExitCode::FAILURE);
                    break;
                }
                let backoff = (defaults.backoff_s * 2f64.powi(s.failures.saturating_sub(1) as i32))
                    .min(defaults.backoff_max_s);
                eprintln!("launch: restarting {name} in {backoff:.1} s");
                s.next_start = Some(Instant::now() + Duration::from_secs_f64(backoff));
            } else {
                s.held = true;
                if !ok && until_done {
                    // Nothing will decide what this stage was for: the run cannot complete.
                    eprintln!(
                        "launch: {name} failed and its restart policy ({policy:?}) does not \
                         restart it; stopping the pipeline"
                    );
                    end = Some(ExitCode::FAILURE);
                    break;
                }
            }
        }
        for t in said {
            self.say(&t);
        }
        end
    }

    fn take_metrics(&mut self) {
        while let Some(m) = self.metrics_in.pop() {
            let e = self.seen.entry(m.stage.as_str().to_string()).or_default();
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

    /// Heartbeats: in real time, says when a running stage stops sending them (hung:
    /// SIGSTOP, a deadlock) and when it starts again. It does not kill it.
    fn watch(&mut self) {
        let now = Instant::now();
        while let Some(h) = self.health_in.pop() {
            let pid = h.pid;
            if let Some(s) = self.stages.iter_mut().find(|s| {
                s.entry.name == h.stage.as_str() && s.child.as_ref().map(Child::id) == Some(pid)
            }) {
                s.heard = Some(now);
            }
        }
        if !self.realtime {
            return;
        }
        let mut said = Vec::new();
        for s in self.stages.iter_mut().filter(|s| s.child.is_some()) {
            let Some(t) = s.heard else { continue };
            let silent = now.duration_since(t) > UNRESPONSIVE_AFTER;
            if silent != s.unresponsive {
                s.unresponsive = silent;
                let what = if silent {
                    "unresponsive"
                } else {
                    "responsive again"
                };
                eprintln!("launch: {} {what}", s.entry.name);
                said.push(format!("{} {what}", s.entry.name));
            }
        }
        for t in said {
            self.say(&t);
        }
    }

    fn answer_control(&mut self) {
        while let Some(c) = self.control_in.pop() {
            let (status, text) = control(&c, &mut self.stages, self.a.log_dir.as_deref());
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
}

/// speech-replay's settings that say which references it sends: the scorer takes them too.
const SELECTION_KEYS: [&str; 4] = ["recordings", "start_recording", "start_reference", "motion"];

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
                if a.speed.is_some_and(|s| s > 0.0) {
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

fn status_line(stages: &[Supervised], seen: &BTreeMap<String, Seen>) -> String {
    let mut parts: Vec<String> = stages
        .iter()
        .map(|s| {
            let state = if s.child.is_some() {
                "up"
            } else if s.held {
                "stopped"
            } else {
                "down"
            };
            let m = seen.get(&s.entry.name).cloned().unwrap_or_default();
            format!("{} {state} ({} out, {:.0}/s)", s.entry.name, m.out, m.rate)
        })
        .collect();
    if let Some(f) = seen.get(stage::FUSION) {
        parts.push(format!("decisions {}", f.out));
    }
    parts.join(" | ")
}

/// Applies one `ctl` command; the reply's status and text.
fn control(c: &msg::Control, stages: &mut [Supervised], log_dir: Option<&Path>) -> (u32, String) {
    if c.command == command::STATUS {
        let text = stages
            .iter()
            .map(|s| {
                format!(
                    "{} {} (pid {}, started {} times{})",
                    s.entry.name,
                    if s.child.is_some() {
                        "up"
                    } else if s.held {
                        "stopped"
                    } else {
                        "down"
                    },
                    s.child.as_ref().map_or(0, Child::id),
                    s.starts,
                    s.last_exit
                        .as_ref()
                        .map(|e| format!(", last exit: {e}"))
                        .unwrap_or_default()
                )
            })
            .collect::<Vec<_>>()
            .join("\n");
        return (reply::OK, text);
    }
    let name = c.stage.as_str();
    let Some(s) = stages.iter_mut().find(|s| s.entry.name == name) else {
        return (
            reply::ERROR,
            format!(
                "no stage {name:?} under this launcher (it runs: {})",
                stages
                    .iter()
                    .map(|s| s.entry.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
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
    match c.command {
        command::STOP => {
            s.held = true;
            s.stop(Duration::from_secs(5));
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
                if let Err(e) = print_settings(s, &sets) {
                    return (reply::ERROR, e);
                }
                s.overrides = sets;
            }
            s.stop(Duration::from_secs(5));
            s.held = false;
            s.failures = 0;
            match s.spawn(log_dir) {
                Ok(()) => (
                    reply::OK,
                    format!(
                        "started {name} (pid {}){}",
                        s.child.as_ref().map_or(0, Child::id),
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
        command::SETTINGS => match print_settings(s, &sets) {
            Ok(t) => (reply::OK, t),
            Err(e) => (reply::ERROR, e),
        },
        other => (reply::ERROR, format!("unknown command {other}")),
    }
}

/// The stage's resolved settings with its launch arguments (and `sets`), from the stage
/// itself (`poserefer stage NAME --print-settings`).
fn print_settings(s: &Supervised, sets: &[String]) -> Result<String, String> {
    let mut cmd = stage_command(&s.entry.name).map_err(|e| format!("{e:#}"))?;
    cmd.args(&s.args).arg("--print-settings");
    for kv in s.overrides.iter().chain(sets) {
        cmd.arg("--set").arg(kv);
    }
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("running {} --print-settings: {e}", s.entry.name))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(cpus: Vec<usize>, nice: Option<i32>) -> StageEntry {
        StageEntry {
            name: "fusion".into(),
            host: None,
            args: Vec::new(),
            restart: None,
            cpus,
            nice,
        }
    }

    #[test]
    fn a_cpu_this_host_does_not_give_or_a_nice_out_of_range_is_refused_by_name() {
        let e = Pinning::of(&entry(vec![1000], None))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"fusion\"") && e.contains("CPU 1000"), "{e}");
        let e = Pinning::of(&entry(Vec::new(), Some(25)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"fusion\"") && e.contains("nice = 25"), "{e}");
    }

    /// A child placed by `p` (a `sleep`), seen from /proc: its CPU list and its nice value.
    fn placed_child(p: Pinning) -> (String, i32) {
        use std::os::unix::process::CommandExt;
        let mut cmd = Command::new("sleep");
        cmd.arg("5");
        // SAFETY: `apply` makes async-signal-safe calls only.
        unsafe {
            cmd.pre_exec(move || p.apply());
        }
        let mut child = poserefer_test_support::Reaped(cmd.spawn().unwrap());
        let placed = poserefer_test_support::placement_of(child.0.id()).unwrap();
        child.kill_and_reap();
        placed
    }

    #[test]
    fn a_placed_stage_runs_on_its_cpus_at_its_priority() {
        let p = Pinning::of(&entry(vec![0], Some(7))).unwrap();
        let (cpus, nice) = placed_child(p);
        assert_eq!(cpus, "0");
        assert_eq!(nice, 7);
        // Unplaced: the launcher's own.
        let (_, nice) = placed_child(Pinning::default());
        let (_, ours) = poserefer_test_support::placement_of(std::process::id()).unwrap();
        assert_eq!(nice, ours);
    }
}
