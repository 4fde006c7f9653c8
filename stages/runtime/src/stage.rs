//! What every stage process shares: its bus settings (flags), the pipeline's graph (who
//! writes and who reads each topic), ports that pick their transport from where the two ends
//! of an edge run, and the metrics a stage reports.
//!
//! A stage says which topics it publishes and subscribes; [`Endpoints`] decides per edge:
//! iceoryx2 when the other end is on this host, Zenoh when it is on another, both when a
//! topic has readers here and elsewhere. Stage code does not change with the placement.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use poserefer_messages::{self as msg, Text};

use crate::erased;
use crate::inbox::{Inbox, Queue};
use crate::iox::{IoxBus, IoxOptions};
use crate::names::{Namespace, Topic};
use crate::placement::{Placement, Transport};
use crate::zen::{TlsFiles, ZenohBus, ZenohOptions};
use crate::{Bus, BusError, Message, Publish};

/// The stage names of the pipeline.
pub mod name {
    pub const POSE_REPLAY: &str = "pose-replay";
    pub const SPEECH_REPLAY: &str = "speech-replay";
    pub const AFFORDANCE: &str = "affordance";
    pub const TEXT_ENCODER: &str = "text-encoder";
    pub const FUSION: &str = "fusion";
    pub const SCORER: &str = "scorer";
    /// Writes every topic to an MCAP file and serves the live view (issue 17). An observer:
    /// it runs only where a launch file places it, and no stage waits for it otherwise.
    pub const RECORDER: &str = "recorder";
    /// The stages every pipeline has (placed on this host unless said otherwise).
    pub const CORE: [&str; 6] = [
        POSE_REPLAY,
        SPEECH_REPLAY,
        AFFORDANCE,
        TEXT_ENCODER,
        FUSION,
        SCORER,
    ];
    /// Every stage: the core ones, then the observers.
    pub const ALL: [&str; CORE.len() + 1] = {
        let mut all = [RECORDER; CORE.len() + 1];
        let mut i = 0;
        while i < CORE.len() {
            all[i] = CORE[i];
            i += 1;
        }
        all
    };
}

/// The pipeline's graph: for each topic, the stages that write it and those that read it.
/// Health and metrics are read by the launcher on the writer's own host (not listed).
pub const GRAPH: &[(&str, &[&str], &[&str])] = {
    use name::*;
    &[
        ("pose-frames", &[POSE_REPLAY], &[AFFORDANCE, RECORDER]),
        ("pose-end", &[POSE_REPLAY], &[AFFORDANCE, RECORDER]),
        (
            "scene",
            &[POSE_REPLAY],
            &[AFFORDANCE, TEXT_ENCODER, FUSION, RECORDER],
        ),
        (
            "cues",
            &[SPEECH_REPLAY],
            &[AFFORDANCE, TEXT_ENCODER, FUSION, RECORDER],
        ),
        (
            "cues-end",
            &[SPEECH_REPLAY],
            &[AFFORDANCE, TEXT_ENCODER, FUSION, RECORDER],
        ),
        ("ground-truth", &[SPEECH_REPLAY], &[SCORER, RECORDER]),
        ("pose-scores", &[AFFORDANCE], &[FUSION, RECORDER]),
        ("pose-scores-end", &[AFFORDANCE], &[FUSION, RECORDER]),
        ("text-scores", &[TEXT_ENCODER], &[FUSION, RECORDER]),
        ("text-scores-end", &[TEXT_ENCODER], &[FUSION, RECORDER]),
        ("decisions", &[FUSION], &[SCORER, RECORDER]),
        ("decisions-end", &[FUSION], &[SCORER, RECORDER]),
        // Readiness: the replays wait for their readers' first "running" (sent once a stage
        // has made its subscriptions), wherever those run; fusion hears the pathways'
        // heartbeats (a hung pathway keeps its node but stops them).
        (
            "health",
            &ALL,
            &[POSE_REPLAY, SPEECH_REPLAY, FUSION, RECORDER],
        ),
    ]
};

