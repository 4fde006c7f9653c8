//! The bus over iceoryx2: zero-copy between processes on one host.
//!
//! A topic is an iceoryx2 publish-subscribe service carrying the message type itself (its
//! versioned type name, size and alignment are checked by iceoryx2 when a port connects) plus
//! an event service (`.../wake`) that the publisher notifies after each send. A subscriber
//! first spins for [`IoxOptions::spin`] (a cross-core wake-up from sleep costs about 30 us on
//! the project's machines, a spinning reader sees a sample in under a microsecond), then
//! blocks on the event, so an idle stage sleeps in the kernel.
//!
//! Latched topics keep a history of one sample. iceoryx2 hands history to a new subscriber
//! only when the publisher next updates its connections, so a latched publisher runs a small
//! thread that sleeps on a third event service (`.../latch`), which a new subscriber rings.
//!
//! A reliable topic's queue holds its publisher back only once the subscriber has attached
//! its end of the connection, which it does when it next receives; until then a full queue
//! drops. So a subscriber attaches as soon as it is made (to the publishers already there),
//! and a new publisher rings its subscribers (`EVENT_HELLO`) and waits, at most
//! [`IoxOptions::settle`], for each to answer on `.../attached` that it has attached.
//!
//! Services are `ipc_threadsafe`: the same shared-memory layout as `ipc`, with ports that may
//! move between threads (the latch thread shares the publisher).

use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use poserefer_messages::zero_in_place;

use crate::names::{Namespace, check_stage};
use crate::placement::Transport;
use crate::{Bus, BusError, Message, Publish, Subscribe, Topic};

type Svc = ipc_threadsafe::Service;

// The event ids and the attach slots are the protocol between a topic's ports, which a port
// written outside this crate (the Python package, `python/poserefer`) must follow too: they
// are public, and `crate::foreign` writes them out for it.

/// On the wake service (`.../wake`): a publisher has sent a sample.
pub const EVENT_DATA: EventId = EventId::new(0);
/// On the latch service (`.../latch`): a new subscriber asks the publishers of a topic with
/// history to hand it over (they update their connections, then ring the wake service).
pub const EVENT_LATCH_REQUEST: EventId = EventId::new(1);
/// On the latch service: a publisher's latch thread is asked to look at its stop flag (the
/// other publishers' threads take it for a request).
pub const EVENT_LATCH_STOP: EventId = EventId::new(2);
/// On the wake service: a new publisher asks its subscribers to attach.
pub const EVENT_HELLO: EventId = EventId::new(3);
/// Event ids of the `attached` service (`0..ATTACH_SLOTS`, its `event_id_max_value` is one
/// less): a subscriber answers a hello with the id of its slot, [`attach_slot`] of its port
/// id (iceoryx2 merges notifications of one id, so each subscriber needs its own).
pub const ATTACH_SLOTS: usize = 4096;
/// [`attach_slot`]'s multiplier (Fibonacci hashing: 2^64 over the golden ratio).
pub const ATTACH_SLOT_MULTIPLIER: u64 = 0x9E37_79B9_7F4A_7C15;
/// [`attach_slot`]'s shift: the product's top 12 bits.
pub const ATTACH_SLOT_SHIFT: u32 = 52;

/// How often a publisher held back by a full queue looks for a dead reader to clean up.
const DEAD_READER_CHECK: Duration = Duration::from_millis(50);

