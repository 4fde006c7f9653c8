//! The bus over Zenoh: between hosts, carrying the same bytes as iceoryx2.
//!
//! Every session is a peer with multicast scouting off, connecting only to the
//! endpoints it is given (loopback or a test's own network namespaces). A topic is the key
//! `poserefer/<ns>/<topic>`; the payload is the message's wire bytes, validated on receipt.
//! A latched topic's publisher also answers queries on its key with its last sample, and a new
//! subscriber queries once after subscribing. Each stage declares a liveliness token, which
//! disappears when its session closes or its process dies (TCP reset, or the link lease).
//!
//! Zenoh's reliability is hop by hop: a reader that was away (killed, respawned) or a link
//! that was down misses what was published meanwhile. So a reliable topic's publisher is
//! Zenoh's advanced one ([`zenoh_ext`]): it numbers its samples, keeps the last
//! `topic.history()` of them (as iceoryx2 keeps its history), says it is there (a liveliness
//! token under its key's `@adv` space) and sends a heartbeat with its last sequence number
//! every [`RECOVERY_HEARTBEAT`], droppable, so that a saturated link is never held up by it.
//! Its subscribers are advanced ones: a subscriber asks a publisher's cache for what it
//! missed only when the next sample or a heartbeat shows a gap (never periodically: periodic
//! queries broke a saturated link, docs/PERFORMANCE.md), and on subscribing, or when a
//! publisher comes later, for that publisher's cached past, as an iceoryx2 subscriber gets
//! its history. Peers that are not advanced (a lab's Python source on plain `eclipse-zenoh`)
//! still interoperate: their samples carry no sequence and are delivered as they come.
//! The shipped configuration uses Zenoh's low-latency unicast transport (every pipeline
//! message fits one batch); see [`ZenohOptions::lowlatency`]. A process that opens sessions
//! should call [`use_single_runtime`] at the start of `main` (one Zenoh runtime with one
//! worker, so a received message does not cross threads inside Zenoh before it reaches the
//! subscriber).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use poserefer_messages::{DecodeError, decode_box, encode, reset, view, zeroed_box};
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh_ext::{
    AdvancedPublisherBuilderExt, AdvancedSubscriberBuilderExt, CacheConfig, HistoryConfig,
    MissDetectionConfig, RecoveryConfig,
};

use crate::names::{Namespace, check_stage};
use crate::placement::Transport;
use crate::{Bus, BusError, Message, Publish, Subscribe, Topic};

/// Mutual-TLS files of one peer (see [`crate::certs`]).
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
    /// Check that the peer's certificate names the host connected to (the lab certificates
    /// carry the hosts' names and addresses).
    pub verify_name: bool,
}

/// Access control: what each certificate name may do on this session's links (see
/// [`crate::acl`]; anything not allowed is denied). Needs TLS, which authenticates the names.
#[derive(Debug, Clone)]
pub struct Acl {
    pub members: Vec<crate::acl::Member>,
}

/// The largest message the low-latency transport is allowed to carry here. Zenoh's
/// low-latency transport does not fragment: a message and its framing must fit one batch
/// (`transport/link/tx/batch_size`, 65,535 bytes by default), and a receiver that gets a
/// longer one closes the link. 60 KiB leaves room for the framing and the key; every
/// pipeline message is at most 7,848 bytes (`SceneGraph`).
pub const LOWLATENCY_MAX_MESSAGE: usize = 60 * 1024;

/// How many of the latest (writer, sequence) pairs a subscriber remembers, to drop a message
/// that comes twice (more than a publisher's cache holds of any topic).
const SEEN_KEPT: usize = 4096;

/// How often a reliable topic's publisher tells its subscribers its last sequence number: a
/// subscriber that missed the publisher's last samples (a link that came back, with nothing
/// published since) notices within this. One small droppable message per publisher per
/// period.
pub const RECOVERY_HEARTBEAT: Duration = Duration::from_millis(250);