fn edge(topic: &str) -> (&'static [&'static str], &'static [&'static str]) {
    GRAPH
        .iter()
        .find(|(t, _, _)| *t == topic)
        .map_or((&[], &[]), |(_, w, r)| (*w, *r))
}

/// A stage's bus settings, the same flags for every stage (the launcher passes them).
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// The pipeline's namespace: two pipelines on one host never meet.
    #[arg(long, env = "POSEREFER_PIPELINE", default_value = "default")]
    pub pipeline: String,
    /// This machine's name in the placement (default: the host name).
    #[arg(long)]
    pub host: Option<String>,
    /// Where another stage runs, `stage=host`; unplaced stages are taken to be on this host.
    #[arg(long = "place", value_name = "STAGE=HOST")]
    pub place: Vec<String>,
    /// Zenoh endpoints to connect to for edges that leave this host (e.g. the host's router).
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// Zenoh endpoints to listen on.
    #[arg(long)]
    pub zenoh_listen: Vec<String>,
    /// Directory with the lab's certificates (`ca.pem`, `<stage>.pem`, `<stage>.key`, from
    /// `poserefer certs`): Zenoh then runs over mutual TLS.
    #[arg(long)]
    pub tls_dir: Option<PathBuf>,
    /// Join Zenoh as a client of the router `--zenoh-connect` names, not as a peer: a stage on
    /// a host that runs no launcher, reached through another host's router (a launch file's
    /// `via`; see `ZenohOptions::client`).
    #[arg(long)]
    pub zenoh_client: bool,
}

impl BusArgs {
    /// This host's name.
    pub fn host_name(&self) -> String {
        self.host.clone().unwrap_or_else(local_host)
    }

    /// The placement the flags describe, with `me` on this host.
    pub fn placement(&self, me: &str) -> Result<Placement, BusError> {
        let host = self.host_name();
        let mut p = Placement::new();
        for s in name::CORE {
            p = p.with(s, &host);
        }
        for entry in &self.place {
            let Some((s, h)) = entry.split_once('=') else {
                return Err(BusError::Config(format!(
                    "--place {entry:?}: expected STAGE=HOST"
                )));
            };
            if !name::ALL.contains(&s) {
                return Err(BusError::Config(format!(
                    "--place {entry:?}: no stage {s:?} (stages: {})",
                    name::ALL.join(", ")
                )));
            }
            p = p.with(s, h);
        }
        Ok(p.with(me, &host))
    }
}

/// This machine's host name.
pub fn local_host() -> String {
    hostname::get()
        .ok()
        .and_then(|h| h.into_string().ok())
        .unwrap_or_else(|| "localhost".into())
}

/// One stage's ports onto the pipeline.
pub struct Endpoints {
    pub stage: &'static str,
    pub ns: Namespace,
    pub placement: Placement,
    pub iox: IoxBus,
    pub zenoh: Option<ZenohBus>,
}

impl std::fmt::Debug for Endpoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Endpoints")
            .field("stage", &self.stage)
            .field("ns", &self.ns)
            .field("zenoh", &self.zenoh.is_some())
            .finish()
    }
}

impl Endpoints {
    /// Opens the stage's node (iceoryx2, always: health, metrics and local edges) and, when
    /// an edge of the stage leaves the host, its Zenoh session.
    pub fn open(stage: &'static str, args: &BusArgs) -> Result<Self, BusError> {
        let ns = Namespace::new(&args.pipeline)?;
        let placement = args.placement(stage)?;
        let iox = IoxBus::new(&ns, stage, IoxOptions::default())?;
        let remote = GRAPH.iter().any(|(_, w, r)| {
            (w.contains(&stage)
                && r.iter()
                    .any(|x| placement.edge(stage, x) == Some(Transport::Zenoh)))
                || (r.contains(&stage)
                    && w.iter()
                        .any(|x| placement.edge(x, stage) == Some(Transport::Zenoh)))
        });
        let zenoh = if remote || !args.zenoh_connect.is_empty() || !args.zenoh_listen.is_empty() {
            let tls = args.tls_dir.as_ref().map(|d| TlsFiles {
                ca: d.join("ca.pem"),
                cert: d.join(format!("{stage}.pem")),
                key: d.join(format!("{stage}.key")),
                // The router's certificate must name the address dialled (its host's endpoint).
                verify_name: true,
            });
            let opts = ZenohOptions {
                listen: args.zenoh_listen.clone(),
                connect: args.zenoh_connect.clone(),
                tls,
                client: args.zenoh_client,
                ..ZenohOptions::default()
            };
            Some(ZenohBus::open(&ns, stage, &opts)?)
        } else {
            None
        };
        Ok(Self {
            stage,
            ns,
            placement,
            iox,
            zenoh,
        })
    }