/// Settings of an iceoryx2 bus.
#[derive(Debug, Clone)]
pub struct IoxOptions {
    /// How long a subscriber polls before it sleeps on the wake-up event.
    pub spin: Duration,
    /// A subscriber whose input comes at a steady period (a sensor's frames) sleeps until
    /// this long before the next message is due, then spins for it (up to twice this past
    /// the due time): close to a spinning reader's latency for a fraction of its CPU. `None`
    /// (the default): spin for [`Self::spin`], then sleep until the message comes.
    pub anticipate: Option<Duration>,
    /// Samples a subscriber may queue before the oldest is overwritten.
    pub buffer: usize,
    /// Publishers and subscribers per topic.
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// How long a publisher of a reliable topic waits for a full subscriber queue to make
    /// room before it gives that subscriber up (a reader that is alive but stuck; a dead one
    /// is cleaned up long before). The wait ends early when the stage is asked to stop.
    pub give_up: Duration,
    /// How long a new publisher of a reliable topic waits at most for its subscribers to
    /// attach before it sends. iceoryx2 creates a connection's sending end with the publisher,
    /// but a subscriber attaches its end only the next time it receives; until then a full
    /// queue drops instead of blocking. The publisher rings the subscribers, which attach and
    /// answer at once when they are waiting for messages; one that is busy elsewhere answers
    /// late, and is not waited for longer than this.
    pub settle: Duration,
}

impl Default for IoxOptions {
    fn default() -> Self {
        Self {
            spin: Duration::from_micros(50),
            anticipate: None,
            buffer: 64,
            // Every stage publishes health and metrics; a topic may have readers on each stage.
            max_publishers: 16,
            max_subscribers: 16,
            give_up: Duration::from_secs(120),
            settle: Duration::from_millis(100),
        }
    }
}

/// One stage's iceoryx2 node in a namespace.
#[derive(Debug, Clone)]
pub struct IoxBus {
    node: Arc<Node<Svc>>,
    ns: Namespace,
    opts: IoxOptions,
}

fn service_name(s: &str) -> Result<ServiceName, BusError> {
    ServiceName::new(s).map_err(|e| BusError::iox(format!("service name {s}"), e))
}

/// How long a stage waits for a service that another process is still creating.
const CREATION_PATIENCE: Duration = Duration::from_secs(10);

/// Whether opening a service failed only because another process has not finished creating
/// it (or is creating and removing it): worth trying again.
fn in_creation(
    e: &iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> bool {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
        PublishSubscribeOpenOrCreateError as E,
    };
    matches!(
        e,
        E::PublishSubscribeOpenError(O::HangsInCreation)
            | E::PublishSubscribeCreateError(C::HangsInCreation)
            | E::SystemInFlux
    )
}

