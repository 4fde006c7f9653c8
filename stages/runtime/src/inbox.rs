//! Fan-in of several subscriptions into one stage loop, with back-pressure kept.
//!
//! Each subscription gets a reader thread that blocks on its transport (an iceoryx2 event or a
//! Zenoh channel: no polling) and copies each validated message into a bounded queue of its
//! own, then rings the stage's one bell. The stage loop takes from the queues it wants and
//! sleeps on the bell otherwise. A queue the loop leaves alone fills up; its reader then stops
//! taking from the transport, whose own queue fills, and the publisher is held back: that is
//! how "as fast as the consumers take it" reaches the replays without a message dropped.
//!
//! The copy out of shared memory is the one the stages need anyway: every stage keeps what it
//! received (frames until their windows close, cues until scored, scores until fused).

use std::any::Any;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, SendTimeoutError, Sender, bounded};

use crate::erased::{AnySubscriber, Port, Subscriber};
use crate::{BusError, Message, Subscribe};

/// How often a reader thread looks at the stop flag while its transport is idle.
const READER_TICK: Duration = Duration::from_millis(200);

#[derive(Debug, Default)]
struct Bell {
    rung: Mutex<u64>,
    cv: Condvar,
}

impl Bell {
    fn ring(&self) {
        if let Ok(mut n) = self.rung.lock() {
            *n += 1;
            self.cv.notify_all();
        }
    }
}

/// One subscription's queue in the stage loop.
///
/// Its channel carries the messages as `Box<dyn Any + Send>`, so that the reader thread and
/// the channel are compiled once, in this crate, not again for every message type in every
/// stage crate ([`crate::erased`] says why that matters); [`Queue::pop`] casts back.
#[derive(Debug)]
pub struct Queue<M> {
    rx: Receiver<Received>,
    held: Option<Box<M>>,
    decode_errors: Arc<AtomicU64>,
    received: u64,
}

/// A received message in a reader's channel, its type erased.
type Received = Box<dyn Any + Send>;

impl<M: 'static> Queue<M> {
    /// The next message in the channel. Every message in it is an `M` (the reader's port was
    /// checked to be of `M`), so a failed cast cannot happen; it would drop the message.
    fn take(&self) -> Option<Box<M>> {
        self.rx.try_recv().ok().and_then(|m| m.downcast::<M>().ok())
    }

    /// The next message, if one is waiting.
    pub fn pop(&mut self) -> Option<Box<M>> {
        let m = self.held.take().or_else(|| self.take());
        if m.is_some() {
            self.received += 1;
        }
        m
    }

    /// The next message, left in the queue.
    pub fn peek(&mut self) -> Option<&M> {
        if self.held.is_none() {
            self.held = self.take();
        }
        self.held.as_deref()
    }

    /// Messages that failed validation and were skipped (each logged with its topic).
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors.load(Ordering::Relaxed)
    }

    /// Messages popped so far.
    pub fn received(&self) -> u64 {
        self.received
    }
}

/// Copies a received `M` out of the transport's buffer into the reader's channel.
fn copy_out<M: Message>(m: &dyn Any) -> Option<Received> {
    m.downcast_ref::<M>().map(|m| Box::new(*m) as Received)
}

/// The stage loop's side of its subscriptions.
#[derive(Debug, Default)]
pub struct Inbox {
    bell: Arc<Bell>,
    seen: u64,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

/// At most one log line per [`LogLimit::PERIOD`]; counts what it held back.
#[derive(Debug, Default)]
pub struct LogLimit {
    last: Option<std::time::Instant>,
    held: u64,
}

impl LogLimit {
    pub const PERIOD: Duration = Duration::from_secs(5);

    /// Whether to log now; if so, how many were held back since the last line (this one
    /// included).
    pub fn allow(&mut self) -> Option<u64> {
        self.held += 1;
        let now = std::time::Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < Self::PERIOD)
        {
            return None;
        }
        self.last = Some(now);
        Some(std::mem::take(&mut self.held))
    }
}

impl Inbox {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts reading `sub` into a queue of `capacity` messages. `topic` names it in logs.
    pub fn add<M, S>(
        &mut self,
        topic: &'static str,
        sub: S,
        capacity: usize,
    ) -> Result<Queue<M>, BusError>
    where
        M: Message + Send + 'static,
        S: Subscribe<M> + Send + 'static,
    {
        self.add_erased(
            topic,
            Subscriber::new(Box::new(Port::<S, M>::new(sub)))?,
            capacity,
        )
    }

    /// Starts reading a port made by [`crate::erased`] into a queue of `capacity` messages.
    pub fn add_erased<M: Message>(
        &mut self,
        topic: &'static str,
        sub: Subscriber<M>,
        capacity: usize,
    ) -> Result<Queue<M>, BusError> {
        let sub = sub.into_inner();
        let decode_errors = Arc::new(AtomicU64::new(0));
        let rx = self.start_reader(topic, sub, capacity, copy_out::<M>, decode_errors.clone())?;
        Ok(Queue {
            rx,
            held: None,
            decode_errors,
            received: 0,
        })
    }

    /// The reader thread of one subscription (not generic: compiled once, here).
    fn start_reader(
        &mut self,
        topic: &'static str,
        mut sub: Box<dyn AnySubscriber>,
        capacity: usize,
        copy: fn(&dyn Any) -> Option<Received>,
        errors: Arc<AtomicU64>,
    ) -> Result<Receiver<Received>, BusError> {
        let (tx, rx): (Sender<Received>, Receiver<Received>) = bounded(capacity.max(1));
        let (bell, stop) = (self.bell.clone(), self.stop.clone());
        let thread = std::thread::Builder::new()
            .name(format!("rx-{topic}"))
            .spawn(move || {
                let mut limit = LogLimit::default();
                while !stop.load(Ordering::Relaxed) {
                    let mut got = None;
                    match sub.recv_any(READER_TICK, &mut |m| got = copy(m)) {
                        Ok(_) => {
                            let Some(mut m) = got else { continue };
                            loop {
                                match tx.send_timeout(m, READER_TICK) {
                                    Ok(()) => break,
                                    Err(SendTimeoutError::Timeout(back)) => {
                                        if stop.load(Ordering::Relaxed) {
                                            return;
                                        }
                                        bell.ring();
                                        m = back;
                                    }
                                    Err(SendTimeoutError::Disconnected(_)) => return,
                                }
                            }
                            bell.ring();
                        }
                        Err(BusError::Decode(e)) => {
                            let total = errors.fetch_add(1, Ordering::Relaxed) + 1;
                            // A foreign writer can send junk as fast as it likes: at most one
                            // line per topic every few seconds, with the count.
                            if let Some(since) = limit.allow() {
                                tracing::warn!(topic, error = %e, skipped_since_last_line = since, total, "skipped an invalid message");
                            }
                        }
                        Err(e) => {
                            tracing::error!(topic, error = %e, "receiving failed; retrying");
                            std::thread::sleep(READER_TICK);
                        }
                    }
                }
            })
            .map_err(|e| BusError::io(format!("spawn the reader of {topic}"), e))?;
        self.threads.push(thread);
        Ok(rx)
    }

    /// Sleeps until some reader delivered a message since the last call, or `timeout` passed.
    pub fn wait(&mut self, timeout: Duration) {
        let Ok(guard) = self.bell.rung.lock() else {
            return;
        };
        let seen = self.seen;
        let (guard, _) = self
            .bell
            .cv
            .wait_timeout_while(guard, timeout, |n| *n == seen)
            .unwrap_or_else(|p| p.into_inner());
        self.seen = *guard;
    }
}

impl Drop for Inbox {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