    /// A publisher of `topic`, on each transport one of its readers needs.
    pub fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<Out<M>, BusError> {
        let (_, readers) = edge(topic.name());
        // Readers that run somewhere (an observer the launch file does not place runs nowhere).
        let placed: Vec<&str> = readers
            .iter()
            .copied()
            .filter(|r| self.placement.host_of(r).is_some())
            .collect();
        let remote = placed
            .iter()
            .any(|r| self.placement.edge(self.stage, r) == Some(Transport::Zenoh));
        let local = placed.is_empty()
            || placed
                .iter()
                .any(|r| self.placement.edge(self.stage, r) != Some(Transport::Zenoh));
        let iox = if local {
            Some(erased::iox_publisher_of(&self.iox, topic)?)
        } else {
            None
        };
        let zenoh = match (&self.zenoh, remote) {
            (Some(z), true) => Some(erased::zenoh_publisher_of(z, topic)?),
            (None, true) => {
                return Err(BusError::Config(format!(
                    "{}: readers on another host but no Zenoh session",
                    topic.name()
                )));
            }
            _ => None,
        };
        Ok(Out {
            iox,
            zenoh,
            next: 0,
            instance: instance_id(),
        })
    }

    /// Subscribes to `topic` into `inbox`: iceoryx2 when its writer runs here, Zenoh when it
    /// runs elsewhere.
    pub fn subscribe<M: Message + Send + 'static>(
        &self,
        inbox: &mut Inbox,
        topic: Topic<M>,
        capacity: usize,
    ) -> Result<Queue<M>, BusError> {
        let (writers, _) = edge(topic.name());
        let remote = writers
            .iter()
            .any(|w| self.placement.edge(w, self.stage) == Some(Transport::Zenoh));
        let port = match (&self.zenoh, remote) {
            (Some(z), true) => erased::zenoh_subscriber_of(z, topic)?,
            (None, true) => {
                return Err(BusError::Config(format!(
                    "{}: its writer is on another host but there is no Zenoh session",
                    topic.name()
                )));
            }
            _ => erased::iox_subscriber_of(&self.iox, topic)?,
        };
        inbox.add_erased(topic.name(), port, capacity)
    }

    /// Subscribes to `topic` on every transport this stage has (iceoryx2, and Zenoh when it
    /// has a session): for topics whose writers may be anywhere, such as health.
    pub fn subscribe_all<M: Message + Send + 'static>(
        &self,
        inbox: &mut Inbox,
        topic: Topic<M>,
        capacity: usize,
    ) -> Result<Vec<Queue<M>>, BusError> {
        let local = erased::iox_subscriber_of(&self.iox, topic)?;
        let mut out = vec![inbox.add_erased(topic.name(), local, capacity)?];
        if let Some(z) = &self.zenoh {
            let remote = erased::zenoh_subscriber_of(z, topic)?;
            out.push(inbox.add_erased(topic.name(), remote, capacity)?);
        }
        Ok(out)
    }

    /// The stages that are alive: iceoryx2 nodes on this host, Zenoh liveliness elsewhere.
    pub fn alive(&self) -> Result<Vec<String>, BusError> {
        let mut out = self.iox.alive_stages()?;
        if let Some(z) = &self.zenoh {
            out.extend(z.alive_stages()?);
        }
        out.sort();
        out.dedup();
        Ok(out)
    }

    /// Waits until every stage that reads one of `topics` has said it is running (its
    /// subscriptions made; up to `timeout`, not at all when it is zero); the ones still
    /// missing, which it also warns of. Replays wait for their readers: at `--speed 0` "as fast
    /// as the readers take it" needs readers, and a message sent before a reader subscribed
    /// never reaches it.
    pub fn wait_for_readers(&self, topics: &[&str], timeout: Duration) -> Vec<String> {
        if timeout.is_zero() {
            return Vec::new();
        }
        let missing = self.readers_missing_after(topics, timeout);
        if !missing.is_empty() {
            tracing::warn!(?missing, "starting without these readers");
        }
        missing
    }

    fn readers_missing_after(&self, topics: &[&str], timeout: Duration) -> Vec<String> {
        let mut want: Vec<&str> = topics
            .iter()
            .flat_map(|t| edge(t).1.iter().copied())
            .collect();
        // An observer (the recorder) is waited for only where the launch file placed it.
        want.retain(|s| self.placement.host_of(s).is_some());
        want.sort_unstable();
        want.dedup();
        let mut missing: Vec<String> = want.iter().map(|s| s.to_string()).collect();
        // Readers on this host say so on iceoryx2, readers elsewhere on Zenoh.
        let mut inbox = Inbox::new();
        let mut queues = match self.subscribe_all(&mut inbox, crate::topics::HEALTH, 256) {
            Ok(q) => q,
            Err(e) => {
                tracing::warn!(%e, "cannot hear the readers' health");
                Vec::new()
            }
        };
        let start = Instant::now();
        while !missing.is_empty() && start.elapsed() < timeout && !crate::shutdown::requested() {
            for q in &mut queues {
                while let Some(h) = q.pop() {
                    if h.state == msg::health::RUNNING {
                        missing.retain(|m| m != h.stage.as_str());
                    }
                }
            }
            inbox.wait(Duration::from_millis(100));
        }
        missing
    }

    /// Whether `stage` is alive, asking only the transport its edge uses.
    pub fn is_alive(&self, stage: &str) -> Result<bool, BusError> {
        match (self.placement.edge(stage, self.stage), &self.zenoh) {
            (Some(Transport::Zenoh), Some(z)) => Ok(z.alive_stages()?.iter().any(|s| s == stage)),
            _ => Ok(self.iox.alive_stages()?.iter().any(|s| s == stage)),
        }
    }
}