/// The environment variable Zenoh reads its runtime layout from, once, on first use.
pub const ZENOH_RUNTIME_ENV: &str = "ZENOH_RUNTIME";

/// Zenoh's runtime layout for the lowest latency on these hosts (RON, as Zenoh reads it from
/// [`ZENOH_RUNTIME_ENV`]): every Zenoh runtime handed over to one with a single worker
/// thread. By default Zenoh 1.10 starts five tokio runtimes (`app`, `acc`, `tx`, `net`, and
/// `rx` with two workers). A link's socket is registered with the I/O driver of the runtime
/// that made it, while the link's receive task runs on `rx`, so each received message first
/// wakes one thread (the I/O driver's, which sees the socket readable), which wakes an `rx`
/// worker (which in turn wakes the other `rx` worker), before it reaches the subscriber. With
/// one runtime and one worker, the thread that waits on the socket is the one that reads it.
/// Blocking calls inside Zenoh (`block_in_place`) hand the worker over to another thread, so
/// one worker does not serialise them.
pub const SINGLE_RUNTIME: &str = "(app: (worker_threads: 1), acc: (handover: app), \
    tx: (handover: app), rx: (handover: app), net: (handover: app))";

/// Makes this process's Zenoh sessions run on [`SINGLE_RUNTIME`], unless
/// [`ZENOH_RUNTIME_ENV`] is already set (an explicit layout wins). Returns the layout in
/// effect. Zenoh reads the variable once, when the first session starts its runtime, so this
/// must come first; child processes inherit it.
///
/// # Safety
///
/// It sets an environment variable, which is sound only while no other thread reads or
/// writes the environment: call it at the start of `main`, before any thread is started.
pub unsafe fn use_single_runtime() -> String {
    match std::env::var(ZENOH_RUNTIME_ENV) {
        Ok(v) => v,
        Err(_) => {
            // SAFETY: the caller guarantees that no other thread touches the environment.
            unsafe { std::env::set_var(ZENOH_RUNTIME_ENV, SINGLE_RUNTIME) };
            SINGLE_RUNTIME.to_owned()
        }
    }
}

/// The Zenoh runtime layout this process asks for: `ZENOH_RUNTIME` if set, else `None`
/// (Zenoh's default layout).
pub fn runtime_layout() -> Option<String> {
    std::env::var(ZENOH_RUNTIME_ENV).ok()
}

/// How a Zenoh session connects. [`ZenohOptions::default`] is the configuration the pipeline
/// ships: no endpoints, no TLS, and Zenoh's low-latency unicast transport.
#[derive(Debug, Clone)]
pub struct ZenohOptions {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` or `tls/10.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    pub tls: Option<TlsFiles>,
    pub acl: Option<Acl>,
    /// Zenoh's low-latency unicast transport (on by default): the sending thread writes the
    /// message to the link itself, with no transmission queue and no batching, and there is no
    /// QoS (priorities) and no fragmentation, so a message must fit one batch (see
    /// [`LOWLATENCY_MAX_MESSAGE`]; a publisher of a larger type is refused). It is negotiated
    /// per link: with a peer that does not ask for it (a foreign program on Zenoh's default
    /// configuration) the link falls back to the default transport and still works
    /// (`tests/lowlatency.rs`). Liveliness, queries (the latched topics), TLS and access
    /// control work on it as on the default transport (the conformance, cross-process,
    /// Python, TLS and cross-host tests all run on it).
    pub lowlatency: bool,
    /// Link lease: a peer that stops answering is dropped after this long.
    pub lease: Option<Duration>,
    /// Join as a client of the router at `connect`, not as a peer: what a stage on a host
    /// that runs no router of its own does (a launch file's `via`). Zenoh (1.10) routes
    /// between a router's peers and its clients, and between routers, but not from one of its
    /// peers to another (peers of one region are meant to reach each other directly), so such
    /// a stage joined as a peer would reach none of the router's host's stages.
    pub client: bool,
    /// End-to-end recovery on reliable topics (on by default): Zenoh's advanced publisher
    /// with a cache and heartbeats, and recovering subscribers (the module's doc). Off, a
    /// reliable topic is declared as a lossy one is, with hop-by-hop reliability only: what
    /// `poserefer bench` measures beside it (`zenoh/ll-norec`), to show what recovery costs.
    pub recovery: bool,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        Self {
            listen: Vec::new(),
            connect: Vec::new(),
            tls: None,
            acl: None,
            lowlatency: true,
            lease: None,
            client: false,
            recovery: true,
        }
    }
}

