//! Ports with their message type erased, made here once for every wire type.
//!
//! Why: a generic port (`IoxBus::publisher::<M>`, `Inbox::add::<M, _>`) is compiled again in
//! every crate that names it, with iceoryx2's service code under it: in an optimised build
//! rustc shares no generic code between crates. When every stage crate made its own ports, about
//! half of each one's build was iceoryx2 and its configuration's TOML code (`cargo llvm-lines`:
//! 51% and 23% of pose-replay's), compiled once per crate for the same few types. Made through
//! the functions here, which name each type of `poserefer_messages` in code that is not
//! generic, the ports are compiled once, in this crate; what a stage crate compiles of a topic
//! is a cast ([`Any`]) and a call through a vtable per message.
//!
//! [`crate::stage::Endpoints`] makes every stage's ports this way, and
//! [`crate::inbox::Inbox`] reads every subscription through [`AnySubscriber`]. Code that wants a port of
//! one transport and type (the conformance suite, the benchmarks) still uses the [`crate::Bus`]
//! trait directly.

use std::any::{Any, TypeId};
use std::time::Duration;

use poserefer_messages as msg;

use crate::iox::IoxBus;
use crate::zen::ZenohBus;
use crate::{Bus, BusError, Message, Publish, Subscribe, Topic};

/// A publisher whose message type is known only to itself.
pub trait AnyPublisher: Send {
    /// The type it sends.
    fn message_type(&self) -> TypeId;
    /// As [`Publish::publish_with`], with the message handed over as `&mut dyn Any`.
    fn publish_any(&mut self, fill: &mut dyn FnMut(&mut dyn Any)) -> Result<(), BusError>;
}

impl<P: Publish<M> + Send, M: Message> AnyPublisher for Port<P, M> {
    fn message_type(&self) -> TypeId {
        TypeId::of::<M>()
    }

    fn publish_any(&mut self, fill: &mut dyn FnMut(&mut dyn Any)) -> Result<(), BusError> {
        self.port.publish_with(|m: &mut M| fill(m))
    }
}

/// A subscriber whose message type is known only to itself.
pub trait AnySubscriber: Send {
    /// The type it receives.
    fn message_type(&self) -> TypeId;
    /// As [`Subscribe::recv_with`], with the message handed over as `&dyn Any`: `Ok(false)`
    /// on timeout.
    fn recv_any(
        &mut self,
        timeout: Duration,
        read: &mut dyn FnMut(&dyn Any),
    ) -> Result<bool, BusError>;
}

impl<S: Subscribe<M> + Send, M: Message> AnySubscriber for Port<S, M> {
    fn message_type(&self) -> TypeId {
        TypeId::of::<M>()
    }

    fn recv_any(
        &mut self,
        timeout: Duration,
        read: &mut dyn FnMut(&dyn Any),
    ) -> Result<bool, BusError> {
        Ok(self.port.recv_with(timeout, |m: &M| read(m))?.is_some())
    }
}

/// A typed port behind one of the erased traits.
#[derive(Debug)]
pub struct Port<P, M> {
    port: P,
    _m: std::marker::PhantomData<fn() -> M>,
}

impl<P, M> Port<P, M> {
    pub fn new(port: P) -> Self {
        Self {
            port,
            _m: std::marker::PhantomData,
        }
    }
}

/// A publisher of `M` over an erased port, for code that holds a port of one transport (the
/// launcher's): what it compiles is a cast, as for the stages' ports.
pub struct Publisher<M> {
    inner: Box<dyn AnyPublisher>,
    _m: std::marker::PhantomData<fn(M)>,
}

impl<M> std::fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("erased::Publisher")
    }
}

impl<M: Message> Publisher<M> {
    /// `inner` as a publisher of `M`; an error if it sends another type (whose cast in
    /// [`Publish::publish_with`] would fail and leave the sample unfilled).
    pub fn new(inner: Box<dyn AnyPublisher>) -> Result<Self, BusError> {
        of_type::<M>(inner.message_type(), "publisher")?;
        Ok(Self {
            inner,
            _m: std::marker::PhantomData,
        })
    }
}

impl<M: Message> Publish<M> for Publisher<M> {
    fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<(), BusError> {
        let mut fill = Some(fill);
        // The port's type is `M` (checked in `new`): the cast always succeeds.
        self.inner.publish_any(&mut |m| {
            if let (Some(m), Some(f)) = (m.downcast_mut::<M>(), fill.take()) {
                f(m);
            }
        })
    }
}

/// [`iox_publisher`] for a topic whose type is known here.
pub fn iox_publisher_of<M: Message>(
    bus: &IoxBus,
    topic: Topic<M>,
) -> Result<Publisher<M>, BusError> {
    Publisher::new(iox_publisher(bus, TypeId::of::<M>(), topic.retype())?)
}