/// This process's instance id: a non-zero number drawn once per process, which every message
/// a stage sends carries as its header's `source`. Sequences count per publisher from 0, and
/// a respawned stage starts again at 0: readers match a writer's end marks with that writer's
/// sequences by this id.
pub fn instance_id() -> u32 {
    static ID: std::sync::OnceLock<u32> = std::sync::OnceLock::new();
    *ID.get_or_init(|| {
        use std::hash::{BuildHasher, Hasher};
        // RandomState is seeded from the OS's randomness; mixing in the pid and the time keeps
        // two processes started together apart even if it were not.
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos()),
        );
        (h.finish() as u32).max(1)
    })
}

/// This host's wall clock in nanoseconds since the Unix epoch (0 before it): what a health
/// message's header carries as its event time, so that a launcher can tell how far another
/// host's clock is from its own (`poserefer_launcher::clocks`).
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// A publisher on one or both transports (made in [`erased`], so that a stage crate does not
/// compile the transports' code again).
pub struct Out<M: Message> {
    iox: Option<erased::Publisher<M>>,
    zenoh: Option<erased::Publisher<M>>,
    next: u64,
    instance: u32,
}

impl<M: Message> std::fmt::Debug for Out<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Out")
            .field("iox", &self.iox.is_some())
            .field("zenoh", &self.zenoh.is_some())
            .finish()
    }
}

impl<M: Message> Out<M> {
    /// Publishes `m` (header restamped by each transport).
    pub fn send(&mut self, m: &M) -> Result<(), BusError> {
        self.send_with(|slot| *slot = *m)
    }