impl ZenohOptions {
    /// The Zenoh configuration: peer mode (or client), scouting off, explicit endpoints.
    pub fn config(&self, ns: &Namespace) -> Result<zenoh::Config, BusError> {
        let mut c = zenoh::Config::default();
        let mut set = |k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| BusError::zenoh(format!("config {k} = {v}"), e))
        };
        let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        set(
            "mode",
            if self.client {
                "\"client\""
            } else {
                "\"peer\""
            }
            .into(),
        )?;
        set("scouting/multicast/enabled", "false".into())?;
        // Gossip stays on: it only travels over links already made (no multicast), and
        // without it Zenoh cannot de-duplicate data between peers.
        set("listen/endpoints", list(&self.listen))?;
        set("connect/endpoints", list(&self.connect))?;
        set(
            "connect/retry",
            "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}".into(),
        )?;
        set("timestamping/enabled", "false".into())?;
        if self.lowlatency {
            set("transport/unicast/lowlatency", "true".into())?;
            set("transport/unicast/qos/enabled", "false".into())?;
        }
        if let Some(l) = self.lease {
            set("transport/link/tx/lease", l.as_millis().to_string())?;
        }
        if let Some(t) = &self.tls {
            let p = |p: &PathBuf| serde_json::to_string(&p.to_string_lossy()).unwrap_or_default();
            set("transport/link/tls/root_ca_certificate", p(&t.ca))?;
            set("transport/link/tls/listen_certificate", p(&t.cert))?;
            set("transport/link/tls/listen_private_key", p(&t.key))?;
            set("transport/link/tls/connect_certificate", p(&t.cert))?;
            set("transport/link/tls/connect_private_key", p(&t.key))?;
            set("transport/link/tls/enable_mtls", "true".into())?;
            set(
                "transport/link/tls/verify_name_on_connect",
                t.verify_name.to_string(),
            )?;
        }
        if let Some(acl) = &self.acl {
            if self.tls.is_none() {
                return Err(BusError::Config(
                    "access control by certificate name needs TLS".into(),
                ));
            }
            set("access_control", acl_json(ns, acl))?;
        }
        Ok(c)
    }
}

fn acl_json(ns: &Namespace, acl: &Acl) -> String {
    crate::acl::config(ns, &acl.members).to_string()
}

/// One stage's Zenoh session in a namespace, with its liveliness token.
#[derive(Debug)]
pub struct ZenohBus {
    session: zenoh::Session,
    ns: Namespace,
    lowlatency: bool,
    /// [`ZenohOptions::recovery`].
    recovery: bool,
    _token: zenoh::liveliness::LivelinessToken,
}

impl ZenohBus {
    /// Opens the session and announces `stage`.
    pub fn open(ns: &Namespace, stage: &str, opts: &ZenohOptions) -> Result<Self, BusError> {
        check_stage(stage)?;
        let session = zenoh::open(opts.config(ns)?)
            .wait()
            .map_err(|e| BusError::zenoh("open session", e))?;
        let token = session
            .liveliness()
            .declare_token(ns.zenoh_alive(stage))
            .wait()
            .map_err(|e| BusError::zenoh("declare liveliness token", e))?;
        Ok(Self {
            session,
            ns: ns.clone(),
            lowlatency: opts.lowlatency,
            recovery: opts.recovery,
            _token: token,
        })
    }