/// [`zenoh_publisher`] for a topic whose type is known here.
pub fn zenoh_publisher_of<M: Message>(
    bus: &ZenohBus,
    topic: Topic<M>,
) -> Result<Publisher<M>, BusError> {
    Publisher::new(zenoh_publisher(bus, TypeId::of::<M>(), topic.retype())?)
}

/// An erased subscriber known to be of `M`: what an [`crate::inbox::Inbox`] reads.
pub struct Subscriber<M> {
    inner: Box<dyn AnySubscriber>,
    _m: std::marker::PhantomData<fn() -> M>,
}

impl<M> std::fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("erased::Subscriber")
    }
}

impl<M: Message> Subscriber<M> {
    /// `inner` as a subscriber of `M`; an error if it receives another type.
    pub fn new(inner: Box<dyn AnySubscriber>) -> Result<Self, BusError> {
        of_type::<M>(inner.message_type(), "subscriber")?;
        Ok(Self {
            inner,
            _m: std::marker::PhantomData,
        })
    }

    pub(crate) fn into_inner(self) -> Box<dyn AnySubscriber> {
        self.inner
    }
}

/// [`iox_subscriber`] for a topic whose type is known here.
pub fn iox_subscriber_of<M: Message>(
    bus: &IoxBus,
    topic: Topic<M>,
) -> Result<Subscriber<M>, BusError> {
    Subscriber::new(iox_subscriber(bus, TypeId::of::<M>(), topic.retype())?)
}

/// [`zenoh_subscriber`] for a topic whose type is known here.
pub fn zenoh_subscriber_of<M: Message>(
    bus: &ZenohBus,
    topic: Topic<M>,
) -> Result<Subscriber<M>, BusError> {
    Subscriber::new(zenoh_subscriber(bus, TypeId::of::<M>(), topic.retype())?)
}

/// An error unless a port of `got` is one of `M`.
fn of_type<M: Message>(got: TypeId, kind: &str) -> Result<(), BusError> {
    if got == TypeId::of::<M>() {
        return Ok(());
    }
    Err(BusError::Config(format!(
        "a {kind} of another type where {} was asked for",
        M::TYPE_NAME
    )))
}

fn not_a_message(topic: &str) -> BusError {
    BusError::Config(format!("{topic}: not a message type of poserefer_messages"))
}

/// Makes a port of a topic whose type is named.
trait Make {
    type Port;
    fn make<M: Message>(self, topic: Topic<M>) -> Result<Self::Port, BusError>;
}

/// Names every message type (`for_each_message!`) and makes the port of the one that is `want`.
/// Generic only over the four makers below, so it is compiled here, once for each: this is
/// where the ports of every type are compiled.
fn by_type<K: Make>(want: TypeId, topic: Topic<()>, maker: K) -> Result<K::Port, BusError> {
    macro_rules! arm {
        ($t:ident) => {
            if want == TypeId::of::<msg::$t>() {
                return maker.make(topic.retype::<msg::$t>());
            }
        };
    }
    poserefer_messages::for_each_message!(arm);
    Err(not_a_message(topic.name()))
}

struct IoxPublishers<'a>(&'a IoxBus);
struct ZenohPublishers<'a>(&'a ZenohBus);
struct IoxSubscribers<'a>(&'a IoxBus);
struct ZenohSubscribers<'a>(&'a ZenohBus);

impl Make for IoxPublishers<'_> {
    type Port = Box<dyn AnyPublisher>;
    fn make<M: Message>(self, topic: Topic<M>) -> Result<Self::Port, BusError> {
        Ok(Box::new(Port::<_, M>::new(self.0.publisher(topic)?)))
    }
}

impl Make for ZenohPublishers<'_> {
    type Port = Box<dyn AnyPublisher>;
    fn make<M: Message>(self, topic: Topic<M>) -> Result<Self::Port, BusError> {
        Ok(Box::new(Port::<_, M>::new(self.0.publisher(topic)?)))
    }
}

impl Make for IoxSubscribers<'_> {
    type Port = Box<dyn AnySubscriber>;
    fn make<M: Message>(self, topic: Topic<M>) -> Result<Self::Port, BusError> {
        Ok(Box::new(Port::<_, M>::new(self.0.subscriber(topic)?)))
    }
}

impl Make for ZenohSubscribers<'_> {
    type Port = Box<dyn AnySubscriber>;
    fn make<M: Message>(self, topic: Topic<M>) -> Result<Self::Port, BusError> {
        Ok(Box::new(Port::<_, M>::new(self.0.subscriber(topic)?)))
    }
}

/// The iceoryx2 publisher of `topic`, whose messages are of the type `want`.
pub fn iox_publisher(
    bus: &IoxBus,
    want: TypeId,
    topic: Topic<()>,
) -> Result<Box<dyn AnyPublisher>, BusError> {
    by_type(want, topic, IoxPublishers(bus))
}

