//! A viewer of the live view: a Foxglove WebSocket client (protocol `foxglove.sdk.v1`) that
//! subscribes to every channel the server advertises and hands over each message it gets.
//! The benchmark watches the pipeline with it (the live view's cost with a viewer attached)
//! and the tests read back what the live view sent.

use std::collections::HashMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::Value;
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// The WebSocket subprotocol of Foxglove's SDK servers.
pub const SUBPROTOCOL: &str = "foxglove.sdk.v1";

#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error("connecting to the live view at {url}: {message}")]
    Connect { url: String, message: String },
    #[error("the live view at {url}: {message}")]
    Protocol { url: String, message: String },
    #[error("the live view at {url} closed the connection")]
    Closed { url: String },
}

/// One message the live view sent.
#[derive(Debug, Clone)]
pub struct Received {
    pub topic: String,
    pub log_time: u64,
    pub json: Value,
}

/// A connected viewer.
pub struct Viewer {
    url: String,
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    /// Subscription id -> topic.
    subscriptions: HashMap<u32, String>,
    next_id: u32,
}

impl std::fmt::Debug for Viewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewer")
            .field("url", &self.url)
            .field("subscriptions", &self.subscriptions)
            .finish_non_exhaustive()
    }
}

impl Viewer {
    /// Connects to `url` (`ws://HOST:PORT`), trying again until `within` has passed (the
    /// server may not be up yet).
    pub fn connect(url: &str, within: Duration) -> Result<Self, ViewerError> {
        let start = Instant::now();
        let err = |message: String| ViewerError::Connect {
            url: url.to_owned(),
            message,
        };
        loop {
            let mut req = url.into_client_request().map_err(|e| err(e.to_string()))?;
            req.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                SUBPROTOCOL.parse().map_err(|_| err("subprotocol".into()))?,
            );
            match tungstenite::connect(req) {
                Ok((ws, _)) => {
                    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                        s.set_read_timeout(Some(Duration::from_millis(100)))
                            .map_err(|e| err(e.to_string()))?;
                    }
                    return Ok(Self {
                        url: url.to_owned(),
                        ws,
                        subscriptions: HashMap::new(),
                        next_id: 1,
                    });
                }
                Err(e) if start.elapsed() < within => {
                    tracing::debug!(%e, "live view not up yet");
                    std::thread::sleep(Duration::from_millis(100));
                }
                Err(e) => return Err(err(e.to_string())),
            }
        }
    }

    /// The topics subscribed to so far.
    pub fn topics(&self) -> Vec<&str> {
        self.subscriptions.values().map(String::as_str).collect()
    }

    fn protocol(&self, message: impl Into<String>) -> ViewerError {
        ViewerError::Protocol {
            url: self.url.clone(),
            message: message.into(),
        }
    }

    /// Subscribes to every channel an `advertise` names.
    fn subscribe(&mut self, advertise: &Value) -> Result<(), ViewerError> {
        let mut subs = Vec::new();
        for ch in advertise["channels"].as_array().into_iter().flatten() {
            let (Some(cid), Some(topic)) = (ch["id"].as_u64(), ch["topic"].as_str()) else {
                return Err(
                    self.protocol(format!("an advertised channel without id or topic: {ch}"))
                );
            };
            let id = self.next_id;
            self.next_id += 1;
            self.subscriptions.insert(id, topic.to_owned());
            subs.push(serde_json::json!({"id": id, "channelId": cid}));
        }
        if subs.is_empty() {
            return Ok(());
        }
        let text = serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string();
        self.ws
            .send(Message::text(text))
            .map_err(|e| self.protocol(format!("subscribing: {e}")))
    }

    /// The next message on a subscribed channel, waiting at most `timeout`; `None` when none
    /// came in that time. Advertisements met on the way are subscribed to.
    pub fn next(&mut self, timeout: Duration) -> Result<Option<Received>, ViewerError> {
        let deadline = Instant::now() + timeout;
        loop {
            if Instant::now() >= deadline {
                return Ok(None);
            }
            let m = match self.ws.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    return Err(ViewerError::Closed {
                        url: self.url.clone(),
                    });
                }
                Err(e) => return Err(self.protocol(e.to_string())),
            };
            match m {
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(t.as_str())
                        .map_err(|e| self.protocol(format!("not JSON: {e}")))?;
                    if v["op"] == "advertise" {
                        self.subscribe(&v)?;
                    }
                }
                Message::Binary(b) => {
                    // opcode 1 (message data), u32 subscription id, u64 log time, payload.
                    if b.len() < 13 || b[0] != 1 {
                        continue;
                    }
                    let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                    let mut t = [0u8; 8];
                    t.copy_from_slice(&b[5..13]);
                    let Some(topic) = self.subscriptions.get(&sub).cloned() else {
                        continue;
                    };
                    let json = serde_json::from_slice(&b[13..])
                        .map_err(|e| self.protocol(format!("{topic}: a message not JSON: {e}")))?;
                    return Ok(Some(Received {
                        topic,
                        log_time: u64::from_le_bytes(t),
                        json,
                    }));
                }
                Message::Close(_) => {
                    return Err(ViewerError::Closed {
                        url: self.url.clone(),
                    });
                }
                _ => {}
            }
        }
    }
}