    /// The session (for tests and tools).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Waits until at least `n` other peers are connected (links up), up to `timeout`.
    pub fn wait_for_peers(&self, n: usize, timeout: Duration) -> bool {
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            if self.session.info().peers_zid().wait().count() >= n {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    /// Watches the namespace's liveliness tokens: each stage that is alive now, then every
    /// appearance and disappearance.
    pub fn watch_stages(&self) -> Result<StageWatch, BusError> {
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(self.ns.zenoh_alive_all())
            .history(true)
            .with(FifoChannel::new(64))
            .wait()
            .map_err(|e| BusError::zenoh("liveliness subscriber", e))?;
        Ok(StageWatch {
            sub,
            prefix: self.ns.zenoh_alive_prefix(),
        })
    }
}

impl ZenohBus {
    /// Subscribes to `topic` with a closure that Zenoh runs on its own receive thread, for
    /// each message as it is read off the link (validated; an invalid message is
    /// `Err(BusError::Decode)` and the next one still comes). Unlike [`Bus::subscriber`]
    /// there is no channel and no wake-up of another thread between the link and the code
    /// that handles the message, which saves a thread hop per message (1-2 us one-way in the
    /// benchmark on these machines; see docs/PERFORMANCE.md). A publish from inside the
    /// closure costs a hand-over of Zenoh's worker to another thread (Zenoh's low-latency
    /// transport writes through `tokio::task::block_in_place`), so an echo gains less than
    /// the hop. The closure must be quick and must not wait for
    /// other messages of this session (it holds up the link's receive task); it may publish,
    /// e.g. with a [`ZenohPublisher`] moved into it. Calls are serialised.
    ///
    /// A latched topic's last sample is queried once, as for [`Bus::subscriber`], and handed
    /// to the closure on the calling thread before this returns, unless a live message has
    /// already arrived (which is then as new or newer). The subscription lasts until the
    /// returned handle is dropped.
    pub fn subscribe_callback<M, F>(
        &self,
        topic: Topic<M>,
        f: F,
    ) -> Result<ZenohCallbackSubscriber, BusError>
    where
        M: Message,
        F: FnMut(Result<&M, BusError>) + Send + 'static,
    {
        topic.check()?;
        let key = self.ns.zenoh_key(topic.name());
        let state = Arc::new(Mutex::new(CallbackState { f, live: false }));
        let s = state.clone();
        let sub = recovering(
            self.session.declare_subscriber(key.clone()),
            topic,
            self.recovery,
        )
        .callback(move |sample: Sample| {
            let Ok(mut g) = s.lock() else { return };
            g.live = true;
            g.deliver::<M>(&sample.payload().to_bytes());
        })
        .wait()
        .map_err(|e| BusError::zenoh(format!("declare subscriber {key}"), e))?;
        report_unrecovered::<M, _>(&sub, &key)?;
        if topic.is_latched() {
            let replies = self
                .session
                .get(key.clone())
                .timeout(Duration::from_secs(2))
                .wait()
                .map_err(|e| BusError::zenoh(format!("query latched {key}"), e))?;
            while let Ok(r) = replies.recv() {
                if let Ok(sample) = r.into_result()
                    && let Ok(mut g) = state.lock()
                    && !g.live
                {
                    g.deliver::<M>(&sample.payload().to_bytes());
                }
            }
        }
        Ok(ZenohCallbackSubscriber {
            _sub: sub,
            type_name: M::TYPE_NAME,
        })
    }
}

struct CallbackState<F> {
    f: F,
    /// A live message has been delivered (a latched reply arriving later is older).
    live: bool,
}

impl<F> CallbackState<F> {
    fn deliver<M: Message>(&mut self, bytes: &[u8])
    where
        F: FnMut(Result<&M, BusError>),
    {
        // In place when Zenoh's buffer happens to be aligned for `M`, else one copy.
        match view::<M>(bytes) {
            Ok(m) => (self.f)(Ok(m)),
            Err(DecodeError::Misaligned { .. }) => match decode_box::<M>(bytes) {
                Ok(m) => (self.f)(Ok(&m)),
                Err(e) => (self.f)(Err(e.into())),
            },
            Err(e) => (self.f)(Err(e.into())),
        }
    }
}

/// A subscription made with [`ZenohBus::subscribe_callback`]; dropping it undeclares it.
pub struct ZenohCallbackSubscriber {
    _sub: zenoh_ext::AdvancedSubscriber<()>,
    type_name: &'static str,
}

impl std::fmt::Debug for ZenohCallbackSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohCallbackSubscriber")
            .field("type", &self.type_name)
            .finish()
    }
}