    /// Fills a message in place and publishes it, with this process's instance id as its
    /// source.
    pub fn send_with(&mut self, fill: impl Fn(&mut M)) -> Result<(), BusError> {
        let instance = self.instance;
        let fill = |m: &mut M| {
            fill(m);
            m.header_mut().source = instance;
        };
        if let Some(p) = &mut self.iox {
            p.publish_with(fill)?;
        }
        if let Some(p) = &mut self.zenoh {
            p.publish_with(fill)?;
        }
        self.next += 1;
        Ok(())
    }

    /// The header sequence the next message will carry (each transport counts from 0, one per
    /// message), for end marks: every message sent so far has a smaller one.
    pub fn next_sequence(&self) -> u64 {
        self.next
    }
}

/// A stage's counters and processing-latency histogram, published on the metrics topic
/// every second and printed on exit.
#[derive(Debug)]
pub struct Metrics {
    stage: &'static str,
    pub messages_in: u64,
    pub messages_out: u64,
    pub decode_errors: u64,
    pub dropped: u64,
    /// Input that came again (history after a restart, a resumed replay): counted, ignored.
    pub repeated: u64,
    last_heartbeat: Instant,
    latency_us: Histogram<u64>,
    busy: Duration,
    started: Instant,
    last_report: Instant,
    out: Option<Out<msg::StageMetrics>>,
    health: Option<Out<msg::StageHealth>>,
}