/// The Zenoh publisher of `topic`, whose messages are of the type `want`.
pub fn zenoh_publisher(
    bus: &ZenohBus,
    want: TypeId,
    topic: Topic<()>,
) -> Result<Box<dyn AnyPublisher>, BusError> {
    by_type(want, topic, ZenohPublishers(bus))
}

/// The iceoryx2 subscriber of `topic`, whose messages are of the type `want`.
pub fn iox_subscriber(
    bus: &IoxBus,
    want: TypeId,
    topic: Topic<()>,
) -> Result<Box<dyn AnySubscriber>, BusError> {
    by_type(want, topic, IoxSubscribers(bus))
}

/// The Zenoh subscriber of `topic`, whose messages are of the type `want`.
pub fn zenoh_subscriber(
    bus: &ZenohBus,
    want: TypeId,
    topic: Topic<()>,
) -> Result<Box<dyn AnySubscriber>, BusError> {
    by_type(want, topic, ZenohSubscribers(bus))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::inbox::Inbox;
    use crate::iox::IoxOptions;
    use crate::{Namespace, topics};

    fn bus(ns: &Namespace, stage: &str) -> IoxBus {
        IoxBus::new(ns, stage, IoxOptions::default()).unwrap()
    }

    #[test]
    fn a_port_of_every_message_type_is_of_that_type() {
        let ns = Namespace::unique("erased-types");
        let (a, b) = (bus(&ns, "pose-replay"), bus(&ns, "affordance"));
        let mut n = 0;
        macro_rules! check {
            ($t:ident) => {
                let want = TypeId::of::<msg::$t>();
                let name: &'static str = format!("erased-{n}").leak();
                let topic = Topic::<()>::new(name);
                // The publisher first: it waits for no one.
                let p = iox_publisher(&a, want, topic).unwrap();
                let s = iox_subscriber(&b, want, topic).unwrap();
                assert_eq!(s.message_type(), want, stringify!($t));
                assert_eq!(p.message_type(), want, stringify!($t));
                n += 1;
            };
        }
        poserefer_messages::for_each_message!(check);
        assert_eq!(n, 12);
    }

    #[test]
    fn a_type_that_is_not_a_message_is_refused_with_its_topic_named() {
        let ns = Namespace::unique("erased-foreign");
        let a = bus(&ns, "pose-replay");
        let e = iox_publisher(&a, TypeId::of::<u32>(), Topic::new("not-a-message"))
            .err()
            .unwrap();
        assert!(e.to_string().contains("not-a-message"), "{e}");
        let e = iox_subscriber(&a, TypeId::of::<u32>(), Topic::new("not-a-message"))
            .err()
            .unwrap();
        assert!(e.to_string().contains("not a message type"), "{e}");
    }

    #[test]
    fn a_port_of_another_type_is_refused_where_one_type_is_asked_for() {
        let ns = Namespace::unique("erased-mismatch");
        let b = bus(&ns, "affordance");
        let want = TypeId::of::<msg::SceneGraph>();
        let port = iox_subscriber(&b, want, topics::SCENE.retype()).unwrap();
        let e = Subscriber::<msg::PoseFrame>::new(port).err().unwrap();
        assert!(e.to_string().contains("PoseFrame"), "{e}");
        let a = bus(&ns, "pose-replay");
        let port = iox_publisher(&a, want, Topic::new("erased-mismatch-out")).unwrap();
        let e = Publisher::<msg::PoseFrame>::new(port).err().unwrap();
        assert!(
            e.to_string().contains("publisher") && e.to_string().contains("PoseFrame"),
            "{e}"
        );
    }

    #[test]
    fn a_message_crosses_erased_ports_unchanged_and_in_order() {
        let ns = Namespace::unique("erased-cross");
        let (a, b) = (bus(&ns, "pose-replay"), bus(&ns, "affordance"));
        let want = TypeId::of::<msg::PoseFrame>();
        let mut inbox = Inbox::new();
        let port = iox_subscriber_of(&b, topics::POSE_FRAMES).unwrap();
        let mut q = inbox.add_erased("pose-frames", port, 8).unwrap();
        let mut p = iox_publisher(&a, want, topics::POSE_FRAMES.retype()).unwrap();
        let sent = msg::example::pose_frame(7);
        for i in 0..20u64 {
            p.publish_any(&mut |m| {
                let m = m.downcast_mut::<msg::PoseFrame>().unwrap();
                *m = sent;
                m.frame_index = i;
            })
            .unwrap();
        }
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        let mut got = Vec::new();
        while got.len() < 20 && std::time::Instant::now() < deadline {
            match q.pop() {
                Some(f) => got.push(f),
                None => inbox.wait(Duration::from_millis(50)),
            }
        }
        assert_eq!(got.len(), 20, "frames missing");
        for (i, f) in got.iter().enumerate() {
            assert_eq!(f.frame_index, i as u64);
            assert_eq!(f.header.sequence, i as u64);
            assert_eq!(f.joints, sent.joints);
        }
    }
}