/// A stage appeared (`alive`) or disappeared.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StageEvent {
    pub stage: String,
    pub alive: bool,
}

/// The liveliness events of a namespace.
#[derive(Debug)]
pub struct StageWatch {
    sub: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    prefix: String,
}

impl StageWatch {
    /// The next event, or `None` after `timeout`.
    pub fn next(&self, timeout: Duration) -> Result<Option<StageEvent>, BusError> {
        let s = self
            .sub
            .recv_timeout(timeout)
            .map_err(|e| BusError::zenoh("liveliness event", e))?;
        Ok(s.map(|s| StageEvent {
            stage: s
                .key_expr()
                .as_str()
                .strip_prefix(&self.prefix)
                .unwrap_or(s.key_expr().as_str())
                .to_owned(),
            alive: s.kind() == SampleKind::Put,
        }))
    }
}

impl Bus for ZenohBus {
    type Publisher<M: Message> = ZenohPublisher<M>;
    type Subscriber<M: Message> = ZenohSubscriber<M>;

    fn kind(&self) -> Transport {
        Transport::Zenoh
    }

    fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<ZenohPublisher<M>, BusError> {
        topic.check()?;
        let key = self.ns.zenoh_key(topic.name());
        if self.lowlatency && core::mem::size_of::<M>() > LOWLATENCY_MAX_MESSAGE {
            return Err(BusError::Config(format!(
                "{}: {} bytes do not fit Zenoh's low-latency transport (at most {} bytes, no \
                 fragmentation); open the bus with `lowlatency: false` for this edge",
                M::TYPE_NAME,
                core::mem::size_of::<M>(),
                LOWLATENCY_MAX_MESSAGE
            )));
        }
        let builder = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .advanced();
        let builder = if topic.is_lossy() || !self.recovery {
            builder
        } else {
            builder
                .cache(CacheConfig::default().max_samples(topic.history().max(1)))
                .sample_miss_detection(MissDetectionConfig::default().heartbeat(RECOVERY_HEARTBEAT))
                .publisher_detection()
        };
        let publisher = builder
            .wait()
            .map_err(|e| BusError::zenoh(format!("declare publisher {key}"), e))?;
        let latch = if topic.is_latched() {
            let last: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
            let l = last.clone();
            let reply_key = key.clone();
            let q = self
                .session
                .declare_queryable(key.clone())
                .callback(move |query| {
                    let bytes = l.lock().ok().and_then(|g| g.clone());
                    if let Some(b) = bytes
                        && let Err(e) = query.reply(reply_key.clone(), b).wait()
                    {
                        tracing::warn!(%e, "latched reply");
                    }
                })
                .wait()
                .map_err(|e| BusError::zenoh(format!("declare queryable {key}"), e))?;
            Some((q, last))
        } else {
            None
        };
        Ok(ZenohPublisher {
            publisher,
            buf: zeroed_box(),
            sequence: 0,
            latch,
        })
    }