/// Whether the port `id` is among `service`'s subscribers.
fn is_subscriber<M: Message>(
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, M, ()>,
    id: u128,
) -> bool {
    let mut found = false;
    service.dynamic_config().list_subscribers(|d| {
        found = d.subscriber_id.value() == id;
        if found {
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    found
}

/// A look at the nodes slower than this is logged (it holds up the stage's loop).
const SLOW_NODE_LIST: Duration = Duration::from_millis(100);

/// The nodes whose names start with `prefix` (stage name after it, alive or not); dead ones
/// are cleaned up on the way, which disconnects their ports from every peer.
fn nodes_of(
    config: &iceoryx2::config::Config,
    prefix: &str,
) -> Result<Vec<(String, bool)>, BusError> {
    let mut out = Vec::new();
    let mut dead = Vec::new();
    let started = Instant::now();
    Node::<Svc>::list(config, |state| {
        let (alive, details) = match &state {
            NodeState::Alive(v) => (true, v.details().clone()),
            NodeState::Dead(v) => (false, v.details().clone()),
            _ => return CallbackProgression::Continue,
        };
        if let Some(d) = details
            && let Some(stage) = d.name().as_str().strip_prefix(prefix)
        {
            out.push((stage.to_owned(), alive));
            if let NodeState::Dead(v) = state {
                dead.push(v);
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::iox("list nodes", e))?;
    let listed = started.elapsed();
    let n_dead = dead.len();
    for v in dead {
        if let Err(e) = v.try_remove_stale_resources() {
            tracing::warn!(?e, "could not clean up a dead iceoryx2 node");
        }
    }
    let took = started.elapsed();
    if took > SLOW_NODE_LIST {
        tracing::warn!(
            listed_ms = listed.as_millis() as u64,
            cleaned_ms = (took - listed).as_millis() as u64,
            dead = n_dead,
            "looking at the iceoryx2 nodes was slow"
        );
    }
    Ok(out)
}

impl IoxBus {
    /// Creates the node `poserefer/<ns>/<stage>` (signal handling left to the stage).
    pub fn new(ns: &Namespace, stage: &str, opts: IoxOptions) -> Result<Self, BusError> {
        check_stage(stage)?;
        let name = ns.iox_node(stage);
        let node_name = NodeName::new(&name).map_err(|e| BusError::iox("node name", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| BusError::iox(format!("create node {name}"), e))?;
        Ok(Self {
            node: Arc::new(node),
            ns: ns.clone(),
            opts,
        })
    }

    fn pubsub<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, M, ()>, BusError>
    {
        topic.check()?;
        let name = self.ns.iox_service(topic.name());
        let b = self
            .node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<M>()
            .max_publishers(self.opts.max_publishers)
            .max_subscribers(self.opts.max_subscribers)
            .subscriber_max_buffer_size(self.opts.buffer.max(topic.history()))
            .history_size(topic.history())
            .enable_safe_overflow(topic.is_lossy());
        // Another process creating the service at the same moment, and slow to finish (a
        // loaded machine), makes the open fail with `HangsInCreation` after iceoryx2's
        // creation timeout: wait for it a while longer rather than fail the stage's start.
        let started = Instant::now();
        loop {
            match b.clone().open_or_create() {
                Err(e) if in_creation(&e) && started.elapsed() < CREATION_PATIENCE => {
                    tracing::debug!(service = %name, ?e, "the service is still being created; waiting");
                    std::thread::sleep(Duration::from_millis(20));
                }
                r => {
                    return r
                        .map_err(|e| BusError::iox(format!("open {name} ({})", M::TYPE_NAME), e));
                }
            }
        }
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, BusError> {
        self.node
            .service_builder(&service_name(name)?)
            .event()
            .open_or_create()
            .map_err(|e| BusError::iox(format!("open event {name}"), e))
    }

    /// The event service on which a reliable topic's subscribers answer a new publisher.
    fn attached_events(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, BusError> {
        let name = self.ns.iox_attached(topic);
        self.node
            .service_builder(&service_name(&name)?)
            .event()
            .event_id_max_value(ATTACH_SLOTS - 1)
            .open_or_create()
            .map_err(|e| BusError::iox(format!("open event {name}"), e))
    }

    /// Every node of this namespace, alive or dead; dead ones are cleaned up (their shared
    /// memory and ports removed) so that peers notice and resources do not leak.
    pub fn stages(&self) -> Result<Vec<(String, bool)>, BusError> {
        nodes_of(self.node.config(), &self.ns.iox_node_prefix())
    }

    /// The node, for stages that wait on it (`node.wait(cycle)`).
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }
}

impl IoxBus {
    /// What a publisher of a reliable topic does while a subscriber's queue is full: waits
    /// for room, first spinning, then sleeping in short naps so a held-back publisher costs
    /// little CPU; looks for a dead reader to clean up every [`DEAD_READER_CHECK`]; and gives
    /// a reader that stays stuck up after [`IoxOptions::give_up`] (or when asked to stop).
    ///
    /// A queue whose reader is no longer among the service's subscribers is not waited for:
    /// its process is gone and its node cleaned up, but the connection may still read as
    /// connected (seen after a SIGKILL at full speed, with two processes cleaning the dead
    /// node at once: both replays held back until `give_up`).
    fn held_back<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<
        impl Fn(&iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction
        + Send
        + 'static,
        BusError,
    > {
        use iceoryx2::port::BackpressureAction::{DiscardData, Retry};
        // A handle of the service of its own: the closure asks it who subscribes.
        let service = self.pubsub(topic)?;
        let topic = topic.name();
        let give_up = self.opts.give_up;
        let (config, prefix) = (self.node.config().clone(), self.ns.iox_node_prefix());
        // (elapsed time at the last call, when to look for dead readers next)
        let dead_check = std::cell::Cell::new((Duration::ZERO, DEAD_READER_CHECK));
        Ok(move |info: &iceoryx2::port::BackpressureInfo| {
            // The full queue may be a killed reader's, and nothing else may be there to clean
            // its node up (a launcher's liveness check does, but a stage may run alone).
            // Removing it disconnects the queue, and the send goes on.
            let (last, mut next) = dead_check.get();
            if info.elapsed_time < last {
                next = DEAD_READER_CHECK; // a new wait
            }
            let mut gone = false;
            if info.elapsed_time >= next {
                next = info.elapsed_time + DEAD_READER_CHECK;
                if let Err(e) = nodes_of(&config, &prefix) {
                    tracing::warn!(%e, "could not look for dead readers");
                }
                gone = !is_subscriber(&service, info.receiver_port_id);
            }
            dead_check.set((info.elapsed_time, next));
            if gone {
                tracing::warn!(
                    topic,
                    waited_ms = info.elapsed_time.as_millis() as u64,
                    "a full queue's reader is no longer a subscriber (its process is gone): \
                     not waiting for it"
                );
                return DiscardData;
            }
            if crate::shutdown::requested() || info.elapsed_time >= give_up {
                tracing::warn!(
                    topic,
                    waited_ms = info.elapsed_time.as_millis() as u64,
                    "a subscriber's queue stayed full: this message is not delivered to it"
                );
                return DiscardData;
            }
            if info.retries > 64 {
                std::thread::sleep(Duration::from_micros((info.retries.min(1000) * 2).max(50)));
            } else {
                std::hint::spin_loop();
            }
            Retry
        })
    }

    /// Makes a new publisher's subscribers attach before it sends (see the module's doc):
    /// rings them and waits, at most [`IoxOptions::settle`], for each to answer.
    fn greet_subscribers<M: Message>(
        &self,
        topic: Topic<M>,
        service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, M, ()>,
        publisher: &iceoryx2::port::publisher::Publisher<Svc, M, ()>,
        notifier: &iceoryx2::port::notifier::Notifier<Svc>,
    ) -> Result<(), BusError> {
        let answers = self
            .attached_events(topic.name())?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iox("create attached listener", e))?;
        // A killed reader never answers: clean it up first.
        if let Err(e) = self.stages() {
            tracing::warn!(%e, "could not look for dead readers");
        }
        publisher
            .update_connections()
            .map_err(|e| BusError::iox("connect publisher", e))?;
        notifier
            .notify_with_custom_event_id(EVENT_HELLO)
            .map_err(|e| BusError::iox("notify", e))?;
        let waiting = wait_for_subscribers(service, &answers, self.opts.settle)?;
        if waiting > 0 {
            tracing::debug!(
                topic = topic.name(),
                waiting,
                "subscribers did not answer in time; sending anyway"
            );
        }
        Ok(())
    }
}

impl Bus for IoxBus {
    type Publisher<M: Message> = IoxPublisher<M>;
    type Subscriber<M: Message> = IoxSubscriber<M>;

    fn kind(&self) -> Transport {
        Transport::Iceoryx2
    }

    fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<IoxPublisher<M>, BusError> {
        let service = self.pubsub(topic)?;
        let mut builder = service.publisher_builder();
        if !topic.is_lossy() {
            builder = builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(self.held_back(topic)?);
        }
        let publisher = Arc::new(
            builder
                .create()
                .map_err(|e| BusError::iox("create publisher", e))?,
        );
        let wake = self.event(&self.ns.iox_wake(topic.name()))?;
        let notifier = Arc::new(
            wake.notifier_builder()
                .default_event_id(EVENT_DATA)
                .create()
                .map_err(|e| BusError::iox("create notifier", e))?,
        );
        // A topic with history hands it to a subscriber that comes later when the publisher
        // updates its connections: on the subscriber's request (the latch thread), not only
        // at the next send, which may never come (the end of a stream).
        let latch = if topic.history() > 0 {
            Some(Latch::start(
                self.event(&self.ns.iox_latch(topic.name()))?,
                publisher.clone(),
                notifier.clone(),
            )?)
        } else {
            None
        };
        if !topic.is_lossy() {
            self.greet_subscribers(topic, &service, &publisher, &notifier)?;
        }
        Ok(IoxPublisher {
            publisher,
            notifier,
            _latch: latch,
            sequence: 0,
        })
    }

    fn subscriber<M: Message>(&self, topic: Topic<M>) -> Result<IoxSubscriber<M>, BusError> {
        self.make_subscriber(topic, true)
    }

    fn alive_stages(&self) -> Result<Vec<String>, BusError> {
        Ok(self
            .stages()?
            .into_iter()
            .filter_map(|(s, alive)| alive.then_some(s))
            .collect())
    }
}

impl IoxBus {
    /// A subscriber that takes only what is published from now on, without the topic's
    /// history (an observer such as `poserefer topic hz`).
    pub fn subscriber_from_now<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<IoxSubscriber<M>, BusError> {
        self.make_subscriber(topic, false)
    }

    fn make_subscriber<M: Message>(
        &self,
        topic: Topic<M>,
        with_history: bool,
    ) -> Result<IoxSubscriber<M>, BusError> {
        let service = self.pubsub(topic)?;
        let mut b = service
            .subscriber_builder()
            .buffer_size(self.opts.buffer.max(topic.history()));
        if topic.history() > 0 {
            b = b.history_request(if with_history { topic.history() } else { 0 });
        }
        let subscriber = b
            .create()
            .map_err(|e| BusError::iox("create subscriber", e))?;
        // Attach to the publishers already there now, not at the first receive: until then
        // a publisher running at full speed would fill the queue and drop.
        subscriber
            .update_connections()
            .map_err(|e| BusError::iox("connect subscriber", e))?;
        let answer = if topic.is_lossy() {
            None
        } else {
            let n = self
                .attached_events(topic.name())?
                .notifier_builder()
                .create()
                .map_err(|e| BusError::iox("create attached notifier", e))?;
            Some((n, EventId::new(attach_slot(subscriber.id().value()))))
        };
        let listener = self
            .event(&self.ns.iox_wake(topic.name()))?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iox("create listener", e))?;
        if topic.history() > 0 && with_history {
            // Ring the latch: a running publisher hands over its history.
            let n = self
                .event(&self.ns.iox_latch(topic.name()))?
                .notifier_builder()
                .default_event_id(EVENT_LATCH_REQUEST)
                .create()
                .map_err(|e| BusError::iox("create latch notifier", e))?;
            n.notify().map_err(|e| BusError::iox("ring latch", e))?;
        }
        Ok(IoxSubscriber {
            subscriber,
            listener,
            answer,
            spin: self.opts.spin,
            anticipate: self.opts.anticipate,
            cadence: Cadence::default(),
        })
    }

    /// The publishers and subscribers of `topic` now, if its service exists (it is not
    /// created: an observer looking at a pipeline changes nothing).
    pub fn port_counts<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<Option<(usize, usize)>, BusError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as O;
        topic.check()?;
        let name = self.ns.iox_service(topic.name());
        match self
            .node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<M>()
            .open()
        {
            Ok(s) => Ok(Some((
                s.dynamic_config().number_of_publishers(),
                s.dynamic_config().number_of_subscribers(),
            ))),
            Err(O::DoesNotExist) => Ok(None),
            Err(e) => Err(BusError::iox(format!("open {name} ({})", M::TYPE_NAME), e)),
        }
    }
}

/// A subscriber's slot among the `attached` event ids, from its port id (iceoryx2's
/// `UniqueSubscriberId` value): the two 64-bit halves xor-ed, multiplied by
/// [`ATTACH_SLOT_MULTIPLIER`] modulo 2^64, shifted right by [`ATTACH_SLOT_SHIFT`], modulo
/// [`ATTACH_SLOTS`].
pub fn attach_slot(port_id: u128) -> usize {
    let x = (port_id as u64) ^ ((port_id >> 64) as u64);
    (x.wrapping_mul(ATTACH_SLOT_MULTIPLIER) >> ATTACH_SLOT_SHIFT) as usize % ATTACH_SLOTS
}

/// Waits until every subscriber of `service` has answered on `answers`, or `limit` passed;
/// returns how many did not answer.
fn wait_for_subscribers<M: Message>(
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, M, ()>,
    answers: &iceoryx2::port::listener::Listener<Svc>,
    limit: Duration,
) -> Result<usize, BusError> {
    let mut waiting = std::collections::HashSet::new();
    service.dynamic_config().list_subscribers(|d| {
        waiting.insert(attach_slot(d.subscriber_id.value()));
        CallbackProgression::Continue
    });
    let deadline = Instant::now() + limit;
    while !waiting.is_empty() {
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        match answers.timed_wait(
            |a| {
                waiting.remove(&a.id.as_value());
            },
            deadline - now,
        ) {
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(BusError::iox("wait for subscribers", e)),
        }
    }
    Ok(waiting.len())
}

/// A latched publisher's helper thread: on each latch request it updates the publisher's
/// connections (which delivers the history) and wakes the subscribers.
///
/// It is stopped by a flag of its own, looked at every [`LATCH_LOOK`]: the latch event
/// service is the topic's, shared by every publisher of the topic in every process, so a
/// stop *event* would stop them all (a stage that dropped its health publisher stopped every
/// other process's health latch, and their late subscribers got no history). The stop event
/// is still rung, to end the wait at once; the others take it for a request, which costs them
/// one spare update.
struct Latch {
    stop: iceoryx2::port::notifier::Notifier<Svc>,
    stopping: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How long a latch thread waits for a request before it looks at its stop flag.
const LATCH_LOOK: Duration = Duration::from_millis(100);

impl Latch {
    fn start<M: Message>(
        events: iceoryx2::service::port_factory::event::PortFactory<Svc>,
        publisher: Arc<iceoryx2::port::publisher::Publisher<Svc, M, ()>>,
        wake: Arc<iceoryx2::port::notifier::Notifier<Svc>>,
    ) -> Result<Self, BusError> {
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| BusError::iox("create latch listener", e))?;
        let stop = events
            .notifier_builder()
            .default_event_id(EVENT_LATCH_STOP)
            .create()
            .map_err(|e| BusError::iox("create latch stop notifier", e))?;
        let stopping = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stopping.clone();
        let thread = std::thread::Builder::new()
            .name("iox-latch".into())
            .spawn(move || {
                while !flag.load(std::sync::atomic::Ordering::Acquire) {
                    let mut requested = false;
                    match listener.timed_wait(|_| requested = true, LATCH_LOOK) {
                        Ok(_) => {}
                        // A signal came (SIGTERM to stop, SIGCONT after a hang): the owner
                        // stops this thread with its flag, so keep serving until then.
                        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {
                            continue;
                        }
                        Err(e) => {
                            tracing::warn!(?e, "latch listener failed");
                            return;
                        }
                    }
                    if !requested || flag.load(std::sync::atomic::Ordering::Acquire) {
                        continue;
                    }
                    if let Err(e) = publisher.update_connections() {
                        tracing::warn!(?e, "latch: update connections");
                    }
                    let _ = wake.notify();
                }
            })
            .map_err(|e| BusError::io("spawn latch thread", e))?;
        Ok(Self {
            stop,
            stopping,
            thread: Some(thread),
        })
    }
}

impl Drop for Latch {
    fn drop(&mut self) {
        self.stopping
            .store(true, std::sync::atomic::Ordering::Release);
        let _ = self.stop.notify();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl std::fmt::Debug for Latch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Latch")
    }
}

/// Sends messages of one topic through loaned shared-memory samples.
pub struct IoxPublisher<M: Message> {
    // Dropped first: the latch thread holds clones of the publisher and notifier.
    _latch: Option<Latch>,
    publisher: Arc<iceoryx2::port::publisher::Publisher<Svc, M, ()>>,
    notifier: Arc<iceoryx2::port::notifier::Notifier<Svc>>,
    sequence: u64,
}

impl<M: Message> std::fmt::Debug for IoxPublisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IoxPublisher")
            .field("type", &M::TYPE_NAME)
            .field("sequence", &self.sequence)
            .finish()
    }
}

impl<M: Message> Publish<M> for IoxPublisher<M> {
    fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<(), BusError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| BusError::iox("loan sample", e))?;
        // Zeros straight into the shared memory. (`loan()` and `write_payload` would move a
        // whole `M`, several KiB, in from the stack.)
        zero_in_place(sample.payload_mut());
        // SAFETY: every byte of the payload was just written (zeros), and all zeros is a valid
        // `M` (`M: FromZeros`). iceoryx2 offers no safe way to mark a loan initialised in place:
        // its safe `write_payload` takes the value by move.
        let mut sample = unsafe { sample.assume_init() };
        let m = sample.payload_mut();
        *m.header_mut() = poserefer_messages::Header::new::<M>(0, 0, 0);
        fill(m);
        let h = m.header_mut();
        let (t, src) = (h.event_time_ns, h.source);
        *h = poserefer_messages::Header::new::<M>(self.sequence, t, src);
        self.sequence += 1;
        sample.send().map_err(|e| BusError::iox("send", e))?;
        self.notifier
            .notify()
            .map_err(|e| BusError::iox("notify", e))?;
        Ok(())
    }
}

/// Receives messages of one topic in place from shared memory.
pub struct IoxSubscriber<M: Message> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, M, ()>,
    listener: iceoryx2::port::listener::Listener<Svc>,
    /// Reliable topics: how this subscriber answers a new publisher's hello.
    answer: Option<(iceoryx2::port::notifier::Notifier<Svc>, EventId)>,
    spin: Duration,
    anticipate: Option<Duration>,
    cadence: Cadence,
}

impl<M: Message> std::fmt::Debug for IoxSubscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IoxSubscriber")
            .field("type", &M::TYPE_NAME)
            .finish()
    }
}

