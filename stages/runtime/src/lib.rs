//! The stage runtime (issue 5): the bus that carries `poserefer-messages` between stages.
//!
//! - [`iox`]: iceoryx2 between processes on one host. Publishers loan a sample in shared
//!   memory and the message is written in place; subscribers validate it in place (no copy at
//!   either end). A subscriber spins briefly, then sleeps on an iceoryx2 event, so an idle
//!   stage uses no CPU.
//! - [`zen`]: Zenoh between hosts, carrying the same bytes. Multicast scouting is always off;
//!   peers connect by explicit endpoints, optionally with mutual TLS ([`certs`]) and access
//!   control derived from the pipeline's graph ([`acl`]).
//! - [`placement`]: which of the two an edge uses, from where its ends run.
//! - [`names`]: every service name and key expression, under a per-pipeline namespace.
//! - [`foreign`]: all of that written out for clients outside this runtime (the Python
//!   package in `python/`).
//!
//! Why not `iceoryx2-tunnel-zenoh`: it is published for iceoryx2 0.8 only, and this project is
//! on iceoryx2 0.10, so the runtime puts a cross-host edge on Zenoh itself (the same bytes as
//! iceoryx2 carries, so no translation is needed).

pub mod acl;
pub mod certs;
pub mod erased;
mod error;
pub mod foreign;
pub mod inbox;
pub mod iox;
pub mod marks;
pub mod names;
pub mod placement;
pub mod recent;
pub mod resume;
pub mod scenes;
pub mod settings;
pub mod shutdown;
pub mod stage;
pub mod tap;
pub mod zen;

use std::time::Duration;

pub use error::BusError;
pub use names::{Namespace, Topic, topics};
pub use poserefer_messages as messages;

/// A type the bus can carry: a validated wire type that iceoryx2 may place in shared memory.
pub trait Message: messages::Wire + iceoryx2::prelude::ZeroCopySend {}
impl<M: messages::Wire + iceoryx2::prelude::ZeroCopySend> Message for M {}

/// The sending end of a topic.
pub trait Publish<M: Message> {
    /// Writes a message in place (the transport's buffer, zeroed, header stamped) and sends
    /// it. The publisher sets magic, version, kind and sequence; `fill` sets the rest
    /// (event time and source included).
    fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<(), BusError>;

    /// Sends a copy of `m` (header sequence restamped).
    fn publish(&mut self, m: &M) -> Result<(), BusError> {
        self.publish_with(|slot| *slot = *m)
    }
}

/// The receiving end of a topic.
pub trait Subscribe<M: Message> {
    /// Waits up to `timeout` for the next message and hands it, validated, to `read`
    /// (in place where the transport allows). `Ok(None)` on timeout; an invalid message is
    /// `Err(BusError::Decode)` and the next call goes on with the one after it.
    fn recv_with<R>(
        &mut self,
        timeout: Duration,
        read: impl FnOnce(&M) -> R,
    ) -> Result<Option<R>, BusError>;

    /// Waits up to `timeout` for the next message and copies it out.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Box<M>>, BusError> {
        self.recv_with(timeout, |m| Box::new(*m))
    }
}

/// A transport: makes ports for topics and knows which stages of the namespace are alive.
/// The conformance suite is written once against this trait.
pub trait Bus {
    type Publisher<M: Message>: Publish<M>;
    type Subscriber<M: Message>: Subscribe<M>;
    /// Which transport this is.
    fn kind(&self) -> placement::Transport;
    fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<Self::Publisher<M>, BusError>;
    fn subscriber<M: Message>(&self, topic: Topic<M>) -> Result<Self::Subscriber<M>, BusError>;
    /// The stages of the namespace that are alive now (dead ones are cleaned up on the way).
    fn alive_stages(&self) -> Result<Vec<String>, BusError>;
}

/// Logging for binaries and tests: quiet by default, `RUST_LOG` opens it up. iceoryx2's own
/// logger is set to errors only.
pub fn init_logging() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
}