impl Metrics {
    pub fn new(stage: &'static str, ends: &Endpoints) -> Self {
        let out = ends
            .publisher(crate::topics::METRICS)
            .map_err(|e| tracing::warn!(%e, "no metrics topic"))
            .ok();
        let health = ends
            .publisher(crate::topics::HEALTH)
            .map_err(|e| tracing::warn!(%e, "no health topic"))
            .ok();
        let now = Instant::now();
        let mut m = Self {
            stage,
            messages_in: 0,
            messages_out: 0,
            decode_errors: 0,
            dropped: 0,
            repeated: 0,
            last_heartbeat: now,
            latency_us: Histogram::new_with_bounds(1, 60_000_000, 3)
                .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable_hist())),
            busy: Duration::ZERO,
            started: now,
            last_report: now,
            out,
            health,
        };
        m.health_state(msg::health::RUNNING, "running");
        m
    }

    /// Records the processing time of one unit of work (a message, a reference).
    pub fn record(&mut self, took: Duration) {
        self.busy += took;
        let us = took.as_micros().clamp(1, 60_000_000) as u64;
        let _ = self.latency_us.record(us);
    }

    pub fn p50_us(&self) -> f64 {
        self.latency_us.value_at_quantile(0.5) as f64
    }

    pub fn p99_us(&self) -> f64 {
        self.latency_us.value_at_quantile(0.99) as f64
    }

    /// How often a stage says it is alive (a health message): fusion counts a pathway not
    /// heard from for `absent_after_ms` (200 ms) as absent in real time, so a hung process is
    /// noticed though its node lives. A stage's loop waits at most this long between ticks.
    pub const HEARTBEAT: Duration = Duration::from_millis(50);

    pub fn heartbeat_period(&self) -> Duration {
        Self::HEARTBEAT
    }

    /// Publishes the metrics if a second has passed since the last time, and a heartbeat every
    /// [`Self::HEARTBEAT`]. Called from the stage's loop, so a hung loop stops the heartbeats.
    pub fn tick(&mut self) {
        if self.last_report.elapsed() >= Duration::from_secs(1) {
            self.publish();
        } else if self.last_heartbeat.elapsed() >= Self::HEARTBEAT {
            self.health_state(msg::health::RUNNING, "running");
        }
    }

    /// Says something that happened (a pathway came or went, a resume) on the health topic,
    /// as the stage's status text, for observers such as `poserefer faults`.
    pub fn event(&mut self, text: &str) {
        self.health_state(msg::health::RUNNING, text);
    }

    fn publish(&mut self) {
        self.last_report = Instant::now();
        let wall = self.started.elapsed().as_secs_f64().max(1e-9);
        let busy = (self.busy.as_secs_f64() / wall).clamp(0.0, 1.0) as f32;
        let (stage, i, o, d, x) = (
            self.stage,
            self.messages_in,
            self.messages_out,
            self.decode_errors,
            self.dropped,
        );
        let (p50, p99) = (self.p50_us() as f32, self.p99_us() as f32);
        if let Some(out) = &mut self.out {
            let r = out.send_with(|m| {
                m.stage = short(stage);
                m.messages_in = i;
                m.messages_out = o;
                m.decode_errors = d;
                m.dropped = x;
                m.latency_p50_us = p50;
                m.latency_p99_us = p99;
                m.busy_fraction = busy;
            });
            if let Err(e) = r {
                tracing::warn!(%e, "publishing metrics");
            }
        }
        self.health_state(msg::health::RUNNING, "running");
    }

    fn health_state(&mut self, state: u32, status: &str) {
        self.last_heartbeat = Instant::now();
        let (stage, up) = (self.stage, self.started.elapsed().as_nanos() as u64);
        if let Some(h) = &mut self.health {
            let _ = h.send_with(|m| {
                // The sender's wall clock: the hosts' clocks are compared by it.
                m.header.event_time_ns = wall_clock_ns();
                m.stage = short(stage);
                m.state = state;
                m.pid = std::process::id();
                m.uptime_ns = up;
                m.status.set_truncated(status);
            });
        }
    }

    /// The summary printed on exit (one JSON line on stdout).
    pub fn summary(&self) -> serde_json::Value {
        let wall = self.started.elapsed().as_secs_f64().max(1e-9);
        serde_json::json!({
            "stage": self.stage,
            "messages_in": self.messages_in,
            "messages_out": self.messages_out,
            "decode_errors": self.decode_errors,
            "dropped": self.dropped,
            "repeated": self.repeated,
            "latency_p50_us": self.p50_us(),
            "latency_p99_us": self.p99_us(),
            "latency_max_us": self.latency_us.max(),
            "latency_quantiles_us": quantiles_us(&self.latency_us),
            "work_items": self.latency_us.len(),
            "out_per_s": self.messages_out as f64 / wall,
            "busy_fraction": (self.busy.as_secs_f64() / wall).min(1.0),
            "wall_s": wall,
        })
    }

    /// With `linger`, stays up saying it is alive until asked to stop (a replay that has sent
    /// everything, so that its readers do not see it go); then [`Self::finish`].
    pub fn linger_then_finish(&mut self, linger: bool) {
        while linger && !crate::shutdown::requested() {
            std::thread::sleep(Self::HEARTBEAT);
            self.tick();
        }
        self.finish();
    }

    /// Publishes the last metrics, says the stage is stopping and prints the summary.
    pub fn finish(&mut self) {
        self.publish();
        self.health_state(msg::health::STOPPING, "stopping");
        println!("{}", self.summary());
    }
}

/// The quantiles a latency distribution is reported at (its plot's points).
pub const QUANTILES: [f64; 12] = [
    0.0, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99, 0.995, 0.999, 1.0,
];

/// `[quantile, value]` of a histogram at each of [`QUANTILES`] (empty when it holds nothing).
pub fn quantiles_us(h: &Histogram<u64>) -> Vec<[f64; 2]> {
    if h.is_empty() {
        return Vec::new();
    }
    QUANTILES
        .iter()
        .map(|&q| [q, h.value_at_quantile(q) as f64])
        .collect()
}

fn unreachable_hist() -> Histogram<u64> {
    // `Histogram::new(3)` only fails for a precision above 5.
    Histogram::new(2).unwrap_or_else(|_| std::process::abort())
}

/// Short text, cut at a character boundary if too long.
pub fn short(s: &str) -> msg::ShortText {
    let mut t = Text::empty();
    t.set_truncated(s);
    t
}

/// Id text, cut at a character boundary if too long.
pub fn id_text(s: &str) -> msg::IdText {
    let mut t = Text::empty();
    t.set_truncated(s);
    t
}