impl<M: Message> IoxSubscriber<M> {
    fn try_take<R>(&self, read: &mut Option<impl FnOnce(&M) -> R>) -> Result<Option<R>, BusError> {
        match self
            .subscriber
            .receive()
            .map_err(|e| BusError::iox("receive", e))?
        {
            None => Ok(None),
            Some(sample) => {
                let m = sample.payload();
                m.validate()?;
                match read.take() {
                    Some(f) => Ok(Some(f(m))),
                    None => Ok(None),
                }
            }
        }
    }

    /// Spins until `until`, taking a sample as soon as it is there.
    fn spin_until<R>(
        &self,
        until: Instant,
        read: &mut Option<impl FnOnce(&M) -> R>,
    ) -> Result<Option<R>, BusError> {
        loop {
            if let Some(r) = self.try_take(read)? {
                return Ok(Some(r));
            }
            if Instant::now() >= until {
                return Ok(None);
            }
            std::hint::spin_loop();
        }
    }

    /// Sleeps on the wake-up event until `until`, taking a sample whenever woken (a notify
    /// after the last check still wakes it), and answering a new publisher's hello.
    fn sleep_until<R>(
        &self,
        until: Instant,
        read: &mut Option<impl FnOnce(&M) -> R>,
    ) -> Result<Option<R>, BusError> {
        loop {
            let now = Instant::now();
            if now >= until {
                return Ok(None);
            }
            let mut hello = false;
            match self
                .listener
                .timed_wait(|a| hello |= a.id == EVENT_HELLO, until - now)
            {
                // A signal (SIGSTOP and SIGCONT of a hang, SIGCHLD) cut the wait short:
                // nothing is wrong, wait again for what is left of it.
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => continue,
                r => {
                    r.map_err(|e| BusError::iox("wait", e))?;
                }
            }
            if hello && let Some((notifier, slot)) = &self.answer {
                self.subscriber
                    .update_connections()
                    .map_err(|e| BusError::iox("connect subscriber", e))?;
                notifier
                    .notify_with_custom_event_id(*slot)
                    .map_err(|e| BusError::iox("answer publisher", e))?;
            }
            if let Some(r) = self.try_take(read)? {
                return Ok(Some(r));
            }
        }
    }

