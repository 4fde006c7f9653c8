//! The live view: Foxglove's WebSocket protocol, served by the `foxglove` crate. Open
//! `ws://HOST:PORT` in Foxglove (or `poserefer`'s own test client) while the pipeline runs: the
//! room, the speaker and each decision as it comes, on the same channels and schemas as the
//! recording's Foxglove rendition.
//!
//! A viewer that connects late still gets the room: on every subscription to the scene
//! channel the last scene is sent again (Foxglove's WebSocket has no latching of its own).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    ChannelBuilder, Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};

use crate::foxglove as fx;

/// The live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("live view address {0:?}: expected HOST:PORT (port 0: any free one)")]
    Address(String),
    #[error("live view on {addr}: {source}")]
    Start {
        addr: String,
        #[source]
        source: foxglove::FoxgloveError,
    },
}

/// Which of [`fx::CHANNELS`] a message goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    Scene = 0,
    Skeleton = 1,
    Decision = 2,
    DecisionsLog = 3,
}

struct Latch {
    /// Subscriptions made since the start (by any viewer, to any channel).
    subscribed: AtomicUsize,
    scene: Mutex<Option<(Vec<u8>, u64)>>,
    channel: Mutex<Option<Arc<RawChannel>>>,
}

impl ServerListener for Latch {
    fn on_subscribe(&self, _client: Client, channel: ChannelView<'_>) {
        self.subscribed.fetch_add(1, Ordering::SeqCst);
        if channel.topic() != fx::SCENE.0 {
            return;
        }
        let (Ok(scene), Ok(ch)) = (self.scene.lock(), self.channel.lock()) else {
            return;
        };
        if let (Some((bytes, ts)), Some(ch)) = (scene.as_ref(), ch.as_ref()) {
            ch.log_with_meta(
                bytes,
                foxglove::PartialMetadata {
                    log_time: Some(*ts),
                },
            );
        }
    }
}

/// Messages a slow viewer may fall behind by before it loses the oldest.
pub const BACKLOG: usize = 16_384;

/// A running live view.
pub struct LiveView {
    /// Held for the server's life: the server keeps only a weak reference to its context, and
    /// advertises nothing once it is gone.
    _context: Arc<Context>,
    handle: Option<WebSocketServerHandle>,
    channels: Vec<Arc<RawChannel>>,
    latch: Arc<Latch>,
    /// Messages handed to the server (it sends each to the clients subscribed to it).
    pub sent: u64,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("sent", &self.sent)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// Serves on `addr` (`HOST:PORT`).
    pub fn start(addr: &str) -> Result<Self, LiveError> {
        let (host, port) = addr
            .rsplit_once(':')
            .and_then(|(h, p)| Some((h.trim_matches(['[', ']']), p.parse::<u16>().ok()?)))
            .filter(|(h, _)| !h.is_empty())
            .ok_or_else(|| LiveError::Address(addr.to_owned()))?;
        // A context of its own: nothing else in the process logs to this server.
        let ctx = Context::new();
        let mut channels = Vec::new();
        for (topic, name, schema) in fx::CHANNELS {
            let ch = ChannelBuilder::new(topic)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", schema.as_bytes().to_vec()))
                .context(&ctx)
                .build_raw()
                .map_err(|source| LiveError::Start {
                    addr: addr.to_owned(),
                    source,
                })?;
            channels.push(ch);
        }
        let latch = Arc::new(Latch {
            subscribed: AtomicUsize::new(0),
            scene: Mutex::new(None),
            channel: Mutex::new(Some(channels[View::Scene as usize].clone())),
        });
        let handle = WebSocketServer::new()
            .name("poserefer")
            .bind(host, port)
            .context(&ctx)
            .listener(latch.clone())
            // A viewer that falls behind loses its oldest messages past this many (the
            // pipeline is never held back by a viewer); at 30 fps with every decision, minutes.
            .message_backlog_size(BACKLOG)
            .start_blocking()
            .map_err(|source| LiveError::Start {
                addr: addr.to_owned(),
                source,
            })?;
        Ok(Self {
            _context: ctx,
            handle: Some(handle),
            channels,
            latch,
            sent: 0,
        })
    }

    /// The port it serves on (the one chosen when asked for port 0).
    pub fn port(&self) -> u16 {
        self.handle.as_ref().map_or(0, WebSocketServerHandle::port)
    }

    /// Subscriptions viewers have made since the start.
    pub fn subscriptions(&self) -> usize {
        self.latch.subscribed.load(Ordering::SeqCst)
    }

    /// Waits until a viewer has subscribed (and has gone a moment without subscribing to
    /// more), at most `limit`; whether one did.
    pub fn wait_for_viewer(&self, limit: Duration) -> bool {
        let start = Instant::now();
        let mut last = (0, Instant::now());
        while start.elapsed() < limit && !poserefer_runtime::shutdown::requested() {
            let n = self.subscriptions();
            if n != last.0 {
                last = (n, Instant::now());
            } else if n > 0 && last.1.elapsed() >= Duration::from_millis(200) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.subscriptions() > 0
    }

    /// Viewers connected now.
    pub fn clients(&self) -> usize {
        self.handle
            .as_ref()
            .map_or(0, WebSocketServerHandle::client_count)
    }

    /// Sends `json` on `view`'s channel to every viewer subscribed to it.
    pub fn send(&mut self, view: View, json: &[u8], log_time: u64) {
        if view == View::Scene
            && let Ok(mut s) = self.latch.scene.lock()
        {
            *s = Some((json.to_vec(), log_time));
        }
        let ch = &self.channels[view as usize];
        if ch.has_sinks() {
            ch.log_with_meta(
                json,
                foxglove::PartialMetadata {
                    log_time: Some(log_time),
                },
            );
            self.sent += 1;
        }
    }

    /// Stops serving (viewers are disconnected).
    pub fn stop(mut self) {
        if let Ok(mut c) = self.latch.channel.lock() {
            c.take();
        }
        if let Some(h) = self.handle.take() {
            drop(h.stop());
        }
    }
}