    fn subscriber<M: Message>(&self, topic: Topic<M>) -> Result<ZenohSubscriber<M>, BusError> {
        topic.check()?;
        let key = self.ns.zenoh_key(topic.name());
        let sub = recovering(
            self.session.declare_subscriber(key.clone()),
            topic,
            self.recovery,
        )
        .with(FifoChannel::new(256))
        .wait()
        .map_err(|e| BusError::zenoh(format!("declare subscriber {key}"), e))?;
        report_unrecovered::<M, _>(&sub, &key)?;
        let mut pending = VecDeque::new();
        if topic.is_latched() {
            let replies = self
                .session
                .get(key.clone())
                .timeout(Duration::from_secs(2))
                .wait()
                .map_err(|e| BusError::zenoh(format!("query latched {key}"), e))?;
            while let Ok(r) = replies.recv() {
                if let Ok(s) = r.into_result() {
                    pending.push_back(s.payload().to_bytes().into_owned());
                }
            }
        }
        Ok(ZenohSubscriber {
            sub,
            pending,
            last: std::collections::HashMap::new(),
            seen: crate::recent::Recent::new(SEEN_KEPT),
            missed: 0,
            _m: std::marker::PhantomData,
        })
    }

    fn alive_stages(&self) -> Result<Vec<String>, BusError> {
        let replies = self
            .session
            .liveliness()
            .get(self.ns.zenoh_alive_all())
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(|e| BusError::zenoh("liveliness query", e))?;
        let prefix = self.ns.zenoh_alive_prefix();
        let mut out = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.into_result()
                && let Some(stage) = s.key_expr().as_str().strip_prefix(&prefix)
            {
                out.push(stage.to_owned());
            }
        }
        out.sort();
        out.dedup();
        Ok(out)
    }
}

/// A subscriber of `topic` made advanced: on a reliable topic it gets each publisher's cached
/// past (on subscribing, and when a publisher comes later) and asks for what a heartbeat or
/// the next sample shows it missed. Without `recovery` ([`ZenohOptions::recovery`]), as a
/// lossy topic's.
fn recovering<'a, 'b, M: Message>(
    b: zenoh::pubsub::SubscriberBuilder<'a, 'b, zenoh::handlers::DefaultHandler>,
    topic: Topic<M>,
    recovery: bool,
) -> zenoh_ext::AdvancedSubscriberBuilder<'a, 'b, 'static, zenoh::handlers::DefaultHandler> {
    let b = b.advanced();
    if topic.is_lossy() || !recovery {
        return b;
    }
    let b = b.recovery(RecoveryConfig::default().heartbeat());
    if topic.history() > 0 {
        b.history(
            HistoryConfig::default()
                .detect_late_publishers()
                .max_samples(topic.history()),
        )
    } else {
        b
    }
}

/// Logs what a subscription lost for good: samples a publisher no longer had in its cache
/// when they were asked for (or whose publisher was gone), as Zenoh's advanced subscriber
/// reports them. The subscriber's own sequence check ([`ZenohSubscriber::missed`]) counts them
/// too.
fn report_unrecovered<M: Message, H>(
    sub: &zenoh_ext::AdvancedSubscriber<H>,
    key: &str,
) -> Result<(), BusError> {
    sub.sample_miss_listener()
        .callback(|miss| {
            tracing::warn!(
                topic = M::TYPE_NAME,
                publisher = ?miss.source(),
                missed = miss.nb(),
                "messages lost on a Zenoh subscription: not recovered from the publisher's cache"
            );
        })
        .background()
        .wait()
        .map_err(|e| BusError::zenoh(format!("declare sample miss listener {key}"), e))
}

type Latched = (zenoh::query::Queryable<()>, Arc<Mutex<Option<Vec<u8>>>>);

/// Puts messages of one topic.
pub struct ZenohPublisher<M: Message> {
    publisher: zenoh_ext::AdvancedPublisher<'static>,
    buf: Box<M>,
    sequence: u64,
    latch: Option<Latched>,
}

impl<M: Message> std::fmt::Debug for ZenohPublisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohPublisher")
            .field("type", &M::TYPE_NAME)
            .field("sequence", &self.sequence)
            .finish()
    }
}