    fn wait_for_one<R>(
        &mut self,
        timeout: Duration,
        read: &mut Option<impl FnOnce(&M) -> R>,
    ) -> Result<Option<R>, BusError> {
        let start = Instant::now();
        let deadline = start + timeout;
        // Spin: a sample that arrives now is seen without a wake-up.
        if let Some(r) = self.spin_until(start + self.spin.min(timeout), read)? {
            return Ok(Some(r));
        }
        // A steady input: sleep until shortly before the next is due, then spin for it. The
        // sleep is the thread's, not the listener's: iceoryx2's timed wait on this event
        // overshoots its timeout (in a paced probe it returned only after the message in
        // 288 of 294 waits). A message that comes early is seen at the wake-up (its stream is
        // steady, so that is rare). A hello that comes meanwhile is answered at the next
        // listener wait, within a period, and so within `settle`.
        if let Some(ahead) = self.anticipate
            && let Some(due) = self.cadence.next_due()
        {
            let wake = due.checked_sub(ahead).unwrap_or(due).min(deadline);
            std::thread::sleep(wake.saturating_duration_since(Instant::now()));
            if let Some(r) = self.spin_until((due + ahead * 2).min(deadline), read)? {
                return Ok(Some(r));
            }
        }
        self.sleep_until(deadline, read)
    }
}