/// The flags every stage takes besides its own.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// A settings file over the stage's shipped one (`configs/stages/<stage>.toml`).
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// One setting, `key=value`, over everything else (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the resolved settings as TOML and exit.
    #[arg(long)]
    pub print_settings: bool,
}

impl CommonArgs {
    /// Resolves the settings: shipped, `--settings`, the stage's flags (`flags`, already as
    /// key/value pairs), then `--set`.
    pub fn resolve<S: serde::de::DeserializeOwned>(
        &self,
        stage: &str,
        shipped: &str,
        flags: Vec<(String, toml::Value)>,
    ) -> Result<(S, toml::Table), crate::settings::SettingsError> {
        let mut all = flags;
        for kv in &self.set {
            all.push(crate::settings::parse_set(stage, kv)?);
        }
        crate::settings::resolve(stage, shipped, self.settings.as_deref(), &all)
    }
}

impl CommonArgs {
    /// The stage's resolved settings, or `None` after printing them for `--print-settings`
    /// (the stage then exits without touching the bus).
    pub fn settings<S: serde::de::DeserializeOwned>(
        &self,
        stage: &str,
        shipped: &str,
        flags: Vec<(String, toml::Value)>,
    ) -> Result<Option<S>, crate::settings::SettingsError> {
        let (s, table) = self.resolve(stage, shipped, flags)?;
        if self.print_settings {
            let text =
                toml::to_string(&table).map_err(|e| crate::settings::SettingsError::Invalid {
                    stage: stage.into(),
                    what: "printing the settings".into(),
                    message: e.to_string(),
                })?;
            print!("{text}");
            return Ok(None);
        }
        Ok(Some(s))
    }
}

/// Sleeps until `deadline` in short naps, ticking the stage's metrics (so its heartbeats go
/// on while it waits), returning early (false) when asked to stop.
pub fn sleep_until(deadline: Instant, metrics: &mut Metrics) -> bool {
    loop {
        if crate::shutdown::requested() {
            return false;
        }
        metrics.tick();
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        std::thread::sleep((deadline - now).min(Metrics::HEARTBEAT));
    }
}

/// Sets up a process that will run a stage (or another bus peer) before any thread starts:
/// one candle thread, unless `CANDLE_NUM_THREADS` says otherwise (a stage shares two cores
/// with five others, and runs the same arithmetic as the single-threaded evaluator), and
/// Zenoh's one-runtime layout (docs/PERFORMANCE.md).
///
/// # Safety
///
/// It writes the environment: call it while the process has one thread only.
pub unsafe fn prepare_process() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: the caller guarantees that no other thread exists.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    // SAFETY: as above.
    unsafe { crate::zen::use_single_runtime() };
}

/// The exit code of a stage whose settings were refused (a key it does not have, a value it
/// cannot take: a [`crate::settings::SettingsError`]), sysexits' `EX_CONFIG`. Starting it
/// again with the same settings cannot help, so the launcher never does.
pub const EXIT_CONFIG: u8 = 78;

/// Runs a stage as this process (`poserefer stage NAME`): the stop flag on SIGINT/SIGTERM,
/// then `run`; an error is printed with its causes and the exit code is 1, or
/// [`EXIT_CONFIG`] when the error (or one of its causes) is a refusal of the settings. The
/// caller has called [`prepare_process`] and set up logging.
pub fn exit_code_of(
    run: impl FnOnce() -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
) -> std::process::ExitCode {
    if let Err(e) = crate::shutdown::install() {
        eprintln!("error: installing the signal handlers: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let mut msg = format!("error: {e}");
            let mut config = e.is::<crate::settings::SettingsError>();
            let mut src = e.source();
            while let Some(s) = src {
                msg.push_str(&format!(": {s}"));
                config |= s.is::<crate::settings::SettingsError>();
                src = s.source();
            }
            eprintln!("{msg}");
            if config {
                std::process::ExitCode::from(EXIT_CONFIG)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}