impl<M: Message> Publish<M> for ZenohPublisher<M> {
    fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<(), BusError> {
        // Reuse one buffer: zero it (header stamped), let the caller fill it, stamp the header.
        reset(&mut *self.buf);
        fill(&mut self.buf);
        let h = self.buf.header_mut();
        let (t, src) = (h.event_time_ns, h.source);
        *h = poserefer_messages::Header::new::<M>(self.sequence, t, src);
        self.sequence += 1;
        let bytes = encode(&*self.buf).to_vec();
        if let Some((_, last)) = &self.latch
            && let Ok(mut g) = last.lock()
        {
            *g = Some(bytes.clone());
        }
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| BusError::zenoh("put", e))
    }
}

/// Receives messages of one topic (one copy: out of Zenoh's buffer into an aligned box).
///
/// It watches each writer's sequence (a Zenoh publisher numbers its messages 0, 1, 2, ...):
/// a message that skips some is logged, with the gap, and the gap counted ([`Self::missed`]).
/// Zenoh's advanced subscriber below it repairs gaps from the publisher's cache and delivers
/// in order, so a gap here is a loss that recovery could not mend (more was missed than the
/// publisher keeps), and it must not pass silently.
pub struct ZenohSubscriber<M: Message> {
    sub: zenoh_ext::AdvancedSubscriber<FifoChannelHandler<Sample>>,
    pending: VecDeque<Vec<u8>>,
    /// The last sequence seen from each writer (its header's source).
    last: std::collections::HashMap<u32, u64>,
    /// The (writer, sequence) of the latest messages, to drop one that comes twice.
    seen: crate::recent::Recent<(u32, u64)>,
    missed: u64,
    _m: std::marker::PhantomData<fn() -> M>,
}

impl<M: Message> ZenohSubscriber<M> {
    /// Messages that writers sent and this subscription never got (gaps in their sequences).
    pub fn missed(&self) -> u64 {
        self.missed
    }

    fn watch(&mut self, m: &M) {
        let h = m.header();
        let (source, seq) = (h.source, h.sequence);
        match self.last.get_mut(&source) {
            Some(last) if seq > *last => {
                let gap = seq - *last - 1;
                if gap > 0 {
                    self.missed += gap;
                    tracing::warn!(
                        topic = M::TYPE_NAME,
                        source,
                        from = *last + 1,
                        to = seq - 1,
                        missed_in_all = self.missed,
                        "messages missing on a reliable Zenoh subscription"
                    );
                }
                *last = seq;
            }
            Some(_) => {}
            None => {
                self.last.insert(source, seq);
            }
        }
    }
}

impl<M: Message> std::fmt::Debug for ZenohSubscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohSubscriber")
            .field("type", &M::TYPE_NAME)
            .finish()
    }
}

impl<M: Message> ZenohSubscriber<M> {
    /// Whether `m` came before (the same writer and sequence): a latched sample can come
    /// twice to a late joiner, once from the publisher's queryable and once from its advanced
    /// cache.
    fn again(&mut self, m: &M) -> bool {
        let key = (m.header().source, m.header().sequence);
        if self.seen.contains(&key) {
            return true;
        }
        self.seen.put(key);
        false
    }
}

impl<M: Message> Subscribe<M> for ZenohSubscriber<M> {
    fn recv_with<R>(
        &mut self,
        timeout: Duration,
        read: impl FnOnce(&M) -> R,
    ) -> Result<Option<R>, BusError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let m = if let Some(b) = self.pending.pop_front() {
                decode_box::<M>(&b)?
            } else {
                let left = deadline.saturating_duration_since(std::time::Instant::now());
                let Some(s) = self
                    .sub
                    .recv_timeout(left)
                    .map_err(|e| BusError::zenoh("receive", e))?
                else {
                    return Ok(None);
                };
                decode_box::<M>(&s.payload().to_bytes())?
            };
            if self.again(&m) {
                continue;
            }
            self.watch(&m);
            return Ok(Some(read(&m)));
        }
    }
}