impl<M: Message> Subscribe<M> for IoxSubscriber<M> {
    fn recv_with<R>(
        &mut self,
        timeout: Duration,
        read: impl FnOnce(&M) -> R,
    ) -> Result<Option<R>, BusError> {
        let got = self.wait_for_one(timeout, &mut Some(read))?;
        if got.is_some() && self.anticipate.is_some() {
            self.cadence.arrived(Instant::now());
        }
        Ok(got)
    }
}

/// The cadence of a subscriber's input, learnt from arrival times: once the gaps between
/// messages have been steady (each within a quarter of their running mean) for a few
/// messages, when the next one is due. A gap off the cadence starts the learning again from
/// itself, so a pause costs a few messages, not a slow decay.
#[derive(Debug, Default, Clone)]
struct Cadence {
    last: Option<Instant>,
    period_ns: f64,
    steady: u32,
}

impl Cadence {
    /// Gaps longer than this are not a cadence worth spinning for; shorter than the writer's
    /// `settle`, so a hello that comes during the sleep is answered in time.
    const MAX_PERIOD_NS: f64 = 50e6;
    const STEADY_AFTER: u32 = 4;

    fn arrived(&mut self, at: Instant) {
        if let Some(last) = self.last {
            let gap = at.saturating_duration_since(last).as_nanos() as f64;
            if self.period_ns > 0.0 && (gap - self.period_ns).abs() <= self.period_ns * 0.25 {
                self.steady = self.steady.saturating_add(1);
                self.period_ns += (gap - self.period_ns) / 8.0;
            } else {
                // Off the cadence (a pause, a new stream): learn it again from this gap.
                self.period_ns = gap;
                self.steady = 0;
            }
        }
        self.last = Some(at);
    }

    fn next_due(&self) -> Option<Instant> {
        let steady = self.steady >= Self::STEADY_AFTER
            && self.period_ns > 0.0
            && self.period_ns <= Self::MAX_PERIOD_NS;
        steady.then(|| {
            self.last
                .map(|l| l + Duration::from_nanos(self.period_ns as u64))
        })?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_cadence_predicts_the_next_message_and_a_broken_one_does_not() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut c = Cadence::default();
        for k in 0..6 {
            c.arrived(ms(2 * k));
        }
        let due = c.next_due().expect("steady after a few periods");
        assert!(
            due >= ms(11) && due <= ms(11) + Duration::from_millis(2),
            "{:?}",
            due - t0
        );
        // A gap far off the period: no prediction until it is steady again.
        c.arrived(ms(60));
        assert_eq!(c.next_due(), None);
        // Too slow to be worth spinning for.
        let mut slow = Cadence::default();
        for k in 0..8 {
            slow.arrived(t0 + Duration::from_millis(500 * k));
        }
        assert_eq!(slow.next_due(), None);
    }
}
